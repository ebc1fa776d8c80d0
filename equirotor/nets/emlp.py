"""EMLP trunks: equivariant multilayer perceptrons in the style of Finzi, Welling & Wilson (2021).

    EMLP(in_layout, out_layout, group, hidden_channels, ensemble=None, dtype=torch.float32)

maps (B, in_layout.dim) -> (B, out_layout.dim) raw (unsquashed) values, exactly equivariant:
``net(rho_in(g) x) = rho_out(g) net(x)`` for every g of ``group`` ("so2", "z2", "so2xz2", "trivial"), the
actions being those of :mod:`equirotor.symmetry.groups`. With ``ensemble=E`` every parameter has a leading
axis E and the input is (E, B, in) or (B, in) (broadcast) -> (E, B, out), computed by batched matmuls.

Architecture (one block per entry of ``hidden_channels``, then a readout head)::

    block(x) = gate( L x + b  +  Bo[(U x + u) * (V x + v)] )          x in rep_in, output in rep H
    head(h)  =       L h + b  +  Bo[(U h + u) * (V h + v)]            -> rep_out (raw, no gate)

The head has the same linear + bilinear form without the gate: with an invariant output a purely
linear head could only read the invariant part of the last hidden layer (the e3 components of its
vectors, none of its f2 components), leaving the rest of that layer without any path to the output;
the head's products (dot products of vectors, f2 x f2, odd x odd, ...) give every hidden feature one.

* Every linear map (L, U, V, Bo) and bias is W = sum_k c_k Q_k, with Q the orthonormal equivariant
  basis of :mod:`equirotor.nets.basis`, solved once per pair of reps and cached. The trainable parameters
  are the coefficients c. For the components used here each entry of W is (up to sign) one coefficient,
  so W = sum_k c_k Q_k is a sparse gather (:meth:`EquivariantLinear.weight`). L, U and V share one map.
* Hidden representation H of about ``channels`` dimensions (:func:`hidden_rep`), in the spirit of EMLP's
  uniform allocation over tensor orders: order 0 (invariant scalars), order 1 ("vec": the 3-D rho_theta
  rep) and order 2 reduced to its new irreducible content (frequency-2 planar "f2" components), roughly
  equal dimension per order (1/2, 1/3, 1/6 of the channels when all three are present); groups with Z2 split
  the scalars evenly into invariant and "odd" ones. No order 1/2 for finite groups.
* Gated nonlinearity: every component the group moves (vec, f2, odd ...) is multiplied by
  sigmoid(gate), one extra invariant gate scalar per component (the linear maps output H plus the gates,
  ``gated(H)``); invariant scalars go through swish s * sigmoid(s). Both commute with the group action.
* Equivariant bilinear layer (this module's own construction from the math, exactly equivariant):
  equivariant affine projections u = U x + u0, v = V x + v0 of the block input onto copies of pairs of
  component types (t_a, t_c), their tensor products p = u (x) v, and an equivariant linear map Bo from all
  products to the block's output. Each p is an exactly equivariant feature of type t_a (x) t_c:
  scalar * vec, vec (x) vec (its 9 coordinates hold the dot product, the e3-component of the cross
  product, z*z, the frequency-1 and frequency-2 parts...), vec (x) f2, f2 (x) f2, and for 1-D types a plain
  product (odd * odd is invariant, scalar * odd is odd). Every equivariant bilinear map factors as tensor
  product followed by an equivariant linear map, so this is the general low-rank equivariant quadratic
  layer (Finzi et al.'s bilinear layer W(x) x, whose weight W(x) is filled with x's own features of
  matching type, is another map of this kind). Pairs of two invariant types are left out (swish already makes invariants nonlinear),
  and so are pairs with a factor coordinate that no equivariant map to the output reads
  (:func:`bilinear_slots`). The products are one elementwise product of the projections, gathered. This
  layer is what lets an invariant output depend on the planar parts of vector inputs (through dot and
  cross products; linear maps and gates alone only read their e3 components) and an odd net be nonlinear
  in its odd inputs.

Initialisation (documented choice, keeps activations of order one): coefficient c_k ~ N(0, gain^2 / fan_k),
where fan_k is the fan-in, sum_j sum_l Q_l[i, j]^2, of the output rows of basis element k -- LeCun-normal
in the equivariant basis, so every output coordinate of W x has variance ~ gain^2 for unit-variance inputs.
Gains: L gain sqrt(2) (swish / gates roughly halve the second moment), U and V gain 1 with bias ~ N(0, 0.5^2)
per bias coefficient (so the products also carry linear and constant terms), Bo gain 0.5, L biases 0;
in the head L gain ``out_gain`` (1.0) and Bo gain out_gain / 2. Each ensemble member is drawn independently.

Execution. :class:`EquivariantLinear`, :class:`GatedNonlinearity` and :class:`EMLPBlock` compute the
layers in standard coordinates; they hold the parameters and are the reference (applying ``blocks``
then ``head`` gives the same function). ``EMLP.forward`` runs a fused program planned once at
construction (``_plan_block``) instead, because at these sizes the cost is per op, not per flop:

* One autograd node (``_FusedEMLP``) for the whole network, weight build included, with a hand-written
  backward (first order only; ``create_graph=True`` raises). It skips the weight gradients when the
  engine will not use them (``backward(inputs=...)``, as in TD3's actor step through the critic).
* Activations are feature-major, (E, features, batch): feature windows are contiguous slabs.
* Coordinates can be sorted by isotypic class (:func:`coordinate_classes`: SO(2) frequency and Z2
  parity); an equivariant map never mixes classes, so in that order a weight is block diagonal. A cost
  model picks per block one dense matmul, or one per class group (fewer multiply-adds, more ops).
* The bilinear factors are duplicated weight rows of the projection (one group) or one index_select;
  gates are repeated per gated coordinate inside the weights, so gating is one sigmoid and one multiply.
* All weight pieces are built by one index_select from the concatenated coefficients; the backward
  scatters only the nonzero entries. :meth:`EMLP.cached_weights` (explicit opt-in, version checked)
  reuses the built weights across no-grad calls (acting, target networks).
Hidden coordinates are internal; input and output are in the layouts' own order, and the parameters
(state dict) are those of the reference modules.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..envs.layout import Layout
from .basis import ATOMS, Rep, bias_basis, component_info, equivariant_basis, has_so2, has_z2, product_type
from .linear import check_ensemble, check_input

__all__ = ["EMLP", "EMLPBlock", "EquivariantLinear", "GatedNonlinearity", "hidden_rep", "gated",
           "bilinear_slots", "cached_weights", "keep_cached_weights", "coordinate_classes"]

_DTYPES = (torch.float32, torch.float64)
_RANK_TYPES = {0: "scalar", 1: "vec", 2: "f2"}
_RANK_DIM = {0: 1, 1: 3, 2: 2}
_RANK_SHARE = {0: (1.0,), 1: (0.5, 0.5), 2: (0.5, 1.0 / 3.0, 1.0 / 6.0)}


def _check_dtype(dtype) -> torch.dtype:
    if dtype not in _DTYPES:
        raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype!r}")
    return dtype


def hidden_rep(channels: int, group: str) -> Rep:
    """Hidden representation of ``channels`` dimensions (see the module docstring).

    Highest order R: 2 if channels >= 27, 1 if channels >= 6, else 0 (the thresholds at which EMLP's
    uniform allocation over tensors of the 3-D base rep reaches order 2 / 1); 0 for groups without SO(2).
    Orders r >= 1 get floor(share_r * channels / dim_r) components, scalars the remaining dimensions.
    With Z2, the scalars are split into odd = max(1, n // 2) and even = n - odd. Vectors and f2 stay
    Z2-even: in every layout here Z2 acts on scalars only (yaw errors, M3), and odd x vector products are
    still formed inside the bilinear layer; leaving out odd vectors halves the bilinear layer's type pairs.
    E.g. so2, 62 -> 34 scalar + 6 vec + 5 f2; so2, 24 -> 12 scalar + 4 vec; so2, 16 -> 10 scalar + 2 vec;
    z2, 4 -> 2 scalar + 2 odd; so2xz2, 62 -> 17 scalar + 17 odd + 6 vec + 5 f2.
    """
    if isinstance(channels, bool) or not isinstance(channels, (int, np.integer)) or channels < 1:
        raise ValueError(f"hidden channels must be positive integers, got {channels!r}")
    channels = int(channels)
    R = (2 if channels >= 27 else 1 if channels >= 6 else 0) if has_so2(group) else 0
    counts = {r: int(math.floor(_RANK_SHARE[R][r] * channels / _RANK_DIM[r])) for r in range(1, R + 1)}
    counts[0] = channels - sum(n * _RANK_DIM[r] for r, n in counts.items())
    comps = []
    for r in range(R + 1):
        n = counts[r]
        n_odd = max(1, n // 2) if (r == 0 and has_z2(group)) else 0
        comps += [_RANK_TYPES[r]] * (n - n_odd) + ["odd"] * n_odd
    # invariant components first (their nonlinearity is pointwise), then the ones the group moves
    rep = Rep(group, tuple(comps))
    order = sorted(range(len(comps)), key=lambda i: not rep.is_trivial(i))
    return Rep(group, tuple(comps[i] for i in order))


def gated(rep: Rep) -> Rep:
    """rep followed by one invariant gate scalar per component the group moves."""
    n = sum(not rep.is_trivial(i) for i in range(len(rep)))
    return rep + Rep(rep.group, ("scalar",) * n)


def _reachable(rep_in: Rep, t: str) -> bool:
    """Whether an equivariant affine map rep_in -> t can be nonzero."""
    target = Rep(rep_in.group, (t,))
    return equivariant_basis(rep_in, target).K + bias_basis(target).K > 0


def _is_trivial_type(t: str, group: str) -> bool:
    return Rep(group, (t,)).is_trivial(0)


def _factors_reach_output(ta: str, tc: str, rep_out: Rep) -> bool:
    """Whether every coordinate of both factors of ta (x) tc enters some equivariant map to rep_out (a
    slot failing this would carry projection weights without any path to the output, e.g. scalar * vec
    into invariant outputs, which can only read the vec's e3 component)."""
    b = equivariant_basis(Rep(rep_out.group, (product_type(ta, tc),)), rep_out)
    da, dc = component_info(ta)[0], component_info(tc)[0]
    used = np.zeros(da * dc, dtype=bool)
    used[np.unique(b.rows % b.n_in)] = True
    used = used.reshape(da, dc)
    return bool(used.any(1).all() and used.any(0).all())


def bilinear_slots(rep_in: Rep, rep_out: Rep, width: float = 0.5) -> list:
    """Tensor-product slots [(t_a, t_c, n), ...] of the bilinear layer rep_in -> rep_out.

    One slot per unordered pair of atomic component types {t_a, t_c} occurring in rep_in or rep_out,
    not both invariant, whose factors are reachable from rep_in and whose product maps to rep_out with
    every factor coordinate used; n = max(1, ceil(width * min(m_a, m_c))) copies, m_t the larger
    multiplicity of t in rep_in and rep_out.
    """
    if not width > 0:
        raise ValueError(f"bilinear width must be > 0, got {width!r}")
    mult: dict = {}
    for rep in (rep_in, rep_out):
        for t, n in rep.counts_by_type().items():
            if "*" not in t:
                mult[t] = max(mult.get(t, 0), n)
    types = [t for t in ("scalar", "odd", "vec", "vec_odd", "f2", "f2_odd") if t in mult]
    slots = []
    for i, ta in enumerate(types):
        for tc in types[i:]:
            if _is_trivial_type(ta, rep_out.group) and _is_trivial_type(tc, rep_out.group):
                continue  # products of invariants: the pointwise swish already makes those nonlinear
            if not (_reachable(rep_in, ta) and _reachable(rep_in, tc)):
                continue
            if not _factors_reach_output(ta, tc, rep_out):
                continue
            slots.append((ta, tc, max(1, int(math.ceil(width * min(mult[ta], mult[tc]))))))
    return slots


def _select_last(z: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """z[..., idx]; index_select on the last axis of a 2-D tensor (a 3-D one, (E, B, D), is several
    times slower on CPU, so its leading axes are merged first)."""
    if z.dim() == 2:
        return z.index_select(1, idx)
    return z.reshape(-1, z.shape[-1]).index_select(1, idx).view(z.shape[:-1] + (idx.numel(),))


def _per_row(value, n: int, name: str) -> np.ndarray:
    a = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)).copy()
    if not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name} must be finite and >= 0")
    return a


