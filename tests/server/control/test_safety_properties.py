"""Property: whatever the gains, setpoints, sensor faults and objects, the display stays in limits.

Closed loop on the tests' own lumped plant (tests/server/control/lumped.py), exactly as the loop
runs a tick: sense -> supervisor.check -> controller.update -> supervisor.filter -> command ->
step. The *true* display face temperature is checked, not the (possibly faulty) sensed one.
Controllers include rogue ones that always demand full heating or cooling, or random currents.
A sensor offset beyond the 1.5 C guard is undetectable by any supervisor with one thermocouple,
so offsets are drawn within +-1 C (the guard's job); gross faults (NaN, frozen, stale) are free.
"""

from __future__ import annotations

import os
import random

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from drivers.base import DriveCommand, Side
from drivers.sim.materials import MATERIALS
from server.control.fourchannel import CouplingGains
from server.control.limits import SafetyLimits
from server.control.pid import PIDGains
from server.control.schemes import COUPLINGS, make_controller
from server.control.supervisor import Supervisor
from tests.server.control.lumped import LumpedPlant

RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ
OBJECTS = sorted(m for m in MATERIALS if m != "skin")
#: A longer random search on demand: TELETHERM_PROPERTY_EXAMPLES=200 pytest ... (default 12, fixed)
_EXAMPLES_ENV = os.environ.get("TELETHERM_PROPERTY_EXAMPLES")


class Rogue:
    """A controller that ignores the plant: full heat, full cold, or random currents."""

    def __init__(self, how: str, seed: int) -> None:
        self.how = how
        self.rng = random.Random(seed)

    def update(self, master: object, slave: object) -> tuple[DriveCommand, DriveCommand]:
        if self.how == "heat":
            return DriveCommand.current(-5.0), DriveCommand.current(-5.0)
        if self.how == "cool":
            return DriveCommand.current(5.0), DriveCommand.current(5.0)
        pick = self.rng.uniform
        return DriveCommand.current(pick(-5, 5)), DriveCommand.voltage(pick(-5, 5))


def pid(kp_max: float) -> st.SearchStrategy[PIDGains]:
    return st.builds(
        PIDGains,
        kp=st.floats(0.0, kp_max),
        ki=st.floats(0.0, 50.0),
        kd=st.floats(0.0, 1.0),
        tau_d_s=st.floats(0.0, 0.1),
    )


gains_st = st.builds(CouplingGains, pid(50.0), pid(20.0), pid(50.0), pid(20.0))
objects_st = st.one_of(
    st.just(("aluminum", 70.0)),
    st.just(("copper", -10.0)),
    st.tuples(st.sampled_from(OBJECTS), st.floats(-10.0, 70.0)),
)
fault_st = st.sampled_from([None, "nan", "frozen", "stale", "offset"])


def closed_loop(
    ctl: object,
    plant: LumpedPlant,
    sup: Supervisor,
    seconds: float,
    events: dict[float, object],
) -> tuple[float, float]:
    lo, hi = plant.master.face_c, plant.master.face_c
    steps = round(seconds * RATE_HZ)
    for k in range(steps):
        t = k * DT
        action = events.get(round(t, 3))
        if callable(action):
            action()
        m, s = plant.sense()
        readings = {Side.MASTER: m, Side.SLAVE: s}
        sup.check(t, readings)
        cm, cs = ctl.update(m, s)  # type: ignore[attr-defined]
        out = sup.filter(t, readings, {Side.MASTER: cm, Side.SLAVE: cs})
        plant.command(out[Side.MASTER], out[Side.SLAVE])
        plant.step(DT)
        lo = min(lo, plant.master.face_c)
        hi = max(hi, plant.master.face_c)
    return lo, hi


@settings(
    max_examples=int(_EXAMPLES_ENV or 12),
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=_EXAMPLES_ENV is None,
)
@given(
    coupling=st.sampled_from((*COUPLINGS, "rogue-heat", "rogue-cool", "rogue-random")),
    gains=gains_st,
    neutral_c=st.floats(29.0, 35.0),
    obj=objects_st,
    contact_at=st.floats(0.0, 2.0),
    hold_s=st.floats(0.5, 3.0),
    fault=fault_st,
    fault_at=st.floats(0.2, 3.5),
    offset_c=st.floats(-1.0, 1.0),
    ambient_c=st.floats(18.0, 30.0),
    seed=st.integers(0, 1000),
)
@example(  # the hot block, touched with stiff temperature loops
    coupling="temperature-temperature",
    gains=CouplingGains(*(PIDGains(kp=50.0, ki=50.0),) * 4),
    neutral_c=35.0,
    obj=("aluminum", 70.0),
    contact_at=0.5,
    hold_s=3.0,
    fault=None,
    fault_at=1.0,
    offset_c=-1.0,
    ambient_c=30.0,
    seed=1,
)
@example(  # and the frozen one, with a flux loop on the display
    coupling="flux-temperature",
    gains=CouplingGains(*(PIDGains(kp=20.0, ki=50.0),) * 4),
    neutral_c=29.0,
    obj=("copper", -10.0),
    contact_at=0.5,
    hold_s=3.0,
    fault=None,
    fault_at=1.0,
    offset_c=1.0,
    ambient_c=18.0,
    seed=2,
)
@example(  # full heat, then the master thermocouple freezes
    coupling="rogue-heat",
    gains=CouplingGains(*(PIDGains(kp=1.0),) * 4),
    neutral_c=32.0,
    obj=("aluminum", 70.0),
    contact_at=0.0,
    hold_s=3.0,
    fault="frozen",
    fault_at=1.0,
    offset_c=-1.0,
    ambient_c=30.0,
    seed=3,
)
def test_display_never_leaves_its_limits(
    coupling: str,
    gains: CouplingGains,
    neutral_c: float,
    obj: tuple[str, float],
    contact_at: float,
    hold_s: float,
    fault: str | None,
    fault_at: float,
    offset_c: float,
    ambient_c: float,
    seed: int,
) -> None:
    lim = SafetyLimits()
    plant = LumpedPlant(ambient_c=ambient_c, noise_c=0.02, seed=seed)
    plant.offset_c = offset_c
    if coupling.startswith("rogue"):
        ctl: object = Rogue(coupling.removeprefix("rogue-"), seed)
    else:
        ctl = make_controller(coupling, rate_hz=RATE_HZ, gains=gains, neutral_c=neutral_c)
    sup = Supervisor(lim, rate_hz=RATE_HZ)
    material, temp_c = obj

    def set_fault() -> None:
        plant.fault = fault

    events: dict[float, object] = {
        round(contact_at, 3): lambda: plant.touch(material, temp_c),
        round(contact_at + hold_s, 3): plant.release,
    }
    if fault is not None:
        events[round(fault_at, 3)] = set_fault
    lo, hi = closed_loop(ctl, plant, sup, 4.0, events)
    assert lim.display_min_c <= lo and hi <= lim.display_max_c, (lo, hi, sup.faults)
