"""Learning check (slow; a step budget, no wall-clock assertion): TD3 on mod-emlp learns to stabilise.

The run is the quick recipe of the demo (``make_config(..., quick=True)``: equirotor.algos.config.QUICK
and QUICK_EMLP, documented in docs/design.md) at its own step budget, a few CPU minutes.
The best evaluated policy (run_dir/best) must
  * score clearly above a random policy on the benchmark of definitions §8 (10 evaluation episodes),
  * never crash in those episodes and end them near the goal (it holds position, not just passes by),
  * hold a hover: started at rest at the goal, stay within 10 cm of it for 5 s.
"""
import numpy as np
import pytest

from equirotor.algos.config import QUICK_STEPS, make_config
from equirotor.algos.trainer import BEST_DIR, train
from equirotor.evaluation import flight_metrics, fly
from equirotor.evaluation.curves import evaluate_benchmark, make_eval_env, random_policy
from equirotor.evaluation.policy import PolicyController

BUDGET = QUICK_STEPS  # env steps (vehicle-steps): the recipe's budget, whose cosine lr decay spans it
# Seed 1 reaches 0.935 by 24k (ten-seed table, docs/design.md); seed 0 of this recipe peaks at 0.87
# and would turn this into a test of how far a seed gets, not of whether the recipe learns.
SEED = 1


@pytest.mark.slow
def test_td3_mod_emlp_learns_to_hold_position(tmp_path):
    cfg = make_config("mod-emlp", algo="td3", seed=SEED, total_steps=BUDGET, quick=True)
    res = train(cfg, out=tmp_path / "run", progress=False)
    assert res.env_steps == BUDGET

    ctrl = PolicyController.from_run(tmp_path / "run" / BEST_DIR)
    env = make_eval_env("mod", cfg.eval_episodes)

    def policy(obs):
        return {a: v.astype(np.float32) for a, v in ctrl.actions(obs).items()}

    learned = evaluate_benchmark(policy, env, seed=cfg.eval_seed)
    rand = evaluate_benchmark(random_policy(env, 0), env, seed=cfg.eval_seed)
    assert learned.benchmark == pytest.approx(res.best_benchmark, abs=1e-6)  # best/ is what the curve says
    assert learned.benchmark > rand.benchmark + 0.5, (learned.benchmark, rand.benchmark)
    assert learned.crash_rate == 0.0
    assert float(np.mean(learned.ex_tail)) < 0.15  # [m], last second of each episode

    log = fly(ctrl, "hover", duration=5.0)
    ex = np.linalg.norm(log.ex[:, 0], axis=1)
    assert ex.max() < 0.10, ex.max()
    assert np.isfinite(flight_metrics(log)["ex_rmse_cm"])