class EquivariantLinear(nn.Module):
    """y = W x + b with W = sum_k c_k Q_k, b = sum_k d_k B_k from the cached equivariant bases.

    Parameters: ``weight_coef`` (K,) / (E, K), ``bias_coef`` (Kb,) / (E, Kb) (absent when bias=False or
    rep_out has no invariant vectors). Input (B, in) -> (B, out) (ensemble=None) or (E, B, in) -> (E, B, out).

    ``gain`` and ``bias_std`` are floats or per-output-coordinate arrays; see the module docstring for
    the initialisation.
    """

    def __init__(self, rep_in: Rep, rep_out: Rep, *, bias: bool = True, ensemble: int | None = None,
                 dtype: torch.dtype = torch.float32, gain=1.0, bias_std=0.0):
        super().__init__()
        self.rep_in, self.rep_out = rep_in, rep_out
        self.ensemble = check_ensemble(ensemble)
        dtype = _check_dtype(dtype)
        basis = equivariant_basis(rep_in, rep_out)
        n_in, n_out = rep_in.dim, rep_out.dim
        self.in_features, self.out_features = n_in, n_out
        lead = () if self.ensemble is None else (self.ensemble,)

        self.K = basis.K
        self.w_table = self._gather_table(basis)
        self.register_buffer("_w_idx", torch.as_tensor(self.w_table[0]), persistent=False)
        self.register_buffer("_w_val", torch.as_tensor(self.w_table[1], dtype=dtype), persistent=False)
        self.weight_coef = nn.Parameter(torch.empty(lead + (self.K,), dtype=dtype))
        self._w_std = self._coef_std(basis, _per_row(gain, n_out, "gain"))

        bb = bias_basis(rep_out)
        self.Kb = bb.K if bias else 0
        if self.Kb:
            self.b_table = self._gather_table(bb)
            self.register_buffer("_b_idx", torch.as_tensor(self.b_table[0]), persistent=False)
            self.register_buffer("_b_val", torch.as_tensor(self.b_table[1], dtype=dtype), persistent=False)
            self.bias_coef = nn.Parameter(torch.empty(lead + (self.Kb,), dtype=dtype))
            self._b_std = self._coef_std(bb, _per_row(bias_std, n_out, "bias_std"), fan_in=False)
        else:
            self.b_table = None
            self.bias_coef = None
        self.reset_parameters()

    @staticmethod
    def _gather_table(basis):
        """Flat gather table of W (n_out, n_in) (row-major): W.ravel() = (coef[idx] * val).reshape(n_out *
        n_in, m).sum(-1), i.e. idx, val of length n_out * n_in * m, where m is the largest number of basis
        elements sharing one entry (1 for the components used here). Entries no basis element touches
        point at coefficient 0 with value 0. Returns (idx, val, m)."""
        n_entries = basis.n_out * basis.n_in
        counts = np.bincount(basis.rows, minlength=n_entries) if basis.rows.size else np.zeros(n_entries, int)
        m = max(1, int(counts.max()) if counts.size else 1)
        order = np.argsort(basis.rows, kind="stable")
        r = basis.rows[order]
        slot = np.arange(r.size) - np.repeat(np.cumsum(counts) - counts, counts)
        idx = np.zeros((n_entries, m), np.int64)
        val = np.zeros((n_entries, m))
        idx[r, slot] = basis.cols[order]
        val[r, slot] = basis.vals[order]
        return idx.ravel(), val.ravel(), m

    @staticmethod
    def _coef_std(basis, gain_row: np.ndarray, fan_in: bool = True) -> np.ndarray:
        """Per-coefficient std: gain_row / sqrt(fan-in of the rows the basis element writes to)
        (fan_in=False: just gain_row), averaged over the element's rows with weights Q^2."""
        if basis.K == 0:
            return np.zeros(0)
        out_row = basis.rows // basis.n_in
        v2 = basis.vals ** 2
        fan = np.bincount(out_row, weights=v2, minlength=basis.n_out) if fan_in else np.ones(basis.n_out)
        w = v2 * gain_row[out_row] ** 2 / fan[out_row]
        return np.sqrt(np.bincount(basis.cols, weights=w, minlength=basis.K)
                       / np.bincount(basis.cols, weights=v2, minlength=basis.K))

    @torch.no_grad()
    def reset_parameters(self) -> None:
        std = torch.as_tensor(self._w_std, dtype=self.weight_coef.dtype, device=self.weight_coef.device)
        self.weight_coef.copy_(torch.randn_like(self.weight_coef) * std)
        if self.bias_coef is not None:
            std = torch.as_tensor(self._b_std, dtype=self.bias_coef.dtype, device=self.bias_coef.device)
            self.bias_coef.copy_(torch.randn_like(self.bias_coef) * std)

    @staticmethod
    def _expand(coef: torch.Tensor, idx: torch.Tensor, val: torch.Tensor, m: int) -> torch.Tensor:
        g = coef.index_select(-1, idx) * val
        return g.view(g.shape[:-1] + (-1, m)).sum(-1) if m > 1 else g

    def weight(self) -> torch.Tensor:
        """W (out, in), or (E, out, in) for an ensemble."""
        lead = self.weight_coef.shape[:-1]
        if self.K == 0:
            return self._w_val.new_zeros(lead + (self.out_features, self.in_features))
        return self._expand(self.weight_coef, self._w_idx, self._w_val, self.w_table[2]).view(
            lead + (self.out_features, self.in_features))

    def bias(self) -> torch.Tensor | None:
        """b (out,), or (E, out) for an ensemble; None if the layer has no bias."""
        if self.bias_coef is None:
            return None
        return self._expand(self.bias_coef, self._b_idx, self._b_val, self.b_table[2])

    def forward(self, x: torch.Tensor, W: torch.Tensor | None = None, b: torch.Tensor | None = None,
                add: torch.Tensor | None = None) -> torch.Tensor:
        """W x + b (+ add). W, b default to this layer's own (:meth:`weight`, :meth:`bias`); EMLP passes
        weights it built for all layers at once. ``add`` (same shape as the output) replaces the bias."""
        if W is None:
            W, b = self.weight(), self.bias()
        if add is not None:
            b = add if b is None else add + b
            if self.ensemble is None:
                return torch.addmm(b, x, W.t()) if x.dim() == 2 else F.linear(x, W) + b
            return torch.baddbmm(b, x, W.transpose(1, 2))
        if self.ensemble is None:
            return F.linear(x, W, b)
        if x.dim() == 2:
            x = x.expand(self.ensemble, *x.shape)
        Wt = W.transpose(1, 2)
        return torch.bmm(x, Wt) if b is None else torch.baddbmm(b.unsqueeze(1), x, Wt)

    def extra_repr(self) -> str:
        return (f"{self.rep_in} -> {self.rep_out}, out={self.out_features}, K={self.K}, Kb={self.Kb}, "
                f"ensemble={self.ensemble}")


