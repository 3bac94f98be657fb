"""A passivity guard for a delayed thermal coupling, on exergy (available energy).

Why not temperature times heat flux: T [K] x phi [W] is not a power (its unit is W K), and with T
in deg C it even changes sign with the zero of the scale. In thermodynamics the heat flow is
itself the energy flow, and it is lossless: heat is conserved in conduction, so an energy storage
function (internal energy U = C T) cannot tell a stable coupling from an oscillating one. What
conduction destroys, and what an unstable loop must keep supplying, is *exergy* - the part of
the energy that could still be turned into work against a dead state at T0 (Bejan, Advanced
Engineering Thermodynamics, 3rd ed., Wiley 2006, on exergy; the Gouy-Stodola theorem: the exergy
destroyed is T0 times the entropy generated, >= 0). For a body of heat capacity C at T:

    Ex(T) = C [ (T - T0) - T0 ln(T / T0) ] >= 0,  = 0 only at T = T0   (temperatures in K)
    dEx/dt = C dT/dt (1 - T0/T) = Q (1 - T0/T)

so the exergy flow carried by a heat flow Q across a boundary at temperature T is Q (1 - T0/T)
(the Carnot factor; the power-conjugate pair behind it is T and the entropy flow Q/T: T x (Q/T)
is the power Q; Karnopp, Margolis & Rosenberg, System Dynamics, 5th ed., Wiley 2012, on thermal
bonds).
Ex is convex with its minimum at T0, a Lyapunov function: Ydstie & Alonso, "Process systems and
passivity via the Clausius-Planck inequality", Systems & Control Letters 30 (1997) 253-264, show
that conduction networks are passive with respect to this storage (they only destroy exergy). A
finger touching an object is such a network; a transparent teleoperator between them should not
create exergy either - a delayed one can, which is how delay destabilises it.

The guard is Hannaford & Ryu's time-domain passivity (IEEE Trans. Robotics and Automation 18
(2002) 1-10; REFERENCES.md section 5), in the form of Ryu, Artigas & Preusche for a delayed
two-port ("A passive bilateral control scheme for a teleoperator with time-varying communication
delay", Mechatronics 20 (2010) 812-823): each side observes the exergy flowing through its own
port, split into what it received from its environment (E_in) and what it delivered to it (E_out),
and sends E_in. A side may deliver at most what the other side has received, as far as it knows it
(the delayed E_in), plus a small start-up allowance:

    W(t) = E_in_remote(t - d) + allowance - E_out_local(t) >= 0

So the teleoperator (controllers + link) never delivers more exergy than its environments gave it,
whatever the delay: it is passive with respect to Ex, and a growing oscillation, which needs ever
more exergy, cannot build up. When W falls below `band_j` the passivity controller scales the
side's current by alpha = clip(W / band_j, 0, 1): at alpha = 0 the Peltier carries no current
and is a passive conductor between the face and its heat sink (the thermal counterpart of the
TDPA's added damping: the side stops actuating instead of dissipating).

The dead state T0 is the room (ambient) temperature, 25 C by default (the simulator's ambient;
set it to the lab's): the textbook dead state is the surroundings, and an object lying in the
room is at it, so it holds no exergy - it is a passive element with zero initial storage and can
only absorb exergy. The finger (~34 C) holds exergy and gives it. A transparent teleoperator
passes the finger's exergy to the object; a delayed one that pushes more into the object than the
finger gave, or shows the finger a colder surface than anything in the room could (flux-
temperature's 19 C on a 22 C block), is caught. (With T0 at the 32 C neutral temperature every
cool object would be an endless exergy source and the budget would never bind.)

Ports, with drivers/base.py's signs: master: heat *into* the teleoperator from the finger = phi_m
at the display face T_m; slave: from the object = -phi_s at the robot face T_s.

Pure: no clock, no I/O.
"""

from __future__ import annotations

import math

KELVIN = 273.15
#: The dead state, deg C: the room's temperature (module docstring; drivers/sim PlantConfig's
#: ambient 25 C).
DEFAULT_DEAD_C = 25.0
#: Exergy a side may deliver before the other side's budget arrives, J. One round trip of the
#: largest delay at a typical contact exergy rate (~5-30 mW: 1-3 W at 3-10 K off a 305 K dead
#: state).
DEFAULT_ALLOWANCE_J = 0.02
#: The band below which the guard starts to fade the coupling out, J.
DEFAULT_BAND_J = 0.01


def exergy_flow_w(heat_in_w: float, temp_c: float, dead_c: float) -> float:
    """Exergy carried into a body by `heat_in_w` crossing its boundary at `temp_c`, W.

    Q (1 - T0/T), temperatures in kelvin (module docstring; Bejan 2006)."""
    return heat_in_w * (1.0 - (dead_c + KELVIN) / (temp_c + KELVIN))


def exergy_j(capacity_j_per_k: float, temp_c: float, dead_c: float) -> float:
    """Exergy stored in a heat capacity at `temp_c` against the dead state `dead_c`, J (>= 0)."""
    t, t0 = temp_c + KELVIN, dead_c + KELVIN
    return capacity_j_per_k * ((t - t0) - t0 * math.log(t / t0))


class ExergyGuard:
    """The passivity observer and controller of one side's port (module docstring)."""

    def __init__(
        self,
        dt_s: float,
        dead_c: float,
        *,
        allowance_j: float = DEFAULT_ALLOWANCE_J,
        band_j: float = DEFAULT_BAND_J,
    ) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be > 0 s, got {dt_s!r}")
        if not (math.isfinite(allowance_j) and allowance_j >= 0):
            raise ValueError(f"allowance_j must be >= 0 J, got {allowance_j!r}")
        if not (math.isfinite(band_j) and band_j > 0):
            raise ValueError(f"band_j must be > 0 J, got {band_j!r}")
        self.dt_s = float(dt_s)
        self.dead_c = float(dead_c)
        self.allowance_j = float(allowance_j)
        self.band_j = float(band_j)
        self.reset()

    def reset(self) -> None:
        self.exergy_in_j = 0.0  # received from the environment through this port, J
        self.exergy_out_j = 0.0  # delivered to the environment, J
        self.alpha = 1.0
        self.engaged_s = 0.0  # time with alpha < 1, s

    def observe(self, heat_in_w: float, temp_c: float) -> float:
        """One tick of the port: heat into the teleoperator and the port's temperature; returns
        the exergy flow in, W (non-finite input is ignored: the supervisor trips on it)."""
        if not (math.isfinite(heat_in_w) and math.isfinite(temp_c)):
            return 0.0
        p = exergy_flow_w(heat_in_w, temp_c, self.dead_c)
        if p >= 0.0:
            self.exergy_in_j += p * self.dt_s
        else:
            self.exergy_out_j -= p * self.dt_s
        return p

    def margin_j(self, remote_exergy_in_j: float) -> float:
        """W = remote E_in + allowance - local E_out, J."""
        return remote_exergy_in_j + self.allowance_j - self.exergy_out_j

    def update(self, remote_exergy_in_j: float) -> float:
        """alpha in [0, 1] for this tick, from the other side's latest E_in."""
        w = self.margin_j(remote_exergy_in_j if math.isfinite(remote_exergy_in_j) else 0.0)
        self.alpha = min(1.0, max(0.0, w / self.band_j))
        if self.alpha < 1.0:
            self.engaged_s += self.dt_s
        return self.alpha
