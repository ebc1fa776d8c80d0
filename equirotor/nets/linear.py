"""Batched ("ensemble") linear layer, activations, initialisation and input-shape checks.

Ensemble contract shared by every network in :mod:`equirotor.nets`:
    ensemble=None: input (B, in) -> output (B, out).
    ensemble=E:    every parameter carries a leading axis E (member e's parameter is ``p[e]``, of the
                   shape the ensemble=None network has); input (E, B, in), or (B, in) broadcast to all
                   members -> output (E, B, out). Implemented with one batched matmul per layer
                   (torch.baddbmm), never a Python loop over members.

Initialisation (``init``):
    "orthogonal" (default): weights orthogonal with gain ``gain`` (the hidden layers of an MLP use
                 torch's recommended gain for their activation: 5/3 tanh, sqrt(2) relu ...), biases 0;
                 each ensemble member drawn independently.
    "default":   PyTorch's nn.Linear default, U(-1/sqrt(in), 1/sqrt(in)) for weights and biases.
"""
from __future__ import annotations

import math

import torch
from torch import nn

__all__ = ["EnsembleLinear", "EnsembleLayerNorm", "NORMS", "check_norm", "ACTIVATIONS", "INITS", "DTYPES",
           "make_activation", "activation_gain", "check_input",
           "check_ensemble", "check_dtype"]

ACTIVATIONS = ("tanh", "relu", "elu", "silu", "gelu")
INITS = ("orthogonal", "default")
DTYPES = {"float32": torch.float32, "float64": torch.float64}
NORMS = (None, "layer")


def make_activation(name: str) -> nn.Module:
    """nn.Module for activation ``name`` (one of :data:`ACTIVATIONS`)."""
    table = {"tanh": nn.Tanh, "relu": nn.ReLU, "elu": nn.ELU, "silu": nn.SiLU, "gelu": nn.GELU}
    if name not in table:
        raise ValueError(f"unknown activation {name!r}; choose one of {ACTIVATIONS}")
    return table[name]()


def activation_gain(name: str) -> float:
    """Orthogonal-init gain for the layer feeding activation ``name``."""
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; choose one of {ACTIVATIONS}")
    if name in ("tanh", "relu"):
        return nn.init.calculate_gain(name)
    return math.sqrt(2.0)  # elu / silu / gelu behave like relu for positive inputs


def check_ensemble(ensemble) -> int | None:
    if ensemble is None:
        return None
    if isinstance(ensemble, bool) or not isinstance(ensemble, int) or ensemble < 1:
        raise ValueError(f"ensemble must be None or a positive int, got {ensemble!r}")
    return ensemble


def check_dtype(dtype) -> torch.dtype:
    """The torch dtype for ``dtype`` (torch.float32 / torch.float64, or its name in :data:`DTYPES`)."""
    if isinstance(dtype, str):
        if dtype not in DTYPES:
            raise ValueError(f"unknown dtype {dtype!r}; choose one of {tuple(DTYPES)}")
        return DTYPES[dtype]
    if dtype not in DTYPES.values():
        raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype!r}")
    return dtype


def check_norm(norm) -> str | None:
    """``norm`` if it is one of :data:`NORMS` (None: no normalisation; "layer": layer normalisation)."""
    if norm not in NORMS:
        raise ValueError(f"unknown norm {norm!r}; choose one of {NORMS}")
    return norm