class GatedNonlinearity(nn.Module):
    """gated(rep) -> rep: invariant coordinates s -> s * sigmoid(s) (swish); every other component
    multiplied by sigmoid of its own gate scalar (the trailing coordinates of gated(rep), in order)."""

    def __init__(self, rep: Rep):
        super().__init__()
        self.rep = rep
        sel = np.arange(rep.dim)
        gate = rep.dim
        for i, (o, s) in enumerate(zip(rep.offsets, rep.sizes)):
            if not rep.is_trivial(i):
                sel[o:o + s] = gate
                gate += 1
        self.in_features, self.out_features = gate, rep.dim
        self.register_buffer("_sel", torch.as_tensor(sel), persistent=False)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return z[..., :self.out_features] * torch.sigmoid(_select_last(z, self._sel))

    def extra_repr(self) -> str:
        return f"{self.in_features} -> {self.out_features}"


class EMLPBlock(nn.Module):
    """rep_in -> rep_out: gate(L x + b + Bo[(U x + u) * (V x + v)]) (module docstring).

    ``gate=False`` gives the readout (head) form: no gate scalars, no nonlinearity, output
    L x + b + Bo[...] in rep_out; ``gain`` is then the head's initialisation gain (Bo gets gain / 2).
    """

    def __init__(self, rep_in: Rep, rep_out: Rep, *, ensemble: int | None = None,
                 dtype: torch.dtype = torch.float32, bilinear: bool = True, bilinear_width: float = 0.5,
                 gate: bool = True, gain: float = math.sqrt(2.0)):
        super().__init__()
        self.rep_in, self.rep_out = rep_in, rep_out
        G = gated(rep_out) if gate else rep_out
        self.rep_gated = G
        self.slots = bilinear_slots(rep_in, G, bilinear_width) if bilinear else []
        group = rep_in.group
        U = Rep(group, tuple(c for ta, _, n in self.slots for c in [ta] * n))
        V = Rep(group, tuple(c for _, tc, n in self.slots for c in [tc] * n))
        P = Rep(group, tuple(c for ta, tc, n in self.slots for c in [product_type(ta, tc)] * n))
        self.rep_products = P
        u_idx, v_idx = [], []
        ou = ov = 0
        for ta, tc, n in self.slots:
            da, dc = component_info(ta)[0], component_info(tc)[0]
            for i in range(n):
                # coordinate (a, c) of u (x) v is u[a] * v[c], row-major like component_info's generators
                u_idx.append(ou + i * da + np.repeat(np.arange(da), dc))
                v_idx.append(ov + i * dc + np.tile(np.arange(dc), da))
            ou += n * da
            ov += n * dc
        u_idx = np.concatenate(u_idx) if u_idx else np.zeros(0, np.int64)
        v_idx = np.concatenate(v_idx) if v_idx else np.zeros(0, np.int64)
        self.n_gated, self.n_prod = G.dim, int(u_idx.size)
        # the two factors of every product, gathered from the projection output in one index_select
        self.register_buffer("_prod_idx", torch.as_tensor(np.concatenate([G.dim + u_idx, G.dim + U.dim + v_idx])),
                             persistent=False)
        gain_rows = np.concatenate([np.full(G.dim, gain), np.ones(U.dim + V.dim)])
        bias_std = np.concatenate([np.zeros(G.dim), np.full(U.dim + V.dim, 0.5)])
        self.proj = EquivariantLinear(rep_in, G + U + V, bias=True, ensemble=ensemble, dtype=dtype,
                                      gain=gain_rows, bias_std=bias_std)
        bil_gain = 0.5 if gate else 0.5 * gain
        self.bil_out = (EquivariantLinear(P, G, bias=False, ensemble=ensemble, dtype=dtype, gain=bil_gain)
                        if self.n_prod else None)
        self.gate = GatedNonlinearity(rep_out) if gate else None

    def _products(self, z: torch.Tensor) -> torch.Tensor:
        u, v = _select_last(z, self._prod_idx).chunk(2, -1)
        return u * v

    def products(self, x: torch.Tensor) -> torch.Tensor:
        """The tensor-product features (.., rep_products.dim) of the bilinear layer."""
        return self._products(self.proj(x))

    def preactivation(self, x: torch.Tensor, weights=None) -> torch.Tensor:
        """L x + b + Bo[products] in rep_gated. ``weights``: (W, b) of proj and W of bil_out built by the
        caller, or None to build this block's own."""
        Wp, bp, Wb = (self.proj.weight(), self.proj.bias(),
                      self.bil_out.weight() if self.bil_out is not None else None) if weights is None else weights
        z = self.proj(x, Wp, bp)
        if self.bil_out is None:
            return z.narrow(-1, 0, self.n_gated)
        return self.bil_out(self._products(z), Wb, None, add=z.narrow(-1, 0, self.n_gated))

    def forward(self, x: torch.Tensor, weights=None) -> torch.Tensor:
        pre = self.preactivation(x, weights)
        return pre if self.gate is None else self.gate(pre)

    def extra_repr(self) -> str:
        return f"{self.rep_in} -> {self.rep_out}, slots={self.slots}"


def _as_rep(x, group: str, name: str) -> Rep:
    if isinstance(x, Rep):
        if x.group != group:
            raise ValueError(f"{name} is a rep of group {x.group!r}, but the network's group is {group!r}")
        return x
    if isinstance(x, Layout):
        return Rep.from_layout(x, group)
    raise ValueError(f"{name} must be a Layout or a Rep, got {type(x).__name__}")


