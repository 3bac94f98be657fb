"""Impedance rendering: the display shows the finger the object's own thermal impedance.

The seed's future work lists "thermal impedance shaping"; this is one. The seed's four laws copy
the robot's temperature or flux to the display, but the robot's contact is not a finger's (a
Peltier face behind 5e-4 m^2 K/W, not skin behind 3e-3), so what they copy is the wrong contact
(docs/couplings.md). Here the slave *identifies* the object and the master *renders* it:

- slave, in contact: holds its face at the temperature it had at contact (a step onto the object,
  the identification experiment) and fits, online, T_s = T0 + J_s/e + Rc q (contact_model.py:
  ObjectEstimate; J_s the half-integral of its own flux) -> the object's temperature T0 and
  effusivity e, whatever the robot's contact resistance;
- master, in contact: the surface a finger touching that object would meet, for the flux the real
  finger is giving the display now: T_ref = T0 + J_m/e (Duhamel on the semi-infinite body, J_m the
  half-integral of the measured finger flux phi_m since contact). The finger's own contact
  resistance is the same for the display as for the object, so a display surface at T_ref draws
  the finger's flux a bare touch would. T_ref is kept inside the physical contact range (between
  T0 and the display's temperature at contact: a real contact temperature lies between the two
  bodies'), and the display tracks it with a PI loop plus a feed-forward of the heat the face
  and sensor layer need to follow it (their capacities times dT_ref/dt, through alpha T of the
  module: peltier.py eq. 1 linearised), clipped by the supervisor like every command;
- `set_object(material temperature and effusivity)`: model-mediated rendering of a known or
  identified object (virtual materials, server.experiments' virtual stimuli): the estimate is
  replaced by the given values and the slave is left off.

Out of contact both sides do what the four-channel schemes do (fourchannel.py): the display is
held at the neutral setpoint (ramping 1 C/s), the robot follows the display inside the neutral
zone. Positive current cools the contact face (drivers/base.py).

Pure: standard library, server.control and drivers.base only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from drivers.base import ChannelReading, DriveCommand
from server.control.contact_model import HalfIntegrator, ObjectEstimate, object_surface_c
from server.control.limits import NEUTRAL_MAX_C, NEUTRAL_MIN_C, check_neutral
from server.control.pid import PID, PIDGains

NAME = "impedance"  # the slave identifies the object online; the master renders it
MODEL_NAME = "impedance-model"  # model-mediated: the object is given (identified, or virtual)
AREA_M2 = 15e-3 * 15e-3  # the display's contact area (seed II-E: 15 x 15 mm)
#: Feed-forward capacity of the display's face plate and sensor layer, J/K (drivers/sim's
#: PlantConfig: 0.6 J/K plate + 100 um of copper over 2.25 cm^2, REFERENCES.md section 2).
FACE_CAPACITY_J_PER_K = 0.68
SEEBECK_V_PER_K = 0.01252  # Table I module (peltier.py)
KELVIN = 273.15
#: The finger model of the rendering: skin effusivity (REFERENCES.md section 1: displays use
#: ~1,000-1,100; Jones & Ho 2008) and the fingertip's contact resistance on a hard smooth surface,
#: 3e-3 m^2 K/W (Ho & Jones 2006 via REFERENCES.md section 1: reproduces the ~5 C measured on
#: copper), the same on the display as on the object.
FINGER_EFFUSIVITY = 1100.0
FINGER_RESISTANCE_M2K_PER_W = 3e-3
#: The flux sensor's copper layer, J/K: 100 um of copper (rho c 3.44e6 J/(m^3 K), Incropera
#: Table A.1) over 2.25 cm^2 (drivers/sim/sensors.py HeatFluxSensor). The thermopile measures
#: the flux between this layer and the Peltier face; the contact flux differs from it by what
#: the layer stores, C dT/dt (0.08 J/K x 30 K/s = 2.3 W when the robot meets metal).
LAYER_CAPACITY_J_PER_K = 3.44e6 * 100e-6 * AREA_M2
SMOOTHING_S = 0.01  # both signals low-passed alike (first order) before they are used


class ContactFlux:
    """The flux across the contact from the sensed flux and the layer's temperature, W.

    side "slave" (sign -1): into the object = measured (face -> layer) - C dT/dt;
    side "master" (sign +1): from the finger = measured (layer -> face) + C dT/dt.
    Temperature and flux are low-passed by the same first-order filter (time constant
    SMOOTHING_S) first: the thermocouple's noise (~0.03 C rms) differentiated raw would swamp
    the correction, and filtering both alike keeps every linear relation between them (the
    half-integral model of contact_model.py included) exact. `temp_c` is the filtered
    temperature after `update`."""

    def __init__(self, dt_s: float, sign: float) -> None:
        self._a = 1.0 - math.exp(-dt_s / SMOOTHING_S)
        self._dt = dt_s
        self._sign = sign
        self.reset()

    @property
    def flux_w(self) -> float:
        """The filtered sensed flux, W (nan before the first update)."""
        return self._flux

    def reset(self) -> None:
        self.temp_c = math.nan
        self._flux = math.nan

    def update(self, flux_w: float, temp_c: float) -> float:
        if math.isnan(self.temp_c):
            self.temp_c, self._flux = temp_c, flux_w
            return flux_w
        previous = self.temp_c
        a = self._a
        self.temp_c += a * (temp_c - self.temp_c)
        self._flux += a * (flux_w - self._flux)
        rate = (self.temp_c - previous) / self._dt
        return self._flux + self._sign * LAYER_CAPACITY_J_PER_K * rate


_MASTER = PIDGains(kp=2.0, ki=0.5)
_HOLD = PIDGains(kp=1.0, ki=1.0)


@dataclass(frozen=True, slots=True)
class RenderingGains:
    """master: tracking of T_ref (A/K); slave: its hold (A/K); feed_forward: 0..1 of the model's."""

    master: PIDGains = _MASTER
    slave: PIDGains = _HOLD
    neutral: PIDGains = _HOLD
    feed_forward: float = 1.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "master": self.master.as_dict(),
            "slave": self.slave.as_dict(),
            "neutral": self.neutral.as_dict(),
            "feed_forward": self.feed_forward,
        }


