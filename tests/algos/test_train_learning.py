"""Learning check (slow; a step budget, no wall-clock assertion): TD3 on mod-emlp learns to stabilise.

The run is the demo's (equirotor.algos.config.DEMO: the quick recipe, ``make_config(..., quick=True)``
with QUICK and QUICK_EMLP as docs/design.md documents them, at the demo's seed and budget), about two
CPU minutes.
The best evaluated policy (run_dir/best) must
  * score clearly above a random policy on the benchmark of definitions §8 (10 evaluation episodes),
  * never crash in those episodes and end them near the goal (it holds position, not just passes by),
  * hold a hover on a vehicle 5 % heavier than the one it was trained for: started at rest at the goal,
    stay within 10 cm of it for 5 s. (At the nominal vehicle the recipe's anchored actor commands
    exactly hover there, so only an off-nominal vehicle tests the position loop.)
"""
import numpy as np
import pytest

from equirotor.algos.config import DEMO, make_config
from equirotor.algos.trainer import BEST_DIR, train
from equirotor.dynamics import QuadParams
from equirotor.evaluation import flight_metrics, fly
from equirotor.evaluation.curves import evaluate_benchmark, make_eval_env, random_policy
from equirotor.evaluation.policy import PolicyController

BUDGET = DEMO["total_steps"]  # env steps (vehicle-steps)
SEED = DEMO["seed"]


@pytest.mark.slow
def test_td3_mod_emlp_learns_to_hold_position(tmp_path):
    cfg = make_config("mod-emlp", algo="td3", seed=SEED, total_steps=BUDGET, quick=True)
    res = train(cfg, out=tmp_path / "run", progress=False)
    assert res.env_steps == BUDGET

    ctrl = PolicyController.from_run(tmp_path / "run" / BEST_DIR)
    env = make_eval_env("mod", cfg.eval_episodes, env_config=cfg.env)  # the run's own scales and bounds

    def policy(obs):
        return {a: v.astype(np.float32) for a, v in ctrl.actions(obs).items()}

    learned = evaluate_benchmark(policy, env, seed=cfg.eval_seed)
    rand = evaluate_benchmark(random_policy(env, 0), env, seed=cfg.eval_seed)
    assert learned.benchmark == pytest.approx(res.best_benchmark, abs=1e-6)  # best/ is what the curve says
    assert learned.benchmark > rand.benchmark + 0.5, (learned.benchmark, rand.benchmark)
    assert learned.crash_rate == 0.0
    assert float(np.mean(learned.ex_tail)) < 0.15  # [m], last second of each episode

    heavy = QuadParams().replace(m=1.05 * QuadParams().m)
    log = fly(ctrl, "hover", params=heavy, duration=5.0)
    ex = np.linalg.norm(log.ex[:, 0], axis=1)
    assert ex.max() < 0.10, ex.max()
    assert np.isfinite(flight_metrics(log)["ex_rmse_cm"])


# The quick recipes of SAC and PPO (issue 24, equirotor.algos.config.QUICK_ALGO), each at a small budget
# of its own: env steps where the screens' mod-emlp curves are past 0.9 (SAC: 0.95 by 12k; PPO takes
# off at ~150k). The same behaviour as above, without the heavy-vehicle hover (TD3's anchored actor).
QUICK_CHECKS = {"sac": {"seed": 0, "total_steps": 14_000}, "ppo": {"seed": 0, "total_steps": 180_000}}


@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted(QUICK_CHECKS))
def test_quick_recipe_learns_to_hold_position(algo, tmp_path):
    cfg = make_config("mod-emlp", algo=algo, quick=True, **QUICK_CHECKS[algo])
    res = train(cfg, out=tmp_path / "run", progress=False)
    assert res.env_steps >= QUICK_CHECKS[algo]["total_steps"]

    ctrl = PolicyController.from_run(tmp_path / "run" / BEST_DIR)
    env = make_eval_env("mod", cfg.eval_episodes, env_config=cfg.env)

    def policy(obs):
        return {a: v.astype(np.float32) for a, v in ctrl.actions(obs).items()}

    learned = evaluate_benchmark(policy, env, seed=cfg.eval_seed)
    rand = evaluate_benchmark(random_policy(env, 0), env, seed=cfg.eval_seed)
    assert learned.benchmark == pytest.approx(res.best_benchmark, abs=1e-6)
    assert learned.benchmark > rand.benchmark + 0.5, (learned.benchmark, rand.benchmark)
    assert learned.crash_rate == 0.0
    assert float(np.mean(learned.ex_tail)) < 0.15  # [m]
