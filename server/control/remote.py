"""The coupling split in two: one half per station, the other side's signals arriving late.

With the master (display) and the slave (robot finger) on two stations (issue 17), each station
runs its own 1 kHz loop and sees the other side only through `RemoteSignals` that arrive tens to
hundreds of milliseconds late, jittered, some lost. This module is the pure half of that: each
station calls, every tick,

    cmd = side.step(local_reading, latest_remote_signals_or_None, now_s)
    link.send(side.signals(local_reading, now_s))

`MasterCoupling` and `SlaveCoupling` reuse the one-host controllers unchanged (schemes.py's
four-channel schemes, rendering.py's impedance rendering): each station runs the whole bilateral
controller, feeds it its own reading for its own side and the remote signals for the other, and
keeps only its own side's command. So with zero delay a split pair computes exactly what the
one-host controller computes (tests/server/control/test_remote.py checks it tick by tick).

Schemes (`REMOTE_COUPLINGS`): the seed's four (schemes.COUPLINGS), each over the delayed signals,
and `model-mediated`: the slave identifies the object from its own contact transient (rendering.py:
the robot holds its face at its contact temperature and fits T_s = T0 + J_s/e + Rc q) and sends the
estimate (object temperature T0, effusivity e, nearest catalogue material); the master renders that
model locally with the impedance rendering, each estimate blended in as it arrives
(`ESTIMATE_SMOOTHING_S`). Only model parameters cross the link, no loop is closed through it, so
delay can postpone the sensation but cannot destabilise it.

Invariants (units: deg C, W, s; time on the receiver's axis):

* `remote` None, non-finite, older than `max_age_s` or more than `FUTURE_TOLERANCE_S` in the
  future is *stale*: the master holds the thermal neutral zone (its neutral regulation, 29-35 C,
  ramping at 1 C/s, bumpless), the slave regulates its face to the neutral setpoint as it does
  out of contact. Neither side ever acts on stale data.
* A command is a current of at most `max_current_a` (the controllers clip); the station's
  Supervisor (supervisor.py, limits.py) still filters every command - this module never bypasses
  it and never needs to: it has no path to the drives but its return value.
* `RemoteSignals.exergy_in_j` is the sender's cumulative exergy received from its environment
  (passivity.py); 0 when the sender does not run the guard.

Pure: no clock (time is `now_s`), no I/O; imports drivers.base, drivers.sim.materials (the
catalogue, for the material's name) and server.control only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from drivers.base import ChannelReading, DriveCommand, Side
from drivers.sim.materials import MATERIALS
from server.control.fourchannel import LOOPS
from server.control.limits import NEUTRAL_MAX_C, NEUTRAL_MIN_C, check_neutral
from server.control.passivity import DEFAULT_DEAD_C, ExergyGuard
from server.control.rendering import NAME as RENDERING
from server.control.rendering import ImpedanceRendering
from server.control.schemes import COUPLINGS, CouplingController, GainsLike

MODEL_MEDIATED = "model-mediated"
REMOTE_COUPLINGS: tuple[str, ...] = (*COUPLINGS, MODEL_MEDIATED)
"""What `MasterCoupling` / `SlaveCoupling` accept: the seed's four and `model-mediated`."""

#: Oldest remote signals a side still acts on, s. Above the largest one-way delay the issue asks
#: for (500 ms + 10 % jitter); the link's own watchdog (server/remote) takes the drives off on a
#: lost link, this only keeps a slow link from driving on old data.
DEFAULT_MAX_AGE_S = 1.0
#: Signals stamped this far ahead of the receiver's clock are accepted (clock-offset estimation
#: error); beyond it the mapping is wrong and the signals are stale.
FUTURE_TOLERANCE_S = 0.05
#: Time constant with which the master blends a new object estimate into the model it renders, s:
#: an estimate that jumps would step the rendered surface (and its feed-forward) otherwise.
ESTIMATE_SMOOTHING_S = 0.1


