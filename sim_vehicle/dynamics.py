"""Full nonlinear multibody dynamics of the T³-Multirotor (the plant).

Three rigid bodies in a tree: the thruster part (TP, floating base), the cross
member (CM, revolute about the TP roll axis through the joint centre O_c) and
the fuselage part (FP, revolute about the CM pitch axis through O_c). Eight
degrees of freedom, no small-angle step anywhere: the equations come from the
geometry of SPEC §2 by projecting the Newton–Euler equations of every body on
the joint-space Jacobians (Kane's method),

    M(x) ν̇ = Σ_i J_v,iᵀ (f_i − m_i a0_i) + J_ω,iᵀ (τ_i − I_i ω̇0_i − ω_i × I_i ω_i),

with ν = [v (world, m/s), ω (TP body, rad/s), α̇_r, α̇_p] and a0, ω̇0 the body
accelerations at ν̇ = 0. Everything is in the world frame (NED) except ω.

State ``x`` (17 floats): p (3, m, NED, TP CoG), q (4, unit quaternion w,x,y,z,
world-from-TP), v (3, m/s, world), ω (3, rad/s, TP body FRD), α_r, α_p (rad),
α̇_r, α̇_p (rad/s). Relative attitude as SPEC §2: R_WF = R_WT R_x(−α_r) R_y(−α_p).

Inputs: ``F`` (4, N) rotor thrusts as they act (after rotor dynamics), ``tau``
(2, N m) servo torques as they act; positive drives α positive. Joint friction
and the hard stops are part of the plant (``params`` flag), so they are inside
the integrator step rather than held constant over it.

The functions are compiled with numba: the physics runs ≥ 1 kHz, thousands of
times faster than real time is the goal (bench/), and a Python-level 8×8
assembly would cost 100× more.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from t3link.airframe import G, Airframe
from t3link.rotations import euler_to_quat  # noqa: F401  (part of this module's API)

__all__ = [
    "NX", "params_from_airframe", "derivative", "rk4_step", "rk4_steps", "rest_state",
    "body_frames", "mass_matrix", "energy", "momentum", "cog_in_tp",
    "quat_to_euler", "euler_to_quat", "quat_to_rot",
]

NX = 17  # state length
# indices into the parameter vector
P_MT, P_MF, P_MC, P_DT, P_RF, P_L, P_BK = 0, 1, 2, 3, 4, 5, 6
P_JT, P_JF, P_JC = 7, 10, 13  # three each
P_G, P_VISC, P_COUL, P_LIM, P_KLIM, P_CLIM, P_JOINT_EFFECTS = 16, 17, 18, 19, 20, 21, 22
NP = 23


def params_from_airframe(af: Airframe, joint_effects: bool = True, gravity: float = G) -> np.ndarray:
    """Pack an airframe into the parameter vector of :func:`derivative`.

    ``joint_effects=False`` gives ideal joints (no friction, no hard stops), as
    open-loop replay and the independent-engine comparison use.
    """
    p = np.zeros(NP)
    p[P_MT], p[P_MF], p[P_MC] = af.m_T, af.m_F, af.m_C
    p[P_DT] = af.d_T
    p[P_RF] = af.fp_sign * af.d_F  # FP CoG z in the FP frame, seen from O_c
    p[P_L], p[P_BK] = af.l, af.b_over_k
    p[P_JT:P_JT + 3] = af.J_T
    p[P_JF:P_JF + 3] = af.J_F
    p[P_JC:P_JC + 3] = af.J_C
    p[P_G] = gravity
    p[P_VISC], p[P_COUL] = af.servo.viscous, af.servo.coulomb
    p[P_LIM], p[P_KLIM], p[P_CLIM] = af.servo.joint_limit, af.servo.limit_stiffness, af.servo.limit_damping
    p[P_JOINT_EFFECTS] = 1.0 if joint_effects else 0.0
    return p


@njit(cache=True)
def quat_to_rot(q):
    """Rotation matrix (world from body) of a unit quaternion w,x,y,z."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    R = np.empty((3, 3))
    R[0, 0] = 1 - 2 * (y * y + z * z); R[0, 1] = 2 * (x * y - w * z); R[0, 2] = 2 * (x * z + w * y)
    R[1, 0] = 2 * (x * y + w * z); R[1, 1] = 1 - 2 * (x * x + z * z); R[1, 2] = 2 * (y * z - w * x)
    R[2, 0] = 2 * (x * z - w * y); R[2, 1] = 2 * (y * z + w * x); R[2, 2] = 1 - 2 * (x * x + y * y)
    return R


