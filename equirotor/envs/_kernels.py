"""Compiled per-vehicle kernels of the environment step (numba).

At N = 1 a numpy formulation of one environment step spends its time dispatching ~150 tiny-array
operations; these loops fuse the action scaling and the error/observation/reward evaluation into
two calls (the mixer/saturation kernels belong to the plant, :mod:`equirotor.dynamics.plant`). The
math is the same as the plain-numpy reference functions (:mod:`equirotor.envs.actions`,
:mod:`equirotor.envs.observe`, :mod:`equirotor.envs.rewards`), which the tests compare against these
kernels to float tolerance.

Array conventions: float64, C-contiguous, leading vehicle axis; R[i] has columns b1, b2, b3.
"""
from __future__ import annotations

from math import atan2, sqrt

import numba
import numpy as np

FW_MONO = 0
FW_MOD = 1


@numba.njit(cache=True, inline="always")
def _clip1(a):
    if a < -1.0:
        return -1.0
    if a > 1.0:
        return 1.0
    return a


@numba.njit(cache=True, inline="always")
def _clip(a, lo, hi):
    if a < lo:
        return lo
    if a > hi:
        return hi
    return a


@numba.njit(cache=True, inline="always")
def _clip_vec(q0, q1, q2):
    # SO(2)-equivariant clip of an inertial 3-vector: horizontal part radially to norm <= 1, the e3
    # component to [-1, 1] (see scales.clip_vec)
    h = sqrt(q0 * q0 + q1 * q1)
    if h > 1.0:
        q0 /= h
        q1 /= h
    return q0, q1, _clip1(q2)


@numba.njit(cache=True)
def command_wrench(fw, a_main, a_yaw, R, W, f_min, f_max, M12, tau_s, M3s, J3, f_out, M_out):
    """Normalised actions -> commanded wrench (f [N], M [N m]).

    fw == FW_MONO: a_main (N, 4) = (f, M1, M2, M3); a_yaw unused.
    fw == FW_MOD:  a_main (N, 4) = (f, tau) with tau inertial, a_yaw (N, 1) = M3; tau is projected
    perpendicular to b3 (only b1.tau and b2.tau enter), limited radially to |tau_perp| <= tau_s, and
    M1 = b1.tau + J3 W3 W2, M2 = b2.tau - J3 W3 W1.
    Every normalised component is clipped to [-1, 1] first. Returns the number of non-finite inputs
    (the outputs are then meaningless and the caller must raise).
    """
    n = f_out.shape[0]
    half = 0.5 * (f_max - f_min)
    bad = 0
    for i in range(n):
        for k in range(a_main.shape[1]):
            if not np.isfinite(a_main[i, k]):
                bad += 1
        if fw != FW_MONO and not np.isfinite(a_yaw[i, 0]):
            bad += 1
        f_out[i] = f_min + (_clip1(a_main[i, 0]) + 1.0) * half
        if fw == FW_MONO:
            M_out[i, 0] = _clip1(a_main[i, 1]) * M12
            M_out[i, 1] = _clip1(a_main[i, 2]) * M12
            M_out[i, 2] = _clip1(a_main[i, 3]) * M3s
        else:
            t0 = _clip1(a_main[i, 1]) * tau_s
            t1 = _clip1(a_main[i, 2]) * tau_s
            t2 = _clip1(a_main[i, 3]) * tau_s
            p1 = R[i, 0, 0] * t0 + R[i, 1, 0] * t1 + R[i, 2, 0] * t2
            p2 = R[i, 0, 1] * t0 + R[i, 1, 1] * t1 + R[i, 2, 1] * t2
            nrm = sqrt(p1 * p1 + p2 * p2)
            if nrm > tau_s:
                s = tau_s / nrm
                p1 *= s
                p2 *= s
            M_out[i, 0] = p1 + J3 * W[i, 2] * W[i, 1]
            M_out[i, 1] = p2 - J3 * W[i, 2] * W[i, 0]
            M_out[i, 2] = _clip1(a_yaw[i, 0]) * M3s
    return bad