def check_input(x: torch.Tensor, dim: int, ensemble: int | None, name: str = "input") -> None:
    """ValueError unless ``x`` is (B, dim), or (ensemble, B, dim) for an ensemble network.

    Skipped while tracing (torch.jit.trace / ONNX export): the check is Python-side, not part of the graph.
    """
    if torch.jit.is_tracing():
        return
    if not isinstance(x, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if x.shape[-1:] != (dim,):
        raise ValueError(f"{name} must have last dimension {dim}, got shape {tuple(x.shape)}")
    if ensemble is None:
        if x.dim() != 2:
            raise ValueError(f"{name} must be (B, {dim}) for a network with ensemble=None, got {tuple(x.shape)}")
    elif x.dim() not in (2, 3) or (x.dim() == 3 and x.shape[0] != ensemble):
        raise ValueError(f"{name} must be (B, {dim}) or ({ensemble}, B, {dim}) for ensemble={ensemble}, "
                         f"got {tuple(x.shape)}")


class EnsembleLinear(nn.Module):
    """y = x W + b with W (in, out) (ensemble=None) or (E, in, out) (ensemble=E).

    Parameters: ``weight`` (in, out) / (E, in, out), ``bias`` (out,) / (E, out) (absent if bias=False).
    Input (B, in) -> (B, out); with ensemble=E, (E, B, in) or (B, in) -> (E, B, out).
    """

    def __init__(self, in_features: int, out_features: int, ensemble: int | None = None, bias: bool = True,
                 init: str = "orthogonal", gain: float = 1.0, dtype: torch.dtype = torch.float32):
        super().__init__()
        if in_features < 1 or out_features < 1:
            raise ValueError(f"in_features and out_features must be >= 1, got {in_features}, {out_features}")
        if init not in INITS:
            raise ValueError(f"unknown init {init!r}; choose one of {INITS}")
        self.in_features, self.out_features = in_features, out_features
        self.ensemble = check_ensemble(ensemble)
        lead = () if ensemble is None else (ensemble,)
        self.weight = nn.Parameter(torch.empty(lead + (in_features, out_features), dtype=dtype))
        self.bias = nn.Parameter(torch.empty(lead + (out_features,), dtype=dtype)) if bias else None
        self.init, self.gain = init, float(gain)
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self) -> None:
        W = self.weight if self.ensemble is not None else self.weight.unsqueeze(0)
        bound = 1.0 / math.sqrt(self.in_features)
        for w in W:  # initialisation only: each member drawn independently
            if self.init == "orthogonal":
                nn.init.orthogonal_(w, gain=self.gain)
            else:
                nn.init.uniform_(w, -bound, bound)
        if self.bias is not None:
            if self.init == "orthogonal":
                self.bias.zero_()
            else:
                nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.ensemble is None:
            if self.bias is None:
                return x @ self.weight
            return torch.addmm(self.bias, x, self.weight) if x.dim() == 2 else x @ self.weight + self.bias
        if x.dim() == 2:
            x = x.expand(self.ensemble, *x.shape)
        if self.bias is None:
            return torch.bmm(x, self.weight)
        return torch.baddbmm(self.bias.unsqueeze(-2), x, self.weight)

    def extra_repr(self) -> str:
        return (f"in={self.in_features}, out={self.out_features}, ensemble={self.ensemble}, "
                f"bias={self.bias is not None}, init={self.init}, gain={self.gain:.3g}")


class EnsembleLayerNorm(nn.Module):
    """Layer normalisation over the last axis, y = (x - mean) / sqrt(var + eps) * weight + bias, with
    per-member affine parameters ``weight`` / ``bias`` of shape (d,) (ensemble=None) or (E, d); they
    start at 1 and 0. Input (B, d) or (E, B, d) -> same shape.
    """

    def __init__(self, dim: int, ensemble: int | None = None, eps: float = 1e-5, dtype: torch.dtype = torch.float32):
        super().__init__()
        self.dim, self.eps = int(dim), float(eps)
        self.ensemble = check_ensemble(ensemble)
        lead = () if ensemble is None else (ensemble,)
        self.weight = nn.Parameter(torch.ones(lead + (self.dim,), dtype=dtype))
        self.bias = nn.Parameter(torch.zeros(lead + (self.dim,), dtype=dtype))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.nn.functional.layer_norm(x, (self.dim,), eps=self.eps)
        if self.ensemble is None:
            return y * self.weight + self.bias
        return torch.addcmul(self.bias.unsqueeze(-2), y, self.weight.unsqueeze(-2))

    def extra_repr(self) -> str:
        return f"dim={self.dim}, ensemble={self.ensemble}, eps={self.eps:g}"
