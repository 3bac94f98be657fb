"""A discrete PID controller for a fixed control period, small and exact.

The seed's local controllers are C = kp + kd s + ki/s (section III-A). Discretised for a fixed
period dt (seconds), with e_k = r_k - y_k (setpoint minus measurement), one `update` computes:

    P_k = kp e_k
    I_k = I_{k-1} + ki dt e_k                       (backward rectangle; see anti-windup below)
    D_k = a D_{k-1} - b (y_k - y_{k-1}),  a = tau/(tau + dt),  b = kd/(tau + dt)
    u_k = clamp(P_k + I_k + D_k, out_min, out_max)

* Derivative on the measurement, not the error, so a setpoint step gives no derivative kick; it is
  the backward-Euler form of kd s / (tau s + 1) applied to -y (first-order filter, time constant
  `tau_d_s`; tau = 0 is the unfiltered difference kd (y_{k-1} - y_k)/dt). On the first update after
  a reset D_k = 0 (there is no previous measurement).
* Anti-windup by clamping (conditional integration): when the output with this step's
  integration would saturate and the error pushes further into that limit, the integrator keeps
  I_{k-1}.
* Bumpless transfer: `set_gains` re-bases the integrator so the output for the last error is
  unchanged; `track(output, setpoint, measurement)` initialises the integrator so the next output
  is `output` when the setpoint source changes (e.g. neutral regulation -> coupling law) or when
  another controller had the actuator.

Units are the caller's: gains map error units to output units (here mostly A per K or A per W).
No clock, no I/O: time enters only through dt (STYLE principle 6, as simple-pid's `dt`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class PIDGains:
    """kp [out/err], ki [out/(err s)], kd [out s/err], tau_d_s [s] (derivative filter)."""

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    tau_d_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "tau_d_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"PID gain {name} must be a finite number >= 0, got {value!r}")

    def as_dict(self) -> dict[str, float]:
        return {"kp": self.kp, "ki": self.ki, "kd": self.kd, "tau_d_s": self.tau_d_s}


class PID:
    """One loop. Call `update` exactly once per control period of `dt_s` seconds."""

    def __init__(
        self,
        gains: PIDGains,
        dt_s: float,
        *,
        out_min: float = -math.inf,
        out_max: float = math.inf,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
        if not out_min < out_max:
            raise ValueError(f"out_min ({out_min}) must be below out_max ({out_max})")
        self.dt_s = float(dt_s)
        self.out_min = float(out_min)
        self.out_max = float(out_max)
        self._gains = gains
        self.reset()

    @property
    def gains(self) -> PIDGains:
        return self._gains

    @property
    def output(self) -> float:
        """The last output (0 before the first update)."""
        return self._output

    @property
    def components(self) -> tuple[float, float, float]:
        """(P, I, D) of the last update, for logging and tests."""
        return self._p, self._i, self._d

    def reset(self) -> None:
        """Forget all history: integrator, derivative filter, last measurement and output."""
        self._i = 0.0
        self._d = 0.0
        self._p = 0.0
        self._y_prev: float | None = None
        self._e_prev = 0.0
        self._output = 0.0

    def update(self, setpoint: float, measurement: float) -> float:
        """Advance one period with setpoint r_k and measurement y_k; returns u_k."""
        g = self._gains
        dt = self.dt_s
        e = setpoint - measurement
        p = g.kp * e
        if self._y_prev is None:
            d = 0.0
        else:
            denom = g.tau_d_s + dt
            d = (g.tau_d_s / denom) * self._d - (g.kd / denom) * (measurement - self._y_prev)
        i = self._i + g.ki * dt * e
        u_raw = p + i + d
        if (u_raw > self.out_max and e > 0) or (u_raw < self.out_min and e < 0):
            i = self._i  # clamping anti-windup: do not integrate further into the limit
            u_raw = p + i + d
        self._p, self._i, self._d = p, i, d
        self._y_prev = measurement
        self._e_prev = e
        self._output = min(self.out_max, max(self.out_min, u_raw))
        return self._output

    def set_gains(self, gains: PIDGains) -> None:
        """Change the gains without a bump: the output for the last error stays the same."""
        old = self._gains
        if self._y_prev is not None:
            d_new = self._d * (gains.kd / old.kd) if old.kd > 0 else 0.0
            p_new = gains.kp * self._e_prev
            self._i += (self._p - p_new) + (self._d - d_new)
            self._p, self._d = p_new, d_new
        self._gains = gains

    def track(self, output: float, setpoint: float, measurement: float) -> None:
        """Bumpless transfer: make the next update (same setpoint and measurement) give `output`.

        The integrator absorbs output - kp e; the derivative filter restarts from the
        measurement, so it contributes nothing on that update.
        """
        output = min(self.out_max, max(self.out_min, output))
        e = setpoint - measurement
        self._p = self._gains.kp * e
        self._d = 0.0
        # update() adds ki dt e before it outputs; subtract it here so the first output is exact.
        self._i = output - self._p - self._gains.ki * self.dt_s * e
        self._y_prev = measurement
        self._e_prev = e
        self._output = output
