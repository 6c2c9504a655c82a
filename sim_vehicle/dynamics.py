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

__all__ = [
    "NX", "params_from_airframe", "derivative", "rk4_step", "rest_state",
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
def derivative(x, F, tau, p):
    """State derivative ẋ = f(x, F, τ; params). Units as the module docstring."""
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


@njit(cache=True)
def rk4_step(x, F, tau, p, dt):
    """One classical Runge–Kutta step of ``dt`` s with inputs held; renormalises q."""
    k1 = derivative(x, F, tau, p)
    k2 = derivative(x + 0.5 * dt * k1, F, tau, p)
    k3 = derivative(x + 0.5 * dt * k2, F, tau, p)
    k4 = derivative(x + dt * k3, F, tau, p)
    xn = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    xn[3:7] /= np.sqrt(np.sum(xn[3:7] ** 2))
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


def euler_to_quat(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Unit quaternion w,x,y,z of R = R_z(yaw) R_y(pitch) R_x(roll)."""
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
