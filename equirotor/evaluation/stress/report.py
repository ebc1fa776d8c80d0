"""The stress suite's outputs: :class:`ConditionResult` (success rate and pooled RMSEs of one
controller under one condition), and :class:`StressReport` with the rotation summary, the plain-text
tables (``equirotor stress``) and the JSON form (``equirotor stress --json``)."""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from ..metrics import crashed_text
from .conditions import StressConfig
from .simulate import EpisodeStats


@dataclass(frozen=True)
class ConditionResult:
    """Metrics of one controller under one condition.

    Attributes:
        controller, condition: names.
        episodes: number of episodes.
        success_rate: fraction of episodes without a crash, in [0, 1].
        ex_rmse: pooled RMSE of |e_x| [m] over every step of the episodes that did not crash (NaN if
            all crashed).
        eb1_rmse: the same for e_b1 [rad].
        mean_steps: mean number of steps flown before the end or a crash.
        crashed: number of episodes that crashed (the crash rule of :mod:`equirotor.evaluation.crash`).
    """

    controller: str
    condition: str
    episodes: int
    success_rate: float
    ex_rmse: float
    eb1_rmse: float
    mean_steps: float
    crashed: int = 0

    @classmethod
    def from_stats(cls, controller: str, condition: str, s: EpisodeStats) -> "ConditionResult":
        flew = ~s.crashed  # a crashed episode's steps before its crash would flatter it
        total = int(s.counted[flew].sum())
        ex = float(np.sqrt(s.sq_ex[flew].sum() / total)) if total else float("nan")
        eb = float(np.sqrt(s.sq_eb1[flew].sum() / total)) if total else float("nan")
        return cls(controller, condition, s.n, float(1.0 - s.crashed.mean()), ex, eb, float(s.counted.mean()),
                   int(s.crashed.sum()))

    def crashed_text(self) -> str:
        """"k of n" episodes crashed."""
        return crashed_text(self.crashed, self.episodes)

    def as_dict(self) -> dict:
        """JSON-ready, report units: cm and deg; RMSEs None when every episode crashed."""
        def num(v):
            return float(v) if math.isfinite(v) else None

        return {"controller": self.controller, "condition": self.condition, "episodes": self.episodes,
                "success_rate": self.success_rate, "ex_rmse_cm": num(100.0 * self.ex_rmse),
                "eb1_rmse_deg": num(float(np.rad2deg(self.eb1_rmse))), "mean_steps": self.mean_steps,
                "n_crashed": self.crashed, "crashed": self.crashed_text()}


