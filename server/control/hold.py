"""Display hold: the master display regulated at a commanded temperature (method of limits).

QST thresholds (Rolke et al. 2006, DFNS protocol) ramp the thermode from a baseline until the
subject stops it. The experiment runner does the ramping (server/experiments/station.py sends
`display_setpoint {temp_c}` every step, then `{temp_c: null}`); this module only holds the
display face at the latest `temp_c` with one PID on the display's face temperature, with the
same sign convention and default gains as the coupling's neutral regulation
(server/control/fourchannel.py: `i_m = -PID(setpoint, T_m)`, positive current cools the face;
master_temp gains 1 A/K, 1 A/(K s)).

The hold replaces only the master's command, between `controller.update` and
`supervisor.filter` (server/control/loop.py): the supervisor's limits, rate limit and e-stop
act on it exactly as on the coupling's command. The slave keeps its controller's command.
Pure: no I/O, no clock; one `update` per control period.
"""

from __future__ import annotations

import math

from drivers.base import ChannelReading, DriveCommand
from server.control.pid import PID, PIDGains

#: Neutral regulation's master_temp gains (server/control/schemes.py `_TEMP`).
DEFAULT_HOLD_GAINS = PIDGains(kp=1.0, ki=1.0)


class DisplayHold:
    """Holds the display face at `setpoint_c` (C) with a current command in +-`max_current_a` A."""

    def __init__(
        self,
        setpoint_c: float,
        rate_hz: float,
        gains: PIDGains = DEFAULT_HOLD_GAINS,
        max_current_a: float = 2.5,
    ) -> None:
        self.max_current_a = float(max_current_a)
        self._pid = PID(gains, 1.0 / rate_hz, out_min=-max_current_a, out_max=max_current_a)
        self.setpoint_c = float(setpoint_c)

    def set(self, setpoint_c: float) -> None:
        """Move the held temperature (the caller ramps it; no bump in the integrator)."""
        self.setpoint_c = float(setpoint_c)

    def reset(self) -> None:
        """Integrator to zero (after a trip, so nothing carries over)."""
        self._pid.reset()

    def __call__(self, master: ChannelReading) -> DriveCommand:
        t_m = master.face_temp_c
        if not math.isfinite(t_m):
            self._pid.reset()
            return DriveCommand.off()
        return DriveCommand.current(-self._pid.update(self.setpoint_c, t_m))
