"""The reference feed-forward (equirotor.control.feedforward, definitions §9): the frame, its
symmetry, the identity on a fixed goal, and what it does for a controller that only stabilises."""
import numpy as np
import pytest
import torch

from equirotor.control import get_controller
from equirotor.control.feedforward import GRAVITY, FeedForward, reference_frame, to_reference_frame
from equirotor.dynamics import QuadState
from equirotor.envs.actions import ActionScale
from equirotor.evaluation import flight_metrics, fly
from equirotor.evaluation.policy import PolicyController
from equirotor.nets import build_actor
from equirotor.symmetry import rot_e3
from equirotor.tasks import Reference, get_trajectory
from equirotor.tasks.base import REF_FIELDS



def _random_state(rng, n):
    """Tilted (up to ~50 deg), moving, spinning vehicles near the goal."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    ang = rng.uniform(0.0, 0.9, n)[:, None, None]
    K = np.zeros((n, 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    K -= np.transpose(K, (0, 2, 1))
    R = np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * K @ K
    R = rot_e3(rng.uniform(-np.pi, np.pi, n)) @ R
    return QuadState(rng.uniform(-0.5, 0.5, (n, 3)), rng.uniform(-1.5, 1.5, (n, 3)), R,
                     rng.uniform(-2.0, 2.0, (n, 3)))


@pytest.fixture
def rng():
    return np.random.default_rng(7)


def _random_reference(rng, n):
    """References with accelerations up to ~0.5 g and jerks of a few m/s^3 (e3 down)."""
    v = lambda s: rng.normal(0.0, s, (n, 3))  # noqa: E731
    b1 = np.concatenate([rng.normal(size=(n, 2)), np.zeros((n, 1))], axis=1)
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    return Reference(x_d=v(1.0), v_d=v(1.0), a_d=v(3.0), j_d=v(3.0), s_d=v(3.0), b1d=b1,
                     b1d_dot=v(0.3) * (1 - np.abs(b1)), b1d_ddot=v(0.3))


def _rotated(state, ref, Q):
    """(state, reference) with the world rotated by Q about e3 (body rates unchanged)."""
    ref_q = Reference(*(getattr(ref, k) @ Q.T for k in REF_FIELDS))
    return QuadState(state.x @ Q.T, state.v @ Q.T, Q @ state.R, state.Omega.copy()), ref_q


def test_the_frame_tilts_e3_onto_the_needed_thrust_axis(rng):
    ref = _random_reference(rng, 64)
    fr = reference_frame(ref)
    u = GRAVITY * np.array([0.0, 0.0, 1.0]) - ref.a_d
    n = u / np.linalg.norm(u, axis=1, keepdims=True)
    np.testing.assert_allclose(fr.R[:, :, 2], n, atol=1e-15)
    np.testing.assert_allclose(np.transpose(fr.R, (0, 2, 1)) @ fr.R, np.broadcast_to(np.eye(3), fr.R.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(fr.R), 1.0, atol=1e-14)
    np.testing.assert_allclose(fr.gain, np.linalg.norm(u, axis=1) / GRAVITY, rtol=1e-15)


@pytest.mark.parametrize("name", ["figure8", "circle"])
def test_frame_rate_matches_finite_differences(name):
    traj = get_trajectory(name)
    t, h = np.linspace(0.3, 25.0, 40), 1e-5
    fr, fp, fm = (reference_frame(traj(t + d)) for d in (0.0, h, -h))
    W = (fp.R - fm.R) / (2 * h) @ np.transpose(fr.R, (0, 2, 1))  # [w]x
    w = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
    assert np.abs(fr.w).max() > 0.05  # the curve does turn the frame
    np.testing.assert_allclose(w, fr.w, atol=1e-7)


def test_fixed_goal_is_the_identity(rng):
    """Training never sees a moving goal, so with a_d = j_d = 0 the wrapper must change nothing."""
    n = 16
    ref = Reference.zeros(n)
    ref.x_d[:] = rng.normal(size=(n, 3))
    fr = reference_frame(ref)
    np.testing.assert_array_equal(fr.R, np.broadcast_to(np.eye(3), (n, 3, 3)))
    np.testing.assert_array_equal(fr.w, 0.0)
    np.testing.assert_allclose(fr.gain, 1.0, rtol=1e-15)  # |g e3| / g: a norm kernel, so to rounding
    state = _random_state(rng, n)
    geo = get_controller("geometric")
    f0, M0 = geo(state, ref, 0.005)
    f1, M1 = FeedForward(get_controller("geometric"))(state, ref, 0.005)
    np.testing.assert_allclose(f1, f0, rtol=1e-12)
    np.testing.assert_allclose(M1, M0, rtol=1e-12, atol=1e-14)


def test_the_frame_is_equivariant_under_rotations_about_e3(rng):
    n = 32
    ref, state = _random_reference(rng, n), _random_state(rng, n)
    Q = rot_e3(rng.uniform(-np.pi, np.pi))[0]
    rv = lambda a: a @ Q.T  # noqa: E731  (rows are vectors)
    state_q, ref_q = _rotated(state, ref, Q)
    fr, fq = reference_frame(ref), reference_frame(ref_q)
    np.testing.assert_allclose(fq.R, Q @ fr.R @ Q.T, atol=1e-13)
    np.testing.assert_allclose(fq.w, rv(fr.w), atol=1e-12)
    np.testing.assert_allclose(fq.gain, fr.gain, rtol=1e-13)
    (s, r), (sq, rq) = to_reference_frame(state, ref, fr), to_reference_frame(state_q, ref_q, fq)
    for a, b in ((s.x, sq.x), (s.v, sq.v), (r.b1d, rq.b1d), (r.b1d_dot, rq.b1d_dot)):
        np.testing.assert_allclose(b, rv(a), atol=1e-12)
    np.testing.assert_allclose(sq.R, Q @ s.R, atol=1e-13)
    np.testing.assert_allclose(sq.Omega, s.Omega, atol=1e-12)


def test_an_equivariant_policy_with_the_feedforward_stays_equivariant(rng):
    """Mod-EMLP actors (random weights) with the feed-forward: rotating the world about e3 leaves the
    commanded thrust and body moments unchanged, to float32 rounding (the observations are float32)."""
    torch.manual_seed(3)
    actors = {a: build_actor("mod", a, "emlp").eval() for a in ("trans", "yaw")}
    ctrl = PolicyController(actors, "mod", ActionScale(), feedforward=True)
    n = 32
    ref = _random_reference(rng, n)
    ref.a_d *= 0.5
    state = _random_state(rng, n)
    Q = rot_e3(rng.uniform(-np.pi, np.pi))[0]
    state_q, ref_q = _rotated(state, ref, Q)
    ctrl.reset(n)
    f, M = ctrl(state, ref, 0.005)
    ctrl.reset(n)
    fq, Mq = ctrl(state_q, ref_q, 0.005)
    np.testing.assert_allclose(fq, f, rtol=1e-5)
    np.testing.assert_allclose(Mq, M, rtol=1e-4, atol=1e-6 * np.abs(M).max())
    assert ctrl.name.endswith(" +ff")
    plain = PolicyController(actors, "mod", ActionScale())
    plain.reset(n)
    assert not np.allclose(plain(state, ref, 0.005)[0], f)  # on a moving reference it does act


class _Stabiliser:
    """The geometric controller without its feed-forward: it is handed the goal's position, velocity
    and heading only (a_d = j_d = s_d = 0), like a policy trained on a fixed goal."""

    name = "geometric stabiliser"

    def __init__(self):
        self.inner = get_controller("geometric")

    def reset(self, n, rng=None):
        self.inner.reset(n, rng)

    def __call__(self, state, ref, dt):
        z = np.zeros_like(ref.x_d)
        return self.inner(state, Reference(ref.x_d, ref.v_d, z, z.copy(), z.copy(), ref.b1d, ref.b1d_dot,
                                           ref.b1d_ddot), dt)


def test_a_stabiliser_tracks_the_figure_eight_with_the_feedforward():
    lag = flight_metrics(fly(_Stabiliser(), "figure8", duration=12.0))
    ff = flight_metrics(fly(FeedForward(_Stabiliser()), "figure8", duration=12.0))
    assert lag["ex_rmse_cm"] > 5.0  # it lags without the reference's acceleration
    assert ff["ex_rmse_cm"] < 0.1 * lag["ex_rmse_cm"] and ff["ex_rmse_cm"] < 0.5
    assert FeedForward(_Stabiliser()).name == "geometric stabiliser +ff"


def test_an_unreachable_reference_is_rejected():
    ref = Reference.zeros(2)
    ref.a_d[1, 2] = GRAVITY  # free fall: no thrust axis
    with pytest.raises(ValueError, match=r"a_d\[2\]"):
        reference_frame(ref)