@njit(cache=True)
def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


@njit(cache=True)
def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@njit(cache=True)
def _skew(v):
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@njit(cache=True)
def _frames(x, p):
    """Rotations, CoM offsets and Jacobians of TP, CM, FP (world frame)."""
    R_T = quat_to_rot(x[3:7])
    R_C = R_T @ _rot_x(-x[13])
    R_F = R_C @ _rot_y(-x[14])
    r_c = R_T @ np.array([0.0, 0.0, p[P_DT]])  # TP CoG -> O_c
    r_f = R_F @ np.array([0.0, 0.0, p[P_RF]])  # O_c -> FP CoG
    ex_T = R_T[:, 0].copy()
    ey_C = R_C[:, 1].copy()
    # angular Jacobians (world), columns: v(3) ω(3) α̇_r α̇_p
    Jw_T = np.zeros((3, 8)); Jw_T[:, 3:6] = R_T
    Jw_C = Jw_T.copy(); Jw_C[:, 6] = -ex_T
    Jw_F = Jw_C.copy(); Jw_F[:, 7] = -ey_C
    Jv_T = np.zeros((3, 8)); Jv_T[0, 0] = 1.0; Jv_T[1, 1] = 1.0; Jv_T[2, 2] = 1.0
    Jv_C = Jv_T - _skew(r_c) @ Jw_T
    Jv_F = Jv_C - _skew(r_f) @ Jw_F
    return R_T, R_C, R_F, r_c, r_f, ex_T, ey_C, Jw_T, Jw_C, Jw_F, Jv_T, Jv_C, Jv_F


@njit(cache=True)
def _world_inertia(R, J0, J1, J2):
    return (R * np.array([J0, J1, J2])) @ R.T


@njit(cache=True)
def _mass_matrix(p, R_T, R_C, R_F, Jw_T, Jw_C, Jw_F, Jv_T, Jv_C, Jv_F):
    I_T = _world_inertia(R_T, p[P_JT], p[P_JT + 1], p[P_JT + 2])
    I_C = _world_inertia(R_C, p[P_JC], p[P_JC + 1], p[P_JC + 2])
    I_F = _world_inertia(R_F, p[P_JF], p[P_JF + 1], p[P_JF + 2])
    M = (p[P_MT] * (Jv_T.T @ Jv_T) + Jw_T.T @ I_T @ Jw_T
         + p[P_MC] * (Jv_C.T @ Jv_C) + Jw_C.T @ I_C @ Jw_C
         + p[P_MF] * (Jv_F.T @ Jv_F) + Jw_F.T @ I_F @ Jw_F)
    return M, I_T, I_C, I_F


@njit(cache=True)
def _joint_torque(a, ad, lim, k, c, visc, coul):
    """Friction and hard stop torque of one joint (N m)."""
    tau = -visc * ad - coul * np.tanh(ad / 0.01)
    if a > lim:
        tau -= max(0.0, k * (a - lim) + c * ad)
    elif a < -lim:
        tau += max(0.0, k * (-lim - a) - c * ad)
    return tau


