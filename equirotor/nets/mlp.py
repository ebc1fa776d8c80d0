"""Plain multilayer perceptron with the ensemble contract (see :mod:`equirotor.nets.linear`).

Defaults (documented choices):
    activation "tanh": smooth and bounded; the paper trains for smooth control (temporal / spatial
        regularisation) and the small yaw actor (2 x 4) needs a non-saturating-at-zero, odd-friendly
        nonlinearity. "relu", "elu", "silu", "gelu" are available.
    init "orthogonal": hidden layers with the activation's gain (5/3 for tanh), the output layer with
        ``out_gain`` (1.0 by default), all biases zero. "default" gives PyTorch's nn.Linear init.
    norm None: no normalisation. "layer": a layer normalisation (per-member affine) between each hidden
        linear layer and its activation, the usual stabiliser of TD critics (docs/design.md, quick
        recipe); offered for critics, which are not exported.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from .linear import (EnsembleLayerNorm, EnsembleLinear, activation_gain, check_ensemble, check_input, check_norm,
                     make_activation)

__all__ = ["MLP", "check_hidden"]


def check_hidden(hidden: Sequence[int], name: str = "hidden") -> tuple[int, ...]:
    try:
        h = tuple(int(n) for n in hidden)
    except TypeError:
        raise ValueError(f"{name} must be a sequence of positive ints, got {hidden!r}") from None
    if any(n < 1 for n in h) or any(int(n) != n for n in hidden):
        raise ValueError(f"{name} must be a sequence of positive ints, got {hidden!r}")
    return h


class MLP(nn.Module):
    """in_dim -> hidden[0] -> ... -> hidden[-1] -> out_dim, activation after every hidden layer (after its
    layer normalisation when ``norm="layer"``), linear output.

    Input (B, in_dim) -> (B, out_dim); with ensemble=E, (E, B, in_dim) or (B, in_dim) -> (E, B, out_dim).
    ``out_bias=False`` drops the output layer's bias (used by the Z2-symmetrised networks, where the bias
    of odd outputs would cancel and get no gradient).
    """

    def __init__(self, in_dim: int, out_dim: int, hidden: Sequence[int] = (64, 64), activation: str = "tanh",
                 ensemble: int | None = None, init: str = "orthogonal", out_gain: float = 1.0,
                 out_bias: bool = True, dtype: torch.dtype = torch.float32, norm: str | None = None):
        super().__init__()
        self.in_dim, self.out_dim = int(in_dim), int(out_dim)
        self.hidden = check_hidden(hidden)
        self.ensemble = check_ensemble(ensemble)
        self.activation = activation
        self.norm = check_norm(norm)
        gain = activation_gain(activation)
        layers: list[nn.Module] = []
        widths = (self.in_dim,) + self.hidden
        for a, b in zip(widths[:-1], widths[1:]):
            layers.append(EnsembleLinear(a, b, ensemble, init=init, gain=gain, dtype=dtype))
            if norm == "layer":
                layers.append(EnsembleLayerNorm(b, ensemble, dtype=dtype))
            layers.append(make_activation(activation))
        layers.append(EnsembleLinear(widths[-1], self.out_dim, ensemble, bias=out_bias, init=init, gain=out_gain,
                                     dtype=dtype))
        self.layers = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_input(x, self.in_dim, self.ensemble)
        # The layers' forward() is called directly: at these widths the per-module call machinery
        # of nn.Sequential (hook checks, dispatch) costs as much as the matmuls (the modules carry
        # no hooks; forward hooks registered on the inner layers are not run).
        layers = self.layers._modules.values()
        for layer in layers:
            x = layer.forward(x)
        return x
