"""CoG geometry of the T³: relative attitude α ↔ CoG offset d_C (paper Eq. 7–8).

Derived from SPEC §2, not copied from the paper: the FP CoG sits at
``fp_sign``·d_F·z_FP from O_c, and R_TF = R_x(−α_r) R_y(−α_p), so in the TP frame

    d_C = (m_F (d_T z + R_x(−α_r) R_y(−α_p) (s d_F z)) + m_C d_T z) / M,  s = fp_sign.

Its x, y components are d_1 = s·(m_F d_F / M)·sin(−α_p) … worked out below,
and the inverse is exact (arcsin), valid on both airframes: on T³-Inverted
(s = −1) a positive d_2 needs a negative α_r, on T³-Upright a positive one.
"""
from __future__ import annotations

import math

import numpy as np

from t3link.airframe import Airframe

__all__ = ["cog_offset", "alpha_for_cog", "cog_gain", "reaction_ratio", "GeometryError"]


class GeometryError(ValueError):
    """The requested CoG offset is out of reach of the joint geometry."""


def cog_offset(af: Airframe, alpha_r: float, alpha_p: float) -> np.ndarray:
    """d_C (m, TP frame, from the TP CoG) for relative attitude α (rad).

    R_x(−a) R_y(−b) z = (−sin b, sin a cos b, cos a cos b).
    """
    s = af.fp_sign
    k = af.m_F * af.d_F * s / af.M
    sa, ca = math.sin(alpha_r), math.cos(alpha_r)
    sb, cb = math.sin(alpha_p), math.cos(alpha_p)
    d3 = ((af.m_F + af.m_C) * af.d_T) / af.M + k * ca * cb
    return np.array([-k * sb, k * sa * cb, d3])


def cog_gain(af: Airframe) -> float:
    """The reach ``s·m_F d_F / M`` (m): |d_1|, |d_2| ≤ |gain|."""
    return af.fp_sign * af.m_F * af.d_F / af.M


def alpha_for_cog(af: Airframe, d1: float, d2: float, limit: float | None = None) -> tuple[float, float]:
    """Relative attitude (α_r, α_p) in rad that puts the CoG at (d1, d2) in the TP plane.

    Exact inverse of :func:`cog_offset`: sin α_p = −d1/k, sin α_r = d2/(k cos α_p).
    ``limit`` (rad) clips the result to the joint range; without it an
    unreachable offset raises :class:`GeometryError`.
    """
    k = cog_gain(af)
    sp = -d1 / k
    if abs(sp) >= 1.0:
        if limit is None:
            raise GeometryError(f"CoG x offset {d1:.4f} m is beyond reach ({abs(k):.4f} m)")
        sp = math.copysign(0.999, sp)
    ap = math.asin(sp)
    sr = d2 / (k * math.cos(ap))
    if abs(sr) >= 1.0:
        if limit is None:
            raise GeometryError(f"CoG y offset {d2:.4f} m is beyond reach ({abs(k * math.cos(ap)):.4f} m)")
        sr = math.copysign(0.999, sr)
    ar = math.asin(sr)
    if limit is not None:
        ar, ap = max(-limit, min(limit, ar)), max(-limit, min(limit, ap))
    return ar, ap


def reaction_ratio(af: Airframe, alpha: float, axis: int = 0) -> float:
    """κ: how much of a relative-attitude change the TP takes when no external torque acts.

    Planar two-body model about one joint axis, CoG fixed, zero angular
    momentum: L = A·θ̇_T + B·θ̇_F with
    A = J_T + μ(d_T² + c), B = J_F + μ(d_F² + c), c = s·d_T·d_F·cos α,
    μ = m_T m_F / (m_T + m_F). Then θ̇_T = κ·α̇ with κ = B / (A + B), and
    θ_w = θ_T − κ·α is the attitude of the vehicle as a whole, which internal
    (servo) torques cannot change. With Table II κ ≈ 0.96: the light TP takes
    almost all of a servo swing, the heavy FP hardly moves. ``axis`` 0 is the roll joint
    (J_1 of both parts), 1 the pitch joint (J_2).
    """
    mu = af.m_T * af.m_F / (af.m_T + af.m_F)
    c = af.fp_sign * af.d_T * af.d_F * math.cos(alpha)
    A = af.J_T[axis] + mu * (af.d_T ** 2 + c)
    B = af.J_F[axis] + mu * (af.d_F ** 2 + c)
    return B / (A + B)