@njit(cache=True)
def _derivative_matrix_form(x, F, tau, p):
    """ẋ from the Jacobian (matrix) form of the module docstring, world frame.

    The straightforward transcription of Kane's equations, kept as the
    reference the fast scalar form (:func:`derivative`) is tested and
    benchmarked against; it allocates ~100 small arrays per call (~12 µs).
    """
    R_T, R_C, R_F, r_c, r_f, ex_T, ey_C, Jw_T, Jw_C, Jw_F, Jv_T, Jv_C, Jv_F = _frames(x, p)
    M, I_T, I_C, I_F = _mass_matrix(p, R_T, R_C, R_F, Jw_T, Jw_C, Jw_F, Jv_T, Jv_C, Jv_F)
    wb = x[10:13]
    ard, apd = x[15], x[16]
    w_T = R_T @ wb
    w_C = w_T - ard * ex_T
    w_F = w_C - apd * ey_C
    # body accelerations at ν̇ = 0
    wd_C0 = np.cross(w_T, -ard * ex_T)
    wd_F0 = wd_C0 + np.cross(w_C, -apd * ey_C)
    a_c0 = np.cross(w_T, np.cross(w_T, r_c))
    a_F0 = a_c0 + np.cross(wd_F0, r_f) + np.cross(w_F, np.cross(w_F, r_f))
    g = np.array([0.0, 0.0, p[P_G]])
    mT, mC, mF = p[P_MT], p[P_MC], p[P_MF]
    # rotor wrench on the TP: thrust along -z_TP at the rotor positions, yaw reaction about +z_TP
    l, bk = p[P_L], p[P_BK]
    ftot = F[0] + F[1] + F[2] + F[3]
    tau_b = np.array([l * (F[1] - F[3]), l * (F[0] - F[2]), bk * (F[0] - F[1] + F[2] - F[3])])
    f_T = R_T @ np.array([0.0, 0.0, -ftot])
    Q = (Jv_T.T @ (mT * g + f_T) + Jw_T.T @ (R_T @ tau_b - np.cross(w_T, I_T @ w_T))
         + Jv_C.T @ (mC * (g - a_c0)) + Jw_C.T @ (-(I_C @ wd_C0) - np.cross(w_C, I_C @ w_C))
         + Jv_F.T @ (mF * (g - a_F0)) + Jw_F.T @ (-(I_F @ wd_F0) - np.cross(w_F, I_F @ w_F)))
    tr, tp = tau[0], tau[1]
    if p[P_JOINT_EFFECTS] > 0.5:
        tr += _joint_torque(x[13], ard, p[P_LIM], p[P_KLIM], p[P_CLIM], p[P_VISC], p[P_COUL])
        tp += _joint_torque(x[14], apd, p[P_LIM], p[P_KLIM], p[P_CLIM], p[P_VISC], p[P_COUL])
    Q[6] += tr
    Q[7] += tp
    nud = np.linalg.solve(M, Q)
    q = x[3:7]
    dx = np.empty(NX)
    dx[0:3] = x[7:10]
    dx[3] = 0.5 * (-q[1] * wb[0] - q[2] * wb[1] - q[3] * wb[2])
    dx[4] = 0.5 * (q[0] * wb[0] + q[2] * wb[2] - q[3] * wb[1])
    dx[5] = 0.5 * (q[0] * wb[1] + q[3] * wb[0] - q[1] * wb[2])
    dx[6] = 0.5 * (q[0] * wb[2] + q[1] * wb[1] - q[2] * wb[0])
    dx[7:13] = nud[0:6]
    dx[13] = ard
    dx[14] = apd
    dx[15:17] = nud[6:8]
    return dx


# --------------------------------------------------------------------------
# Fast scalar form. Same equations, but every vector is a 3-tuple in the TP
# frame (tuples live on the stack in numba: no allocation), and the linear
# rows/columns use the world acceleration expressed in the TP frame,
# ã = R_WTᵀ v̇. That is the orthogonal change of variables T = diag(R_WT, 1…),
# M' = Tᵀ M T, so R_WT drops out of the mass matrix and only enters through
# gravity and v̇ = R_WT ã. The 8×8 system is SPD and solved by an in-place
# Cholesky in a caller-owned scratch buffer.
# --------------------------------------------------------------------------

@njit(cache=True, inline="always")
def _cr(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@njit(cache=True, inline="always")
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True, inline="always")
def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@njit(cache=True, inline="always")
def _sc(s, a):
    return (s * a[0], s * a[1], s * a[2])


@njit(cache=True, inline="always")
def _rot_diag(R, J0, J1, J2):
    """R diag(J) Rᵀ for R a row-major 9-tuple; returns the 6 entries xx yy zz xy xz yz."""
    return (J0 * R[0] * R[0] + J1 * R[1] * R[1] + J2 * R[2] * R[2],
            J0 * R[3] * R[3] + J1 * R[4] * R[4] + J2 * R[5] * R[5],
            J0 * R[6] * R[6] + J1 * R[7] * R[7] + J2 * R[8] * R[8],
            J0 * R[0] * R[3] + J1 * R[1] * R[4] + J2 * R[2] * R[5],
            J0 * R[0] * R[6] + J1 * R[1] * R[7] + J2 * R[2] * R[8],
            J0 * R[3] * R[6] + J1 * R[4] * R[7] + J2 * R[5] * R[8])


