"""Robustness suite (issue 5 item 4, beyond the paper): learned policies and the geometric baseline
under realism options, parameter errors, and rotated initial conditions and headings.

    report = stress_runs(["runs/mono-emlp-td3-s0", "runs/mono-mlp-td3-s0"], StressConfig(episodes=20))
    print(report.format_table())          # success rate and RMSE per condition per controller
    report.to_dict()                      # the same for machines (``equirotor stress --json``)
    stress_runs([], foreign=[ForeignController.from_files(["MODUL_agent0.pt", "MODUL_agent1.pt"], "gym-rotor")])
                                          # actors exported elsewhere (``equirotor stress --actors A B``)

Every controller flies the *same* episodes of every condition (common random numbers): one base
set of ``episodes`` initial states drawn from the evaluation distribution of definitions §6 (x ~ U(+-0.4 m)^3
about the trajectory's start point x_d(0), at rest, level, yaw ~ U(+-pi), desired heading
psi_d = yaw + U(+-25 deg)), transformed per condition. All episodes of a condition run as one batch of
vehicles, and conditions with the same realism options share one batch.

Simulation path (:func:`simulate`; identical for policies, foreign controllers
(:class:`~equirotor.evaluation.foreign.ForeignController`) and the baseline, so all see the same noisy,
delayed measurements and lagged motors: no condition acts inside a policy, so each applies to a foreign
controller as it does to a run's policy; only its training step goes unchecked, which the report's notes
say). The vehicles fly through the environments' plant
(:class:`~equirotor.dynamics.plant.Plant`: the true state and the realism models of
:mod:`equirotor.dynamics.realism`, in the same order), per step of dt:

    f, M   = controller(measured_state, ref_k, dt)           (policies and foreign actors build their own
                                                             observations and integrals from it)
    plant.step(f, M): action latency -> mixer -> clip to [T_min, T_max] (saturate) -> first-order
           motor lag -> wrench of T;  wind / gusts / impulses;  RK4 step of the true vehicle (with drag)
    errors of the true state against ref_{k+1}  -> RMSE sums, crash test (crashed vehicles held)
    measured_state = plant.measure(): noisy, delayed measurement of the true state

The controllers always assume the nominal vehicle (the geometric controller is built for the nominal
QuadParams; policies were trained around it); parameter-error conditions change only the simulated
plant.

Conditions (:data:`CONDITIONS`, in table order; magnitudes are moderate values for a 2 kg vehicle):

=================  ========================================================================================
nominal            the evaluation setting: nominal vehicle, ideal motors and sensors
motor_lag          first-order motors, time constant motor_tau = 0.03 s
action_latency     the commanded wrench is applied 4 steps (20 ms) late
obs_latency        the controller sees the measurement of 4 steps (20 ms) ago
sensor_noise       Gaussian noise: x 0.01 m, v 0.05 m/s, attitude 1 deg RMS angle, Omega 0.05 rad/s
wind_gusts         constant wind 2 m/s along e1 + Ornstein-Uhlenbeck gusts (std 1 m/s per component,
                   correlation time 1 s), acting through drag (linear 0.3 N s/m, quadratic 0.05 N s^2/m^2)
drag               aerodynamic drag only (linear 0.3 N s/m, quadratic 0.05 N s^2/m^2), still air
impulses           random pushes: Poisson rate 0.5 /s per vehicle, 0.1 s long, 5 N force in a random
                   inertial direction and 0.1 N m torque in a random body direction
mass_error         plant mass x0.8 or x1.2 (alternating episodes), motors unchanged (T_max nominal)
inertia_error      plant inertia J (all three moments) x0.8 or x1.2 (alternating episodes)
arm_error          plant arm length d x0.8 or x1.2 (alternating episodes)
ctf_error          plant torque coefficient c_tf x0.8 or x1.2 (alternating episodes)
param_error        m, J, d, c_tf each at x0.8 or x1.2, drawn independently per episode (the corners)
heading90          desired heading 90 deg from the initial heading (training: within 25 deg), random sign
heading150         desired heading 150 deg from the initial heading, random sign
rot0 ... rot180    the nominal episodes -- initial states and commands -- rotated about e3 by 0, 45, 90,
                   135, 180 deg (x, v and R of the start, and the whole reference, rotated)
=================  ========================================================================================

Metrics per (controller, condition), from the *true* state (definitions §8 units in the report: cm, deg):

* crashed: "k of n" episodes that crash under the crash rule of flight tests
  (:mod:`equirotor.evaluation.crash`: they leave the bounds of definitions §6 -- any component of e_x reaching
  1 m, of e_v 4 m/s, of e_Omega 2 pi rad/s -- or tilt past 90 deg); success rate = 1 - k / n;
* RMSE of |e_x| and of e_b1, pooled over every step of the episodes that did not crash (NaN when all
  crashed); a crashed vehicle is frozen from its crash on.

Rotations: rotating a whole episode about e3 maps solutions of the vehicle's equations of motion to
solutions, and the errors' norms and e_b1 are invariant, so an exactly SO(2)-equivariant controller
(the geometric controller; "emlp" and "inv" policies) flies identical |e_x| and e_b1 at every angle,
up to round-off, and a plain MLP need not. :meth:`StressReport.rotation_summary` puts the spread
(max - min over the angles) of the RMSEs side by side. Caveat: the bound box of definitions §6 is per component
in the inertial frame and so not itself rotation invariant near its corners; episodes that come close
to the bounds in e_x or e_v can end at different steps at different angles even for an equivariant
controller. The condition gets the nominal plant and no realism, so its episodes are deterministic.

Modules: :mod:`.conditions` the condition grid and :class:`StressConfig`; :mod:`.simulate` the batched
flight through the plant; :mod:`.episodes` the episodes of each condition; :mod:`.report` results, tables
and JSON; :mod:`.runner` :func:`run_stress`; :mod:`.runs` policies of training run directories
and foreign controllers beside them (:func:`stress_runs`).
"""
from .conditions import (
    CONDITIONS, KINDS, PARAM_DRAWS, PARAM_ERROR, PARAM_FIELDS, ROTATION_ANGLES_DEG, Condition, StressConfig,
    condition_names, get_conditions, rotation_conditions,
)
from .episodes import EpisodeBatch, build_episodes
from .report import ConditionResult, StressReport
from .runner import run_stress
from .runs import load_policies, stress_runs
from .simulate import EpisodeStats, rotate_state, simulate

__all__ = [
    "Condition", "CONDITIONS", "KINDS", "ROTATION_ANGLES_DEG", "PARAM_ERROR", "PARAM_FIELDS", "PARAM_DRAWS",
    "condition_names", "get_conditions", "rotation_conditions", "StressConfig", "EpisodeStats", "ConditionResult",
    "StressReport", "EpisodeBatch", "simulate", "rotate_state", "build_episodes", "run_stress", "stress_runs", "load_policies",
]