# ======================================================================================================
# The fused program EMLP.forward runs
# ======================================================================================================
# Cost model of one training step (forward + backward), used only to rank candidate plans of a block
# (every candidate computes the same function): seconds per op (dispatch + autograd node), per
# multiply-add per sample (three matmul passes), per gathered / concatenated element per sample, and
# per weight entry built per ensemble member. Rough single-thread CPU figures (bench/bench_emlp_profile.py).
_COST_OP, _COST_MAC, _COST_ELEM, _COST_WEIGHT = 7e-6, 6e-11, 1.5e-9, 3e-9
#: batch size the plans are chosen for (the training batch; no-grad acting is dominated by op count,
#: where the plans differ little).
PLAN_BATCH = 256


def coordinate_classes(rep: Rep) -> np.ndarray:
    """(dim,) isotypic class of every coordinate of ``rep``: 2 * f + o, with f the SO(2) frequency of
    the coordinate (0 invariant, 1 the planar part of a vec, 2 an f2) and o = 1 if Z2 flips it, each
    only as far as the group contains that factor. Equivariant linear maps between atomic components
    never map one class into another, so in class-sorted coordinates every weight is block diagonal
    (and within a class block almost dense). Coordinates of product components ("a*b") mix
    frequencies and get class -1; the plan reads those through nonzero patterns only."""
    so2, z2 = has_so2(rep.group), has_z2(rep.group)
    out = []
    for c in rep.components:
        if "*" in c:
            out += [-1] * component_info(c)[0]
            continue
        d, tag, parity = ATOMS[c]
        odd = int(z2 and parity == -1)
        freq = {"trivial": 0, "vec": 1, "f2": 2}[tag] if so2 else 0
        out += [2 * freq + odd] * (d - 1) + [odd if tag == "vec" else 2 * freq + odd]
    return np.asarray(out, dtype=np.int64)


def _class_key(c: int) -> tuple:
    # The invariant class goes last: the gate scalars are invariant, so in a block whose output is
    # sorted this way the gate rows can directly follow the coordinates they gate (see _plan_block).
    return (c == 0, c)


def _nonzero(basis) -> np.ndarray:
    """(n_out, n_in) bool: entries of W that some basis element touches."""
    nz = np.zeros((basis.n_out, basis.n_in), dtype=bool)
    nz.flat[basis.rows] = True
    return nz


@dataclass
class _Group:
    """One dense matmul of a block: ``rows`` (standard projection rows; the first ``n_pre`` are the
    block's pre-activation rows, the rest bilinear factors) read input window [lo, hi); its
    pre-activation rows also take the bilinear products ``prods`` (standard product indices)."""
    rows: np.ndarray
    n_pre: int
    lo: int
    hi: int
    prods: np.ndarray
    w: int = -1   # indices of this group's weight pieces (projection, bias, bilinear output)
    b: int = -1
    bo: int = -1


@dataclass
class _BlockPlan:
    """How one EMLPBlock runs in the fused program, and what that costs (see _plan_block)."""
    groups: list
    uv_mode: str                # "rows", "gather" or "none" (no products)
    uv_idx: np.ndarray | None   # gather: positions of [u factors | v factors] in cat(factor rows)
    in_order: np.ndarray        # standard input coordinate at each position of the block input
    in_split: list | None       # split sizes of the input (windows and gaps), or None: narrow per group
    in_take: list
    out_order: np.ndarray       # standard output coordinate at each output position
    out_perm: np.ndarray | None  # head only: index into cat(group outputs) giving standard order
    gated: bool
    n_out: int
    cost: float
    macs: int
    ops: float


def _plan_block(blk: "EMLPBlock", in_order: np.ndarray, group_of: dict, uv_mode: str,
                E: int) -> _BlockPlan:
    """Plan of ``blk`` for an input laid out as ``in_order`` (standard input coordinate per position),
    with the output classes partitioned into matmul groups by ``group_of`` (class -> group, the groups
    runs of the class order with the invariant class in the last one) and bilinear factors either
    ``"rows"`` (duplicated weight rows, one group only) or ``"gather"`` (one index_select).

    Activations are feature-major, (E, features, B): a window of features is a contiguous slab, so
    splitting and concatenating along features is cheap (along the last axis of (B, features) it is not).

    Block of a gated layer, output H in class order (invariant class last):
        z_g     = W_g x[lo_g:hi_g] + b_g          per group g: rows [pre rows of g | factor rows of g]
        u, v    = cat_g(z_g)[uv_pos]               (or, "rows": the factor rows themselves, in order)
        pre_g   = z_g[:n_pre] + Bo_g p[window g],    p = u * v, windows disjoint (shared products repeated)
        s, gexp = cat_g(pre_g) split in two halves    (pre rows: [H coordinates | each one's gate row])
        h       = s * sigmoid(gexp)
    gexp repeats each component's gate scalar once per coordinate (and is s itself for invariant
    scalars: swish), which costs a few weight rows but no gather. The head has no gate; its rows are the
    standard output order (one group) or are put back into it by one index_select.
    """
    gated = blk.gate is not None
    H = blk.rep_out.dim
    cls = coordinate_classes(blk.proj.rep_out)          # every standard projection row: G + U + V
    grp = np.array([group_of[int(c)] for c in cls], dtype=np.int64)
    n_grp = max(group_of.values()) + 1
    if gated:
        S = np.array(sorted(range(H), key=lambda i: (_class_key(int(cls[i])), i)), dtype=np.int64)
        gate_src = blk.gate._sel.cpu().numpy()[S]     # row whose sigmoid multiplies each coordinate
        if np.any(cls[gate_src] != 0) or np.any(grp[gate_src] != n_grp - 1) or np.any(np.diff(grp[S]) < 0):
            raise AssertionError("gate rows must be invariant and in the last group")  # by construction
    else:
        S, gate_src = np.arange(H), np.zeros(0, np.int64)
    pre = [np.concatenate([S[grp[S] == g], gate_src[grp[gate_src] == g]]) for g in range(n_grp)]

    P = blk.n_prod
    if blk.bil_out is not None:
        nzb = _nonzero(equivariant_basis(blk.rep_products, blk.rep_gated))   # (G, P)
        prods = [np.flatnonzero(nzb[r].any(0)) if r.size else np.zeros(0, np.int64) for r in pre]
    else:
        prods = [np.zeros(0, np.int64) for _ in pre]
    all_p = np.concatenate(prods)
    pidx = blk._prod_idx.cpu().numpy()
    u_std, v_std = pidx[:P][all_p], pidx[P:][all_p]
    if all_p.size == 0:
        uv_mode = "none"
    if uv_mode == "rows" and n_grp != 1:
        raise ValueError("uv_mode 'rows' needs a single group")
    uv_idx = None
    if uv_mode == "rows":
        uv_rows = [np.concatenate([u_std, v_std])]
    elif uv_mode == "gather":
        need = np.unique(np.concatenate([u_std, v_std]))
        uv_rows = [need[grp[need] == g] for g in range(n_grp)]
        pos = np.zeros(cls.size, np.int64)
        pos[np.concatenate(uv_rows)] = np.arange(need.size)
        uv_idx = np.concatenate([pos[u_std], pos[v_std]])
    else:
        uv_rows = [np.zeros(0, np.int64) for _ in pre]

    nzp = _nonzero(equivariant_basis(blk.rep_in, blk.proj.rep_out))   # (G + U + V, n_in)
    inv_in = np.argsort(in_order)
    groups = []
    for g in range(n_grp):
        rows = np.concatenate([pre[g], uv_rows[g]]).astype(np.int64)
        if rows.size == 0:
            continue
        used = inv_in[np.flatnonzero(nzp[rows].any(0))]
        lo, hi = (int(used.min()), int(used.max()) + 1) if used.size else (0, 1)
        groups.append(_Group(rows, int(pre[g].size), lo, hi, prods[g]))

    n_in = in_order.size
    wins = [(g.lo, g.hi) for g in groups]
    if len(groups) == 1 and wins[0] == (0, n_in):
        in_split, in_take = None, [None]
    elif all(a[1] <= b[0] for a, b in zip(wins[:-1], wins[1:])):
        in_split, in_take, at = [], [], 0
        for lo, hi in wins:
            in_split += [lo - at, hi - lo]
            in_take.append(len(in_split) - 1)
            at = hi
        in_split.append(n_in - at)
    else:
        in_split, in_take = None, [(g.lo, g.hi) for g in groups]

    out_perm = None
    if not gated:
        cat_order = np.concatenate([g.rows[:g.n_pre] for g in groups])
        if not np.array_equal(cat_order, np.arange(H)):
            out_perm = np.argsort(cat_order)

    # cost of a training step at the planning batch
    N = E * PLAN_BATCH
    n_bo = sum(1 for g in groups if g.prods.size)
    macs = sum(g.rows.size * (g.hi - g.lo) + g.n_pre * g.prods.size for g in groups)
    ops = len(groups) + n_bo + (in_split is not None or isinstance(in_take[0], tuple))
    elems = 0
    if uv_mode == "rows":
        ops += 2                                    # split, product
    elif uv_mode == "gather":
        ops += len(groups) + (len(groups) > 1) + 2  # splits, cat, gather, product
        elems += uv_idx.size + (sum(r.size for r in uv_rows) if len(groups) > 1 else 0)
    ops += (n_bo > 1) + (len(groups) > 1) + (3 if gated else 0) + (out_perm is not None)
    if len(groups) > 1:
        elems += sum(g.n_pre for g in groups)
    weights = sum(g.rows.size * (g.hi - g.lo + 1) + g.n_pre * g.prods.size for g in groups)
    n_pieces = 2 * len(groups) + n_bo
    ops += 0.3 * n_pieces                           # one view per weight piece
    cost = _COST_OP * ops + N * (_COST_MAC * macs + _COST_ELEM * elems) + _COST_WEIGHT * E * weights
    return _BlockPlan(groups, uv_mode, uv_idx, in_order, in_split, in_take, S, out_perm, gated, H, cost,
                      int(macs), float(ops))