@njit(cache=True, inline="always")
def _sym_mul(I, a):
    """Symmetric 3×3 (6-tuple xx yy zz xy xz yz) times a vector."""
    return (I[0] * a[0] + I[3] * a[1] + I[4] * a[2],
            I[3] * a[0] + I[1] * a[1] + I[5] * a[2],
            I[4] * a[0] + I[5] * a[1] + I[2] * a[2])


@njit(cache=True)
def _derivative_into(x, F, tau, p, out, W):
    """ẋ into ``out`` (17); ``W`` is a (9, 8) scratch buffer. No allocation."""
    mT, mC, mF = p[P_MT], p[P_MC], p[P_MF]
    dT, rF, l, bk, g = p[P_DT], p[P_RF], p[P_L], p[P_BK], p[P_G]
    q0, q1, q2, q3 = x[3], x[4], x[5], x[6]
    w = (x[10], x[11], x[12])
    ar, ap, ard, apd = x[13], x[14], x[15], x[16]
    # world-from-TP rotation entries that are needed (gravity: third row; v̇ = R ã: all)
    R00 = 1.0 - 2.0 * (q2 * q2 + q3 * q3); R01 = 2.0 * (q1 * q2 - q0 * q3); R02 = 2.0 * (q1 * q3 + q0 * q2)
    R10 = 2.0 * (q1 * q2 + q0 * q3); R11 = 1.0 - 2.0 * (q1 * q1 + q3 * q3); R12 = 2.0 * (q2 * q3 - q0 * q1)
    R20 = 2.0 * (q1 * q3 - q0 * q2); R21 = 2.0 * (q2 * q3 + q0 * q1); R22 = 1.0 - 2.0 * (q1 * q1 + q2 * q2)
    gT = (g * R20, g * R21, g * R22)  # gravity in the TP frame
    # joint geometry in the TP frame: R_TC = R_x(-α_r), R_TF = R_x(-α_r) R_y(-α_p)
    c, s = np.cos(ar), np.sin(ar)
    cp, sp = np.cos(ap), np.sin(ap)
    RC = (1.0, 0.0, 0.0, 0.0, c, s, 0.0, -s, c)
    RF = (cp, 0.0, -sp, s * sp, c, s * cp, c * sp, -s, c * cp)
    e1 = (1.0, 0.0, 0.0)  # TP roll axis = α_r joint axis
    ey = (0.0, c, -s)  # CM pitch axis = α_p joint axis
    rc = (0.0, 0.0, dT)  # TP CoG -> O_c
    rf = (-sp * rF, s * cp * rF, c * cp * rF)  # O_c -> FP CoG
    rFF = _add(rc, rf)  # TP CoG -> FP CoG
    IT = (p[P_JT], p[P_JT + 1], p[P_JT + 2], 0.0, 0.0, 0.0)
    IC = _rot_diag(RC, p[P_JC], p[P_JC + 1], p[P_JC + 2])
    IF = _rot_diag(RF, p[P_JF], p[P_JF + 1], p[P_JF + 2])
    # body angular velocities and the accelerations at ν̇ = 0
    wC = _add(w, _sc(-ard, e1))
    wF = _add(wC, _sc(-apd, ey))
    wdC0 = _cr(w, _sc(-ard, e1))
    wdF0 = _add(wdC0, _cr(wC, _sc(-apd, ey)))
    ac0 = _cr(w, _cr(w, rc))
    aF0 = _add(_add(ac0, _cr(wdF0, rf)), _cr(wF, _cr(wF, rf)))
    # applied minus inertial forces and torques per body (TP frame)
    ftot = F[0] + F[1] + F[2] + F[3]
    fT = (mT * gT[0], mT * gT[1], mT * gT[2] - ftot)
    fC = _sc(mC, (gT[0] - ac0[0], gT[1] - ac0[1], gT[2] - ac0[2]))
    fF = _sc(mF, (gT[0] - aF0[0], gT[1] - aF0[1], gT[2] - aF0[2]))
    hT = _cr(w, _sym_mul(IT, w))
    tT = (l * (F[1] - F[3]) - hT[0], l * (F[0] - F[2]) - hT[1], bk * (F[0] - F[1] + F[2] - F[3]) - hT[2])
    iC = _sym_mul(IC, wdC0); hC = _cr(wC, _sym_mul(IC, wC))
    tC = (-iC[0] - hC[0], -iC[1] - hC[1], -iC[2] - hC[2])
    iF = _sym_mul(IF, wdF0); hF = _cr(wF, _sym_mul(IF, wF))
    tF = (-iF[0] - hF[0], -iF[1] - hF[1], -iF[2] - hF[2])
    tr, tp = tau[0], tau[1]
    if p[P_JOINT_EFFECTS] > 0.5:
        tr += _joint_torque(ar, ard, p[P_LIM], p[P_KLIM], p[P_CLIM], p[P_VISC], p[P_COUL])
        tp += _joint_torque(ap, apd, p[P_LIM], p[P_KLIM], p[P_CLIM], p[P_VISC], p[P_COUL])
    # joint-velocity columns of the FP CoG velocity
    jr = _cr(rf, e1)
    jp = _cr(rf, ey)
    tCF = _add(tC, tF)
    Qw = _add(_add(_add(_cr(rc, fC), _cr(rFF, fF)), tT), tCF)
    # generalised force (row 8 of W)
    W[8, 0] = fT[0] + fC[0] + fF[0]; W[8, 1] = fT[1] + fC[1] + fF[1]; W[8, 2] = fT[2] + fC[2] + fF[2]
    W[8, 3] = Qw[0]; W[8, 4] = Qw[1]; W[8, 5] = Qw[2]
    W[8, 6] = _dot(jr, fF) - _dot(e1, tCF) + tr
    W[8, 7] = _dot(jp, fF) - _dot(ey, tF) + tp
    # mass matrix M' (lower triangle is all Cholesky reads)
    Mt = mT + mC + mF
    S = _add(_sc(mC, rc), _sc(mF, rFF))  # first moment of mass about the TP CoG
    for i in range(3):
        for j in range(3):
            W[i, j] = Mt if i == j else 0.0
    # vω block = -[S]×, stored as rows ω, columns v: ([S]×)ᵀ = -[S]× ... M'_ωv = [S]×
    W[3, 0] = 0.0; W[3, 1] = -S[2]; W[3, 2] = S[1]
    W[4, 0] = S[2]; W[4, 1] = 0.0; W[4, 2] = -S[0]
    W[5, 0] = -S[1]; W[5, 1] = S[0]; W[5, 2] = 0.0
    # ωω block: Σ m (|r|² 1 − r rᵀ) + I_T + I_C + I_F
    r2c = _dot(rc, rc); r2f = _dot(rFF, rFF)
    W[3, 3] = mC * (r2c - rc[0] * rc[0]) + mF * (r2f - rFF[0] * rFF[0]) + IT[0] + IC[0] + IF[0]
    W[4, 4] = mC * (r2c - rc[1] * rc[1]) + mF * (r2f - rFF[1] * rFF[1]) + IT[1] + IC[1] + IF[1]
    W[5, 5] = mC * (r2c - rc[2] * rc[2]) + mF * (r2f - rFF[2] * rFF[2]) + IT[2] + IC[2] + IF[2]
    W[4, 3] = -mC * rc[0] * rc[1] - mF * rFF[0] * rFF[1] + IC[3] + IF[3]
    W[5, 3] = -mC * rc[0] * rc[2] - mF * rFF[0] * rFF[2] + IC[4] + IF[4]
    W[5, 4] = -mC * rc[1] * rc[2] - mF * rFF[1] * rFF[2] + IC[5] + IF[5]
    # α̇_r column: v rows mF jr; ω rows mF rFF × jr − (I_C + I_F) e1; itself mF|jr|² + e1ᵀ(I_C+I_F)e1
    ICF = (IC[0] + IF[0], IC[1] + IF[1], IC[2] + IF[2], IC[3] + IF[3], IC[4] + IF[4], IC[5] + IF[5])
    a = _add(_sc(mF, _cr(rFF, jr)), _sc(-1.0, _sym_mul(ICF, e1)))
    W[6, 0] = mF * jr[0]; W[6, 1] = mF * jr[1]; W[6, 2] = mF * jr[2]
    W[6, 3] = a[0]; W[6, 4] = a[1]; W[6, 5] = a[2]
    W[6, 6] = mF * _dot(jr, jr) + _dot(e1, _sym_mul(ICF, e1))
    b = _add(_sc(mF, _cr(rFF, jp)), _sc(-1.0, _sym_mul(IF, ey)))
    W[7, 0] = mF * jp[0]; W[7, 1] = mF * jp[1]; W[7, 2] = mF * jp[2]
    W[7, 3] = b[0]; W[7, 4] = b[1]; W[7, 5] = b[2]
    W[7, 6] = mF * _dot(jr, jp) + _dot(e1, _sym_mul(IF, ey))
    W[7, 7] = mF * _dot(jp, jp) + _dot(ey, _sym_mul(IF, ey))
    # in-place Cholesky M' = L Lᵀ (lower triangle of W[0:8]), then solve into W[8]
    for j in range(8):
        d = W[j, j]
        for k in range(j):
            d -= W[j, k] * W[j, k]
        d = np.sqrt(d)
        W[j, j] = d
        for i in range(j + 1, 8):
            sacc = W[i, j]
            for k in range(j):
                sacc -= W[i, k] * W[j, k]
            W[i, j] = sacc / d
    for i in range(8):
        sacc = W[8, i]
        for k in range(i):
            sacc -= W[i, k] * W[8, k]
        W[8, i] = sacc / W[i, i]
    for i in range(7, -1, -1):
        sacc = W[8, i]
        for k in range(i + 1, 8):
            sacc -= W[k, i] * W[8, k]
        W[8, i] = sacc / W[i, i]
    # assemble ẋ
    out[0] = x[7]; out[1] = x[8]; out[2] = x[9]
    out[3] = 0.5 * (-q1 * w[0] - q2 * w[1] - q3 * w[2])
    out[4] = 0.5 * (q0 * w[0] + q2 * w[2] - q3 * w[1])
    out[5] = 0.5 * (q0 * w[1] + q3 * w[0] - q1 * w[2])
    out[6] = 0.5 * (q0 * w[2] + q1 * w[1] - q2 * w[0])
    a0, a1, a2 = W[8, 0], W[8, 1], W[8, 2]
    out[7] = R00 * a0 + R01 * a1 + R02 * a2
    out[8] = R10 * a0 + R11 * a1 + R12 * a2
    out[9] = R20 * a0 + R21 * a1 + R22 * a2
    out[10] = W[8, 3]; out[11] = W[8, 4]; out[12] = W[8, 5]
    out[13] = ard; out[14] = apd
    out[15] = W[8, 6]; out[16] = W[8, 7]


