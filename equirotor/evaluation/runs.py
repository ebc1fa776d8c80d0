"""Training run directories grouped for evaluation (read with :class:`equirotor.rundir.RunDir`).

A run directory holds (:mod:`equirotor.rundir.files`):
    config.json          {"config": TrainConfig.to_dict(), "problem": ..., ...}
    eval.csv             the learning curve of definitions §8, columns :data:`equirotor.rundir.EVAL_CSV_COLUMNS`
                         (step = env steps, i.e. vehicle-steps; benchmark in [0, 1]; return_mean = the
                         sum of the normalised r_eval over the evaluation episode)
    actor_<agent>.pt     + actor_<agent>.json: the actors (loaded by :class:`PolicyController`; best/
                         holds the run's kept policy, which is what is flown)

Runs are grouped into *configurations* (framework, network family, CTDE/DTDE, algorithm); the runs
of one configuration with different seeds are the samples aggregated into mean +- std. Labels follow
the paper: "Mono-MLP", "Mod-MLP", "Mono-EMLP", "Mod-EMLP" (+ "-DTDE" for decentralised critics,
"-INV" for the invariant-feature family), with the algorithm in brackets: "Mod-EMLP (TD3)".
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from ..rundir import CONFIG_JSON, EVAL_CSV, EvalCurve, RunDir, load_eval_csv
from .policy import PolicyController

__all__ = [
    "RunInfo", "RunGroup", "EvalCurve", "load_run", "find_runs", "group_runs", "load_eval_csv", "is_run_dir",
    "framework_label", "framework_colour", "FRAMEWORK_ORDER", "FRAMEWORK_COLOURS", "ALGO_ORDER", "ALGO_LABELS",
    "RUN_CONFIG", "RUN_EVAL_CSV",
]

RUN_CONFIG = CONFIG_JSON
RUN_EVAL_CSV = EVAL_CSV

FRAMEWORK_ORDER = ("Mono-MLP", "Mod-MLP", "Mono-EMLP", "Mod-EMLP")
"""The paper's order of the four frameworks (tables and legends)."""

FRAMEWORK_COLOURS = {
    # the paper's colours; the families beyond the paper get colours of their own
    "Mono-MLP": "tab:green",
    "Mod-MLP": "tab:orange",
    "Mono-EMLP": "tab:blue",
    "Mod-EMLP": "tab:red",
    "Mono-INV": "tab:purple",
    "Mod-INV": "tab:brown",
}

ALGO_ORDER = ("td3", "sac", "ppo")
ALGO_LABELS = {"td3": "TD3", "sac": "SAC", "ppo": "PPO"}

_FAMILY_LABELS = {"mlp": "MLP", "emlp": "EMLP", "inv": "INV"}
_FRAMEWORK_LABELS = {"mono": "Mono", "mod": "Mod"}
# config fields that may differ between the seeds of one configuration without making them different
# configurations (compute placement only)
_SEED_FIELDS = frozenset({"seed", "device", "torch_threads"})


def framework_label(framework: str, net: str, ctde: bool = True) -> str:
    """The paper's name of a framework: ("mod", "emlp") -> "Mod-EMLP"; DTDE modular runs get "-DTDE"."""
    if framework not in _FRAMEWORK_LABELS:
        raise ValueError(f"framework must be one of {sorted(_FRAMEWORK_LABELS)}, got {framework!r}")
    if net not in _FAMILY_LABELS:
        raise ValueError(f"network family must be one of {sorted(_FAMILY_LABELS)}, got {net!r}")
    label = f"{_FRAMEWORK_LABELS[framework]}-{_FAMILY_LABELS[net]}"
    if framework == "mod" and not ctde:
        label += "-DTDE"
    return label


def framework_colour(label: str) -> str:
    """Matplotlib colour of a framework label (DTDE variants share their CTDE colour); grey if unknown."""
    return FRAMEWORK_COLOURS.get(label.removesuffix("-DTDE"), "tab:gray")


