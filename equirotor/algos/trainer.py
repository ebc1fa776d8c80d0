"""Training loop: collection from the batched env, evaluation curve, checkpoints, resume, many seeds.

    run_dir = train(make_config("mod-emlp", algo="td3", seed=0, total_steps=300_000))
    run_dir = resume("runs/mod-emlp-td3-s0-...", total_steps=600_000)
    run_dirs = train_seeds(config, seeds=range(10))

Run directory (``--out``, default ``runs/<framework>-<net>-<algo>-s<seed>-<YYYYmmdd-HHMMSS>``), written
with :mod:`equirotor.rundir` (its layout, writers and the one reader):
    config.json          the full TrainConfig (its env: every EnvConfig field), the ProblemSpec, package versions
    eval.csv             evaluation curve of definitions §8 (columns rundir.EVAL_CSV_COLUMNS, scored by
                         :mod:`equirotor.algos.benchmark`), one row per evaluation, appended and flushed
                         row by row; deterministic (no wall times)
    timing.csv           step, wall_s, steps_per_s, benchmark (wall-clock figures, not reproducible)
    tb/                  TensorBoard events (eval/*, train/*, loss/*)
    checkpoint.pt        everything needed to resume, torch.load(weights_only=True)-loadable
    actor_<agent>.pt     actor state_dict of each agent (latest), + actor_<agent>.json: how to rebuild
                         it (nets build_spec), obs / act layouts, ActionScale, ObsScale, env step
    best/                the run's result: the same actor files of the best evaluation so far (highest
                         benchmark, rewritten at every improvement, so an interrupted run keeps it);
                         every reader of RUN_DIR (fly --policy, evaluate, stress, export) uses it
    last/                the latest actors again (``fly --policy RUN_DIR/last`` flies the final policy)

Env steps are vehicle-steps: one ``env.step`` of N vehicles is N env steps. Per vector step:
``act(explore=True)`` -> ``env.step`` -> ``record`` (next_obs = info["final_obs"]) -> ``update``.

Resume, bit-exact on CPU (the design choice): training is cut into *segments* of
``checkpoint_every`` env steps (default N x the env's 4000-step time limit). At the start of
segment k the training env is reset with a seed derived from (seed, k) only; on the last step of a
segment every vehicle's transition is marked truncated (a time-limit cut: targets still bootstrap)
and a checkpoint is written. So the env's state at a checkpoint is a function of (seed, k), and
nothing of the simulator needs saving; the checkpoint holds the algorithm (networks, targets,
optimisers, replay buffer, update credit, counters, its torch and numpy generators), the trainer's
counters and the global torch RNG. A run that is interrupted (or ends between two boundaries)
resumes from its last boundary checkpoint: eval.csv rows after it are dropped and recomputed (the
same values), TensorBoard purges the steps after it. Schedules depend on env steps and the config's
``schedule_steps`` only, never on ``total_steps``, so ``resume(run, total_steps=T)`` equals a run
launched with T. A checkpoint that is truncated, not a torch file or lacks what a resume needs raises
:class:`CheckpointError` (a ValueError: ``equirotor train --resume`` exits with 2) naming the file and
which of best/, last/ and eval.csv are intact.
"""
from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..envs.vec_env import QuadVecEnv
from ..nets import cached_weights
from ..rundir import (
    CHECKPOINT, CONFIG_JSON, EVAL_CSV, EVAL_CSV_COLUMNS, KEPT_DIR, LAST_DIR, TB_DIR, TIMING_CSV, TIMING_CSV_COLUMNS,
    CsvLog, actor_sidecar, atomic_torch_save, finished_steps, write_actors, write_json,
)
from .base import ProblemSpec, build_algorithm
from .benchmark import evaluate_benchmark, make_eval_env
from .config import ConfigError, TrainConfig, config_from_dict