@njit(cache=True)
def derivative(x, F, tau, p):
    """State derivative ẋ = f(x, F, τ; params). Units as the module docstring."""
    out = np.empty(NX)
    _derivative_into(x, F, tau, p, out, np.empty((9, 8)))
    return out


@njit(cache=True)
def _rk4_into(x, F, tau, p, dt, xn, K, W):
    """One RK4 step from ``x`` into ``xn`` (may alias ``x``); ``K`` (5, 17) and
    ``W`` (9, 8) are scratch. Renormalises q. No allocation."""
    k1, k2, k3, k4, xt = K[0], K[1], K[2], K[3], K[4]
    _derivative_into(x, F, tau, p, k1, W)
    for i in range(NX):
        xt[i] = x[i] + 0.5 * dt * k1[i]
    _derivative_into(xt, F, tau, p, k2, W)
    for i in range(NX):
        xt[i] = x[i] + 0.5 * dt * k2[i]
    _derivative_into(xt, F, tau, p, k3, W)
    for i in range(NX):
        xt[i] = x[i] + dt * k3[i]
    _derivative_into(xt, F, tau, p, k4, W)
    h = dt / 6.0
    for i in range(NX):
        xn[i] = x[i] + h * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
    n = np.sqrt(xn[3] * xn[3] + xn[4] * xn[4] + xn[5] * xn[5] + xn[6] * xn[6])
    for i in range(3, 7):
        xn[i] /= n