def _order_key(framework_lbl: str, algo: str) -> tuple:
    base = framework_lbl.removesuffix("-DTDE")
    fw = FRAMEWORK_ORDER.index(base) if base in FRAMEWORK_ORDER else len(FRAMEWORK_ORDER)
    al = ALGO_ORDER.index(algo) if algo in ALGO_ORDER else len(ALGO_ORDER)
    return (al, fw, framework_lbl.endswith("-DTDE"), framework_lbl, algo)


# -- runs -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunInfo:
    """What evaluation needs to know about one training run directory.

    Attributes:
        path: the run directory.
        framework: "mono" | "mod"; net: "mlp" | "emlp" | "inv"; algo: "td3" | "sac" | "ppo";
        seed: training seed; ctde: centralised critics (modular runs); trajectory: training task.
        config: the run's TrainConfig as a dict (config.json["config"]).
    """

    path: Path
    framework: str
    net: str
    algo: str
    seed: int
    ctde: bool
    trajectory: str
    config: dict = field(repr=False, compare=False, hash=False)
    run: RunDir | None = field(default=None, repr=False, compare=False, hash=False)

    @property
    def rundir(self) -> RunDir:
        """The run directory, read (:class:`equirotor.rundir.RunDir`)."""
        return self.run if self.run is not None else RunDir.open(self.path)

    @property
    def framework_label(self) -> str:
        return framework_label(self.framework, self.net, self.ctde)

    @property
    def algo_label(self) -> str:
        return ALGO_LABELS.get(self.algo, self.algo.upper())

    @property
    def label(self) -> str:
        """"Mod-EMLP (TD3)"."""
        return f"{self.framework_label} ({self.algo_label})"

    @property
    def group_key(self) -> tuple:
        return (self.framework, self.net, bool(self.ctde) if self.framework == "mod" else True, self.algo)

    @property
    def has_curve(self) -> bool:
        return (self.path / RUN_EVAL_CSV).is_file()

    @property
    def has_actors(self) -> bool:
        return bool(self.rundir.actor_sides())

    def curve(self) -> EvalCurve:
        return self.rundir.curve()

    def dt(self) -> float:
        """Control step the actors were trained with [s] (their sidecars' ``dt``; 0.005 if absent)."""
        return self.rundir.dt()

    def controller(self, feedforward: bool = False):
        """The run's trained policy as a controller (:class:`PolicyController`), labelled :attr:`label`
        (with the reference feed-forward of definitions §9 if ``feedforward``)."""
        if not self.has_actors:
            raise ValueError(f"run {str(self.path)!r} has no actor_<agent>.json / .pt files (training not started?)")
        try:
            return PolicyController.from_run(self.path, name=self.label, feedforward=feedforward)
        except (FileNotFoundError, KeyError) as e:
            raise ValueError(f"cannot load the actors of run {str(self.path)!r}: {e}") from None
        except RuntimeError as e:  # torch: the saved weights do not fit the network the sidecar describes
            first = str(e).strip().splitlines()[0]
            raise ValueError(f"the actor weights of run {str(self.path)!r} do not match the network their "
                             f"actor_<agent>.json describes (trained with another equirotor version?): {first}") from None


def is_run_dir(path) -> bool:
    """True if ``path`` is a directory holding a trainer's config.json."""
    path = Path(path)
    return (path / RUN_CONFIG).is_file()


def load_run(path) -> RunInfo:
    """Read a run directory's config.json (ValueError naming the path and what is wrong)."""
    path = Path(path)
    if not path.is_dir():
        raise ValueError(f"run directory {str(path)!r} does not exist")
    cfg_path = path / RUN_CONFIG
    if not cfg_path.is_file():
        raise ValueError(f"{str(path)!r} is not a training run directory (no {RUN_CONFIG})")
    run = RunDir.open(path)
    cfg = run.meta.get("config")
    if not isinstance(cfg, dict):
        raise ValueError(f"{str(cfg_path)!r} has no 'config' object (not written by equirotor's trainer?)")
    missing = [k for k in ("framework", "net", "algo", "seed") if k not in cfg]
    if missing:
        raise ValueError(f"{str(cfg_path)!r}: config lacks {missing}")
    info = RunInfo(path=path, framework=str(cfg["framework"]), net=str(cfg["net"]), algo=str(cfg["algo"]),
                   seed=int(cfg["seed"]), ctde=bool(cfg.get("ctde", True)),
                   trajectory=str(cfg.get("trajectory", "stabilise")), config=cfg, run=run)
    _ = info.framework_label  # validates framework and net with a clear message
    return info


