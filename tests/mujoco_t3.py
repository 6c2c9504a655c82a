"""The T³ built in MuJoCo from the same Airframe: an independent engine for validation.

Built directly in NED (MuJoCo takes any gravity vector, here (0, 0, +g)), so
positions and the free joint's quaternion mean the same as in
``sim_vehicle.dynamics``:

- ``tp``: free joint; body frame = TP frame (FRD) at the TP CoG; mass m_T, J_T.
- ``cm``: child of ``tp`` at O_c = (0, 0, d_T), hinge ``alpha_r_hinge`` about +x.
  MuJoCo's hinge angle θ_r rotates the child by R_x(θ_r); SPEC §2 has
  R_TC = R_x(−α_r), so **α_r = −θ_r**. Mass m_C, J_C.
- ``fp``: child of ``cm`` at O_c, hinge ``alpha_p_hinge`` about +y; **α_p = −θ_p**.
  CoG at (0, 0, ∓d_F) (−: inverted, +: upright); mass m_F, J_F.
- Rotors: sites on the TP at (+l,0,0), (0,−l,0), (−l,0,0), (0,+l,0); one
  ``motor`` actuator each with site transmission and gear (0,0,−1, 0,0,±b/k):
  thrust F_i along −z_TP at the rotor and the yaw reaction ±(b/k)·F_i about
  +z_TP (+ for motors 1, 3), so the wrench turns with the body inside every
  RK4 stage.
- Servos: ``motor`` actuators on the hinges with gear −1 (θ = −α): the
  generalised force on the hinge is −τ, i.e. +τ on the TP about the joint axis
  and −τ on the child, the equal and opposite pair of SPEC §2.

Contacts are disabled, no joint damping, armature or friction (the replay's
ideal joints). MuJoCo refuses inertias that violate the triangle inequality
(Table II does): build from an airframe with valid ones (see :data:`VALID_INERTIAS`).
"""
from __future__ import annotations

import numpy as np

import mujoco

from t3link.airframe import G, Airframe

__all__ = ["VALID_INERTIAS", "validation_airframe", "build_model", "simulate"]

# Physically valid inertias used in BOTH engines for the comparison (kg m²);
# a small cross member so that MuJoCo's moving bodies all have mass.
VALID_INERTIAS = {"J_T": (0.002, 0.002, 0.0035), "J_F": (0.014, 0.014, 0.02),
                  "m_C": 0.01, "J_C": (1e-5, 1e-5, 1e-5)}


def validation_airframe(af: Airframe) -> Airframe:
    """The airframe with :data:`VALID_INERTIAS` (same geometry and masses otherwise)."""
    return af.replace(**VALID_INERTIAS)


def _vec(v) -> str:
    return " ".join(f"{float(c):.17g}" for c in v)


def build_model(af: Airframe, timestep: float = 1e-5) -> mujoco.MjModel:
    """An MjModel of ``af`` (RK4, NED gravity, contacts off)."""
    l, bk = af.l, af.b_over_k
    rotors = [(+l, 0, 0, +bk), (0, -l, 0, -bk), (-l, 0, 0, +bk), (0, +l, 0, -bk)]
    sites = "\n".join(f'      <site name="rotor{i + 1}" pos="{_vec(r[:3])}" size="0.01"/>'
                      for i, r in enumerate(rotors))
    motors = "\n".join(f'    <motor name="F{i + 1}" site="rotor{i + 1}" gear="0 0 -1 0 0 {r[3]:.17g}"/>'
                       for i, r in enumerate(rotors))
    fp_z = af.fp_sign * af.d_F
    xml = f"""
<mujoco model="t3_{af.layout}">
  <option timestep="{timestep:.17g}" integrator="RK4" gravity="0 0 {G:.17g}">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="tp" pos="0 0 0">
      <freejoint name="tp_free"/>
      <inertial pos="0 0 0" mass="{af.m_T:.17g}" diaginertia="{_vec(af.J_T)}"/>
{sites}
      <body name="cm" pos="0 0 {af.d_T:.17g}">
        <joint name="alpha_r_hinge" type="hinge" axis="1 0 0" limited="false"/>
        <inertial pos="0 0 0" mass="{af.m_C:.17g}" diaginertia="{_vec(af.J_C)}"/>
        <body name="fp" pos="0 0 0">
          <joint name="alpha_p_hinge" type="hinge" axis="0 1 0" limited="false"/>
          <inertial pos="0 0 {fp_z:.17g}" mass="{af.m_F:.17g}" diaginertia="{_vec(af.J_F)}"/>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
{motors}
    <motor name="tau_r" joint="alpha_r_hinge" gear="-1"/>
    <motor name="tau_p" joint="alpha_p_hinge" gear="-1"/>
  </actuator>
</mujoco>
"""
    return mujoco.MjModel.from_xml_string(xml)


def _euler(q) -> tuple[float, float, float]:
    w, x, y, z = q
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def simulate(af: Airframe, inputs: np.ndarray, rate: float = 100.0, timestep: float = 1e-5,
             init: dict | None = None, start=(0.0, 0.0, -10.0)) -> np.ndarray:
    """Replay ``inputs`` (N×7: t,F1..F4,tau_r,tau_p; each row holds until the
    next, the last t ends the run) in MuJoCo; returns rows of
    t,x,y,z,roll,pitch,yaw,alpha_r,alpha_p at ``rate`` Hz, as ``sim_vehicle.replay``.
    Input switches and samples must lie on the ``timestep`` grid."""
    model = build_model(af, timestep)
    data = mujoco.MjData(model)
    init = init or {}
    data.qpos[0:3] = start
    data.qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
    data.qpos[7] = -init.get("alpha_r", 0.0)
    data.qpos[8] = -init.get("alpha_p", 0.0)
    mujoco.mj_forward(model, data)
    inputs = np.asarray(inputs, float)
    t0, t_end = inputs[0, 0], inputs[-1, 0]
    n_total = int(round((t_end - t0) / timestep))
    per_sample = int(round(1.0 / (rate * timestep)))
    switch = {int(round((t - t0) / timestep)): i for i, t in enumerate(inputs[:, 0])}
    marks = sorted(set(range(0, n_total + 1, per_sample)) | set(k for k in switch if k <= n_total))
    out = []
    k = 0
    for m in marks:
        if m > k:
            mujoco.mj_step(model, data, nstep=m - k)  # inputs constant in between
            k = m
        if k % per_sample == 0:
            out.append([t0 + k * timestep, *data.qpos[0:3], *_euler(data.qpos[3:7]),
                        -data.qpos[7], -data.qpos[8]])
        if k in switch:
            data.ctrl[:] = inputs[switch[k], 1:7]
    return np.array(out)
