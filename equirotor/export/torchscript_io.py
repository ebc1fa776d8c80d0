"""PyTorch -> TorchScript by ``torch.jit.trace`` (not ``torch.jit.script``).

Why trace: the actors validate their inputs and pick code paths with plain Python (layout-derived
index buffers, ``isinstance`` checks, optional ensemble axes) that scripting would have to compile;
for one fixed actor these are all constant, so the traced graph is exactly the arithmetic that runs.
Batch-size dependence stays dynamic in the trace (``x.shape[-2]`` is recorded as ``aten::size``),
and the exporter checks parity at batch sizes other than the traced one. The tracer's and
TorchScript's deprecation warnings (torch >= 2.10) are silenced.

A traced file loads without equirotor: ``torch.jit.load(path)(obs)`` with obs (B, obs_dim) float32.
"""
from __future__ import annotations

import warnings
from pathlib import Path

import torch

from .onnx_io import float32_eval_copy

__all__ = ["export_module_torchscript", "export_actor_torchscript", "load_torchscript"]


def export_module_torchscript(module: torch.nn.Module, example: tuple, path: str | Path) -> Path:
    path = Path(path)
    m = float32_eval_copy(module)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with torch.no_grad():
            traced = torch.jit.trace(m, example, check_trace=True)
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.jit.save(traced, str(path))
    return path


def export_actor_torchscript(actor: torch.nn.Module, obs_dim: int, path: str | Path) -> Path:
    example = (torch.zeros(2, int(obs_dim)).uniform_(-1.0, 1.0, generator=torch.Generator().manual_seed(0)),)
    return export_module_torchscript(actor, example, path)


def load_torchscript(path: str | Path) -> torch.jit.ScriptModule:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return torch.jit.load(str(path), map_location="cpu")
