"""equirotor export: a run's actors as ONNX, TorchScript or C (implementation in equirotor.export)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

def add_export_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "export",
        help="export a run's actor(s) as ONNX, TorchScript or a dependency-free C header (parity-checked)",
        description="Export the actor(s) of a training run (both modules for the modular framework) with the "
        "wrench conversion (normalised actions -> f, M; tau -> M1, M2 for mod) and a JSON sidecar "
        "(policy.json: observation layout, normalisation, frames, units, action scaling, integral rates). "
        "Every artefact is checked against the PyTorch actor (within 1e-5) before the command succeeds.",
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="training run directory (actor_<agent>.pt files)")
    p.add_argument("--format", required=True, choices=("onnx", "torchscript", "c"), help="export format")
    p.add_argument("-o", "--out", required=True, type=Path, metavar="OUT_DIR", help="output directory")
    p.add_argument("--c-type", choices=("float", "double"), default="float",
                   help="arithmetic type of the generated C (default: float, like the PyTorch actors)")
    p.add_argument("--no-check", action="store_true", help="skip the parity check against PyTorch")
    p.add_argument("--tol", type=float, default=1e-5, help="parity tolerance (default: 1e-5)")
    p.set_defaults(func=_run_export)
    return p


def _run_export(args) -> int:
    from ..export import ExportParityError, export_run

    try:
        res = export_run(args.run_dir, args.format, args.out, real=args.c_type, check=not args.no_check,
                         tol=args.tol)
    except ExportParityError as e:
        print(f"equirotor export: parity check failed: {e}", file=sys.stderr)
        return 1
    print(f"{res.framework}-{res.family} -> {res.format} in {res.out_dir}")
    for path in res.files:
        print(f"  {path.relative_to(res.out_dir)}")
    for name, err in res.parity.items():
        print(f"  parity {name}: " + ("not checked" if err is None else f"max error {err:.2e}"))
    return 0