def _candidate_groupings(classes) -> list:
    """Partitions of the classes into runs of the class order (invariant class last): all in one
    group (one dense matmul), one group per class, and the invariant class apart from the rest."""
    order = sorted(set(int(c) for c in classes), key=_class_key)
    cands = [{c: 0 for c in order}]
    if len(order) > 1:
        cands.append({c: i for i, c in enumerate(order)})
        if 0 in order and len(order) > 2:
            cands.append({c: int(c == 0) for c in order})
    return cands


def _class_major(rep: Rep) -> np.ndarray:
    cls = coordinate_classes(rep)
    return np.array(sorted(range(rep.dim), key=lambda i: (_class_key(int(cls[i])), i)), dtype=np.int64)


def _choose_plan(blk: "EMLPBlock", in_order: np.ndarray | None, E: int, force: str | None = None) -> _BlockPlan:
    """Cheapest candidate plan of ``blk`` by the cost model. ``in_order`` None: the block reads the
    network input, whose coordinates the plan may first permute into class order (one index_select).
    ``force``: "dense" (one group) or "classes" (one group per class), for benchmarks and tests."""
    cands = []
    for gi, group_of in enumerate(_candidate_groupings(coordinate_classes(blk.proj.rep_out))):
        if force == "dense" and gi != 0 or force == "classes" and gi != min(1, len(group_of) - 1):
            continue
        single = max(group_of.values()) == 0
        if in_order is not None:
            orders = [in_order]
        else:
            orders = [np.arange(blk.rep_in.dim)] if single else [_class_major(blk.rep_in)]
        for order in orders:
            for mode in (("rows", "gather") if single else ("gather",)):
                plan = _plan_block(blk, order, group_of, mode, E)
                if in_order is None and not np.array_equal(order, np.arange(order.size)):
                    plan.cost += _COST_OP                # the input permutation
                cands.append(plan)
    return min(cands, key=lambda p: p.cost)


