"""Signal converter: control allocation by one effectiveness matrix (paper §III-A).

u = [τ_1, τ_2, τ_3, F_T] (N m, N m, N m, N) is produced by the augmented input
c_aug = [F_1..F_4, d_1, d_2] (N, m) through A_aug(F_T) (paper Eq. 11–12, SPEC
§2 conventions). Every flight configuration is a choice of columns (PX4
style: a failed motor is a removed column, not a special mixer):

- nominal: the four motors (A_0, the CoG held at zero by the servos);
- motor k failed: the three others plus the CoG coordinate on k's arm axis
  (d_2 for k = 2, 4 — Mode 1; d_1 for k = 1, 3 — Mode 2): A_k = A_aug E_k;
- two adjacent motors failed: the two others plus d_1 and d_2 (A_jk);
- two opposite motors: rank 3, refused with :class:`AllocationError`.

The same solver also handles a CoG that is *given* rather than commanded
(during the planned CoG slew of the transition): those columns move to the
right-hand side and the remaining, over-determined system is solved in the
weighted least-squares sense, so the lowest-priority axis (yaw) yields.

Saturation: a thrust is never negative nor above F_max. When the exact
solution does not fit, yaw yields first (its demand is scaled down), then
roll and pitch together, and collective thrust is clipped last.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from t3link.airframe import Airframe

__all__ = ["AllocationError", "Configuration", "Allocation", "a_aug", "configuration_for",
           "allocate", "COL_D1", "COL_D2", "YIELD_ORDER"]

COL_D1, COL_D2 = 4, 5  # CoG columns of c_aug
YIELD_ORDER = ("yaw", "roll+pitch", "thrust")  # which axis gives way first when saturated


class AllocationError(ValueError):
    """The failure set leaves the allocation rank-deficient."""


def a_aug(af: Airframe, F_T: float) -> np.ndarray:
    """A_aug(F_T) (4×6): rows τ_1, τ_2, τ_3, F_T; columns F_1..F_4, d_1, d_2."""
    l, bk = af.l, af.b_over_k
    return np.array([
        [0.0, l, 0.0, -l, 0.0, F_T],
        [l, 0.0, -l, 0.0, -F_T, 0.0],
        [bk, -bk, bk, -bk, 0.0, 0.0],
        [1.0, 1.0, 1.0, 1.0, 0.0, 0.0],
    ])


@dataclass(frozen=True)
class Configuration:
    """Which columns of c_aug the allocator may use."""
    failed: frozenset[int] = frozenset()  # motors 1..4
    columns: tuple[int, ...] = (0, 1, 2, 3)  # indices into c_aug
    mode: int = 0  # 0 nominal, 1 / 2 single failure (paper Mode i), 3 dual

    @property
    def cog_columns(self) -> tuple[int, ...]:
        return tuple(c for c in self.columns if c >= COL_D1)


def configuration_for(failed) -> Configuration:
    """The allocation configuration for a set of failed motors (1..4)."""
    failed = frozenset(int(k) for k in failed)
    if not failed <= {1, 2, 3, 4}:
        raise AllocationError(f"motor numbers must be 1..4, got {sorted(failed)}")
    motors = tuple(m - 1 for m in (1, 2, 3, 4) if m not in failed)
    if not failed:
        return Configuration(failed, motors, 0)
    if len(failed) == 1:
        (k,) = failed
        # motors 2, 4 sit on the y arm: their roll torque is replaced by d_2 (Mode 1)
        col, mode = (COL_D2, 1) if k in (2, 4) else (COL_D1, 2)
        return Configuration(failed, motors + (col,), mode)
    if len(failed) == 2:
        if failed in ({1, 3}, {2, 4}):
            j, k = sorted(failed)
            raise AllocationError(
                f"motors {j} and {k} are opposite: A_{j}{k} has rank 3, so roll, pitch, yaw and "
                "thrust cannot all be controlled (the CoG can replace one torque per arm axis only)")
        return Configuration(failed, motors + (COL_D1, COL_D2), 3)
    raise AllocationError(f"{len(failed)} failed motors leave fewer than 2 thrusters: not flyable")


@dataclass
class Allocation:
    thrust: np.ndarray  # N per motor (0 for failed motors)
    cog: np.ndarray  # m, (d_1, d_2) desired CoG offset
    achieved: np.ndarray  # u actually produced by (thrust, cog), N m / N
    yielded: tuple[str, ...] = field(default_factory=tuple)  # axes scaled down by saturation


YAW_WEIGHT = 0.05  # row weight of yaw against 1 for roll, pitch, thrust: yaw yields when over-determined


def _solve(A: np.ndarray, rhs: np.ndarray, yaw_weight: float) -> np.ndarray:
    if A.shape[1] == A.shape[0]:
        return np.linalg.solve(A, rhs)
    w = np.array([1.0, 1.0, yaw_weight, 1.0])
    return np.linalg.lstsq(w[:, None] * A, w * rhs, rcond=None)[0]


def allocate(af: Airframe, u_d, config: Configuration, F_T: float | None = None,
             cog_given: dict[int, float] | None = None, cog_hold=(0.0, 0.0),
             yaw_weight: float = YAW_WEIGHT) -> Allocation:
    """Solve A(F_T) c = u_d for the columns of ``config``.

    ``F_T`` (N) parameterises A_aug (default: the demanded thrust u_d[3], as
    paper Eq. 20). ``cog_given`` maps CoG columns (COL_D1, COL_D2) to a known
    offset (m) that the allocator must take as it is instead of commanding it.
    CoG coordinates the configuration does not use are held at ``cog_hold``.
    ``yaw_weight`` weighs the yaw row when the system is over-determined.
    """
    u_d = np.asarray(u_d, dtype=float)
    F_T = float(u_d[3] if F_T is None else F_T)
    F_T = max(F_T, 0.1 * af.M * 9.81)  # A_k is singular at zero thrust; never fly there anyway
    A = a_aug(af, F_T)
    given = dict(cog_given or {})
    free = [c for c in config.columns if c not in given]
    fixed_cols = list(given)
    cog = np.array(cog_hold, dtype=float)
    for c, v in given.items():
        cog[c - COL_D1] = v

    def solve(u):
        rhs = u - A[:, fixed_cols] @ np.array([given[c] for c in fixed_cols]) if fixed_cols else u.copy()
        sol = _solve(A[:, free], rhs, yaw_weight)
        c_aug = np.zeros(6)
        c_aug[COL_D1:] = cog
        for col, val in zip(free, sol):
            c_aug[col] = val
        return c_aug

    def fits(c_aug):
        F = c_aug[:4]
        return bool(np.all(F >= -1e-9) and np.all(F <= af.F_max + 1e-9))

    c_aug = solve(u_d)
    yielded: list[str] = []
    if not fits(c_aug):
        # yaw yields first, then roll and pitch together; bisection on the scale
        for axes, name in (((2,), "yaw"), ((0, 1), "roll+pitch")):
            u_try = u_d.copy()
            u_try[list(axes)] = 0.0
            if not fits(solve(u_try)):
                u_d = u_try
                yielded.append(name)
                continue
            lo, hi = 0.0, 1.0
            for _ in range(20):
                mid = 0.5 * (lo + hi)
                u_mid = u_d.copy()
                u_mid[list(axes)] *= mid
                lo, hi = (mid, hi) if fits(solve(u_mid)) else (lo, mid)
            u_d = u_d.copy()
            u_d[list(axes)] *= lo
            yielded.append(name)
            break
        c_aug = solve(u_d)
        if not fits(c_aug):
            yielded.append("thrust")
    F = np.clip(c_aug[:4], 0.0, af.F_max)
    for k in config.failed:
        F[k - 1] = 0.0
    c_aug[:4] = F
    return Allocation(F, c_aug[COL_D1:].copy(), a_aug(af, F.sum()) @ c_aug, tuple(yielded))
