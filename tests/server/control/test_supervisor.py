"""The supervisor on hand-made readings: each trip, its event, the latch, reset, the envelope."""

from __future__ import annotations

import math

import pytest

from drivers.base import ChannelReading, DriveCommand, DriveMode, Fault, Side
from server.control.events import SafeAction, SafetyState
from server.control.limits import SafetyLimits
from server.control.supervisor import Supervisor

RATE = 1000.0
DT = 1.0 / RATE


class Feed:
    """Readings with a fresh sequence number and a dither, as a live board sends them."""

    def __init__(self) -> None:
        self.seq = 0

    def __call__(
        self, t_s: float, master_c: float = 32.0, slave_c: float = 32.0, **kw: object
    ) -> dict[Side, ChannelReading]:
        self.seq += 1
        dither = 0.01 * (self.seq % 2)
        out = {}
        for side, temp in ((Side.MASTER, master_c), (Side.SLAVE, slave_c)):
            fields: dict[str, object] = {
                "side": side,
                "board_time_s": t_s,
                "face_temp_c": temp + dither,
                "plate_temp_c": 25.0,
                "flux_w": 0.1 + dither,
                "current_a": 0.0,
                "voltage_v": 0.0,
                "contact": False,
                "seq": self.seq,
            }
            fields.update({k[len(side) + 1 :]: v for k, v in kw.items() if k.startswith(side)})
            out[side] = ChannelReading(**fields)  # type: ignore[arg-type]
        return out


HEAT = {Side.MASTER: DriveCommand.current(-2.0), Side.SLAVE: DriveCommand.current(-2.0)}


def run(sup: Supervisor, feed: Feed, t0: float, n: int, **kw: object) -> float:
    t = t0
    for _ in range(n):
        r = feed(t, **kw)
        sup.check(t, r)
        sup.filter(t, r, HEAT)
        t += DT
    return t


def test_good_data_passes_and_nothing_trips() -> None:
    sup, feed = Supervisor(rate_hz=RATE), Feed()
    run(sup, feed, 0.0, 500)
    assert sup.state is SafetyState.OK and sup.faults == [] and sup.pop_events() == []
    r = feed(0.5)
    assert sup.filter(0.5, r, HEAT) == HEAT


def test_nan_trips_off_latches_and_resets() -> None:
    sup, feed = Supervisor(rate_hz=RATE), Feed()
    t = run(sup, feed, 0.0, 10)
    r = feed(t, master_face_temp_c=math.nan)
    assert sup.check(t, r) is SafetyState.TRIPPED
    out = sup.filter(t, r, HEAT)
    assert not out[Side.MASTER].enabled and not out[Side.SLAVE].enabled
    (ev,) = sup.pop_events()
    assert (ev.kind, ev.cause, ev.side, ev.time_s) == ("trip", "sensor_nan", "master", t)
    assert math.isnan(ev.values["face_temp_c"])
    # latched: good data again, still off
    t = run(sup, feed, t + DT, 20)
    r = feed(t)
    sup.check(t, r)
    assert not sup.filter(t, r, HEAT)[Side.MASTER].enabled
    assert sup.faults == ["sensor_nan"]
    assert sup.reset() is True
    assert sup.state is SafetyState.OK
    assert [e.kind for e in sup.pop_events()] == ["reset"]
    t += DT
    r = feed(t)
    sup.check(t, r)
    assert sup.filter(t, r, HEAT)[Side.MASTER] == HEAT[Side.MASTER]


def test_reset_is_refused_while_the_fault_is_present() -> None:
    sup, feed = Supervisor(rate_hz=RATE), Feed()
    r = feed(0.0, slave_face_temp_c=500.0)
    sup.check(0.0, r)
    assert sup.faults == ["sensor_range"]
    assert sup.reset() is False
    assert sup.state is SafetyState.TRIPPED
    assert [e.kind for e in sup.pop_events()] == ["trip", "reset_refused"]