def _affine(W: torch.Tensor, b: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """W x + b, feature-major: W (E, r, c), b (E, r, 1), x (E, c, B) or (c, B) shared by the members.
    The bias is added in place after the matmul: baddbmm / addmm first copy the broadcast bias into
    the output, a strided copy that costs more than the matmul itself here; and TorchScript rewrites
    addmm into mm + add, with different rounding (exported graphs must reproduce eager exactly)."""
    return (torch.bmm(W, x) if x.dim() == 3 else torch.matmul(W, x)).add_(b)


def _mm(A: torch.Tensor, B: torch.Tensor, out: torch.Tensor | None = None) -> torch.Tensor:
    """Batched A @ B (backward only); B may be 2-D, shared by the members."""
    return torch.bmm(A, B, out=out) if B.dim() == 3 else torch.matmul(A, B, out=out)


class _FusedBlock:
    """Runtime of one _BlockPlan: forward, and the hand-written backward the fused autograd function
    uses. Plain object (not a submodule: module traversals in zero_grad / parameters() stay short);
    its index tensors are buffers of the EMLP, looked up per call. Activations are feature-major,
    (features, B) or (E, features, B); the loops run over the plan's matmul groups (one to four)."""

    def __init__(self, net: nn.Module, i: int, plan: _BlockPlan, is_head: bool):
        self.plan, self.gated = plan, plan.gated
        g = plan.groups
        self.groups = g
        self.one = len(g) == 1
        self.H = plan.n_out
        self.p_sizes = [grp.prods.size for grp in g]
        self.n_prod = sum(self.p_sizes)
        self.rows_split = [g[0].n_pre, self.n_prod, self.n_prod] if plan.uv_mode == "rows" else None
        # backward stacks the gradients of all groups' matmul outputs in one buffer: group g's rows
        # at [row_off[g], row_off[g] + rows), its pre-activation rows first; pre_off[g]: where those
        # rows sit in the pre-activation order
        sizes = [grp.rows.size for grp in g]
        self.n_rows = int(sum(sizes))
        self.row_off = [int(o) for o in np.cumsum([0] + sizes[:-1])]
        self.pre_off = [int(o) for o in np.cumsum([0] + [grp.n_pre for grp in g[:-1]])]
        self.full_input = plan.in_split is None and plan.in_take[0] is None
        self.name = f"_blk{i}_"
        pos = None
        if plan.uv_idx is not None:
            fac_pos = np.concatenate([np.arange(o + grp.n_pre, o + grp.rows.size) for o, grp in zip(self.row_off, g)])
            pos = torch.as_tensor(fac_pos[plan.uv_idx])   # factor rows of u then v, in the stacked buffer
        perm = inv = None
        if plan.out_perm is not None:
            perm, inv = torch.as_tensor(plan.out_perm), torch.as_tensor(np.argsort(plan.out_perm))
        u_pos = v_pos = None
        if pos is not None:
            u_pos, v_pos = pos[:pos.numel() // 2].clone(), pos[pos.numel() // 2:].clone()
        for k, t in (("uv_pos", pos), ("u_pos", u_pos), ("v_pos", v_pos), ("out_perm", perm),
                     ("out_perm_inv", inv)):
            net.register_buffer(self.name + k, t, persistent=False)
        # head: the last matmul writes the batch-major (.., B, out) output itself (transposed operands
        # cost nothing, a transposed copy of the result would)
        self.batch_major = is_head and self.one and plan.out_perm is None and self.n_prod > 0
        # the common case -- one dense group, duplicated factor rows, whole input -- runs straight-line
        # code (_forward_rows / _backward_rows): at acting batch sizes Python overhead is the cost
        self.fast = (self.one and plan.uv_mode == "rows" and self.full_input
                     and (self.gated or self.batch_major))

    def _inputs(self, x: torch.Tensor) -> list:
        if self.full_input:
            return [x]
        plan = self.plan
        if plan.in_split is not None:
            parts = torch.split_with_sizes(x, plan.in_split, -2)
            return [parts[k] for k in plan.in_take]
        return [x.narrow(-2, lo, hi - lo) for lo, hi in plan.in_take]

    def _forward_rows(self, x: torch.Tensor, pieces: list, save: list | None) -> torch.Tensor:
        g = self.groups[0]
        z = (torch.bmm(pieces[g.w], x) if x.dim() == 3 else torch.matmul(pieces[g.w], x)).add_(pieces[g.b])
        L, u, v = torch.split_with_sizes(z, self.rows_split, -2)
        p = u * v
        if not self.gated:
            if save is not None:
                save += [x, u, v, p]
            return torch.baddbmm(L.transpose(-2, -1), p.transpose(-2, -1), pieces[g.bo].transpose(-2, -1))
        s, gexp = torch.split_with_sizes(torch.baddbmm(L, pieces[g.bo], p), [self.H, self.H], -2)
        sig = torch.sigmoid(gexp)
        if save is not None:
            save += [x, u, v, p, s, sig]
        return s * sig

    def _backward_rows(self, grad, saved, pieces, gpieces, need_input_grad):
        g, H, (n_pre, P, _) = self.groups[0], self.H, self.rows_split
        x, u, v, p = saved[:4]
        B = grad.shape[-1] if self.gated else grad.shape[-2]
        gz = grad.new_empty(grad.shape[:-2] + (self.n_rows, B))
        if self.gated:
            s, sig = saved[4:]
            torch.mul(grad, sig, out=gz.narrow(-2, 0, H))
            torch.ops.aten.sigmoid_backward.grad_input(grad * s, sig, grad_input=gz.narrow(-2, H, H))
        else:
            gz.narrow(-2, 0, n_pre).copy_(grad.transpose(-2, -1))
        gL = gz.narrow(-2, 0, n_pre)
        if gpieces is not None:
            torch.bmm(gL, p.transpose(-2, -1), out=gpieces[g.bo])
        gp = torch.bmm(pieces[g.bo].transpose(-2, -1), gL)
        torch.mul(gp, v, out=gz.narrow(-2, n_pre, P))
        torch.mul(gp, u, out=gz.narrow(-2, n_pre + P, P))
        if gpieces is not None:
            _mm(gz, x.transpose(-2, -1), out=gpieces[g.w])
            torch.sum(gz, -1, keepdim=True, out=gpieces[g.b])
        if not need_input_grad:
            return None
        W = pieces[g.w]
        if x.dim() == 2:   # input shared by the members: the stacked matmul also sums over them
            E, r, c = W.shape
            return W.view(E * r, c).t() @ gz.view(E * r, B)
        return torch.bmm(W.transpose(-2, -1), gz)

    def forward(self, net, x: torch.Tensor, pieces: list, save: list | None) -> torch.Tensor:
        """x (n_in, B) or (E, n_in, B) -> (.., H, B), or (.., B, out) for the head. ``save``: a list
        to append what backward needs to (None when no backward follows)."""
        if self.fast:
            return self._forward_rows(x, pieces, save)
        groups, plan = self.groups, self.plan
        zs = [_affine(pieces[g.w], pieces[g.b], xg) for g, xg in zip(groups, self._inputs(x))]
        u = v = p = None
        if self.rows_split is not None:
            L, u, v = torch.split_with_sizes(zs[0], self.rows_split, -2)
            Ls = [L]
        elif plan.uv_mode == "gather":
            # stack every group's output (the layout backward uses too) and gather the factors from it
            z = torch.cat(zs, -2) if len(zs) > 1 else zs[0]
            Ls = [z.narrow(-2, ro, g.n_pre) for g, ro in zip(groups, self.row_off)]
            u, v = z.index_select(-2, net._buffers[self.name + "uv_pos"]).chunk(2, -2)
        else:
            Ls = zs
        if u is not None:
            p = u * v
        if save is not None:
            save += [x, u, v, p]

        if self.batch_major:
            g = groups[0]
            return torch.baddbmm(Ls[0].transpose(-2, -1), p.transpose(-2, -1), pieces[g.bo].transpose(-2, -1))
        if self.one:
            g = groups[0]
            pre = torch.baddbmm(Ls[0], pieces[g.bo], p) if p is not None else Ls[0]
        else:
            ps = torch.split_with_sizes(p, self.p_sizes, -2) if p is not None else [None] * len(groups)
            pres = [torch.baddbmm(L, pieces[g.bo], pg) if g.prods.size else L
                    for g, L, pg in zip(groups, Ls, ps) if g.n_pre]
            pre = torch.cat(pres, -2) if len(pres) > 1 else pres[0]
        if self.gated:
            s, gexp = torch.split_with_sizes(pre, [self.H, self.H], -2)
            sig = torch.sigmoid(gexp)
            if save is not None:
                save += [s, sig]
            return s * sig
        perm = net._buffers[self.name + "out_perm"]
        if perm is not None:
            pre = pre.index_select(-2, perm)
        return pre.transpose(-2, -1).contiguous()

    def backward(self, net, grad: torch.Tensor, saved: list, pieces: list, gpieces: list | None,
                 need_input_grad: bool) -> torch.Tensor | None:
        """Gradient of the block input from the output gradient ``grad`` (shaped like forward's
        output); weight gradients are written into ``gpieces`` (views of one flat buffer; None: not
        needed). Intermediate gradients are written in place (out=) into one stacked buffer."""
        if self.fast:
            return self._backward_rows(grad, saved, pieces, gpieces, need_input_grad)
        groups, H, one = self.groups, self.H, self.one
        x, u, v, p = saved[:4]
        B = grad.shape[-1] if self.gated else grad.shape[-2]
        lead = grad.shape[:-2]
        gather = self.plan.uv_mode == "gather"
        gz = grad.new_zeros(lead + (self.n_rows, B)) if gather else grad.new_empty(lead + (self.n_rows, B))
        if self.gated:
            s, sig = saved[4:]
            gpre = gz.narrow(-2, 0, 2 * H) if one else grad.new_empty(lead + (2 * H, B))
            torch.mul(grad, sig, out=gpre.narrow(-2, 0, H))
            torch.ops.aten.sigmoid_backward.grad_input(grad * s, sig, grad_input=gpre.narrow(-2, H, H))
        else:
            gpre = grad.transpose(-2, -1)
            inv = net._buffers[self.name + "out_perm_inv"]
            if inv is not None:
                gpre = gpre.index_select(-2, inv)
        if not (self.gated and one):
            for g, ro, po in zip(groups, self.row_off, self.pre_off):
                if g.n_pre:
                    gz.narrow(-2, ro, g.n_pre).copy_(gpre.narrow(-2, po, g.n_pre))

        if one:
            g = groups[0]
            if p is not None:
                gL = gz.narrow(-2, 0, g.n_pre)
                if gpieces is not None:
                    _mm(gL, p.transpose(-2, -1), out=gpieces[g.bo])
                gp = _mm(pieces[g.bo].transpose(-2, -1), gL)
        elif p is not None:
            ps = torch.split_with_sizes(p, self.p_sizes, -2)
            gp = grad.new_empty(lead + (self.n_prod, B))
            gps = torch.split_with_sizes(gp, self.p_sizes, -2)
            for g, ro, pg, gpg in zip(groups, self.row_off, ps, gps):
                if g.prods.size:
                    gL = gz.narrow(-2, ro, g.n_pre)
                    if gpieces is not None:
                        _mm(gL, pg.transpose(-2, -1), out=gpieces[g.bo])
                    _mm(pieces[g.bo].transpose(-2, -1), gL, out=gpg)
        if self.rows_split is not None:
            n_pre, P = self.rows_split[0], self.n_prod
            torch.mul(gp, v, out=gz.narrow(-2, n_pre, P))
            torch.mul(gp, u, out=gz.narrow(-2, n_pre + P, P))
        elif gather:   # a factor row may feed several products: accumulate
            gz.index_add_(-2, net._buffers[self.name + "u_pos"], gp * v)
            gz.index_add_(-2, net._buffers[self.name + "v_pos"], gp * u)

        shared = x.dim() == 2
        gxs = []
        for g, ro, xg in zip(groups, self.row_off, self._inputs(x)):
            W = pieces[g.w]
            gzg = gz if one else gz.narrow(-2, ro, g.rows.size)
            if gpieces is not None:
                _mm(gzg, xg.transpose(-2, -1), out=gpieces[g.w])
                torch.sum(gzg, -1, keepdim=True, out=gpieces[g.b])
            if need_input_grad:
                if shared:   # input shared by the members: the stacked matmul also sums over them
                    E, r, c = W.shape
                    gxs.append(W.view(E * r, c).t() @ gzg.reshape(E * r, B))
                else:
                    gxs.append(_mm(W.transpose(-2, -1), gzg))
        if not need_input_grad:
            return None
        if self.full_input:
            return gxs[0]
        gx = x.new_zeros(x.shape)
        for g, gxg in zip(groups, gxs):
            gx.narrow(-2, g.lo, g.hi - g.lo).add_(gxg)
        return gx


class _FusedEMLP(torch.autograd.Function):
    """The whole network, weight build included, as one autograd node: forward saves the few
    activations the hand-written backward (_FusedBlock.backward) needs. That replaces some forty
    generic autograd nodes, whose bookkeeping costs more than the arithmetic at these sizes.
    Inputs: x, the EMLP, then its coefficient tensors. First-order gradients only."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, net: "EMLP", *coefs: torch.Tensor) -> torch.Tensor:
        pieces = net._pieces(net._flat_weights(coefs))
        saves = [[] for _ in net.program]
        out = net._run(x, pieces, saves)
        ctx.net, ctx.saves, ctx.pieces, ctx.x_shape = net, saves, pieces, x.shape
        return out

    @staticmethod
    def backward(ctx, grad: torch.Tensor):
        # create_graph=True runs backward with gradients enabled; the hand-written backward is not
        # itself differentiable, and returning detached gradients would silently drop the second-
        # order terms (e.g. of a gradient penalty), so refuse
        if torch.is_grad_enabled():
            raise RuntimeError("EMLP supports first-order gradients only (create_graph=True / double "
                               "backward is not implemented by its fused backward)")
        net, pieces, saves = ctx.net, ctx.pieces, ctx.saves
        # an optimiser stepping only some networks (backward(inputs=...)) still marks every input as
        # needing a gradient; ask the engine which it will actually use
        # (next_functions has one edge per tensor input: x, then the coefficients; the EMLP has none)
        need_x = _will_use(ctx, 0, ctx.needs_input_grad[0])
        need_w = any(_will_use(ctx, i - 1, n) for i, n in enumerate(ctx.needs_input_grad) if i >= 2)
        gflat = grad.new_zeros(net._n_flat) if need_w else None
        gpieces = net._pieces(gflat) if need_w else None
        if net.ensemble is None:
            grad = grad.unsqueeze(0)
        program = net.program
        for i in range(len(program) - 1, -1, -1):
            grad = program[i].backward(net, grad, saves[i], pieces, gpieces, need_x or i > 0)
        gx = None
        if need_x:   # back from feature-major (and the input permutation) to the caller's layout
            gx = grad[0].transpose(-2, -1) if net.ensemble is None else grad.transpose(-2, -1)
            if net._in_perm is not None:
                gx = gx.index_select(-1, net._in_perm_inv)
            gx = gx.reshape(ctx.x_shape)
        gcoefs = net._coef_grads(gflat) if need_w else [None] * (len(ctx.needs_input_grad) - 2)
        return (gx, None, *gcoefs)


def _will_use(ctx, i: int, needed: bool) -> bool:
    if not needed:
        return False
    node = ctx.next_functions[i][0]
    if node is None:
        return False
    try:
        return bool(torch._C._will_engine_execute_node(node))
    except (RuntimeError, AttributeError):   # leaf under autograd.grad, or an older torch: assume used
        return True


class _WeightCache:
    """Fused weights built once under no_grad, valid while no coefficient changes (see
    EMLP.cached_weights): the key holds every coefficient's storage, dtype and version counter."""

    def __init__(self):
        self.key = self.flat = self.pieces = None


class EMLP(nn.Module):
    """Equivariant MLP trunk in_layout -> out_layout under ``group`` (module docstring).

    Args:
        in_layout, out_layout: :class:`~equirotor.envs.layout.Layout` (or :class:`Rep`) of input / output.
        group: "so2", "z2", "so2xz2" or "trivial".
        hidden_channels: channels (about the dimension) of each hidden layer, e.g. [62, 62]; [] gives the
            head alone (an equivariant quadratic map; a linear one with bilinear=False).
        ensemble: None, or E independent members evaluated together.
        dtype: torch.float32 or torch.float64.
        bilinear: include the bilinear layer in every block and the head (default True).
        bilinear_width: tensor-product copies per pair of component types, as a fraction of the smaller
            multiplicity (default 0.5).
        out_gain: initialisation gain of the head (default 1.0).

    Attributes: ``in_rep``, ``out_rep``, ``hidden_reps``, ``in_dim``, ``out_dim``, ``ensemble``, ``group``,
    ``blocks`` and ``head`` (the :class:`EMLPBlock` reference modules holding the parameters).

    ``forward`` runs the fused program of the module docstring ("Execution"); applying ``blocks`` and
    ``head`` one after the other computes the same function in standard coordinates (the reference).
    """

    def __init__(self, in_layout, out_layout, group: str, hidden_channels: Sequence[int],
                 ensemble: int | None = None, dtype: torch.dtype = torch.float32, *, bilinear: bool = True,
                 bilinear_width: float = 0.5, out_gain: float = 1.0):
        super().__init__()
        Rep(group, ())  # validates the group name
        dtype = _check_dtype(dtype)
        self.group = group
        self.ensemble = check_ensemble(ensemble)
        self.in_rep = _as_rep(in_layout, group, "in_layout")
        self.out_rep = _as_rep(out_layout, group, "out_layout")
        if self.in_rep.dim < 1 or self.out_rep.dim < 1:
            raise ValueError("in_layout and out_layout must have at least one coordinate")
        if isinstance(hidden_channels, (int, str)) or not isinstance(hidden_channels, Sequence):
            raise ValueError(f"hidden_channels must be a list of positive ints, got {hidden_channels!r}")
        self.hidden_reps = [hidden_rep(c, group) for c in hidden_channels]
        self.hidden_channels = [int(c) for c in hidden_channels]
        reps = [self.in_rep] + self.hidden_reps
        self.blocks = nn.ModuleList(
            EMLPBlock(reps[i], reps[i + 1], ensemble=self.ensemble, dtype=dtype, bilinear=bilinear,
                      bilinear_width=bilinear_width) for i in range(len(self.hidden_reps)))
        self.head = EMLPBlock(reps[-1], self.out_rep, ensemble=self.ensemble, dtype=dtype, bilinear=bilinear,
                              bilinear_width=bilinear_width, gate=False, gain=out_gain)
        self.in_dim, self.out_dim = self.in_rep.dim, self.out_rep.dim
        self._cache = None
        self._coef_slots = [(lin, n) for lin in self._linears() for n in ("weight_coef", "bias_coef")
                            if getattr(lin, n) is not None]
        self._build_program(dtype)

    def _all_blocks(self) -> list:
        return list(self.blocks) + [self.head]

    def _linears(self) -> list:
        out = []
        for blk in self._all_blocks():
            out += [blk.proj] + ([blk.bil_out] if blk.bil_out is not None else [])
        return out

    def _coefs(self) -> list:
        # read straight from each owner's parameter dict (nn.Module attribute lookup is slow and this
        # runs every forward); looked up every time, so replaced Parameters are always picked up
        return [m._parameters[n] for m, n in self._coef_slots]

    # ---- construction of the fused program -------------------------------------------------------
    def _build_program(self, dtype: torch.dtype, force: str | None = None) -> None:
        """Plan every block (``_choose_plan``) and build one gather table for all their weight pieces:
        piece-major, each piece (E, rows, cols) contiguous, so it is a view of the flat weights and an
        (E * rows, cols) matrix for the first layer's shared-input matmul."""
        E = self.ensemble or 1
        plans, order = [], None
        for blk in self._all_blocks():
            plan = _choose_plan(blk, order, E, force)
            plans.append(plan)
            order = plan.out_order
        first = plans[0].in_order
        perm = None if np.array_equal(first, np.arange(first.size)) else torch.as_tensor(first)
        self.register_buffer("_in_perm", perm, persistent=False)
        self.register_buffer("_in_perm_inv", None if perm is None else torch.as_tensor(np.argsort(first)),
                             persistent=False)
        self.program = [_FusedBlock(self, i, p, i == len(plans) - 1) for i, p in enumerate(plans)]

        # Flat coefficient vector: every coefficient tensor flattened, in _coefs() order, then one zero
        # that structural zeros read; member e of a (E, K) tensor starting at o holds o + e * K + k.
        sizes = [int(np.prod(p.shape)) for p in self._coefs()]
        starts = dict(zip((id(p) for p in self._coefs()), np.cumsum([0] + sizes[:-1]).tolist()))
        zero = int(sum(sizes))
        self._coef_sizes = sizes + [1]
        self._coef_shapes = [tuple(p.shape) for p in self._coefs()] + [(1,)]
        m_all = max(t[2] for lin in self._linears() for t in (lin.w_table, lin.b_table) if t is not None)
        idx, val, self._piece_sizes, self._piece_shapes = [], [], [], []

        def add(table, coef, rows, cols, n_in, shape):
            """Gather entries of one weight piece (E, *shape): W[rows][:, cols] of a standard table."""
            if table is None:   # a layer without bias: all structural zeros
                loc, v = np.zeros((rows.size * cols.size, m_all), np.int64), np.zeros((rows.size * cols.size, m_all))
            else:
                t_idx, t_val, m = table
                ent = (rows[:, None] * n_in + cols[None, :]).ravel()
                loc, v = np.zeros((ent.size, m_all), np.int64), np.zeros((ent.size, m_all))
                loc[:, :m], v[:, :m] = t_idx.reshape(-1, m)[ent], t_val.reshape(-1, m)[ent]
            K = coef.shape[-1] if coef is not None else 0
            o = starts[id(coef)] if coef is not None else zero
            i = o + np.arange(E)[:, None] * K + loc.ravel()[None, :]
            vv = np.broadcast_to(v.ravel(), i.shape)
            idx.append(np.where(vv != 0, i, zero).ravel())
            val.append(vv.ravel())
            self._piece_sizes.append(E * int(np.prod(shape)))
            self._piece_shapes.append((E,) + shape)
            return len(self._piece_sizes) - 1

        for blk, plan in zip(self._all_blocks(), plans):
            proj, bo = blk.proj, blk.bil_out
            for g in plan.groups:
                cols = plan.in_order[g.lo:g.hi]
                g.w = add(proj.w_table, proj.weight_coef, g.rows, cols, proj.in_features, (g.rows.size, cols.size))
                g.b = add(proj.b_table, proj.bias_coef, g.rows, np.zeros(1, np.int64), 1, (g.rows.size, 1))
                if g.prods.size:
                    g.bo = add(bo.w_table, bo.weight_coef, g.rows[:g.n_pre], g.prods, bo.in_features,
                               (g.n_pre, g.prods.size))
        self._m = m_all
        self._n_flat = int(sum(self._piece_sizes))
        idx_all, val_all = np.concatenate(idx), np.concatenate(val)
        nz = np.flatnonzero(val_all)
        # forward gathers every entry (a 1-D index_select is the fast gather); backward scatters only
        # the nonzero ones (scatter_add_ of those is several times faster than index_select's own
        # backward, an index_add_ over all entries)
        self.register_buffer("_w_idx", torch.as_tensor(idx_all), persistent=False)
        self.register_buffer("_w_val", torch.as_tensor(val_all, dtype=dtype), persistent=False)
        self.register_buffer("_nz_pos", torch.as_tensor(nz), persistent=False)
        self.register_buffer("_nz_idx", torch.as_tensor(idx_all[nz]), persistent=False)
        self.register_buffer("_nz_val", torch.as_tensor(val_all[nz], dtype=dtype), persistent=False)
        self.register_buffer("_zero", torch.zeros(1, dtype=dtype), persistent=False)

    def plan_summary(self) -> list:
        """[(groups, bilinear factor mode, multiply-adds per sample, modelled ops), ...] per block."""
        return [(len(b.plan.groups), b.plan.uv_mode, b.plan.macs, round(b.plan.ops, 1)) for b in self.program]

    # ---- weights -------------------------------------------------------------------------------------
    def _flat_weights(self, coefs=None) -> torch.Tensor:
        """Every weight piece of the program, flat, from the coefficients: one cat, one index_select,
        one multiply (no zero fill, no scatter)."""
        coefs = list(self._coefs() if coefs is None else coefs)
        if self.ensemble is not None:
            coefs = [c.reshape(-1) for c in coefs]
        flat = torch.cat(coefs + [self._zero]).index_select(0, self._w_idx) * self._w_val
        return flat.view(-1, self._m).sum(-1) if self._m > 1 else flat

    def _coef_grads(self, gflat: torch.Tensor) -> list:
        """Backward of _flat_weights: the gradient of every coefficient tensor (views of one buffer)."""
        if self._m > 1:
            gflat = gflat.repeat_interleave(self._m)
        src = gflat.index_select(0, self._nz_pos) * self._nz_val
        g = gflat.new_zeros(sum(self._coef_sizes)).scatter_add_(0, self._nz_idx, src)
        parts = torch.split_with_sizes(g, self._coef_sizes)[:-1]      # the last one is the zero slot
        return [t.view(s) for t, s in zip(parts, self._coef_shapes)]

    def _pieces(self, flat: torch.Tensor) -> list:
        return [t.view(s) for t, s in zip(torch.split_with_sizes(flat, self._piece_sizes), self._piece_shapes)]

    def _weights(self) -> tuple:
        """(flat, pieces): built now, or taken from the active cached_weights() cache (no-grad only)."""
        cache = self._cache
        if cache is None or torch.is_grad_enabled():
            with torch.no_grad():
                return self._flat_weights(), None
        key = tuple((p.data_ptr(), p.dtype, p._version) for p in self._coefs())
        if cache.key != key:
            with torch.no_grad():
                flat = self._flat_weights()
            cache.key, cache.flat, cache.pieces = key, flat, self._pieces(flat)
        return cache.flat, cache.pieces

    @contextlib.contextmanager
    def cached_weights(self):
        """Context manager: inside it, forwards run with gradients disabled (torch.no_grad /
        inference_mode) build the fused weights once and reuse them -- for acting and target networks,
        where building them costs more than the small-batch forward itself. Forwards with gradients
        enabled ignore the cache (their gradients must reach the coefficients). The cache is rebuilt
        whenever a coefficient changed (in-place updates bump its version counter; load_state_dict,
        optimiser steps and Polyak averaging all do); it is dropped on exit. Nesting is allowed.

            with actor.trunk.cached_weights(), torch.no_grad():
                for obs in stream: act = actor(obs)
        """
        prev = self._cache
        self._cache = _WeightCache()
        try:
            yield self
        finally:
            self._cache = prev

    def layer_weights(self) -> list:
        """[(W, b), ...] of every linear layer in standard coordinates (projection and bilinear output
        of each block, then of the head), as :meth:`EquivariantLinear.weight` / ``bias`` build them;
        b is None for layers without bias. Reference only: forward uses the fused pieces."""
        return [(lin.weight(), lin.bias()) for lin in self._linears()]

    # ---- forward -------------------------------------------------------------------------------------
    def _run(self, x: torch.Tensor, pieces: list, saves: list | None = None) -> torch.Tensor:
        """The program on x (B, in) (shared by the members) or (E, B, in) -> (E, B, out) / (B, out)."""
        if self._in_perm is not None:
            x = x.index_select(-1, self._in_perm)
        # feature-major: (n, B) shared by the members, or (E, n, B) (transpose, not .mT: ONNX has no mT)
        h = x.transpose(-2, -1)
        if self.ensemble is None:
            h = h.unsqueeze(0)
        for i, blk in enumerate(self.program):
            h = blk.forward(self, h, pieces, None if saves is None else saves[i])
        return h[0] if self.ensemble is None else h

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_input(x, self.in_dim, self.ensemble)
        if x.dtype != self._w_val.dtype:
            raise ValueError(f"input dtype {x.dtype} does not match the network's {self._w_val.dtype}")
        if x.dim() == 3 and x.stride(0) == 0:
            x = x[0]           # an input expanded over the members: read it once
        if torch.is_grad_enabled() and not torch.jit.is_tracing():
            coefs = self._coefs()
            if x.requires_grad or any(c.requires_grad for c in coefs):
                return _FusedEMLP.apply(x, self, *coefs)
        if torch.jit.is_tracing():   # export: the weight build as traceable ops (folded to constants)
            return self._run(x, self._pieces(self._flat_weights()))
        # no backward follows: the same program as plain ops
        flat, pieces = self._weights()
        return self._run(x, self._pieces(flat) if pieces is None else pieces)

    def extra_repr(self) -> str:
        return f"group={self.group}, in={self.in_rep}, out={self.out_rep}, ensemble={self.ensemble}"


@contextlib.contextmanager
def cached_weights(*modules: nn.Module):
    """:meth:`EMLP.cached_weights` of every EMLP inside ``modules`` at once (a no-op for networks
    without one, so callers need not know the family), e.g.
    ``with cached_weights(actor, critic_target), torch.no_grad(): ...``."""
    with contextlib.ExitStack() as stack:
        for mod in modules:
            for m in mod.modules():
                if isinstance(m, EMLP):
                    stack.enter_context(m.cached_weights())
        yield


def keep_cached_weights(*modules: nn.Module) -> contextlib.ExitStack:
    """:func:`cached_weights` of ``modules`` kept open until the returned stack is closed: for networks that are only evaluated without gradients between in-place updates --
    target networks, or actors flown in a flight test. Version checked like ``cached_weights``."""
    stack = contextlib.ExitStack()
    stack.enter_context(cached_weights(*modules))
    return stack