@numba.njit(cache=True)
def evaluate(
    rows, x, v, R, W, xd, vd, b1d, b1d_dot, eI, integrate, dec_x, gain_x, dec_b, gain_b, sc, fw,
    kw, ksum, r_crash, eval_min, do_obs, obs_a, obs_b, do_rew, steps, max_steps, rew, crash, trunc, r_eval,
):
    """Errors (definitions §3), observations (definitions §4), rewards and crash flags (definitions §6) of vehicles ``rows``.

    eI (N, 4) = (e_Ix (3) [m s], e_Ib1 [rad s]); when ``integrate`` it is first advanced one step with
    the error of the given state: eI <- dec * eI + gain * e.
    sc = (ObsScale.as_array(), CrashBounds.resolve()) (9,); kw = (k_x, k_Ix, k_v, k_W, k_w12, k_b1, k_Ib1, k_W3, k_xl); ksum = the three
    sums of weights (mono, mod1, mod2).
    Outputs (written only for ``rows``): obs_a/obs_b float32 (mono: obs_a (N, 23); mod: obs_a (N, 15)
    trans, obs_b (N, 3) yaw) when do_obs; when do_rew: rew (2, N) float32 (row 0 mono or mod1, row 1
    mod2), crash (N,) bool, trunc (N,) bool (steps >= max_steps and not crashed), r_eval (N,) float64.
    Returns the number of rows that crashed or hit the time limit (0 unless do_rew).
    """
    n_done = 0
    sx, sv, sW, sb, sIx, sIb = sc[0], sc[1], sc[2], sc[3], sc[4], sc[5]
    cx, cv, cW = sc[6], sc[7], sc[8]
    kx, kIx, kv, kW, kw12, kb1, kIb1, kW3, kxl = kw[0], kw[1], kw[2], kw[3], kw[4], kw[5], kw[6], kw[7], kw[8]
    for r in range(rows.shape[0]):
        i = rows[r]
        b10, b11, b12 = R[i, 0, 0], R[i, 1, 0], R[i, 2, 0]
        b20, b21, b22 = R[i, 0, 1], R[i, 1, 1], R[i, 2, 1]
        b30, b31, b32 = R[i, 0, 2], R[i, 1, 2], R[i, 2, 2]
        W0, W1, W2 = W[i, 0], W[i, 1], W[i, 2]
        # projected heading command b1c and its rate about b3 (errors.heading_command)
        d0, d1, d2 = b1d[i, 0], b1d[i, 1], b1d[i, 2]
        dd0, dd1, dd2 = b1d_dot[i, 0], b1d_dot[i, 1], b1d_dot[i, 2]
        bd0 = W1 * b10 - W0 * b20
        bd1 = W1 * b11 - W0 * b21
        bd2 = W1 * b12 - W0 * b22
        p = b30 * d0 + b31 * d1 + b32 * d2
        u0, u1, u2 = d0 - p * b30, d1 - p * b31, d2 - p * b32
        nu = sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        if nu < 1e-12:
            # b1d parallel to b3: heading undefined; take the current heading (zero error, zero rate)
            c0, c1, c2, wc3 = b10, b11, b12, 0.0
        else:
            c0, c1, c2 = u0 / nu, u1 / nu, u2 / nu
            pd = bd0 * d0 + bd1 * d1 + bd2 * d2 + b30 * dd0 + b31 * dd1 + b32 * dd2
            ud0 = dd0 - pd * b30 - p * bd0
            ud1 = dd1 - pd * b31 - p * bd1
            ud2 = dd2 - pd * b32 - p * bd2
            cu = c0 * ud0 + c1 * ud1 + c2 * ud2
            cd0 = (ud0 - c0 * cu) / nu
            cd1 = (ud1 - c1 * cu) / nu
            cd2 = (ud2 - c2 * cu) / nu
            # b3 . (b1c x b1c_dot)
            wc3 = b30 * (c1 * cd2 - c2 * cd1) + b31 * (c2 * cd0 - c0 * cd2) + b32 * (c0 * cd1 - c1 * cd0)
        eb1 = atan2(-(c0 * b20 + c1 * b21 + c2 * b22), c0 * b10 + c1 * b11 + c2 * b12)
        eW2 = W2 - wc3
        ex0, ex1, ex2 = x[i, 0] - xd[i, 0], x[i, 1] - xd[i, 1], x[i, 2] - xd[i, 2]
        ev0, ev1, ev2 = v[i, 0] - vd[i, 0], v[i, 1] - vd[i, 1], v[i, 2] - vd[i, 2]
        if integrate:
            eI[i, 0] = dec_x * eI[i, 0] + gain_x * ex0
            eI[i, 1] = dec_x * eI[i, 1] + gain_x * ex1
            eI[i, 2] = dec_x * eI[i, 2] + gain_x * ex2
            eI[i, 3] = dec_b * eI[i, 3] + gain_b * eb1
        # normalised (unclipped for the crash test)
        qx0, qx1, qx2 = ex0 / sx, ex1 / sx, ex2 / sx
        qv0, qv1, qv2 = ev0 / sv, ev1 / sv, ev2 / sv
        qW0, qW1, qW2 = W0 / sW, W1 / sW, eW2 / sW
        nx0, nx1, nx2 = _clip_vec(qx0, qx1, qx2)
        nv0, nv1, nv2 = _clip_vec(qv0, qv1, qv2)
        nW0, nW1, nW2 = _clip1(qW0), _clip1(qW1), _clip1(qW2)
        nI0, nI1, nI2 = _clip_vec(eI[i, 0] / sIx, eI[i, 1] / sIx, eI[i, 2] / sIx)
        nIb = _clip1(eI[i, 3] / sIb)
        nb = _clip1(eb1 / sb)
        # e_omega12 = eW1 b1 + eW2 b2 (inertial), normalised like e_Omega
        w0, w1, w2 = _clip_vec((W0 * b10 + W1 * b20) / sW, (W0 * b11 + W1 * b21) / sW, (W0 * b12 + W1 * b22) / sW)
        if do_obs:
            if fw == FW_MONO:
                o = obs_a
                o[i, 0], o[i, 1], o[i, 2] = nx0, nx1, nx2
                o[i, 3], o[i, 4], o[i, 5] = nI0, nI1, nI2
                o[i, 6], o[i, 7], o[i, 8] = nv0, nv1, nv2
                o[i, 9], o[i, 10], o[i, 11] = b10, b11, b12
                o[i, 12], o[i, 13], o[i, 14] = b20, b21, b22
                o[i, 15], o[i, 16], o[i, 17] = b30, b31, b32
                o[i, 18], o[i, 19] = nb, nIb
                o[i, 20], o[i, 21], o[i, 22] = nW0, nW1, nW2
            else:
                o = obs_a
                o[i, 0], o[i, 1], o[i, 2] = nx0, nx1, nx2
                o[i, 3], o[i, 4], o[i, 5] = nI0, nI1, nI2
                o[i, 6], o[i, 7], o[i, 8] = nv0, nv1, nv2
                o[i, 9], o[i, 10], o[i, 11] = b30, b31, b32
                o[i, 12], o[i, 13], o[i, 14] = w0, w1, w2
                obs_b[i, 0], obs_b[i, 1], obs_b[i, 2] = nb, nIb, nW2
        if do_rew:
            # "not (a < 1)" also flags NaN as a crash
            # the same quotients as the observations' when the bounds are the scales (the default)
            ok = (
                abs(ex0 / cx) < 1.0 and abs(ex1 / cx) < 1.0 and abs(ex2 / cx) < 1.0
                and abs(ev0 / cv) < 1.0 and abs(ev1 / cv) < 1.0 and abs(ev2 / cv) < 1.0
                and abs(W0 / cW) < 1.0 and abs(W1 / cW) < 1.0 and abs(eW2 / cW) < 1.0
            )
            crash[i] = not ok
            trunc[i] = ok and steps[i] >= max_steps
            if not ok or steps[i] >= max_steps:
                n_done += 1
            ex_sq = nx0 * nx0 + nx1 * nx1 + nx2 * nx2
            pos_pen = kx * ex_sq + kxl * sqrt(ex_sq)
            eI_sq = nI0 * nI0 + nI1 * nI1 + nI2 * nI2
            ev_sq = nv0 * nv0 + nv1 * nv1 + nv2 * nv2
            yaw_pen = kb1 * abs(nb) + kIb1 * nIb * nIb
            if not ok:
                rew[0, i] = r_crash
                rew[1, i] = r_crash
            elif fw == FW_MONO:
                pen = pos_pen + kIx * eI_sq + kv * ev_sq + yaw_pen + kW * (nW0 * nW0 + nW1 * nW1 + nW2 * nW2)
                rew[0, i] = _clip(1.0 - pen / ksum[0], 0.0, 1.0)
                rew[1, i] = 0.0
            else:
                pen1 = pos_pen + kIx * eI_sq + kv * ev_sq + kw12 * (w0 * w0 + w1 * w1 + w2 * w2)
                pen2 = yaw_pen + kW3 * nW2 * nW2
                rew[0, i] = _clip(1.0 - pen1 / ksum[1], 0.0, 1.0)
                rew[1, i] = _clip(1.0 - pen2 / ksum[2], 0.0, 1.0)
            re = -(sqrt(ex0 * ex0 + ex1 * ex1 + ex2 * ex2) + abs(eb1))
            r_eval[i] = _clip(1.0 - re / eval_min, 0.0, 1.0)
    return n_done
