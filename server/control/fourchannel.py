"""The four-channel thermal teleoperator (seed Fig. 9, after Lawrence 1993) and its neutral mode.

Variables, by the seed's analogy (section III): temperature T is the effort, heat flux phi the
flow. `m` is the master (thermal display under the finger), `s` the slave (robot finger).
Sign conventions are drivers/base.py's (seed eqs. 8 and 11): phi_m is heat from the finger into
the display, phi_s heat from the robot finger into the object.

Lawrence's four feed-forward channels, here gains (0 = channel absent):

    C1: master flow  -> slave     (phi_m is the slave's flux reference)
    C2: slave effort -> master    (T_s is the master's temperature reference)
    C3: master effort -> slave    (T_m is the slave's temperature reference)
    C4: slave flow   -> master    (phi_s is the master's flux reference)

and the local controllers Cm, Cs = kp + kd s + ki/s (one PID per side and variable). Each
non-zero channel closes a loop through the matching local controller:

    tau_m = Cm_T (C2 T_s - T_m) + Cm_phi (C4 phi_s - phi_m)
    tau_s = Cs_T (C3 T_m - T_s) + Cs_phi (C1 phi_m - phi_s)

With exactly one channel per side and unity gains this is the seed's eqs. 18-25 (schemes.py).
tau is turned into Peltier current with the physics of each sign convention (positive current
cools the contact face, drivers/base.py DriveMode.CURRENT):

* a temperature error > 0 asks for a warmer face: heating, current = -tau_T (gains in A/K);
* master flux error phi_s - phi_m > 0 asks the display to draw more heat from the finger: a
  cooler face, current = +tau_phi (gains in A/W);
* slave flux error phi_m - phi_s > 0 asks the robot to push more heat into the object: a warmer
  face, current = -tau_phi.

Before contact (and after release) the master is regulated in the thermal neutral zone (seed
section III-A: 29-35 C, default 32 C) by its temperature PID, and the slave follows the master's
face temperature (clamped to that zone) so the robot finger meets the object at a skin-like
temperature. The slave's contact switch starts the coupling law; release returns to neutral.
Both switches are bumpless: each newly active PID is `track`ed to the current its side was
already drawing, and on release the neutral setpoint ramps from the display's present
temperature to neutral at `neutral_ramp_c_per_s` (default 1 C/s, the QST ramp rate).

Pure: no clock (the period is dt_s), no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from drivers.base import ChannelReading, DriveCommand
from server.control.limits import NEUTRAL_MAX_C, NEUTRAL_MIN_C, check_neutral
from server.control.pid import PID, PIDGains


@dataclass(frozen=True, slots=True)
class Channels:
    """Feed-forward channel gains C1..C4 (dimensionless; 0 disables the channel)."""

    c1: float = 0.0
    c2: float = 0.0
    c3: float = 0.0
    c4: float = 0.0


@dataclass(frozen=True, slots=True)
class CouplingGains:
    """Local controller gains: temperature loops in A/K (ki A/(K s), kd A s/K), flux in A/W."""

    master_temp: PIDGains
    master_flux: PIDGains
    slave_temp: PIDGains
    slave_flux: PIDGains

    def as_dict(self) -> dict[str, dict[str, float]]:
        return {f.name: getattr(self, f.name).as_dict() for f in fields(self)}


LOOPS = ("master_temp", "master_flux", "slave_temp", "slave_flux")


class FourChannel:
    """A bilateral controller: `update(master, slave) -> (cmd_master, cmd_slave)` each period."""

    def __init__(
        self,
        channels: Channels,
        gains: CouplingGains,
        *,
        dt_s: float,
        max_current_a: float = 2.5,
        neutral_c: float = 32.0,
        neutral_ramp_c_per_s: float = 1.0,
        name: str = "four-channel",
    ) -> None:
        if not (math.isfinite(max_current_a) and max_current_a > 0):
            raise ValueError(f"max_current_a must be > 0, got {max_current_a!r}")
        if not (math.isfinite(neutral_ramp_c_per_s) and neutral_ramp_c_per_s > 0):
            raise ValueError(f"neutral_ramp_c_per_s must be > 0, got {neutral_ramp_c_per_s!r}")
        self.name = name
        self.channels = channels
        self.dt_s = float(dt_s)
        self.max_current_a = float(max_current_a)
        self.neutral_ramp_c_per_s = float(neutral_ramp_c_per_s)
        self._neutral_c = check_neutral(neutral_c)
        lim = self.max_current_a
        self._pids = {
            loop: PID(getattr(gains, loop), self.dt_s, out_min=-lim, out_max=lim) for loop in LOOPS
        }
        self._gains = gains
        self.reset()

    # -- public state -------------------------------------------------------------------------
    @property
    def coupled(self) -> bool:
        """True while the coupling law runs (slave in contact); False in neutral regulation."""
        return self._coupled

    @property
    def mode(self) -> str:
        return "coupled" if self._coupled else "neutral"

    @property
    def neutral_c(self) -> float:
        return self._neutral_c

    @property
    def neutral_setpoint_c(self) -> float:
        """The ramping setpoint the neutral regulation is following now (nan before the start)."""
        return self._sp_c

    @property
    def gains(self) -> CouplingGains:
        return self._gains

    def reset(self) -> None:
        """Back to neutral regulation from scratch; the setpoint ramps from the next reading."""
        for pid in self._pids.values():
            pid.reset()
        self._coupled = False
        self._sp_c = math.nan
        self._last_a = (0.0, 0.0)

    def set_gains(self, gains: CouplingGains) -> None:
        """New local-controller gains, bumplessly (each PID keeps its present output)."""
        for loop in LOOPS:
            self._pids[loop].set_gains(getattr(gains, loop))
        self._gains = gains

    def set_neutral(self, temp_c: float) -> None:
        """Move the neutral setpoint (29-35 C); the regulation ramps there, it does not step."""
        self._neutral_c = check_neutral(temp_c)

    # -- the law ------------------------------------------------------------------------------
    def update(
        self, master: ChannelReading, slave: ChannelReading
    ) -> tuple[DriveCommand, DriveCommand]:
        t_m, t_s = master.face_temp_c, slave.face_temp_c
        phi_m, phi_s = master.flux_w, slave.flux_w
        if not all(math.isfinite(v) for v in (t_m, t_s, phi_m, phi_s)):
            # Nothing sensible to do with bad data; the supervisor trips on it. Start afresh later.
            self.reset()
            return DriveCommand.off(), DriveCommand.off()
        if math.isnan(self._sp_c):
            self._sp_c = t_m
        contact = bool(slave.contact)
        if contact and not self._coupled:
            self._enter_coupled(t_m, t_s, phi_m, phi_s)
        elif not contact and self._coupled:
            self._enter_neutral(t_m, t_s)

        if self._coupled:
            i_m, i_s = self._coupled_currents(t_m, t_s, phi_m, phi_s)
        else:
            i_m, i_s = self._neutral_currents(t_m, t_s)
        lim = self.max_current_a
        i_m = min(lim, max(-lim, i_m))
        i_s = min(lim, max(-lim, i_s))
        self._last_a = (i_m, i_s)
        return DriveCommand.current(i_m), DriveCommand.current(i_s)

    def _ramp_setpoint(self) -> float:
        step = self.neutral_ramp_c_per_s * self.dt_s
        delta = self._neutral_c - self._sp_c
        self._sp_c += max(-step, min(step, delta))
        return self._sp_c

    def _slave_neutral_ref(self, t_m: float) -> float:
        return min(NEUTRAL_MAX_C, max(NEUTRAL_MIN_C, t_m))

    def _neutral_currents(self, t_m: float, t_s: float) -> tuple[float, float]:
        sp = self._ramp_setpoint()
        i_m = -self._pids["master_temp"].update(sp, t_m)
        i_s = -self._pids["slave_temp"].update(self._slave_neutral_ref(t_m), t_s)
        return i_m, i_s

    def _coupled_currents(
        self, t_m: float, t_s: float, phi_m: float, phi_s: float
    ) -> tuple[float, float]:
        c = self.channels
        p = self._pids
        i_m = 0.0
        i_s = 0.0
        if c.c2:
            i_m -= p["master_temp"].update(c.c2 * t_s, t_m)  # eqs. 22, 24
        if c.c4:
            i_m += p["master_flux"].update(c.c4 * phi_s, phi_m)  # eqs. 18, 20
        if c.c3:
            i_s -= p["slave_temp"].update(c.c3 * t_m, t_s)  # eqs. 21, 23
        if c.c1:
            i_s -= p["slave_flux"].update(c.c1 * phi_m, phi_s)  # eqs. 19, 25
        return i_m, i_s

    def _enter_coupled(self, t_m: float, t_s: float, phi_m: float, phi_s: float) -> None:
        """Contact made: hand each side's present current to the loops of the coupling law."""
        self._coupled = True
        c = self.channels
        i_m, i_s = self._last_a
        # (loop, sign from PID output to current, setpoint, measurement), in hand-over order
        master = [
            ("master_temp", -1.0, c.c2 * t_s, t_m, c.c2),
            ("master_flux", +1.0, c.c4 * phi_s, phi_m, c.c4),
        ]
        slave = [
            ("slave_temp", -1.0, c.c3 * t_m, t_s, c.c3),
            ("slave_flux", -1.0, c.c1 * phi_m, phi_s, c.c1),
        ]
        for side_loops, current in ((master, i_m), (slave, i_s)):
            remaining = current
            for loop, sign, sp, y, gain in side_loops:
                if not gain:
                    continue
                self._pids[loop].track(sign * remaining, sp, y)
                remaining = 0.0

    def _enter_neutral(self, t_m: float, t_s: float) -> None:
        """Contact broken: neutral regulation takes over from here, ramping from T_m."""
        self._coupled = False
        i_m, i_s = self._last_a
        self._sp_c = t_m
        self._pids["master_temp"].track(-i_m, t_m, t_m)
        self._pids["slave_temp"].track(-i_s, self._slave_neutral_ref(t_m), t_s)
