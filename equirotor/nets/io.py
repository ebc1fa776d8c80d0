"""Parameter counts, checkpoints and ensemble-member surgery for networks made by the builders.

A checkpoint is a plain dict ``{"spec": build_spec, "state_dict": ...}`` (tensors and primitives
only, so ``torch.load(weights_only=True)`` reads it); the network is rebuilt from the spec and the
state loaded strictly. Ensemble members: member e of an ensemble network has, for every parameter p
of shape (E, *s), the slice p[e] of shape s (the ensemble contract); :func:`extract_member` and
:func:`stack_members` convert between one E-member network and E single networks.
"""
from __future__ import annotations

import os

import torch
from torch import nn

from .builders import build_from_spec

__all__ = ["count_parameters", "to_checkpoint", "from_checkpoint", "save_network", "load_network",
           "member_state_dict", "extract_member", "stack_members"]


def count_parameters(module: nn.Module, trainable_only: bool = True) -> int:
    """Number of scalar parameters (trainable ones only by default)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)


def _spec(module: nn.Module) -> dict:
    spec = getattr(module, "build_spec", None)
    if spec is None:
        raise ValueError("module has no build_spec: only networks made by equirotor.nets builders can be "
                         "checkpointed / split (use module.state_dict() directly otherwise)")
    spec = dict(spec)
    p = next(module.parameters(), None)
    if p is not None:  # .double() / .float() after building changes the dtype the spec recorded
        spec["dtype"] = {torch.float32: "float32", torch.float64: "float64"}.get(p.dtype, spec.get("dtype"))
    return spec


def to_checkpoint(module: nn.Module) -> dict:
    """{"spec": build_spec, "state_dict": state dict on CPU}."""
    return {"spec": _spec(module), "state_dict": {k: v.detach().cpu() for k, v in module.state_dict().items()}}


def from_checkpoint(ckpt: dict) -> nn.Module:
    """Rebuild the network of :func:`to_checkpoint` and load its state (strict)."""
    if not isinstance(ckpt, dict) or "spec" not in ckpt or "state_dict" not in ckpt:
        raise ValueError("checkpoint must be a dict with keys 'spec' and 'state_dict'")
    net = build_from_spec(ckpt["spec"])
    net.load_state_dict(ckpt["state_dict"])
    return net


def save_network(module: nn.Module, path: str | os.PathLike) -> None:
    torch.save(to_checkpoint(module), path)


def load_network(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> nn.Module:
    return from_checkpoint(torch.load(path, map_location=map_location, weights_only=True))


def member_state_dict(ensemble_state: dict, single_state: dict, e: int) -> dict:
    """State dict of member e for a single network whose state dict is ``single_state`` (used for shapes):
    entries of shape (E, *s) where the single network has s are sliced, equal shapes are copied."""
    out = {}
    for k, ref in single_state.items():
        if k not in ensemble_state:
            raise ValueError(f"ensemble state has no entry {k!r}")
        v = ensemble_state[k]
        if v.shape == ref.shape:
            out[k] = v.clone()
        elif v.dim() == ref.dim() + 1 and v.shape[1:] == ref.shape:
            if not 0 <= e < v.shape[0]:
                raise ValueError(f"member index e={e} out of range [0, {v.shape[0]})")
            out[k] = v[e].clone()
        else:
            raise ValueError(f"entry {k!r}: ensemble shape {tuple(v.shape)} does not match single {tuple(ref.shape)}")
    return out


def extract_member(module: nn.Module, e: int) -> nn.Module:
    """Member e of an ensemble network, as a network built with ensemble=None (a copy)."""
    spec = _spec(module)
    E = spec.get("ensemble")
    if E is None:
        raise ValueError("module is not an ensemble (build_spec ensemble=None)")
    if not 0 <= e < E:
        raise ValueError(f"member index e={e} out of range [0, {E})")
    single = build_from_spec({**spec, "ensemble": None})
    single.load_state_dict(member_state_dict(module.state_dict(), single.state_dict(), e))
    return single


def stack_members(modules: list[nn.Module]) -> nn.Module:
    """One ensemble network (E = len(modules)) whose member e equals modules[e] (all built alike, ensemble=None)."""
    if not modules:
        raise ValueError("stack_members needs at least one module")
    specs = [_spec(m) for m in modules]
    if any(s != specs[0] for s in specs[1:]):
        raise ValueError("all modules must share one build_spec to be stacked")
    if specs[0].get("ensemble") is not None:
        raise ValueError("stack_members takes single networks (ensemble=None)")
    ens = build_from_spec({**specs[0], "ensemble": len(modules)})
    states = [m.state_dict() for m in modules]
    target = ens.state_dict()
    stacked = {}
    for k, v in target.items():
        if v.shape == states[0][k].shape:
            stacked[k] = states[0][k].clone()
        else:
            stacked[k] = torch.stack([s[k] for s in states])
    ens.load_state_dict(stacked)
    return ens