def test_frozen_readings_trip_after_frozen_s() -> None:
    sup = Supervisor(rate_hz=RATE)
    frozen = {
        side: ChannelReading(side, 0.0, 32.0, 25.0, 0.1, 0.0, 0.0, False, seq=0) for side in Side
    }
    trip_t = None
    for k in range(100):
        t = k * DT
        r = {s: ChannelReading(s, t, 32.0, 25.0, 0.1, 0.0, 0.0, False, seq=k) for s in frozen}
        if sup.check(t, r) is not SafetyState.OK:
            trip_t = t
            break
    assert trip_t == pytest.approx(SafetyLimits().frozen_s, abs=1.5 * DT)
    assert sup.faults == ["sensor_frozen"]


def test_no_new_sample_is_stale() -> None:
    # The same sample again and again: stale (not frozen: the sequence does not advance).
    sup, feed = Supervisor(rate_hz=RATE), Feed()
    r = feed(0.0)
    trip_t = None
    for k in range(200):
        if sup.check(k * DT, r) is not SafetyState.OK:  # the same reading again and again
            trip_t = k * DT
            break
    assert trip_t is not None and trip_t > SafetyLimits().stale_s
    assert trip_t < SafetyLimits().stale_s + 2 * DT
    assert sup.faults == ["sensor_stale"]
    sup2 = Supervisor(rate_hz=RATE)
    sup2.check(0.0, feed(0.0, slave_stale=True))
    assert sup2.faults == ["sensor_stale"]


def test_missing_side_and_board_fault_bits() -> None:
    sup, feed = Supervisor(rate_hz=RATE), Feed()
    r = feed(0.0)
    sup.check(0.0, {Side.MASTER: r[Side.MASTER]})
    assert sup.faults == ["sensor_missing"]
    sup = Supervisor(rate_hz=RATE)
    sup.check(0.0, feed(0.0, master_faults=Fault.WATCHDOG | Fault.DRIVE_DISABLED))
    assert sup.state is SafetyState.OK  # the drive is merely off
    sup.check(DT, feed(DT, master_faults=Fault.OVERTEMP))
    assert sup.faults == ["board_fault"] and sup.action is SafeAction.OFF


def test_current_readback_beyond_the_module_limit_trips() -> None:
    sup, feed = Supervisor(rate_hz=RATE), Feed()
    sup.check(0.0, feed(0.0, slave_current_a=3.5))
    assert sup.faults == ["over_current"]


def test_estop_latches_until_reset() -> None:
    sup, feed = Supervisor(rate_hz=RATE), Feed()
    t = run(sup, feed, 0.0, 5)
    sup.estop("operator pressed the button")
    assert sup.state is SafetyState.ESTOP and sup.estopped
    r = feed(t)
    sup.check(t, r)
    assert all(not c.enabled for c in sup.filter(t, r, HEAT).values())
    ev = sup.pop_events()[0]
    assert (ev.kind, ev.message) == ("estop", "operator pressed the button")
    assert ev.as_dict()["cause"] == "estop"
    assert sup.reset() is True and sup.state is SafetyState.OK


def test_current_is_clipped_to_the_module_limit() -> None:
    sup, feed = Supervisor(rate_hz=RATE), Feed()
    r = feed(0.0, master_c=30.0, slave_c=30.0)
    sup.check(0.0, r)
    cmds = {Side.MASTER: DriveCommand.current(9.0), Side.SLAVE: DriveCommand.voltage(-9.0)}
    out = sup.filter(0.0, r, cmds)
    assert out[Side.MASTER] == DriveCommand.current(2.8)
    assert out[Side.SLAVE] == DriveCommand.voltage(-3.7)