def find_runs(paths) -> list[RunInfo]:
    """Run directories named by ``paths``: each is a run directory, or a folder searched recursively
    for run directories (e.g. the root ``train_seeds`` writes), or a :class:`RunInfo` (kept as is).
    Duplicates are dropped; order kept."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    found, seen = [], set()
    for p in paths:
        if isinstance(p, RunInfo):
            key = p.path.resolve()
            if key not in seen:
                seen.add(key)
                found.append(p)
            continue
        p = Path(p)
        if not p.exists():
            raise ValueError(f"run directory {str(p)!r} does not exist")
        if is_run_dir(p):
            dirs = [p]
        elif p.is_dir():
            dirs = sorted(c.parent for c in p.rglob(RUN_CONFIG))
            if not dirs:
                raise ValueError(f"{str(p)!r} is neither a training run directory nor a folder holding any "
                                 f"(no {RUN_CONFIG} below it)")
        else:
            raise ValueError(f"{str(p)!r} is a file, not a training run directory")
        for d in dirs:
            key = d.resolve()
            if key not in seen:
                seen.add(key)
                found.append(load_run(d))
    return found


@dataclass
class RunGroup:
    """The runs of one configuration (framework, family, CTDE, algorithm), one per seed.

    Attributes:
        key: (framework, net, ctde, algo); label: "Mod-EMLP (TD3)"; runs: in seed order.
        notes: what an honest table should say about the group: config fields that differ between
            its runs besides the seed, duplicated seeds.
    """

    key: tuple
    label: str
    framework_label: str
    algo: str
    runs: list
    notes: list = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.runs)

    @property
    def seeds(self) -> list:
        return [r.seed for r in self.runs]

    @property
    def colour(self) -> str:
        return framework_colour(self.framework_label)

    @property
    def row_label(self) -> str:
        """Table label: "Mod-EMLP (TD3), n=3" for several seeds, "Mod-EMLP (TD3)" for one."""
        return f"{self.label}, n={self.n}" if self.n > 1 else self.label


def _config_value(run: RunInfo, name: str):
    """A config field as compared between seeds; ``env`` with every field (older runs hold overrides)."""
    if name == "env":
        try:
            return run.rundir.env_config.to_dict()
        except ValueError:
            pass
    return run.config.get(name)


def group_runs(runs) -> list[RunGroup]:
    """Group runs by configuration, ordered by algorithm (TD3, SAC, PPO) then the paper's framework
    order (Mono-MLP, Mod-MLP, Mono-EMLP, Mod-EMLP, then others)."""
    buckets: dict = {}
    for r in runs:
        if not isinstance(r, RunInfo):
            raise ValueError(f"group_runs needs RunInfo objects (see load_run), got {type(r).__name__}")
        buckets.setdefault(r.group_key, []).append(r)
    groups = []
    for key, members in buckets.items():
        members = sorted(members, key=lambda r: (r.seed, str(r.path)))
        notes = []
        seeds = [r.seed for r in members]
        dup = sorted({s for s in seeds if seeds.count(s) > 1})
        if dup:
            notes.append(f"seeds {dup} appear more than once (not independent samples)")
        fields_ = sorted(set().union(*(r.config.keys() for r in members)) - _SEED_FIELDS)
        differ = [f for f in fields_ if len({json.dumps(_config_value(r, f), sort_keys=True) for r in members}) > 1]
        if differ:
            notes.append(f"runs differ in config fields {differ}")
        first = members[0]
        groups.append(RunGroup(key=key, label=first.label, framework_label=first.framework_label, algo=first.algo,
                               runs=members, notes=notes))
    groups.sort(key=lambda g: _order_key(g.framework_label, g.algo))
    return groups