class ImpedanceRendering:
    """The `impedance` controller (module docstring); the control loop's Controller protocol."""

    def __init__(
        self,
        *,
        rate_hz: float,
        gains: RenderingGains | None = None,
        neutral_c: float = 32.0,
        max_current_a: float = 2.8,
        name: str = NAME,
    ) -> None:
        self.name = name
        self.dt_s = 1.0 / float(rate_hz)
        self.max_current_a = float(max_current_a)
        self._gains = gains or RenderingGains()
        self._neutral_c = check_neutral(neutral_c)
        lim = self.max_current_a
        self._pid_m = PID(self._gains.master, self.dt_s, out_min=-lim, out_max=lim)
        self._pid_n = PID(self._gains.neutral, self.dt_s, out_min=-lim, out_max=lim)
        self._pid_s = PID(self._gains.slave, self.dt_s, out_min=-lim, out_max=lim)
        self._estimate = ObjectEstimate(self.dt_s, AREA_M2)
        self._j_m = HalfIntegrator(self.dt_s, AREA_M2)
        self._flux_m = ContactFlux(self.dt_s, +1.0)
        self._flux_s = ContactFlux(self.dt_s, -1.0)
        self._virtual: tuple[float, float] | None = None
        self.reset()

    # -- the protocol -------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return "rendering" if self._coupled else "neutral"

    @property
    def gains(self) -> RenderingGains:
        return self._gains

    @property
    def estimate(self) -> ObjectEstimate:
        return self._estimate

    @property
    def reference_c(self) -> float:
        """The surface temperature being rendered now (nan out of contact)."""
        return self._ref_c

    def reset(self) -> None:
        for pid in (self._pid_m, self._pid_n, self._pid_s):
            pid.reset()
        self._coupled = False
        self._sp_c = math.nan
        self._last_a = (0.0, 0.0)
        self._ref_c = math.nan
        self._prev_ref_c = math.nan
        self._estimate.reset()
        self._j_m.reset()
        self._flux_m.reset()
        self._flux_s.reset()

    def set_gains(self, gains: Any = None, **loops: Any) -> None:
        """A RenderingGains, or loops by name: master/slave/neutral as PIDGains or mappings."""
        new = gains if isinstance(gains, RenderingGains) else self._gains
        changes: dict[str, Any] = {}
        for name, value in {**(gains if isinstance(gains, dict) else {}), **loops}.items():
            if name == "feed_forward":
                changes[name] = float(value)
                continue
            if name not in ("master", "slave", "neutral"):
                raise ValueError(f"unknown loop {name!r}; known: master, slave, neutral")
            base = getattr(new, name).as_dict()
            base.update(value.as_dict() if isinstance(value, PIDGains) else dict(value))
            changes[name] = PIDGains(**base)
        new = replace(new, **changes)
        self._pid_m.set_gains(new.master)
        self._pid_s.set_gains(new.slave)
        self._pid_n.set_gains(new.neutral)
        self._gains = new

    def set_neutral(self, temp_c: float) -> None:
        self._neutral_c = check_neutral(temp_c)

    def set_object(self, temp_c: float | None, effusivity: float | None = None) -> None:
        """Render a known object (model-mediated); None: identify it from the slave again."""
        if temp_c is None or effusivity is None:
            self._virtual = None
            return
        lo, hi = ObjectEstimate.E_RANGE
        if not (math.isfinite(temp_c) and math.isfinite(effusivity) and lo <= effusivity <= hi):
            raise ValueError(f"object {temp_c!r} C, effusivity {effusivity!r}: out of range")
        self._virtual = (float(temp_c), float(effusivity))

    # -- the law ------------------------------------------------------------------------------
    def update(
        self, master: ChannelReading, slave: ChannelReading
    ) -> tuple[DriveCommand, DriveCommand]:
        t_m, t_s = master.face_temp_c, slave.face_temp_c
        phi_m, phi_s = master.flux_w, slave.flux_w
        if not all(math.isfinite(v) for v in (t_m, t_s, phi_m, phi_s)):
            self.reset()
            return DriveCommand.off(), DriveCommand.off()
        if math.isnan(self._sp_c):
            self._sp_c = t_m
        contact = bool(slave.contact)
        if contact and not self._coupled:
            self._enter(t_m, t_s)
        elif not contact and self._coupled:
            self._leave(t_m, t_s)
        if self._coupled:
            i_m, i_s = self._render(t_m, t_s, phi_m, phi_s)
        else:
            step = self.dt_s  # the neutral setpoint ramps at 1 C/s
            self._sp_c += max(-step, min(step, self._neutral_c - self._sp_c))
            i_m = -self._pid_n.update(self._sp_c, t_m)
            self._flux_m.update(phi_m, t_m)  # the finger's resting flux, for its temperature
            i_s = -self._pid_s.update(min(NEUTRAL_MAX_C, max(NEUTRAL_MIN_C, t_m)), t_s)
        lim = self.max_current_a
        i_m = min(lim, max(-lim, i_m))
        i_s = min(lim, max(-lim, i_s))
        self._last_a = (i_m, i_s)
        if self._virtual is not None and self._coupled:
            return DriveCommand.current(i_m), DriveCommand.off()
        return DriveCommand.current(i_m), DriveCommand.current(i_s)

    def _enter(self, t_m: float, t_s: float) -> None:
        self._coupled = True
        self._t_m0 = t_m
        self._since_s = 0.0
        # The finger's temperature, from the flux it was giving the display at rest (behind its
        # contact resistance; the skin's own gradient is left out: < 0.1 K at rest).
        rest = self._flux_m.flux_w if math.isfinite(self._flux_m.flux_w) else 0.0
        self._finger_c = t_m + rest * FINGER_RESISTANCE_M2K_PER_W / AREA_M2
        self._hold_s_c = t_s
        self._estimate.reset()
        self._j_m.reset()
        self._ref_c = t_m
        self._prev_ref_c = t_m
        i_m, i_s = self._last_a
        self._pid_m.track(-i_m, t_m, t_m)
        self._pid_s.track(-i_s, t_s, t_s)

    def _leave(self, t_m: float, t_s: float) -> None:
        self._coupled = False
        self._sp_c = t_m
        self._ref_c = math.nan
        i_m, i_s = self._last_a
        self._pid_n.track(-i_m, t_m, t_m)
        self._pid_s.track(-i_s, t_s, t_s)

    def _object(self) -> tuple[float, float] | None:
        if self._virtual is not None:
            return self._virtual
        est = self._estimate
        if est.ready:
            return est.temp0_c, est.effusivity
        return None

    def _render(self, t_m: float, t_s: float, phi_m: float, phi_s: float) -> tuple[float, float]:
        if self._virtual is None:
            i_s = -self._pid_s.update(self._hold_s_c, t_s)
            flux = self._flux_s.update(phi_s, t_s)
            self._estimate.update(self._flux_s.temp_c, flux)
        else:
            i_s = 0.0
        self._j_m.step(self._flux_m.update(phi_m, t_m))
        self._since_s += self.dt_s
        obj = self._object()
        if obj is None:
            ref = self._t_m0
        else:
            temp0, e = obj
            ref = object_surface_c(
                self._since_s,
                self._finger_c,
                FINGER_EFFUSIVITY,
                temp0,
                e,
                FINGER_RESISTANCE_M2K_PER_W,
            )
            lo, hi = min(temp0, self._finger_c), max(temp0, self._finger_c)
            ref = min(hi, max(lo, ref))
        self._prev_ref_c, self._ref_c = self._ref_c, ref
        # Feed-forward: heat the face must gain to follow T_ref, pumped at ~alpha T per ampere
        # (cooling current positive: -C dT/dt / (alpha T)).
        d_ref = (ref - self._prev_ref_c) / self.dt_s
        ff = (
            -self._gains.feed_forward
            * FACE_CAPACITY_J_PER_K
            * d_ref
            / (SEEBECK_V_PER_K * (t_m + KELVIN))
        )
        i_m = -self._pid_m.update(ref, t_m) + ff
        return i_m, i_s