@pytest.mark.parametrize(
    ("temp_c", "lo_a", "hi_a"),
    [
        # heating fades from 39.5 C (43 - guard 1.5 - taper 2) to 41.5 C: fraction (41.5 - T)/2
        (39.0, -2.8, 2.8),
        (40.5, -1.4, 2.8),
        (41.5, 0.0, 2.8),
        # past 41.5 C a cooling current of 0.5 A/K x excess is demanded (at most 1 A)
        (42.3, 0.4, 2.8),
        (44.0, 1.0, 2.8),
        # cooling fades from 18.5 C to 16.5 C, then heating is demanded
        (17.5, -2.8, 1.4),
        (16.0, -2.8, -0.25),
    ],
)
def test_display_envelope_by_hand(temp_c: float, lo_a: float, hi_a: float) -> None:
    # Steady readings (rate 0, so the lookahead adds nothing); a fresh supervisor per case.
    sup = Supervisor(SafetyLimits(display_max_c=45.0, display_min_c=14.0), rate_hz=RATE)
    lim = sup.limits.with_operating(display_max_c=43.0, display_min_c=15.0)
    sup.set_limits(lim)
    r = {
        s: ChannelReading(s, 0.0, temp_c if s is Side.MASTER else 30.0, 25.0, 0.0, 0.0, 0.0, False)
        for s in Side
    }
    sup._update_rate(0.0, temp_c)  # no history: rate 0
    lo = sup._envelope(Side.MASTER, temp_c, DriveCommand.current(-5.0)).value
    hi = sup._envelope(Side.MASTER, temp_c, DriveCommand.current(5.0)).value
    assert lo == pytest.approx(lo_a, abs=1e-9)
    assert hi == pytest.approx(hi_a, abs=1e-9)
    assert r  # readings unused: the envelope is a pure function of temperature and rate


def test_over_temperature_trips_to_a_gentle_return_to_neutral() -> None:
    sup, feed = Supervisor(rate_hz=RATE), Feed()
    r = feed(0.0, master_c=43.5)
    sup.check(0.0, r)
    assert sup.faults == ["display_over_temp"] and sup.action is SafeAction.NEUTRAL
    ev = sup.pop_events()[0]
    assert ev.values["temp_c"] == pytest.approx(43.5, abs=0.011) and ev.values["limit_c"] == 43.0
    # the safe state ignores the controller, switches the slave off and cools the display
    # towards a setpoint that ramps from 43.5 C to 32 C at 2 C/s: after 1 s it is 41.5 C.
    t = 0.0
    for _ in range(1000):
        t += DT
        r = feed(t, master_c=43.5)
        sup.check(t, r)
        out = sup.filter(t, r, HEAT)
    assert not out[Side.SLAVE].enabled
    assert out[Side.MASTER].mode is DriveMode.CURRENT
    # P 1 A/K x (43.5 - 41.5) = 2 A, capped at return_current_a = 1 A
    assert out[Side.MASTER].value == pytest.approx(1.0)
    assert sup.reset() is False  # still too hot


def test_warm_dwell_trips_after_max_time() -> None:
    sup, feed = Supervisor(SafetyLimits(max_time_warm_s=2.0), rate_hz=100.0), Feed()
    trip_t = None
    for k in range(400):
        t = k * 0.01
        if sup.check(t, feed(t, master_c=41.0)) is not SafetyState.OK:
            trip_t = t
            break
    assert trip_t == pytest.approx(2.0, abs=0.02)
    assert sup.faults == ["warm_dwell"]


def test_runaway_rate_trips_off() -> None:
    sup, feed = Supervisor(rate_hz=RATE), Feed()
    trip_t = None
    for k in range(1000):
        t = k * DT
        if sup.check(t, feed(t, master_c=20.0 + 20.0 * t)) is not SafetyState.OK:
            trip_t = t
            break
    # 20 C/s > 1.5 x 10 C/s, sustained 0.2 s, once the 50 ms slope window is full
    assert trip_t is not None and 0.2 <= trip_t <= 0.26
    assert sup.faults == ["display_rate"] and sup.action is SafeAction.OFF


def test_bad_command_trips() -> None:
    sup, feed = Supervisor(rate_hz=RATE), Feed()
    r = feed(0.0)
    out = sup.filter(0.0, r, {Side.MASTER: DriveCommand.current(math.nan)})
    assert all(not c.enabled for c in out.values())
    assert sup.faults == ["bad_command"]
