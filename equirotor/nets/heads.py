"""Actors and critics around any "raw equivariant trunk".

A trunk is an nn.Module mapping (B, in_layout.dim) -> (B, out_layout.dim) raw outputs (and
(E, B, .) with ensemble=E), equivariant from rho(in_layout, group) to rho(out_layout, group) (see
:func:`equirotor.symmetry.rho`); a plain MLP is a trunk for the trivial group. The heads here add the
symmetry-respecting squash and the distribution, so every family (mlp, inv, emlp) gets the same heads:
the family only changes the trunk.

    Actor(trunk, obs_layout, act_layout, group):            o -> squash(trunk(o)) in [-1, 1]
    StochasticActor(trunk, obs_layout, act_layout, group):  Gaussian in pre-squash space
    Critic(trunk, obs_layout, act_layout | None, group):    Q(o, a) / V(o) -> (B,) or (E, B)

Anchored actors (``anchor=(obs*, a*)``): the trunk's output is shifted so that the policy commands a*
exactly at obs*, u(o) = trunk(o) - P (trunk(obs*) - squash^-1(a*)), with P the projection onto the output
coordinates the actor's group leaves fixed (all of them for the trivial group; for SO(2) the scalars and
the e3 part of vec fields; odd fields never). The equilibrium (obs* = hover at the goal, a* = hover
thrust, zero moments) is itself fixed by the group, so trunk(obs*) already lies in that subspace and the
shift keeps the policy exactly as equivariant as its trunk; P only removes the float rounding there.
obs* is evaluated as one extra row of the same trunk call, so gradients see the constraint and the
module stays a plain function of its input (the exports trace it like any other actor).

Stochastic policy (SAC, PPO), equivariant as a distribution:
    u ~ N(mu(o), diag sigma(o)^2), a = squash(u); mu from the equivariant trunk, log sigma invariant:
    either one state-independent parameter per std slot, or extra "inv" outputs of the trunk
    (``state_dependent_std``) mapped into [log_std_min, log_std_max] by a tanh. Std slots (see
    :func:`std_layout`): one per scalar action coordinate, two per vec field (planar, shared by the two
    horizontal components so the noise is isotropic in the e1-e2 plane, and z). Then
    rho(g) N(mu(o), Sigma) = N(mu(g.o), Sigma) with Sigma invariant, the squash commutes with rho(g)
    and its log-det is invariant, so log pi(g.a | g.o) = log pi(a | o). Odd yaw outputs get an odd mean
    and an invariant std: a sign-symmetric distribution.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from ..envs.layout import Field, Layout
from ..symmetry.groups import check_group, rho
from .linear import check_ensemble, check_input
from .squash import Squash, unsquash

__all__ = ["Actor", "StochasticActor", "Critic", "std_layout", "VALUE_LAYOUT"]

VALUE_LAYOUT = Layout("value", (Field("value", 1, "inv", "Q(o, a) or V(o)"),))
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def std_layout(act_layout: Layout) -> tuple[Layout, np.ndarray]:
    """(layout of the invariant log-std slots, index (act_dim,) of each action coordinate's slot)."""
    fields, index = [], []
    for f in act_layout.fields:
        if f.kind == "vec":
            index += [len(fields)] * 2 + [len(fields) + 1]
            fields += [Field(f"{f.name}.planar", 1, "inv", "log-std of both horizontal components"),
                       Field(f"{f.name}.z", 1, "inv", "log-std of the e3 component")]
        else:
            for i in range(f.size):
                index.append(len(fields))
                fields.append(Field(f.name if f.size == 1 else f"{f.name}[{i}]", 1, "inv", "log-std"))
    return Layout(f"{act_layout.name}_logstd", tuple(fields)), np.asarray(index, dtype=np.int64)


def _common_lead(a: torch.Tensor, b: torch.Tensor):
    """Broadcast (B, .) against (E, B, .) so the two can be concatenated along the last axis."""
    if a.dim() == b.dim():
        return a, b
    if a.dim() < b.dim():
        return a.expand(*b.shape[:-1], a.shape[-1]), b
    return a, b.expand(*a.shape[:-1], b.shape[-1])


def fixed_mask(layout: Layout, group: str) -> np.ndarray:
    """(dim,) float64, 1 on the coordinates of ``layout`` that every element of ``group`` leaves fixed
    (a generic element, theta = 1 rad and the sign flip, fixes exactly those), else 0."""
    r = rho(layout, group, theta=1.0, sign=-1.0)[0]
    return np.all(np.abs(r - np.eye(layout.dim)) <= 1e-12, axis=1).astype(np.float64)


class _Head(nn.Module):
    def __init__(self, trunk: nn.Module, obs_layout: Layout, group: str, ensemble: int | None):
        super().__init__()
        self._param_dtype = False  # unknown
        check_group(group)
        self.trunk, self.obs_layout, self.group = trunk, obs_layout, group
        self.ensemble = check_ensemble(ensemble)
        self.anchor = None  # [obs*, a*] as float lists (the build spec's form), or None

    @property
    def anchored(self) -> bool:
        return self.anchor is not None

    def _set_anchor(self, anchor, act_layout: Layout, out_dim: int, dtype: torch.dtype) -> None:
        """Validate ``anchor`` = (obs* (obs_dim,), a* (act_dim,)) or None, keep it as ``self.anchor`` and
        register its buffers (module docstring); the trunk has ``out_dim`` >= act_dim outputs, the extra
        ones (log-std) never shifted."""
        if anchor is None:
            return
        try:
            obs, act = anchor
        except (TypeError, ValueError):
            raise ValueError(f"anchor must be a pair (observation, action), got {anchor!r}") from None
        obs = np.asarray(obs, dtype=np.float64).reshape(-1)
        if obs.shape != (self.obs_layout.dim,) or not np.all(np.isfinite(obs)):
            raise ValueError(f"anchor observation must be {self.obs_layout.dim} finite numbers, got {obs}")
        act = np.asarray(act, dtype=np.float64).reshape(-1)
        pre, mask = np.zeros(out_dim), np.zeros(out_dim)
        pre[:act_layout.dim] = unsquash(act_layout, act)
        mask[:act_layout.dim] = fixed_mask(act_layout, self.group)
        self.anchor = [obs.tolist(), act.tolist()]
        self.register_buffer("anchor_obs", torch.as_tensor(obs, dtype=dtype))
        self.register_buffer("anchor_pre", torch.as_tensor(pre, dtype=dtype))
        self.register_buffer("anchor_mask", torch.as_tensor(mask, dtype=dtype))

    def _trunk(self, obs: torch.Tensor) -> torch.Tensor:
        """trunk(obs), anchored when the head has an anchor (one extra row: obs*)."""
        if not self.anchored:
            return self.trunk(obs)
        star = self.anchor_obs.expand(*obs.shape[:-2], 1, self.anchor_obs.shape[0])
        out = self.trunk(torch.cat([obs, star], dim=-2))
        return out[..., :-1, :] - (out[..., -1:, :] - self.anchor_pre) * self.anchor_mask

    def _check(self, x: torch.Tensor, dim: int, name: str) -> None:
        check_input(x, dim, self.ensemble, name)
        dt = self._param_dtype
        if dt is False:  # walking the module tree costs more than these small forwards: cached
            p = next(self.parameters(), None)
            dt = self._param_dtype = None if p is None else p.dtype
        if dt is not None and x.dtype != dt:
            raise ValueError(f"{name} has dtype {x.dtype} but the network's parameters are {dt}; "
                             f"convert one of them (tensor.to(dtype) or net.to(dtype))")

    # the cached parameter dtype is forgotten whenever parameters may have been converted / replaced
    def _apply(self, fn, recurse=True):
        out = super()._apply(fn, recurse)
        self._param_dtype = False  # unknown
        return out

    def _load_from_state_dict(self, *args, **kwargs):
        super()._load_from_state_dict(*args, **kwargs)
        self._param_dtype = False  # unknown


class Actor(_Head):
    """Deterministic policy o (B, obs_dim) -> a (B, act_dim) in [-1, 1] ((E, B, .) with ensemble=E)."""

    def __init__(self, trunk: nn.Module, obs_layout: Layout, act_layout: Layout, group: str,
                 ensemble: int | None = None, anchor=None, dtype: torch.dtype = torch.float32):
        super().__init__(trunk, obs_layout, group, ensemble)
        self.act_layout = act_layout
        self.squash = Squash(act_layout)
        self._set_anchor(anchor, act_layout, act_layout.dim, dtype)

    def pre_squash(self, obs: torch.Tensor) -> torch.Tensor:
        self._check(obs, self.obs_layout.dim, "obs")
        return self._trunk(obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.squash(self.pre_squash(obs))


class StochasticActor(_Head):
    """Squashed Gaussian policy (see module docstring).

    The trunk must output act_layout.dim mean coordinates, followed (state_dependent_std=True) by
    one invariant raw log-std per slot of :func:`std_layout`. ``forward(obs)`` is the deterministic
    (mean) action, so the module doubles as an evaluation / export policy.
    """

    def __init__(self, trunk: nn.Module, obs_layout: Layout, act_layout: Layout, group: str,
                 ensemble: int | None = None, state_dependent_std: bool = True, log_std_init: float = -0.5,
                 log_std_min: float = -5.0, log_std_max: float = 2.0, dtype: torch.dtype = torch.float32,
                 anchor=None):
        super().__init__(trunk, obs_layout, group, ensemble)
        if not log_std_min < log_std_max:
            raise ValueError(f"need log_std_min < log_std_max, got {log_std_min}, {log_std_max}")
        if not state_dependent_std and not log_std_min <= log_std_init <= log_std_max:
            raise ValueError(f"log_std_init must lie in [{log_std_min}, {log_std_max}], got {log_std_init}")
        self.act_layout = act_layout
        self.squash = Squash(act_layout)
        slots, index = std_layout(act_layout)
        self.std_slots = slots
        self.register_buffer("std_index", torch.as_tensor(index), persistent=False)
        self.state_dependent_std = bool(state_dependent_std)
        self.log_std_min, self.log_std_max = float(log_std_min), float(log_std_max)
        if self.state_dependent_std:
            self.log_std = None
        else:
            lead = () if ensemble is None else (ensemble,)
            self.log_std = nn.Parameter(torch.full(lead + (slots.dim,), float(log_std_init), dtype=dtype))
        out_dim = act_layout.dim + (slots.dim if self.state_dependent_std else 0)
        self._set_anchor(anchor, act_layout, out_dim, dtype)

    def distribution(self, obs: torch.Tensor):
        """(mean (..., act_dim), log-std (..., act_dim)) of the pre-squash Gaussian."""
        self._check(obs, self.obs_layout.dim, "obs")
        out = self._trunk(obs)
        d = self.act_layout.dim
        mu = out[..., :d]
        if self.state_dependent_std:  # tanh onto [log_std_min, log_std_max]
            mid, half = 0.5 * (self.log_std_max + self.log_std_min), 0.5 * (self.log_std_max - self.log_std_min)
            slot = torch.tanh(out[..., d:]) * half + mid
        else:
            ls = self.log_std if self.ensemble is None else self.log_std.unsqueeze(-2)
            slot = ls.expand(*mu.shape[:-1], self.std_slots.dim)
        return mu, torch.index_select(slot, -1, self.std_index)

    def log_prob_from(self, u: torch.Tensor, mu: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
        """log pi(squash(u)) (...,) from an already evaluated :meth:`distribution` (mu, log_std), e.g.
        when one forward pass serves several losses."""
        z = (u - mu) * torch.exp(-log_std)
        gauss = -0.5 * (z * z).sum(-1) - log_std.sum(-1) - self.act_layout.dim * _HALF_LOG_2PI
        return gauss - self.squash.log_det(u)

    def sample(self, obs: torch.Tensor, deterministic: bool = False, generator: torch.Generator | None = None):
        """(action in [-1, 1] (..., act_dim), log_prob (...,), pre_squash u (..., act_dim)).

        deterministic=True returns the squashed mean and the density at the mean.
        """
        mu, log_std = self.distribution(obs)
        if deterministic:
            u = mu
        else:
            eps = torch.randn(mu.shape, dtype=mu.dtype, device=mu.device, generator=generator)
            u = mu + torch.exp(log_std) * eps
        return self.squash(u), self.log_prob_from(u, mu, log_std), u

    def log_prob(self, obs: torch.Tensor, pre_squash: torch.Tensor) -> torch.Tensor:
        """log pi(squash(u) | o) for stored pre-squash samples u (..., act_dim) -> (...,)."""
        mu, log_std = self.distribution(obs)
        if pre_squash.shape[-1] != self.act_layout.dim:
            raise ValueError(f"pre_squash must have last dimension {self.act_layout.dim}, "
                             f"got shape {tuple(pre_squash.shape)}")
        return self.log_prob_from(pre_squash, mu, log_std)

    def gaussian_entropy(self, obs: torch.Tensor) -> torch.Tensor:
        """Entropy of the pre-squash Gaussian (...,) (invariant); the squashed entropy is this plus
        E[log|det|] (<= 0), which -log_prob of a sample estimates without bias."""
        _, log_std = self.distribution(obs)
        return log_std.sum(-1) + self.act_layout.dim * (0.5 + _HALF_LOG_2PI)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action squash(mean) (the log-std is not computed)."""
        self._check(obs, self.obs_layout.dim, "obs")
        return self.squash(self._trunk(obs)[..., :self.act_layout.dim])


class Critic(_Head):
    """Q(o, a) (act_layout given) or V(o) (act_layout None) -> (B,) or (E, B).

    The trunk sees concat(o, a) with layout obs_layout.concat(act_layout) (or obs_layout for V) and
    returns one invariant value.
    """

    def __init__(self, trunk: nn.Module, obs_layout: Layout, act_layout: Layout | None, group: str,
                 ensemble: int | None = None):
        super().__init__(trunk, obs_layout, group, ensemble)
        self.act_layout = act_layout
        self.kind = "v" if act_layout is None else "q"
        self.in_layout = obs_layout if act_layout is None else obs_layout.concat(act_layout)

    def forward(self, obs: torch.Tensor, act: torch.Tensor | None = None) -> torch.Tensor:
        self._check(obs, self.obs_layout.dim, "obs")
        if self.act_layout is None:
            if act is not None:
                raise ValueError("a V critic takes obs only; got an action")
            x = obs
        else:
            if act is None:
                raise ValueError(f"a Q critic needs act ({self.act_layout.dim} coordinates)")
            self._check(act, self.act_layout.dim, "act")
            x = torch.cat(_common_lead(obs, act), -1)
        return self.trunk(x).squeeze(-1)
