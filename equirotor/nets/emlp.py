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
  so W = sum_k c_k Q_k is a sparse gather: at every forward EMLP builds the weights and biases of all its
  layers at once (one index_select of the nonzero entries from the concatenated coefficients, one
  multiply by the basis values, one index_copy into zeros; for an ensemble the same ops act on the
  (E, K) coefficients and give (E, out, in) weights), then applies each by one matmul (F.linear /
  torch.addmm / torch.baddbmm). L, U and V share one matmul.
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
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ..envs.layout import Layout
from .basis import Rep, bias_basis, component_info, equivariant_basis, has_so2, has_z2, product_type
from .linear import check_ensemble, check_input

__all__ = ["EMLP", "EMLPBlock", "EquivariantLinear", "GatedNonlinearity", "hidden_rep", "gated",
           "bilinear_slots"]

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

    Attributes: ``in_rep``, ``out_rep``, ``hidden_reps``, ``in_dim``, ``out_dim``, ``ensemble``, ``group``.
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
        self._build_fused_tables(dtype)

    def _all_blocks(self) -> list:
        return list(self.blocks) + [self.head]

    def _linears(self) -> list:
        out = []
        for blk in self._all_blocks():
            out += [blk.proj] + ([blk.bil_out] if blk.bil_out is not None else [])
        return out

    def _coefs(self) -> list:
        return [p for lin in self._linears() for p in (lin.weight_coef, lin.bias_coef) if p is not None]

    def _build_fused_tables(self, dtype: torch.dtype) -> None:
        """One table for the weights and biases of every layer, so a forward builds them all at once:
        the nonzero entries are gathered from the concatenated coefficients (one index_select and one
        multiply) and copied into a zero vector holding every W and b (one index_copy); structural zeros
        (most entries, e.g. between components of different parity) cost nothing but the zero fill."""
        idx, val, pos, self._pieces = [], [], [], []
        off = start = 0
        for lin in self._linears():
            for table, K, shape in ((lin.w_table, lin.K, (lin.out_features, lin.in_features)),
                                    (lin.b_table, lin.Kb, (lin.out_features,))):
                if table is None:
                    continue
                i, v, m = table
                nz = np.flatnonzero(v)
                idx.append(i[nz] + off)
                val.append(v[nz])
                pos.append(nz + start)
                self._pieces.append((int(i.size), m, shape))
                off += K
                start += i.size
        self._n_flat = start
        self._piece_sizes = [n for n, _, _ in self._pieces]
        idx, val, pos = np.concatenate(idx), np.concatenate(val), np.concatenate(pos)
        E = self.ensemble or 1
        # ensemble members are rows of the (E, K) coefficients and (E, n_flat) weights; the tables address
        # both flattened, because 1-D index_select / index_copy are the fast paths on CPU
        idx = (np.arange(E)[:, None] * off + idx[None, :]).ravel()
        pos = (np.arange(E)[:, None] * start + pos[None, :]).ravel()
        self.register_buffer("_idx_all", torch.as_tensor(idx), persistent=False)
        self.register_buffer("_val_all", torch.as_tensor(np.tile(val, E), dtype=dtype), persistent=False)
        self.register_buffer("_pos_all", torch.as_tensor(pos), persistent=False)

    def layer_weights(self) -> list:
        """[(W, b), ...] for every linear layer (projection and bilinear output of each block, then of
        the head), in order, built from the coefficients in one pass; b is None for layers without bias."""
        coefs = torch.cat(self._coefs(), -1)
        lead = coefs.shape[:-1]
        nz = coefs.reshape(-1).index_select(0, self._idx_all) * self._val_all
        flat = nz.new_zeros(math.prod(lead) * self._n_flat).index_copy(0, self._pos_all, nz)
        flat = flat.view(lead + (self._n_flat,))
        mats = []
        for piece, (_, m, shape) in zip(flat.split(self._piece_sizes, -1), self._pieces):
            if m > 1:
                piece = piece.view(lead + (-1, m)).sum(-1)
            mats.append(piece.view(lead + shape))
        out, it = [], iter(mats)
        for lin in self._linears():
            W = next(it)
            out.append((W, next(it) if lin.b_table is not None else None))
        return out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        check_input(x, self.in_dim, self.ensemble)
        if x.dtype != self._val_all.dtype:
            raise ValueError(f"input dtype {x.dtype} does not match the network's {self._val_all.dtype}")
        if self.ensemble is not None and x.dim() == 2:
            x = x.expand(self.ensemble, *x.shape)
        wb = iter(self.layer_weights())
        for blk in self._all_blocks():
            Wp, bp = next(wb)
            Wb = next(wb)[0] if blk.bil_out is not None else None
            x = blk(x, (Wp, bp, Wb))
        return x

    def extra_repr(self) -> str:
        return f"group={self.group}, in={self.in_rep}, out={self.out_rep}, ensemble={self.ensemble}"
