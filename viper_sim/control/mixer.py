"""Mixer: collective thrust and body torques -> four motor thrusts, saturation-aware.

When the request does not fit in [0, max_thrust] per motor, attitude authority wins
over collective thrust (as in PX4's airmode-less mixer): roll/pitch torques are kept
(scaled down only if their spread alone exceeds the motor range), yaw torque is
reduced first, then the collective is shifted so that every motor is in range.
"""

from __future__ import annotations

import numpy as np

from viper_sim.sim.airframe import Airframe

_SPREAD_TOL = 1e-9  # N: far below any motor's resolution, far above float rounding


class Mixer:
    def __init__(self, airframe: Airframe) -> None:
        B = airframe.allocation
        self.B = B
        self.B_inv = np.linalg.inv(B)
        self._inv_T = np.ascontiguousarray(self.B_inv.T)      # f = u @ B_inv.T, u = [T, tx, ty, tz]
        self._col_T = self.B_inv[:, 0]
        self._cols_rp = self.B_inv[:, 1:3].T.copy()           # (2, 4)
        self._col_y = self.B_inv[:, 3]
        self.f_max = float(airframe.max_thrust)

    def mix(self, u: np.ndarray) -> np.ndarray:
        """u (n, 4) = [T, tau_x, tau_y, tau_z] (N, N m) -> motor thrusts (n, 4) in [0, f_max]."""
        f = u @ self._inv_T
        flat = f.ravel().tolist()                               # Python min/max beat numpy on 4n numbers
        if min(flat) >= 0.0 and max(flat) <= self.f_max:
            return f                                            # common case: nothing saturates
        return self._saturated(u)

    def _saturated(self, u: np.ndarray) -> np.ndarray:
        fmax = self.f_max
        f_rp = u[:, 1:3] @ self._cols_rp                        # (n, 4) roll/pitch part
        spread_rp = f_rp.max(1) - f_rp.min(1)
        k_rp = np.where(spread_rp > fmax, fmax / np.maximum(spread_rp, 1e-12), 1.0)
        f_rp *= k_rp[:, None]
        spread_rp = np.minimum(spread_rp, fmax)
        f_y = u[:, 3:4] * self._col_y                           # (n, 4)
        f_att = f_rp + f_y
        spread = f_att.max(1) - f_att.min(1)
        # spread is convex in the yaw scale s, so s below keeps spread(s) <= fmax. When yaw leaves the
        # spread unchanged (max and min motors share its sign) spread == fmax up to rounding: the tolerance
        # keeps all of the yaw there instead of letting the last bit decide between all and none of it.
        over = spread > fmax + _SPREAD_TOL
        s = np.where(over, np.clip((fmax - spread_rp) / np.maximum(spread - spread_rp, 1e-12), 0, 1), 1.0)
        f_att = f_rp + s[:, None] * f_y
        f = u[:, 0:1] * self._col_T + f_att
        lo, hi = f.min(1), f.max(1)
        shift = np.where(lo < 0, -lo, 0.0) + np.where(hi > fmax, fmax - hi, 0.0)
        return np.clip(f + shift[:, None], 0.0, fmax)