@njit(cache=True)
def rk4_step(x, F, tau, p, dt):
    """One classical Runge–Kutta step of ``dt`` s with inputs held; renormalises q."""
    xn = np.empty(NX)
    _rk4_into(x, F, tau, p, dt, xn, np.empty((5, NX)), np.empty((9, 8)))
    return xn


@njit(cache=True)
def rk4_steps(x, F, tau, p, dt, n):
    """``n`` RK4 steps of ``dt`` s with inputs held; returns the new state (x untouched)."""
    xn = x.copy()
    K = np.empty((5, NX)); W = np.empty((9, 8))
    for _ in range(n):
        _rk4_into(xn, F, tau, p, dt, xn, K, W)
    return xn


def rest_state(position=(0.0, 0.0, 0.0), yaw: float = 0.0, alpha=(0.0, 0.0)) -> np.ndarray:
    """A state at rest, TP level, at ``position`` (m, NED) with heading ``yaw`` (rad)."""
    x = np.zeros(NX)
    x[0:3] = position
    x[3:7] = euler_to_quat(0.0, 0.0, yaw)
    x[13:15] = alpha
    return x


@njit(cache=True)
def _body_frames_jit(x, p):
    R_T, R_C, R_F, r_c, r_f, ex_T, ey_C, Jw_T, Jw_C, Jw_F, Jv_T, Jv_C, Jv_F = _frames(x, p)
    nu = np.concatenate((x[7:13], x[15:17]))
    pos = np.empty((3, 3)); vel = np.empty((3, 3)); omg = np.empty((3, 3))
    pos[0] = x[0:3]; pos[1] = x[0:3] + r_c; pos[2] = x[0:3] + r_c + r_f
    vel[0] = Jv_T @ nu; vel[1] = Jv_C @ nu; vel[2] = Jv_F @ nu
    omg[0] = Jw_T @ nu; omg[1] = Jw_C @ nu; omg[2] = Jw_F @ nu
    return pos, vel, omg, R_T, R_C, R_F