@dataclass
class StressReport:
    """All results of a stress evaluation.

    Attributes:
        config: the :class:`StressConfig`.
        conditions: the conditions, in table order.
        controllers: controller names, in table order (the baseline first when present).
        results: {(controller, condition): ConditionResult}.
        notes: {controller: one line} on how a row was flown where it differs from a policy of a run
            directory (foreign controllers: :func:`~.runs.stress_runs`); printed under the table.
    """

    config: StressConfig
    conditions: tuple
    controllers: tuple
    results: dict
    notes: dict = field(default_factory=dict)

    def result(self, controller: str, condition: str) -> ConditionResult:
        try:
            return self.results[(controller, condition)]
        except KeyError:
            raise ValueError(f"no result for controller {controller!r} under condition {condition!r}") from None

    def rotation_summary(self) -> list:
        """Per controller, over the "rotation" conditions: RMSEs and success per angle and their
        spread (max - min); ``rel_spread`` = the larger of the two spreads, each relative to its mean
        RMSE (~1e-6 or below for an exactly equivariant controller). Empty without rotation conditions.
        Angles where every episode crashed have no RMSE (None) and are left out of the spreads (None
        when no angle has one)."""
        rots = [c for c in self.conditions if c.kind == "rotation"]
        if not rots:
            return []
        out = []
        for name in self.controllers:
            rs = [self.results[(name, c.name)] for c in rots]
            ex = np.array([r.ex_rmse for r in rs])
            eb = np.array([r.eb1_rmse for r in rs])
            fin = np.isfinite(ex) & np.isfinite(eb)
            if fin.any():
                exf, ebf = ex[fin], eb[fin]
                sex, seb = float(exf.max() - exf.min()), float(ebf.max() - ebf.min())
                rel = max(sex / max(float(exf.mean()), 1e-300), seb / max(float(ebf.mean()), 1e-300))
            else:
                sex = seb = rel = math.nan
            out.append({
                "controller": name,
                "angles_deg": [c.rotation_deg for c in rots],
                "ex_rmse_cm": _or_none(100.0 * ex),
                "eb1_rmse_deg": _or_none(np.rad2deg(eb)),
                "success_rate": [r.success_rate for r in rs],
                "n_crashed": [r.crashed for r in rs],
                "spread_ex_cm": _or_none(100.0 * sex),
                "spread_eb1_deg": _or_none(float(np.rad2deg(seb))),
                "rel_spread": _or_none(float(rel)),
            })
        return out

    def to_dict(self) -> dict:
        return {
            "config": self.config.as_dict(),
            "conditions": [c.as_dict() for c in self.conditions],
            "controllers": list(self.controllers),
            "results": [self.results[(a, c.name)].as_dict() for c in self.conditions for a in self.controllers],
            "rotation": self.rotation_summary(),
            "notes": dict(self.notes),
        }

    def to_json(self, **kw) -> str:
        return json.dumps(self.to_dict(), **kw)

    def format_table(self, legend: bool = True) -> str:
        """Plain-text tables: per condition and controller (success %, e_x RMSE [cm], e_b1 RMSE [deg]),
        then the rotation comparison, then (``legend``) what each condition does."""
        cfg = self.config
        w = max([len("controller")] + [len(c) for c in self.controllers])
        wc = max([len("condition")] + [len(c.name) for c in self.conditions])
        params = "".join(f", {k} = {v:g}" for k, v in cfg.trajectory_params)
        lines = [f"stress: {cfg.trajectory}{params}, {cfg.episodes} episode(s) per condition, "
                 f"{cfg.episode_duration:g} s ({cfg.steps} steps of {cfg.dt:g} s), "
                 f"saturation {'on' if cfg.saturate else 'off'}, seed {cfg.seed}",
                 "crashed = left the bounds of docs/definitions.md §6 or tilted past 90 deg (docs/design.md); "
                 "success = no crash; RMSE pooled over all steps of the episodes that did not crash (– when all crashed)",
                 ""]
        wk = max([len("crashed")] + [len(r.crashed_text()) for r in self.results.values()])
        head = (f"{'condition':<{wc}}  {'controller':<{w}}  {'crashed':>{wk}}  {'success':>8}  {'e_x RMSE [cm]':>13}  "
                f"{'e_b1 RMSE [deg]':>15}")
        lines += [head, "-" * len(head)]
        kind = None
        for c in self.conditions:
            if kind is not None and c.kind != kind:
                lines.append("")
            kind = c.kind
            for i, a in enumerate(self.controllers):
                r = self.results[(a, c.name)]
                lines.append(f"{c.name if i == 0 else '':<{wc}}  {a:<{w}}  {r.crashed_text():>{wk}}  "
                             f"{100 * r.success_rate:>7.1f}%  {_num(100 * r.ex_rmse, 13, '.3f')}  "
                             f"{_num(np.rad2deg(r.eb1_rmse), 15, '.3f')}")
        rot = self.rotation_summary()
        if rot:
            angles = rot[0]["angles_deg"]
            lines += ["", "rotated episodes: the same initial states and commands rotated about e3; an exactly "
                      "equivariant controller has spread ~0 (round-off), an MLP need not"]
            cols = "".join(f"{f'{a:g} deg':>10}" for a in angles)
            head = (f"{'controller':<{w}}  e_x RMSE [cm] at{cols}  {'spread [cm]':>11}  {'e_b1 spread [deg]':>17}  "
                    f"{'rel. spread':>11}  {'min success':>11}")
            lines += [head, "-" * len(head)]
            for s in rot:
                nan = lambda v: math.nan if v is None else v  # noqa: E731
                vals = "".join(_num(nan(v), 10, ".3f") for v in s["ex_rmse_cm"])
                lines.append(f"{s['controller']:<{w}}  {'':<16}{vals}  {_num(nan(s['spread_ex_cm']), 11, '.2e')}  "
                             f"{_num(nan(s['spread_eb1_deg']), 17, '.2e')}  {_num(nan(s['rel_spread']), 11, '.1e')}  "
                             f"{100 * min(s['success_rate']):>10.1f}%")
        if self.notes:
            lines += ["", "notes:"]
            lines += [f"  {a}: {self.notes[a]}" for a in self.controllers if a in self.notes]
        if legend:
            lines += ["", "conditions:"]
            lines += [f"  {c.name:<{wc}}  {c.description}" for c in self.conditions]
        return "\n".join(lines)


def _or_none(v):
    """JSON-ready: NaN -> None, element-wise for arrays (as a list)."""
    if np.ndim(v):
        return [float(x) if math.isfinite(x) else None for x in np.asarray(v, dtype=float)]
    return float(v) if math.isfinite(v) else None


def _num(v, width: int, fmt: str) -> str:
    return f"{v:>{width}{fmt}}" if math.isfinite(v) else f"{'–':>{width}}"