__all__ = ["Trainer", "TrainResult", "train", "resume", "train_seeds", "parse_seeds", "segment_seed",
           "load_checkpoint", "CheckpointError", "default_run_dir", "finished_steps", "CHECKPOINT", "EVAL_CSV", "BEST_DIR"]

# the run directory's names (equirotor.rundir), kept here for older imports
BEST_DIR = KEPT_DIR
CHECKPOINT_VERSION = 1


def segment_seed(seed: int, segment: int) -> int:
    """Reset seed of the training env at the start of segment ``segment``: a function of both only."""
    return int(np.random.SeedSequence([int(seed), int(segment), 0x5E6]).generate_state(1, np.uint32)[0])


def default_run_dir(config: TrainConfig, root: str | os.PathLike = "runs") -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return Path(root) / f"{config.run_name}-{stamp}"


class CheckpointError(ValueError):
    """A run's checkpoint.pt cannot be resumed from (truncated, not a torch file, or without what a
    resume needs); the message names the file and says which of the run's other files are intact."""


#: what a checkpoint holds (:meth:`Trainer._checkpoint`); a file without one of them cannot be resumed from
CHECKPOINT_KEYS = ("version", "config", "env_steps", "next_eval", "wall_s", "last_benchmark", "best_benchmark",
                   "eval_rows", "timing_rows", "best", "torch_global_rng", "algo")


def _intact(run_dir: Path) -> str:
    """Which of the run's result files are there (best/, last/, eval.csv), for a damaged checkpoint's message."""
    parts = []
    for name, what in ((KEPT_DIR, "the best policy so far"), (LAST_DIR, "the latest policy")):
        d = run_dir / name
        files = sorted(f.name for f in d.glob("actor_*.pt")) if d.is_dir() else []
        parts.append(f"{name}/ ({what}) {'present: ' + ', '.join(files) if files else 'missing'}")
    csv_path = run_dir / EVAL_CSV
    if csv_path.is_file():
        with csv_path.open() as fh:
            rows = max(sum(1 for line in fh if line.strip()) - 1, 0)
        parts.append(f"{EVAL_CSV} (the learning curve) present, {rows} row(s)")
    else:
        parts.append(f"{EVAL_CSV} (the learning curve) missing")
    return "; ".join(parts)


def _checkpoint_error(run_dir, reason: str) -> CheckpointError:
    """The :class:`CheckpointError` of ``run_dir``'s damaged checkpoint: ``reason``, what is intact, what to do."""
    run_dir = Path(run_dir)
    kept = next((run_dir / d for d in (KEPT_DIR, LAST_DIR) if any((run_dir / d).glob("actor_*.pt"))), None)
    keep = (f"the policies there can still be flown or evaluated (e.g. equirotor fly --policy {kept})" if kept
            else "no policy folder is intact")
    return CheckpointError(
        f"{run_dir / CHECKPOINT} is damaged and cannot be resumed from ({reason}). Intact in {run_dir}: "
        f"{_intact(run_dir)}. A run cannot continue from a corrupt checkpoint, with or without --steps; {keep}, "
        "and further training needs a fresh run in another directory (equirotor train --out NEW_RUN_DIR ...)")


def load_checkpoint(run_dir) -> dict:
    """The checkpoint of ``run_dir`` (``torch.load(weights_only=True)``). Raises FileNotFoundError
    without one, and :class:`CheckpointError` (a ValueError) for one that is truncated, not a torch file,
    or lacks what a resume needs (:data:`CHECKPOINT_KEYS`)."""
    path = Path(run_dir) / CHECKPOINT
    if not path.exists():
        raise FileNotFoundError(f"no {CHECKPOINT} in {run_dir}; is it a training run directory?")
    try:
        ck = torch.load(path, weights_only=True, map_location="cpu")
    except Exception as e:  # noqa: BLE001 -- truncated zip, garbage bytes, foreign pickles: all unreadable
        first = " ".join(str(e).split()).split(". ")[0][:160]  # torch's first sentence; its advice does not apply
        raise _checkpoint_error(run_dir, f"torch.load fails, the file is truncated or not a torch file: "
                               f"{type(e).__name__}: {first}") from None
    if not isinstance(ck, dict):
        raise _checkpoint_error(run_dir, f"it holds a {type(ck).__name__}, not a checkpoint dict")
    missing = [k for k in CHECKPOINT_KEYS if k not in ck]
    if missing:
        raise _checkpoint_error(run_dir, f"it lacks {missing}")
    if not isinstance(ck["config"], dict) or not isinstance(ck["algo"], dict):
        raise _checkpoint_error(run_dir, "its config or algo entry is not a dict")
    return ck


