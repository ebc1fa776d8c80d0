"""What several subcommands share: trajectory parameters, policy and feed-forward arguments, flight-test
arguments, sweep directories."""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

DEFAULT_FLIGHT_DIR = Path("runs") / "flights"


def _safe_name(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_") or "flight"


# -- trajectory parameters (--trajectory NAME --param KEY=VALUE; shared by fly, evaluate, report, stress) --
def _key_value(text: str) -> tuple:
    key, sep, value = text.partition("=")
    if not sep or not key.strip() or not value.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. radius=1.5), got {text!r}")
    return key.strip(), value.strip()


def _add_param_argument(p) -> None:
    p.add_argument("--param", dest="params", action="append", type=_key_value, default=[], metavar="KEY=VALUE",
                   help="a shape parameter of --trajectory in SI units (m, s, rad, rad/s), repeatable, e.g. "
                   "--trajectory circle --param radius=1.5 --param yaw_rate=0.35; the keys and ranges of each "
                   "trajectory are in equirotor.tasks.trajectories.PARAMETERS")


def _trajectory_params(args) -> dict:
    """The validated --param values of --trajectory (ValueError naming the key and its range)."""
    from ..tasks.trajectories import parse_trajectory_params

    pairs = list(getattr(args, "params", None) or [])
    if not pairs:
        return {}
    try:
        return parse_trajectory_params(args.trajectory, pairs)
    except ValueError as e:
        raise ValueError(f"--param: {e}") from None


def _trajectory(args):
    from ..tasks import get_trajectory

    get_trajectory(args.trajectory)  # an unknown name is reported before its parameters
    return get_trajectory(args.trajectory, **_trajectory_params(args))


def _add_fly_policy_argument(p) -> None:
    p.add_argument("--policy", type=Path, default=None, metavar="RUN_DIR",
                   help="fly the trained actors of a training run directory instead of --controller "
                   "(the table then shows the geometric controller beside it)")
    _add_feedforward_argument(p)


def _add_feedforward_argument(p) -> None:
    p.add_argument("--feedforward", action="store_true",
                   help="fly the policies with the reference feed-forward (docs/definitions.md §9): the same network in the "
                   "frame that moves and tilts with the reference, so that it is handed the reference's acceleration; "
                   "rows labelled +ff. Default: the network alone, as in the paper")


def _policy_controller(args):
    from ..evaluation.policy import PolicyController

    run = Path(args.policy)
    if not run.is_dir():
        raise ValueError(f"--policy {run}: not a directory (expected a training run directory)")
    try:
        return PolicyController.from_run(run, feedforward=args.feedforward)
    except FileNotFoundError as e:
        raise ValueError(f"--policy {run}: {e}") from None


def _expand_sweep_dirs(paths) -> tuple[list, list]:
    """``paths`` with every sweep directory (one holding sweep.json) replaced by its finished runs;
    and the sweeps' states (for the report's grid table)."""
    from ..sweep import is_sweep_dir, load_sweep

    out, sweeps = [], []
    for p in paths:
        if not is_sweep_dir(p):
            out.append(p)
            continue
        state = load_sweep(p)
        done = state.run_dirs(("done",))
        c = state.counts()
        if len(done) < len(state.runs):
            print(f"sweep {p}: {len(state.runs) - len(done)} of {len(state.runs)} runs not finished "
                  f"({c['running']} running, {c['pending']} pending, {c['failed']} failed): left out", file=sys.stderr)
        if not done:
            raise ValueError(f"sweep {p} has no finished runs yet (see {state.path})")
        out += done
        sweeps.append(state)
    return out, sweeps


def _add_flight_test_arguments(p) -> None:
    p.add_argument("run_dirs", nargs="*", type=Path, metavar="RUN_DIR",
                   help="training run directories, folders holding them, or sweep directories (sweep.json: "
                   "their finished runs); runs of one configuration "
                   "(framework, network, algorithm) with different seeds are aggregated to mean ± std. "
                   "None: the geometric baseline only")
    p.add_argument("--trajectory", default="figure8",
                   help="registered trajectory name flown by every policy and the baseline (default: figure8)")
    _add_param_argument(p)
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="flight length in seconds (default: the trajectory's own, 27 s for figure8)")
    _add_feedforward_argument(p)
    _add_metric_argument(p)
    _add_released_argument(p)
    _add_actors_arguments(p, repeat=True)


# -- the tables' convention and actors exported elsewhere (fly, evaluate, report, stress) ---------------
def _add_metric_argument(p) -> None:
    p.add_argument("--metric", choices=("paper", "norm"), default="paper",
                   help="the table's convention (docs/definitions.md §8): paper (default; the paper's authors' mean of "
                   "the per-axis RMSEs and RMS thrust, in which the paper's rows are) or norm (RMSE of the error "
                   "vector's length, mean thrust)")


def _add_actors_arguments(p, repeat: bool = False) -> None:
    help_ = ("fly actors exported elsewhere (TorchScript .pt or ONNX .onnx): one file is a monolithic actor, two "
             "the modular pair (translational, then yaw); read under --convention")
    if repeat:
        p.add_argument("--actors", nargs="+", action="append", type=Path, default=None, metavar="FILE",
                       help=help_ + "; repeat for several rows")
    else:
        p.add_argument("--actors", nargs="+", type=Path, default=None, metavar="FILE", help=help_)
    p.add_argument("--convention", default="gym-rotor",
                   help="observation/action convention of --actors: gym-rotor (the paper authors' code; default) or "
                   "equirotor (this package's, e.g. its own TorchScript export)")


def _foreign_controller(paths, args):
    """The :class:`ForeignController` of --actors files under --convention (ValueError naming the file,
    the widths or the convention)."""
    from ..evaluation.foreign import ForeignController

    try:
        return ForeignController.from_files(list(paths), args.convention, feedforward=getattr(args, "feedforward", False))
    except ValueError as e:
        raise ValueError(f"--actors: {e}") from None


def _foreign_rows(args) -> list:
    """One :class:`ForeignController` per --actors group."""
    return [_foreign_controller(group, args) for group in (args.actors or [])]


def _add_released_argument(p) -> None:
    p.add_argument("--released", type=Path, default=None, metavar="DIR",
                   help="folder of the paper authors' released actors (default: $EQUIROTOR_RELEASED or "
                   "shared/reference-policies/gym-rotor beside the checkout); their rows are flown with --paper")
