"""Normalised actions -> commanded wrench (f, M), as exportable modules and as C.

This is the part of the environment's action pipeline (:class:`equirotor.envs.actions.ActionScale`,
``QuadVecEnv.physical_action``) that a deployed policy needs after the actors. For the modular
framework it includes the translational module's tau -> (M1, M2) conversion, which needs the
attitude and body rates (not part of the translational observation):

    every normalised component clipped to [-1, 1]
    f   = f_min + (a_f + 1) / 2 (f_max - f_min)                                         [N]
    mono: M = (M12 a_M1, M12 a_M2, M3 a_M3)                                             [N m]
    mod:  tau = tau_s a_tau (inertial);  p1 = b1 . tau,  p2 = b2 . tau   (tau projected perpendicular
          to b3: only its b1, b2 components matter), (p1, p2) limited radially to norm <= tau_s,
          M1 = p1 + J3 Omega3 Omega2,  M2 = p2 - J3 Omega3 Omega1,  M3 = M3_s a_yaw     [N m]

Single flat input (so every exported graph has one input and one output):
    mono: ``wrench_in`` (B, 4) = the mono action.
    mod:  ``wrench_in`` (B, 17) = trans action (4) | yaw action (1) | R (9, column by column: b1, b2,
          b3, i.e. R body -> inertial) | Omega (3, body frame, rad/s).
Output ``wrench`` (B, 4) = (f [N], M1, M2, M3 [N m]); M in the body frame.
"""
from __future__ import annotations

import torch
from torch import nn

from ..envs.actions import ActionScale
from ..envs.layout import Field, Layout

__all__ = ["WRENCH_IN", "WRENCH_OUT", "Wrench", "wrench_c_source"]

WRENCH_IN = {
    "mono": Layout("mono_wrench_in", (Field("mono_act", 4, "inv", "normalised mono action (f, M1, M2, M3)"),)),
    "mod": Layout("mod_wrench_in", (
        Field("trans_act", 4, "inv", "normalised translational action (f, tau1, tau2, tau3)"),
        Field("yaw_act", 1, "inv", "normalised yaw action M3"),
        Field("R", 9, "inv", "attitude, body -> inertial, column by column: b1, b2, b3"),
        Field("Omega", 3, "inv", "body angular velocity [rad/s], body frame"),
    )),
}
WRENCH_OUT = Layout("wrench", (
    Field("f", 1, "inv", "total thrust [N] along -b3"),
    Field("M", 3, "inv", "body moments M1, M2, M3 [N m], body frame"),
))


class Wrench(nn.Module):
    """(B, in_dim) -> (B, 4) wrench (f, M1, M2, M3) of ``framework`` (see module docstring)."""

    def __init__(self, framework: str, scale: ActionScale):
        super().__init__()
        if framework not in WRENCH_IN:
            raise ValueError(f"unknown framework {framework!r}; choose one of {sorted(WRENCH_IN)}")
        if not isinstance(scale, ActionScale):
            raise ValueError(f"scale must be an ActionScale, got {type(scale).__name__}")
        self.framework, self.scale = framework, scale
        self.in_dim = WRENCH_IN[framework].dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.scale
        a = torch.clamp(x[:, :5] if self.framework == "mod" else x, -1.0, 1.0)
        f = s.f_min + (a[:, 0:1] + 1.0) * (0.5 * (s.f_max - s.f_min))
        if self.framework == "mono":
            return torch.cat([f, a[:, 1:3] * s.M12, a[:, 3:4] * s.M3], dim=1)
        tau = a[:, 1:4] * s.tau
        b1, b2 = x[:, 5:8], x[:, 8:11]
        W = x[:, 14:17]
        p1 = (b1 * tau).sum(dim=1, keepdim=True)
        p2 = (b2 * tau).sum(dim=1, keepdim=True)
        nrm = torch.sqrt(p1 * p1 + p2 * p2)
        k = torch.clamp(s.tau / torch.clamp(nrm, min=1e-30), max=1.0)  # radial limit |p| <= tau_s
        w1, w2, w3 = W[:, 0:1], W[:, 1:2], W[:, 2:3]
        M1 = p1 * k + s.J3 * w3 * w2
        M2 = p2 * k - s.J3 * w3 * w1
        return torch.cat([f, M1, M2, a[:, 4:5] * s.M3], dim=1)