def body_frames(x: np.ndarray, p: np.ndarray):
    """Per body (TP, CM, FP): CoM position (m), velocity (m/s), angular velocity
    (rad/s, world) and rotation matrix (world from body)."""
    pos, vel, omg, R_T, R_C, R_F = _body_frames_jit(np.asarray(x, float), p)
    return pos, vel, omg, (R_T, R_C, R_F)


def mass_matrix(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Generalised mass matrix M(x) (8×8) for ν = [v, ω, α̇_r, α̇_p]."""
    R_T, R_C, R_F, r_c, r_f, ex_T, ey_C, Jw_T, Jw_C, Jw_F, Jv_T, Jv_C, Jv_F = _frames(np.asarray(x, float), p)
    return _mass_matrix(p, R_T, R_C, R_F, Jw_T, Jw_C, Jw_F, Jv_T, Jv_C, Jv_F)[0]


def _masses(p):
    return np.array([p[P_MT], p[P_MC], p[P_MF]])


def _inertias(p, rots):
    return [R @ np.diag(p[i:i + 3]) @ R.T for R, i in zip(rots, (P_JT, P_JC, P_JF))]


def energy(x: np.ndarray, p: np.ndarray) -> float:
    """Kinetic plus gravitational potential energy, J (z down: U = -Σ m g z)."""
    nu = np.concatenate((x[7:13], x[15:17]))
    pos, _, _, _ = body_frames(x, p)
    return 0.5 * nu @ mass_matrix(x, p) @ nu - p[P_G] * float(_masses(p) @ pos[:, 2])


def momentum(x: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear momentum (kg m/s) and angular momentum about the world origin (kg m²/s)."""
    pos, vel, omg, rots = body_frames(x, p)
    m = _masses(p)
    lin = (m[:, None] * vel).sum(axis=0)
    ang = sum(np.cross(pos[i], m[i] * vel[i]) + I @ omg[i] for i, I in enumerate(_inertias(p, rots)))
    return lin, ang


def cog_in_tp(x: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Whole-vehicle CoG relative to the TP CoG in the TP frame (the paper's d_C), m."""
    pos, _, _, rots = body_frames(x, p)
    m = _masses(p)
    c = (m[:, None] * pos).sum(axis=0) / m.sum()
    return rots[0].T @ (c - pos[0])


@njit(cache=True)
def quat_to_euler(q):
    """Roll, pitch, yaw (rad) of R = R_z(yaw) R_y(pitch) R_x(roll)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    s = 2 * (w * y - z * x)
    s = min(1.0, max(-1.0, s))
    pitch = np.arcsin(s)
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.array([roll, pitch, yaw])


