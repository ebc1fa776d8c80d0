"""Output squashing onto [-1, 1] that respects the symmetry, with its log-determinant.

Per action field:
    "inv" / "odd" fields: a = tanh(u) per component (tanh is odd, so sign flips commute with it);
        log|det| = sum log(1 - tanh(u)^2).
    "vec" fields (tau): radial a = h(r) u / r with h = tanh, r = |u| (all three components), so
        |a| < 1 (hence every component in (-1, 1)) and a(R u) = R a(u) for every rotation R;
        the Jacobian of a radial map in 3-D has eigenvalues h'(r) (radial) and h(r)/r (twice,
        tangential): log|det| = log h'(r) + 2 log(h(r) / r). r is clamped to >= 1e-6 before dividing
        (no 0/0 at u = 0, finite gradients, error < 1e-12 relative).
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from ..envs.layout import Layout

__all__ = ["Squash", "layout_pieces", "log_one_minus_tanh_sq", "tanh_ratio", "unsquash"]

# r^2 is clamped here before the square root: finite gradients at u = 0, and the value differs from
# the exact one by at most r_tiny^2 / 3 ~ 3e-13 relative (the map stays exactly radial).
_R2_TINY = 1e-12
_LOG2 = math.log(2.0)


def log_one_minus_tanh_sq(u: torch.Tensor) -> torch.Tensor:
    """log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), stable for large |u| (elementwise)."""
    return 2.0 * (_LOG2 - u - nn.functional.softplus(-2.0 * u))


def tanh_ratio(r2: torch.Tensor):
    """(r, tanh(r) / r) for r^2 >= 0 (r clamped to >= 1e-6): smooth through r = 0."""
    r = torch.sqrt(torch.clamp(r2, min=_R2_TINY))
    return r, torch.tanh(r) / r


def layout_pieces(layout: Layout) -> tuple:
    """((is_vec, start, stop), ...) covering ``layout`` in order: one piece per "vec" field, runs of
    consecutive scalar fields ("inv" / "odd") merged into one piece (what is squashed or clipped
    per component)."""
    pieces = []
    for f in layout.fields:
        sl = layout.slice(f.name)
        vec = f.kind == "vec"
        if not vec and pieces and not pieces[-1][0] and pieces[-1][2] == sl.start:
            pieces[-1] = (False, pieces[-1][1], sl.stop)
        else:
            pieces.append((vec, sl.start, sl.stop))
    return tuple(pieces)


def unsquash(layout: Layout, a) -> np.ndarray:
    """The pre-squash u (layout.dim,) float64 with ``Squash(layout)(u) = a`` for an action a whose scalar
    components lie in (-1, 1) and whose vec fields have norm < 1 (atanh per scalar, radially per vec field)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    if a.shape != (layout.dim,) or not np.all(np.isfinite(a)):
        raise ValueError(f"action must be {layout.dim} finite numbers for layout {layout.name!r}, got {a}")
    u = np.empty_like(a)
    for vec, i, j in layout_pieces(layout):
        v = a[i:j]
        if vec:
            r = float(np.linalg.norm(v))
            if r >= 1.0:
                raise ValueError(f"vec action {layout.name}[{i}:{j}] must have norm < 1 to be unsquashed, got {r}")
            u[i:j] = v * (math.atanh(r) / r) if r > 0 else 0.0
        else:
            if np.any(np.abs(v) >= 1.0):
                raise ValueError(f"action {layout.name}[{i}:{j}] must lie in (-1, 1) to be unsquashed, got {v}")
            u[i:j] = np.arctanh(v)
    return u


class Squash(nn.Module):
    """u (..., act_layout.dim) -> a in [-1, 1]^dim; ``log_det(u)`` (...,) = log|det da/du|.

    Works field by field on slices (no gathers): scalar runs through tanh, each vec field radially.
    """

    def __init__(self, act_layout: Layout):
        super().__init__()
        self.layout = act_layout
        self._pieces = layout_pieces(act_layout)
        self.num_vecs = sum(p[0] for p in self._pieces)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        if self.num_vecs == 0:
            return torch.tanh(u)
        out = []
        for vec, a, b in self._pieces:
            v = u[..., a:b]
            if vec:
                _, ratio = tanh_ratio((v * v).sum(-1, keepdim=True))
                out.append(v * ratio)
            else:
                out.append(torch.tanh(v))
        return out[0] if len(out) == 1 else torch.cat(out, -1)

    def log_det(self, u: torch.Tensor) -> torch.Tensor:
        if self.num_vecs == 0:
            return log_one_minus_tanh_sq(u).sum(-1)
        total = 0.0
        for vec, a, b in self._pieces:
            v = u[..., a:b]
            if vec:  # log h'(r) + 2 log(h(r) / r)
                r, ratio = tanh_ratio((v * v).sum(-1))
                total = total + log_one_minus_tanh_sq(r) + 2.0 * torch.log(ratio)
            else:
                total = total + log_one_minus_tanh_sq(v).sum(-1)
        return total