@dataclass(frozen=True, slots=True)
class RemoteSignals:
    """One side's coupling signals, as the other side receives them.

    time_s: when the sender sampled them, on the *receiver's* time axis (the sender's clock
    mapped through the estimated offset; the link does the mapping), s.
    temp_c: the sender's contact-face temperature, deg C (display surface / robot fingertip).
    flux_w: the sender's heat flux, W, with drivers/base.py's signs (master: finger -> display;
    slave: robot -> object).
    contact: the slave's contact switch (the master sends its own, normally False).
    material: the slave's identified catalogue material (nearest effusivity), or None.
    object_temp_c, effusivity: the slave's object estimate (deg C, W s^0.5 m^-2 K^-1) in
    model-mediated mode once it is ready, else None.
    exergy_in_j: cumulative exergy the sender received from its environment, J (passivity.py).
    """

    time_s: float
    temp_c: float
    flux_w: float
    contact: bool
    material: str | None
    object_temp_c: float | None = None
    effusivity: float | None = None
    exergy_in_j: float = 0.0

    def age_s(self, now_s: float) -> float:
        """How old the signals are at receiver time `now_s`, s (negative: from the future)."""
        return now_s - self.time_s

    def as_dict(self) -> dict[str, Any]:
        return {
            "time_s": self.time_s,
            "temp_c": self.temp_c,
            "flux_w": self.flux_w,
            "contact": self.contact,
            "material": self.material,
            "object_temp_c": self.object_temp_c,
            "effusivity": self.effusivity,
            "exergy_in_j": self.exergy_in_j,
        }


def usable(remote: RemoteSignals | None, now_s: float, max_age_s: float) -> bool:
    """True when `remote` may be acted on at `now_s` (module docstring: else it is stale)."""
    if remote is None:
        return False
    if not (math.isfinite(remote.temp_c) and math.isfinite(remote.flux_w)):
        return False
    age = now_s - remote.time_s
    return -FUTURE_TOLERANCE_S <= age <= max_age_s


def nearest_material(effusivity: float) -> str | None:
    """The catalogue material (skin excluded) nearest in log-effusivity, or None if not finite."""
    if not (math.isfinite(effusivity) and effusivity > 0):
        return None
    best, dist = None, math.inf
    for name, m in MATERIALS.items():
        if name == "skin":
            continue
        d = abs(math.log(m.effusivity / effusivity))
        if d < dist:
            best, dist = name, d
    return best


def _reading(side: Side, now_s: float, temp_c: float, flux_w: float, contact: bool) -> Any:
    return ChannelReading(
        side=side,
        board_time_s=now_s,
        face_temp_c=temp_c,
        plate_temp_c=temp_c,
        flux_w=flux_w,
        current_a=0.0,
        voltage_v=0.0,
        contact=contact,
    )


def _check_coupling(coupling: str) -> None:
    if coupling not in REMOTE_COUPLINGS:
        raise ValueError(f"unknown coupling {coupling!r}; known: {', '.join(REMOTE_COUPLINGS)}")