def _lit(v: float, real: str) -> str:
    return f"{float(v):.9e}f" if real == "float" else f"{float(v):.17e}"


def wrench_c_source(framework: str, scale: ActionScale, real: str = "float") -> str:
    """C definitions of the scaling constants and ``mono_wrench`` / ``mod_wrench`` (see module docstring).

    The constants are macros (``EQR_F_MIN`` ... ``EQR_J3``) guarded by #ifndef, so a build for a vehicle
    whose controller model differs can override them with -D; the defaults are those the policy was
    trained with.
    """
    if framework not in WRENCH_IN:
        raise ValueError(f"unknown framework {framework!r}; choose one of {sorted(WRENCH_IN)}")
    fn = (lambda n: n + "f") if real == "float" else (lambda n: n)
    consts = [("EQR_F_MIN", scale.f_min, "thrust at a_f = -1 [N] (4 T_min)"),
              ("EQR_F_MAX", scale.f_max, "thrust at a_f = +1 [N] (4 T_max)"),
              ("EQR_M12", scale.M12, "mono roll/pitch moment per unit action [N m]"),
              ("EQR_TAU", scale.tau, "trans fictitious moment tau per unit action [N m]; radial limit of (b1.tau, b2.tau)"),
              ("EQR_M3", scale.M3, "yaw moment per unit action [N m]"),
              ("EQR_J3", scale.J3, "yaw inertia of the controller model [kg m^2]")]
    out = ["/* ---- action scaling: normalised actions in [-1, 1] -> wrench (f [N], M [N m], body frame) ---- */"]
    for name, v, doc in consts:
        out += [f"#ifndef {name}", f"#define {name} {_lit(v, real)} /* {doc} */", "#endif"]
    out += [
        f"static inline {real} eqr_clip1({real} a) {{ return a < -1 ? -1 : (a > 1 ? 1 : a); }}",
        "",
    ]
    if framework == "mono":
        out += [
            "/* mono action (f, M1, M2, M3) -> f [N], M [N m] (body). */",
            "static inline void mono_wrench(const float act[4], float *f, float M[3])",
            "{",
            f"    *f = (float)(EQR_F_MIN + (eqr_clip1(act[0]) + 1) * ({_lit(0.5, real)} * (EQR_F_MAX - EQR_F_MIN)));",
            "    M[0] = (float)(eqr_clip1(act[1]) * EQR_M12);",
            "    M[1] = (float)(eqr_clip1(act[2]) * EQR_M12);",
            "    M[2] = (float)(eqr_clip1(act[3]) * EQR_M3);",
            "}",
        ]
    else:
        out += [
            "/* trans action (f, tau) and yaw action (M3) -> f [N], M [N m] (body).",
            " * R: attitude body -> inertial, column by column (R[0..2] = b1, R[3..5] = b2, R[6..8] = b3);",
            " * Omega: body angular velocity [rad/s]. tau is inertial and projected perpendicular to b3. */",
            "static inline void mod_wrench(const float trans_act[4], const float yaw_act[1], const float R[9],",
            "                              const float Omega[3], float *f, float M[3])",
            "{",
            f"    {real} t0 = eqr_clip1(trans_act[1]) * EQR_TAU;",
            f"    {real} t1 = eqr_clip1(trans_act[2]) * EQR_TAU;",
            f"    {real} t2 = eqr_clip1(trans_act[3]) * EQR_TAU;",
            f"    {real} p1 = R[0] * t0 + R[1] * t1 + R[2] * t2;  /* b1 . tau */",
            f"    {real} p2 = R[3] * t0 + R[4] * t1 + R[5] * t2;  /* b2 . tau */",
            f"    {real} nrm = {fn('sqrt')}(p1 * p1 + p2 * p2);",
            "    if (nrm > EQR_TAU) { p1 *= EQR_TAU / nrm; p2 *= EQR_TAU / nrm; }",
            f"    *f = (float)(EQR_F_MIN + (eqr_clip1(trans_act[0]) + 1) * ({_lit(0.5, real)} * (EQR_F_MAX - EQR_F_MIN)));",
            "    M[0] = (float)(p1 + EQR_J3 * Omega[2] * Omega[1]);",
            "    M[1] = (float)(p2 - EQR_J3 * Omega[2] * Omega[0]);",
            "    M[2] = (float)(eqr_clip1(yaw_act[0]) * EQR_M3);",
            "}",
        ]
    return "\n".join(out) + "\n"