@dataclass
class TrainResult:
    run_dir: Path
    env_steps: int
    last_benchmark: float
    best_benchmark: float
    wall_s: float


class Trainer:
    """One training run (see the module docstring). ``Trainer(config, run_dir).run()``."""

    def __init__(self, config: TrainConfig, run_dir, progress: bool = True, resume: bool = False):
        self.config = config.validate()
        self.run_dir = Path(run_dir)
        self.progress = progress
        torch.set_num_threads(config.torch_threads)
        self.env_config = config.env
        self.env = QuadVecEnv(config.framework, config.num_envs, trajectory=config.trajectory, mode="train",
                              config=self.env_config, seed=segment_seed(config.seed, 0))
        self.eval_env = make_eval_env(config.framework, config.eval_episodes, config.trajectory, self.env_config,
                                      seed=config.eval_seed)
        self.problem = ProblemSpec.from_env(self.env)
        self.segment_steps = config.checkpoint_every or config.num_envs * self.env_config.max_steps_train
        if self.segment_steps % config.num_envs:
            raise ConfigError(f"checkpoint_every must be a multiple of num_envs = {config.num_envs}, got {self.segment_steps}")
        torch.manual_seed(config.seed)
        self.algo = build_algorithm(config.algo, self.problem, config, config.seed, device=config.device)
        self.env_steps = 0
        self.next_eval = 0
        self.wall_offset = 0.0
        self.last_benchmark = float("nan")
        self.best_benchmark = float("nan")
        self._resumed = resume
        self._keep_rows = (0, 0)
        self._best = None  # {"actors", "env_steps", "benchmark"} of the best evaluation
        if resume:
            self._load(load_checkpoint(self.run_dir))

    # ---- files ---------------------------------------------------------------------------------
    def _write_config(self) -> None:
        self.run_dir.mkdir(parents=True, exist_ok=True)
        meta = {
            "config": self.config.to_dict(), "problem": self.problem.to_json(), "segment_steps": self.segment_steps,
            "versions": {"python": sys.version.split()[0], "torch": torch.__version__, "numpy": np.__version__},
        }
        write_json(meta, self.run_dir / CONFIG_JSON)

    def _checkpoint(self) -> None:
        state = {
            "version": CHECKPOINT_VERSION,
            "config": self.config.to_dict(),
            "env_steps": int(self.env_steps),
            "next_eval": int(self.next_eval),
            "wall_s": float(self.wall_offset + time.perf_counter() - self._t0),
            "last_benchmark": float(self.last_benchmark),
            "best_benchmark": float(self.best_benchmark),
            "eval_rows": int(self._evals.count), "timing_rows": int(self._timing.count),
            "best": self._best,
            "torch_global_rng": torch.get_rng_state(),
            "algo": self.algo.state_dict(),
        }
        atomic_torch_save(state, self.run_dir / CHECKPOINT)
        self._write_actors()

    def _write_actors(self, folder: Path | None = None, best: dict | None = None) -> None:
        """actor_<agent>.pt + .json into ``folder`` (default: the run directory): the current actors, or
        the ``best`` record {"actors": states, "env_steps", "benchmark"}."""
        if folder is None and best is None:
            # the latest actors: at the top level (older readers) and in last/, so that the run's
            # result (best/, which readers of the run directory use) and its end are both flyable
            self._write_actors(self.run_dir / LAST_DIR)
        folder = self.run_dir if folder is None else folder
        specs = self.algo.actor_spec()
        if best is None:
            states, steps, bench = self.algo.actor_state(), self.env_steps, self.last_benchmark
        else:
            states, steps, bench = best["actors"], best["env_steps"], best["benchmark"]
        sides = {a: actor_sidecar(a, specs[a], self.env_config, self.env.action_scale, self.problem.hover_action[a],
                                  steps, bench, self.config.trajectory) for a in self.problem.agents}
        write_actors(folder, {a: states[a] for a in self.problem.agents}, sides)

    def _load(self, ck: dict) -> None:
        if ck.get("version") != CHECKPOINT_VERSION:
            raise ValueError(f"checkpoint version {ck.get('version')} is not supported (expected {CHECKPOINT_VERSION})")
        try:
            self.algo.load_state_dict(ck["algo"])
            self.env_steps = int(ck["env_steps"])
            self.next_eval = int(ck["next_eval"])
            self.wall_offset = float(ck["wall_s"])
            self.last_benchmark = float(ck["last_benchmark"])
            self.best_benchmark = float(ck["best_benchmark"])
            self._keep_rows = (int(ck["eval_rows"]), int(ck["timing_rows"]))
            self._best = ck["best"]
            torch.set_rng_state(ck["torch_global_rng"])
        except (KeyError, IndexError, TypeError, ValueError, RuntimeError, AttributeError) as e:
            # entries of the wrong type or shape for this run's algorithm and networks
            reason = " ".join(str(e).split())[:200]
            raise _checkpoint_error(self.run_dir, f"its contents do not fit the run's config: {type(e).__name__}: "
                                   f"{reason}") from None
        if self.env_steps % self.segment_steps:
            raise ValueError(f"checkpoint at env step {self.env_steps} is not on a segment boundary "
                             f"(segment = {self.segment_steps} env steps)")

    # ---- evaluation ----------------------------------------------------------------------------
    def evaluate(self):
        # the actors are fixed during an evaluation: EMLP actors build their fused weights once
        with cached_weights(*self.algo.actors().values()):
            return evaluate_benchmark(lambda o: self.algo.act(o, explore=False), self.eval_env,
                                      steps=self.config.eval_steps, seed=self.config.eval_seed)

    # ---- main loop -----------------------------------------------------------------------------
    def run(self, stop_at: int | None = None, target_benchmark: float | None = None) -> TrainResult:
        """Train to ``config.total_steps`` env steps. ``stop_at``: stop early after that many env steps
        without a final checkpoint (what an interruption looks like; used by the resume tests).
        ``target_benchmark``: stop after the first evaluation reaching it (time-to-policy benchmark)."""
        from torch.utils.tensorboard import SummaryWriter
        from tqdm.auto import tqdm

        cfg, env, algo, N = self.config, self.env, self.algo, self.config.num_envs
        self._write_config()
        self._t0 = time.perf_counter()
        self._evals = evals = CsvLog(self.run_dir / EVAL_CSV, EVAL_CSV_COLUMNS, self._keep_rows[0])
        self._timing = timing = CsvLog(self.run_dir / TIMING_CSV, TIMING_CSV_COLUMNS, self._keep_rows[1])
        writer = SummaryWriter(str(self.run_dir / TB_DIR), purge_step=self.env_steps if self._resumed else None)
        bar = tqdm(total=cfg.total_steps, initial=self.env_steps, unit="step", unit_scale=True, dynamic_ncols=True,
                   disable=not self.progress, mininterval=0.5, desc=cfg.run_name)
        ep_ret = {a: np.zeros(N) for a in self.problem.agents}
        ep_len = np.zeros(N, dtype=np.int64)
        done_ret = {a: [] for a in self.problem.agents}
        done_len: list = []
        logs: dict = {}
        next_log = (self.env_steps // cfg.log_every + 1) * cfg.log_every
        t_rate, s_rate = time.perf_counter(), self.env_steps
        if self.env_steps == 0:
            self._checkpoint()  # a run interrupted before its first boundary resumes from here
        obs = None

        def maybe_eval(force: bool = False) -> None:
            if not (force or self.env_steps >= self.next_eval):
                return
            res = self.evaluate()
            self.last_benchmark = res.benchmark
            if not self.best_benchmark >= res.benchmark:  # also replaces the initial nan
                self.best_benchmark = res.benchmark
                # the best policy of the curve so far (kept in the checkpoint too, see _load)
                self._best = {"actors": self.algo.actor_state(), "env_steps": int(self.env_steps),
                              "benchmark": float(res.benchmark)}
                self._write_actors(self.run_dir / BEST_DIR, self._best)
            evals.write(res.csv_row(self.env_steps))
            wall = self.wall_offset + time.perf_counter() - self._t0
            timing.write({"step": self.env_steps, "wall_s": f"{wall:.3f}",
                          "steps_per_s": f"{self.env_steps / max(wall, 1e-9):.1f}",
                          "benchmark": f"{res.benchmark:.6f}"})
            writer.add_scalar("eval/benchmark", res.benchmark, self.env_steps)
            writer.add_scalar("eval/crash_rate", res.crash_rate, self.env_steps)
            writer.add_scalar("eval/return_mean", float(np.mean(res.returns)), self.env_steps)
            bar.set_postfix(bench=f"{res.benchmark:.3f}", refresh=False)
            while self.next_eval <= self.env_steps:
                self.next_eval += cfg.eval_every

        if self._best is not None:  # resumed: best/ as of the checkpoint (a later, dropped eval may have moved it)
            self._write_actors(self.run_dir / BEST_DIR, self._best)
        try:
            if self.env_steps == 0:
                maybe_eval()      # the untrained policy: the curve's first point
                self._checkpoint()  # a run interrupted before its first boundary resumes from here
            while self.env_steps < cfg.total_steps:
                if self.env_steps % self.segment_steps == 0:
                    obs, _ = env.reset(seed=segment_seed(cfg.seed, self.env_steps // self.segment_steps))
                    ep_ret = {a: np.zeros(N) for a in self.problem.agents}
                    ep_len[:] = 0
                actions = algo.act(obs, explore=True)
                next_obs, rewards, terminated, truncated, info = env.step(actions)
                seg_end = (self.env_steps + N) % self.segment_steps == 0
                if seg_end:
                    truncated = np.ones(N, dtype=bool)
                algo.record(obs, actions, rewards, info["final_obs"], terminated, truncated)
                self.env_steps += N
                step_logs = algo.update(self.env_steps)
                if step_logs:
                    logs = step_logs
                obs = next_obs
                # episode statistics (TensorBoard only)
                ep_len += 1
                for a in self.problem.agents:
                    ep_ret[a] += rewards[a]
                ended = terminated | truncated
                if ended.any():
                    for a in self.problem.agents:
                        done_ret[a].extend(ep_ret[a][ended].tolist())
                        ep_ret[a][ended] = 0.0
                    done_len.extend(ep_len[ended].tolist())
                    ep_len[ended] = 0
                bar.update(N)
                if self.env_steps >= next_log:
                    now = time.perf_counter()
                    writer.add_scalar("train/steps_per_s", (self.env_steps - s_rate) / max(now - t_rate, 1e-9),
                                      self.env_steps)
                    t_rate, s_rate = now, self.env_steps
                    for k, v in logs.items():
                        writer.add_scalar(f"train/{k}", v, self.env_steps)
                    if done_len:
                        for a in self.problem.agents:
                            writer.add_scalar(f"train/episode_reward/{a}", float(np.mean(done_ret[a])), self.env_steps)
                            done_ret[a] = []
                        writer.add_scalar("train/episode_length", float(np.mean(done_len)), self.env_steps)
                        done_len = []
                    next_log += cfg.log_every
                # scheduled evaluation before the checkpoint: a checkpoint at step s holds every row <= s
                maybe_eval()
                if seg_end:
                    self._checkpoint()
                if stop_at is not None and self.env_steps >= stop_at:
                    break
                if target_benchmark is not None and evals.last_step == self.env_steps \
                        and self.last_benchmark >= target_benchmark:
                    break
            if self.env_steps >= cfg.total_steps and evals.last_step != self.env_steps:
                # the curve ends with the final policy; written after the last checkpoint, so a
                # resumed longer run (which has no row here) drops it
                maybe_eval(force=True)
            self._write_actors()
        finally:
            bar.close()
            writer.close()
            evals.close()
            timing.close()
        return TrainResult(self.run_dir, self.env_steps, self.last_benchmark, self.best_benchmark,
                           self.wall_offset + time.perf_counter() - self._t0)


def train(config: TrainConfig, out=None, progress: bool = True, stop_at: int | None = None) -> TrainResult:
    """Start a new run in ``out`` (default :func:`default_run_dir`); refuses a directory that
    already holds a checkpoint (use :func:`resume`)."""
    run_dir = Path(out) if out is not None else default_run_dir(config)
    if (run_dir / CHECKPOINT).exists():
        raise FileExistsError(f"{run_dir} already holds a training run; use --resume {run_dir} to continue it")
    return Trainer(config, run_dir, progress=progress).run(stop_at=stop_at)


def resume(run_dir, total_steps: int | None = None, progress: bool = True, stop_at: int | None = None) -> TrainResult:
    """Continue the run in ``run_dir`` from its last checkpoint to ``total_steps`` (default: the
    run's own total)."""
    ck = load_checkpoint(run_dir)
    d = dict(ck["config"])
    if total_steps is not None:
        d["total_steps"] = int(total_steps)
    config = config_from_dict(d)
    return Trainer(config, run_dir, progress=progress, resume=True).run(stop_at=stop_at)


def parse_seeds(text: str) -> list:
    """"0-9" -> [0..9]; "0,3,5" -> [0, 3, 5]; "2" -> [2]; mixtures "0-2,7"."""
    seeds = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                seeds += list(range(lo, hi + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise ValueError(f"--seeds must look like 0-9, 0,3,5 or 4 (non-negative ints), got {text!r}") from None
    if not seeds or min(seeds) < 0 or len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds must name distinct non-negative seeds, got {text!r}")
    return seeds


def _train_child(args) -> tuple:
    config_dict, out = args
    torch.set_num_threads(1)
    res = train(config_from_dict(config_dict), out=out, progress=False)
    return str(res.run_dir), res.env_steps, res.last_benchmark, res.wall_s


def train_seeds(config: TrainConfig, seeds, out_root=None, processes: int | None = None) -> list:
    """Train one run per seed, ``processes`` at a time (default: one per CPU core), each in its own
    spawned process and run directory ``<out_root>/<run name>`` (default out_root runs/<name>-<time>/).
    Returns [(run_dir, env_steps, last_benchmark, wall_s)] in seed order."""
    import multiprocessing as mp

    seeds = list(seeds)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    root = Path(out_root) if out_root is not None else Path("runs") / f"{config.replace(seed=0).run_name[:-3]}-seeds-{stamp}"
    jobs = []
    for s in seeds:
        c = config.replace(seed=int(s))
        jobs.append((c.to_dict(), str(root / c.run_name)))
    procs = processes or min(len(jobs), os.cpu_count() or 1)
    if procs <= 1:
        return [_train_child(j) for j in jobs]
    with mp.get_context("spawn").Pool(procs) as pool:
        return pool.map(_train_child, jobs, chunksize=1)