class _Half:
    """What both halves share: the whole bilateral controller, the staleness rule."""

    side: Side

    def __init__(
        self,
        coupling: str,
        *,
        rate_hz: float,
        gains: GainsLike | None = None,
        neutral_c: float = 32.0,
        max_age_s: float = DEFAULT_MAX_AGE_S,
        guard: bool = False,
        dead_c: float = DEFAULT_DEAD_C,
    ) -> None:
        _check_coupling(coupling)
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be a positive number of hertz, got {rate_hz!r}")
        if not (math.isfinite(max_age_s) and max_age_s > 0):
            raise ValueError(f"max_age_s must be > 0 s, got {max_age_s!r}")
        self.coupling = coupling
        self.rate_hz = float(rate_hz)
        self.dt_s = 1.0 / self.rate_hz
        self.max_age_s = float(max_age_s)
        self._neutral_c = check_neutral(neutral_c)
        self._core: CouplingController | ImpedanceRendering
        if coupling == MODEL_MEDIATED:
            self._core = ImpedanceRendering(rate_hz=rate_hz, neutral_c=neutral_c, name=RENDERING)
            if gains:
                self._core.set_gains(gains)
        else:
            self._core = CouplingController(
                coupling, rate_hz=rate_hz, gains=gains, neutral_c=neutral_c
            )
        self.remote_ok = False  # did the last step have usable remote signals?
        self.dead_c = float(dead_c)
        #: The exergy passivity guard (passivity.py) when on, against the dead state `dead_c`.
        self.guard = ExergyGuard(self.dt_s, dead_c) if guard else None

    def set_guard(self, on: bool) -> None:
        """Switch the exergy guard on (its ledgers from zero, as after a reset) or off. The
        peer's half switches when the station's `control` reaches it (one-way delay later);
        meanwhile a guard that hears no E_in from the peer only delivers the allowance: the
        rendering is limited for that time, never the safety."""
        if on and self.guard is None:
            self.guard = ExergyGuard(self.dt_s, self.dead_c)
        elif not on:
            self.guard = None

    @property
    def mode(self) -> str:
        """The controller's mode ("neutral", "coupled", "rendering"); "stale" on stale input."""
        return self._core.mode if self.remote_ok else "stale"

    @property
    def controller(self) -> CouplingController | ImpedanceRendering:
        """The bilateral controller this half runs (read-only use: gains, mode, estimate)."""
        return self._core

    @property
    def neutral_c(self) -> float:
        return self._neutral_c

    def set_neutral(self, temp_c: float) -> None:
        """Move the neutral setpoint (29-35 C); ValueError/LimitsError outside."""
        self._neutral_c = check_neutral(temp_c)
        self._core.set_neutral(temp_c)

    def set_gains(self, gains: Any = None, **loops: Any) -> None:
        self._core.set_gains(gains, **loops)

    def reset(self) -> None:
        """Back to neutral regulation from scratch (after a trip, a reconnection)."""
        self._core.reset()
        self.remote_ok = False
        if self.guard is not None:
            self.guard.reset()

    def _heat_in_w(self, local: ChannelReading) -> float:
        """Heat into the teleoperator through this side's port, W (passivity.py)."""
        return local.flux_w if self.side is Side.MASTER else -local.flux_w

    def _guarded(
        self, local: ChannelReading, remote: RemoteSignals | None, cmd: DriveCommand
    ) -> DriveCommand:
        """The passivity controller: scale the current by alpha (0 A: a passive Peltier)."""
        g = self.guard
        if g is None:
            return cmd
        g.observe(self._heat_in_w(local), local.face_temp_c)
        alpha = g.update(remote.exergy_in_j if remote is not None and self.remote_ok else 0.0)
        if alpha >= 1.0 or not cmd.enabled:
            return cmd
        return DriveCommand.current(alpha * cmd.value)

    def signals(self, local: ChannelReading, now_s: float) -> RemoteSignals:
        """What this side sends the other for this tick, stamped `now_s` (sender's clock)."""
        return RemoteSignals(
            time_s=now_s,
            temp_c=local.face_temp_c,
            flux_w=local.flux_w,
            contact=bool(local.contact),
            material=None,
            exergy_in_j=self.guard.exergy_in_j if self.guard is not None else 0.0,
        )


