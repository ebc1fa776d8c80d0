"""The invariant-feature ("inv") family of exactly equivariant networks.

:class:`InvariantTrunk` maps ``in_layout`` -> ``out_layout`` equivariantly for any of the groups:

SO(2) part (rotations about e3):
    phi = SO2Features(x)                                   invariant features (z components, dot and
                                                           cross products of planar parts, "inv" and
                                                           "odd" coordinates unchanged)
    s = MLP(phi)                                           invariant
    scalar outputs ("inv"/"odd" fields)    = entries of s
    vec output field  y = sum_i a_i p_i + b_i J p_i + c e3   (a_i, b_i, c entries of s)
with p_i the planar parts of the input vec fields and J the 90-degree rotation about e3; because R
commutes with J and every coefficient is invariant, y(R x) = R y(x).

Z2 part (sign flip S of "odd" coordinates), the Reynolds average on top of the invariant features:
    s(x) = (m(phi) + S_s m(S_phi phi)) / 2
where S_phi flips the features that are odd inputs (the dot / cross / z features are Z2-invariant) and
S_s is -1 on MLP outputs that feed odd output fields, +1 on the rest (vec coefficients included).
Then y(S x) = S y(x): the yaw actor is the odd network (m(o) - m(-o)) / 2, critics of SO(2) x Z2 are
averaged invariant networks. Averaging keeps every even combination of odd inputs (products of two odd
inputs, their relative signs), unlike feeding |x|. Both halves run as one MLP batch of 2B rows; the
features and the vector assembly are computed once. The MLP's output bias would cancel on odd outputs,
so it is replaced by a bias on the even outputs only.

Initialisation as :mod:`equirotor.nets.mlp`, except that Z2-averaged trunks start with nonzero hidden
biases U(+-1/sqrt(fan_in)): with zero biases a tanh MLP is itself odd, so the even part of a network
whose inputs are all odd (the yaw critic) would vanish identically at initialisation, with zero
gradient with respect to every input.

Shapes: (B, in) -> (B, out) raw (unsquashed) outputs, with the ensemble contract of
:mod:`equirotor.nets.linear` ((E, B, in) or (B, in) -> (E, B, out)).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
from torch import nn

from ..envs.layout import Layout
from ..symmetry.groups import check_group, has_so2, has_z2
from .features import SO2Features
from .linear import EnsembleLinear, check_ensemble, check_input
from .mlp import MLP

__all__ = ["InvariantTrunk", "make_invariant_trunk"]


class InvariantTrunk(nn.Module):
    """Equivariant network in_layout -> out_layout for ``group`` from invariant features (module docstring).

    Input (B, in_layout.dim) [or (E, B, .) with ensemble=E] -> raw output (B, out_layout.dim) [(E, B, .)].
    Raises ValueError for layouts no equivariant map can serve (a vec output without vec inputs under
    SO(2), an odd output without odd inputs under Z2: both would be identically zero).
    """

    def __init__(self, in_layout: Layout, out_layout: Layout, group: str, hidden: Sequence[int],
                 activation: str = "tanh", ensemble: int | None = None, init: str = "orthogonal",
                 out_gain: float = 1.0, dtype: torch.dtype = torch.float32, norm: str | None = None):
        super().__init__()
        check_group(group)
        self.in_layout, self.out_layout, self.group = in_layout, out_layout, group
        self.ensemble = check_ensemble(ensemble)
        self.features = SO2Features(in_layout, group, dtype=dtype)
        k = self.features.num_vecs
        out_vecs = [f for f in out_layout.fields if f.kind == "vec"] if has_so2(group) else []
        if out_vecs and k == 0:
            raise ValueError(f"output layout {out_layout.name!r} has vec fields but input layout "
                             f"{in_layout.name!r} has none: an SO(2)-equivariant planar output would be zero")
        odd_in, odd_out = in_layout.kind_mask("odd").any(), out_layout.kind_mask("odd").any()
        if has_z2(group) and odd_out and not odd_in:
            raise ValueError(f"output layout {out_layout.name!r} has odd fields but input layout "
                             f"{in_layout.name!r} has none: a Z2-equivariant odd output would be zero")
        self.z2 = bool(has_z2(group) and (odd_in or odd_out))

        n_ov = self.num_out_vecs = len(out_vecs)
        n_s = self.num_scalars = out_layout.dim - 3 * n_ov
        n_out = n_s + n_ov * 2 * k + n_ov
        # MLP output order [scalars (n_s) | planar coefficients (n_ov, 2k) | z (n_ov)]; ``pieces`` lists the
        # output in layout order: ("scalar", start, stop) slices of the scalars, ("vec", v, v + 1) vec field v.
        pieces, si, vi, out_sign = [], 0, 0, []
        for f in out_layout.fields:
            if f.kind == "vec" and has_so2(group):
                pieces.append(("vec", vi, vi + 1))
                vi += 1
            else:
                pieces.append(("scalar", si, si + f.size))
                si += f.size
                out_sign += [-1.0 if (f.kind == "odd" and has_z2(group)) else 1.0] * f.size
        self._pieces = _merge_pieces(pieces)
        out_sign = np.asarray(out_sign + [1.0] * (n_out - n_s))

        self.mlp = MLP(self.features.num_features, n_out, hidden, activation, ensemble, init=init,
                       out_gain=out_gain, out_bias=not self.z2, dtype=dtype, norm=norm)
        self.bias = None
        if self.z2:
            _nonzero_hidden_biases(self.mlp)
            raw_odd = in_layout.kind_mask("odd")[self.features.raw_index]
            feat_sign = np.concatenate([np.where(raw_odd, -1.0, 1.0), np.ones(self.features.num_pairs)])
            self.register_buffer("feat_sign", torch.as_tensor(feat_sign, dtype=dtype), persistent=False)
            self.register_buffer("out_sign", torch.as_tensor(out_sign, dtype=dtype), persistent=False)
            # fast paths: these nets are small enough for per-op overhead to matter
            self._out_mode = "odd" if np.all(out_sign < 0) else ("even" if np.all(out_sign > 0) else "mixed")
            even = np.flatnonzero(out_sign > 0)
            if even.size:
                lead = () if ensemble is None else (ensemble,)
                self.bias = nn.Parameter(torch.zeros(lead + (even.size,), dtype=dtype))
                self._bias_full = even.size == n_out
                P = np.zeros((even.size, n_out))
                P[np.arange(even.size), even] = 1.0
                self.register_buffer("bias_map", torch.as_tensor(P, dtype=dtype), persistent=False)

    def _averaged(self, feats: torch.Tensor) -> torch.Tensor:
        B = feats.shape[-2]
        s = self.mlp.layers(torch.cat([feats, feats * self.feat_sign], -2))
        s1, s2 = s[..., :B, :], s[..., B:, :]
        if self._out_mode == "even":
            s = torch.lerp(s1, s2, 0.5)
        elif self._out_mode == "odd":
            s = (s1 - s2) * 0.5
        else:
            s = (s1 + s2 * self.out_sign) * 0.5
        if self.bias is not None:
            b = self.bias if self._bias_full else self.bias @ self.bias_map
            s = s + b.unsqueeze(-2)
        return s

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_input(x, self.in_layout.dim, self.ensemble)
        feats, L = self.features(x)
        s = self._averaged(feats) if self.z2 else self.mlp.layers(feats)
        n_ov = self.num_out_vecs
        if n_ov == 0:
            return s
        n_s, k = self.num_scalars, self.features.num_vecs
        Lx, Ly = L
        parts = []
        for name, a, b in self._pieces:
            if name == "scalar":
                parts.append(s[..., a:b])
                continue
            # sum_i a_i p_i + b_i J p_i, elementwise (L broadcasts over ensemble members): no bmm, no reshape
            c = s[..., n_s + 2 * k * a:n_s + 2 * k * b]
            z = n_s + 2 * k * n_ov + a
            parts += [(c * Lx).sum(-1, keepdim=True), (c * Ly).sum(-1, keepdim=True), s[..., z:z + 1]]
        return parts[0] if len(parts) == 1 else torch.cat(parts, -1)


@torch.no_grad()
def _nonzero_hidden_biases(mlp: MLP) -> None:
    for lin in list(mlp.layers)[:-1]:
        if isinstance(lin, EnsembleLinear) and lin.bias is not None:
            bound = 1.0 / math.sqrt(lin.in_features)
            lin.bias.uniform_(-bound, bound)


def _merge_pieces(pieces):
    """Join consecutive scalar slices (fewer cat inputs)."""
    out = []
    for name, a, b in pieces:
        if out and name == "scalar" and out[-1][0] == name and out[-1][2] == a:
            out[-1] = (name, out[-1][1], b)
        else:
            out.append((name, a, b))
    return out


def make_invariant_trunk(in_layout: Layout, out_layout: Layout, group: str, hidden: Sequence[int],
                         activation: str = "tanh", ensemble: int | None = None, init: str = "orthogonal",
                         out_gain: float = 1.0, dtype: torch.dtype = torch.float32,
                         norm: str | None = None) -> InvariantTrunk:
    """Equivariant raw trunk of the "inv" family for ``group`` (rho(in_layout) -> rho(out_layout)).
    ``norm`` acts inside the MLP on invariant features, so it keeps the trunk exactly equivariant."""
    return InvariantTrunk(in_layout, out_layout, group, hidden, activation, ensemble, init, out_gain, dtype, norm)