class MasterCoupling(_Half):
    """The display station's half: `step(display_reading, slave_signals, now_s) -> command`."""

    side = Side.MASTER

    def __init__(self, coupling: str, **kwargs: Any) -> None:
        super().__init__(coupling, **kwargs)
        self._object: tuple[float, float] | None = None  # smoothed (T0 C, ln e)

    def reset(self) -> None:
        super().reset()
        self._object = None

    def step(
        self, local: ChannelReading, remote: RemoteSignals | None, now_s: float
    ) -> DriveCommand:
        """The display's command for this tick.

        local: the display's own reading; remote: the latest signals received from the slave
        (None if none yet); now_s: this station's time, on the axis `remote.time_s` is mapped to.
        Stale remote -> the neutral-zone hold (module docstring).
        """
        ok = usable(remote, now_s, self.max_age_s)
        self.remote_ok = ok
        t_m = local.face_temp_c
        if not ok or remote is None:
            slave = _reading(Side.SLAVE, now_s, t_m, 0.0, False)
            self._object = None
        elif isinstance(self._core, ImpedanceRendering):
            contact = remote.contact and self._take_estimate(remote)
            slave = _reading(Side.SLAVE, now_s, remote.temp_c, remote.flux_w, contact)
        else:
            slave = _reading(Side.SLAVE, now_s, remote.temp_c, remote.flux_w, remote.contact)
        cmd_m, _ = self._core.update(local, slave)
        return self._guarded(local, remote, cmd_m)

    def _take_estimate(self, remote: RemoteSignals) -> bool:
        """Blend the remote object estimate into the rendered model; False if there is none."""
        assert isinstance(self._core, ImpedanceRendering)
        t0, e = remote.object_temp_c, remote.effusivity
        if t0 is None or e is None or not (math.isfinite(t0) and math.isfinite(e) and e > 0):
            return self._object is not None
        lo, hi = self._core.estimate.E_RANGE
        log_e = math.log(min(hi, max(lo, e)))
        if self._object is None:
            self._object = (t0, log_e)
        else:
            a = 1.0 - math.exp(-self.dt_s / ESTIMATE_SMOOTHING_S)
            ot, oe = self._object
            self._object = (ot + a * (t0 - ot), oe + a * (log_e - oe))
        ot, oe = self._object
        self._core.set_object(ot, min(hi, max(lo, math.exp(oe))))
        return True

    @property
    def rendered_object(self) -> tuple[float, float] | None:
        """(T0 C, effusivity) the master renders now in model-mediated mode, else None."""
        if self._object is None:
            return None
        return self._object[0], math.exp(self._object[1])


class SlaveCoupling(_Half):
    """The robot station's half: `step(robot_reading, master_signals, now_s) -> command`."""

    side = Side.SLAVE

    def step(
        self, local: ChannelReading, remote: RemoteSignals | None, now_s: float
    ) -> DriveCommand:
        """The robot's command for this tick.

        local: the robot finger's own reading (its contact switch included); remote: the latest
        signals received from the master. Stale remote -> the robot regulates its face to the
        neutral setpoint, in or out of contact (module docstring).
        """
        ok = usable(remote, now_s, self.max_age_s)
        self.remote_ok = ok
        if not ok or remote is None:
            master = _reading(Side.MASTER, now_s, self._neutral_c, 0.0, False)
            local = _reading(Side.SLAVE, now_s, local.face_temp_c, local.flux_w, False)
        else:
            t_m = remote.temp_c
            if isinstance(self._core, ImpedanceRendering):
                # the rendering's slave follows the display only out of contact, inside the zone
                t_m = min(NEUTRAL_MAX_C, max(NEUTRAL_MIN_C, t_m))
            master = _reading(Side.MASTER, now_s, t_m, remote.flux_w, False)
        _, cmd_s = self._core.update(master, local)
        return self._guarded(local, remote, cmd_s)

    def signals(self, local: ChannelReading, now_s: float) -> RemoteSignals:
        base = super().signals(local, now_s)
        core = self._core
        if not isinstance(core, ImpedanceRendering) or core.mode != "rendering":
            return base
        est = core.estimate
        if not est.ready:
            return base
        return RemoteSignals(
            time_s=base.time_s,
            temp_c=base.temp_c,
            flux_w=base.flux_w,
            contact=base.contact,
            material=nearest_material(est.effusivity),
            object_temp_c=est.temp0_c,
            effusivity=est.effusivity,
            exergy_in_j=base.exergy_in_j,
        )


def make_pair(coupling: str, **kwargs: Any) -> tuple[MasterCoupling, SlaveCoupling]:
    """A master half and a slave half of one scheme, built alike (kwargs: `_Half`'s)."""
    return MasterCoupling(coupling, **kwargs), SlaveCoupling(coupling, **kwargs)


__all__ = [
    "DEFAULT_MAX_AGE_S",
    "LOOPS",
    "MODEL_MEDIATED",
    "REMOTE_COUPLINGS",
    "MasterCoupling",
    "RemoteSignals",
    "SlaveCoupling",
    "make_pair",
    "nearest_material",
    "usable",
]
