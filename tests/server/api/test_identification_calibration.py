"""The station calibration step over HTTP, on the real `teletherm serve` (simulator, loopback).

The experimenter touches known objects through `POST /api/sim/touch`, labels each completed
contact (`POST /api/identification/calibration/contacts`), fits (`.../fit`), and the server
saves `<data_dir>/identification/<station>.json` and identifies the next contact with it.

References, not the code's own output: the simulator's flux sensor is exact (`gain_error` 0,
drivers/sim/sensors.py), so the fitted gain must be 1 within a few per cent; its object contact
resistance is 5e-4 m^2 K/W (`PlantConfig.object_contact_resistance_m2k_per_w`,
drivers/sim/assembly.py), which is what the fitted series-resistance prior must find; the
objects' effusivities are the catalogue's handbook values (drivers/sim/materials.py).

The tests share one server and run in file order (the first one needs a server that has seen
no contact yet); each clears the pending contacts it may leave.
"""

from __future__ import annotations

import asyncio
import json
import math
import shutil
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError
from websockets.asyncio.client import connect

from drivers.sim.assembly import PlantConfig
from drivers.sim.materials import MATERIALS
from server.identification.calibration import StationCalibration
from server.identification.estimator import SensorModel
from server.identification.online import OnlineIdentifier
from server.identification.subscriber import ContactRecorder, TelemetryIdentifier
from server.settings import Settings
from tests.server.api.wsclient import url
from tests.support.inprocess import InProcessServer
from tests.support.server import ServerProcess
from tests.support.tiers import tier
from tests.support.wait import wait_until

STATION = "bench-a"
#: Either server answers the same REST calls (tests/support).
Station = ServerProcess | InProcessServer
CAL = "/api/identification/calibration"
CONTACTS = CAL + "/contacts"
FIT = CAL + "/fit"
R_SIM = PlantConfig().object_contact_resistance_m2k_per_w


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[InProcessServer]:
    """The app in-process, for the HTTP contract (refusals, auth) on a station never touched."""
    data: Path = tmp_path_factory.mktemp("app-cal")
    with InProcessServer(data, rate=100, station=STATION, loop_runner="thread") as srv:
        yield srv


@pytest.fixture(scope="module")
@tier("process")  # the real `teletherm serve` subprocess: its users are `process` tests
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    data: Path = tmp_path_factory.mktemp("serve-cal")
    # Accuracy is judged here, not promptness (identification/test_budget.py tests the deadline).
    env = {
        "TELETHERM_RATE": "500",
        "TELETHERM_STATION": STATION,
        "TELETHERM_IDENT_DEADLINE_S": "10",
    }
    with ServerProcess(data, env=env) as srv:
        yield srv


def state(server: Station) -> dict[str, Any]:
    return server.get(CAL)  # type: ignore[no-any-return]


def free_for_a_second(server: ServerProcess) -> None:
    """Leave the finger free for a second of the loop's own time (the next contact's pre-contact
    samples), not of the wall clock: a starved loop takes longer to record that second."""
    server.wait_loop_time(1.25)  # the stats that carry the loop's uptime come every 0.25 s


def last_seq(server: Station) -> int:
    last = state(server)["last_contact"]
    return 0 if last is None else int(last["seq"])


def touch(server: ServerProcess, material: str, temp_c: float) -> None:
    status, body = server.request(
        "POST", "/api/sim/touch", {"material": material, "object_temp_c": temp_c}
    )
    assert status == 200, body


def release(server: ServerProcess) -> None:
    status, body = server.request("POST", "/api/sim/release", {})
    assert status == 200, body


def complete_contact(server: ServerProcess, material: str, temp_c: float) -> int:
    """Touch, wait until the server holds the contact as complete (>= 1.2 s), release, and
    leave the finger free for a second (the next contact's pre-contact noise)."""
    before = last_seq(server)
    touch(server, material, temp_c)
    try:
        seq = wait_until(
            lambda: last_seq(server) > before and last_seq(server), what="a complete contact"
        )
    finally:
        release(server)
    free_for_a_second(server)
    return int(seq)


def capture(server: ServerProcess, label: dict[str, Any]) -> tuple[int, Any]:
    return server.request("POST", CONTACTS, label)


def touch_and_capture(
    server: ServerProcess, material: str, temp_c: float, label: dict[str, Any] | None = None
) -> dict[str, Any]:
    """A complete contact, labelled; touched again when the server refuses it because the loop
    was late at the touch (its rule, server/api/identification.py: the touch instant is then
    uncertain). A busy machine's SCHED_OTHER loop is often late: this polls for an on-time touch,
    as an operator would touch again, until a generous deadline."""
    end = time.monotonic() + 180.0
    late = 0
    while True:
        complete_contact(server, material, temp_c)
        status, body = capture(server, label or {"material": material})
        if status == 422 and "late at the touch" in detail(body) and time.monotonic() < end:
            late += 1
            continue
        assert status == 201, (late, body)
        return body  # type: ignore[no-any-return]


def fit(server: Station) -> tuple[int, Any]:
    """POST .../fit with a generous timeout (~1 s on a quiet machine, several when loaded)."""
    return server.request("POST", FIT, {}, timeout_s=120.0)


def discard(server: Station) -> None:
    status, _ = server.request("DELETE", CONTACTS)
    assert status == 200


def detail(body: Any) -> str:
    return json.dumps(body["detail"]) if isinstance(body, dict) else str(body)


def test_nothing_to_capture_before_the_first_contact(app: InProcessServer) -> None:
    server = app
    body = state(server)
    assert body["station"] == STATION and body["calibrated"] is False
    assert body["flux_gain"] == 1.0 and body["pending"] == [] and body["last_contact"] is None
    status, body = capture(server, {"material": "glass"})
    assert status == 409 and "no completed contact" in detail(body), body
    status, body = fit(server)
    assert status == 409 and "at least 2 contacts" in detail(body), body


def test_every_endpoint_needs_the_experimenter(app: InProcessServer) -> None:
    server = app
    for method, path, body in (
        ("GET", CAL, None),
        ("POST", CONTACTS, {"material": "glass"}),
        ("DELETE", CONTACTS, None),
        ("POST", FIT, {}),
    ):
        status, _ = server.request(method, path, body, auth=False)
        assert status == 401, (method, path)


@pytest.mark.parametrize(
    ("label", "field", "words"),
    [
        ({"material": "unobtainium"}, "material", "unknown material"),
        ({"name": "tile", "effusivity": -3.0}, "effusivity", "positive finite"),
        ({"name": "tile", "effusivity": 0.0}, "effusivity", "positive finite"),
        ({"name": "tile", "effusivity": math.inf}, "effusivity", "positive finite"),
        ({"name": "tile", "effusivity": math.nan}, "effusivity", "positive finite"),
        ({"name": "tile", "effusivity": "lots"}, "effusivity", "number"),
        ({"name": "tile"}, "effusivity", "both a name and an effusivity"),
        ({}, "material", "give a material"),
        ({"effusivity": 1500.0}, "name", "give a material"),
        ({"material": "glass", "effusivity": 1500.0}, "material", "not both"),
        ({"material": "glass", "colour": "blue"}, "colour", "xtra"),
        ({"name": "", "effusivity": 1500.0}, "name", "at least 1"),
    ],
)
def test_bad_labels_are_422_naming_the_field(
    app: InProcessServer, label: dict[str, Any], field: str, words: str
) -> None:
    server = app
    status, body = capture(server, label)
    assert status == 422, body
    (err,) = body["detail"]
    assert words in err["msg"], err
    assert err["loc"] == ["body", field], err  # the field named, for the console
    assert state(server)["pending"] == []


#: Attempts at landing a capture inside a contact's first 1.2 s of loop time (or a release
#: inside its first 0.5 s): the requests race the loop, and on a starved machine one round trip
#: can outlast the window. A miss is recognised from the server's own answer (it names the
#: completed contact) and the scene is played again; landing is not what is tested.
ATTEMPTS = 5


def test_a_contact_in_progress_or_too_short_is_refused(server: ServerProcess) -> None:
    discard(server)
    seen: list[Any] = []
    for _ in range(ATTEMPTS):  # 1. a capture while the contact is in progress
        before = last_seq(server)
        touch(server, "glass", 15.0)
        try:
            wait_until(lambda: state(server)["contact_in_progress"], what="the contact")
            status, body = capture(server, {"material": "glass"})
        finally:
            release(server)
        wait_until(lambda b=before: last_seq(server) > b, what="the contact's end")
        if status == 409 and "in progress" in detail(body):
            break
        # missed the window: the answer is about the contact just completed, never an older one
        assert last_seq(server) == before + 1, body
        seen.append(body)
        discard(server)
        free_for_a_second(server)
    else:
        raise AssertionError(f"no capture landed inside a contact in {ATTEMPTS} tries: {seen}")
    free_for_a_second(server)
    seen = []
    for _ in range(ATTEMPTS):  # 2. a contact released before MIN_CONTACT_S
        before = last_seq(server)
        touch(server, "glass", 15.0)
        release(server)
        wait_until(lambda b=before: last_seq(server) > b, what="the contact's end")
        status, body = capture(server, {"material": "glass"})
        if status == 422 and "lasted" in detail(body):
            assert "0.5 s" in detail(body), body
            break
        seen.append((status, body, state(server)["last_contact"]))
        assert state(server)["last_contact"]["duration_s"] >= 0.5 or status == 422, seen[-1]
        discard(server)
        free_for_a_second(server)
    else:
        raise AssertionError(f"no contact shorter than 0.5 s in {ATTEMPTS} tries: {seen}")
    assert state(server)["pending"] == []
    free_for_a_second(server)


def test_one_contact_cannot_be_fitted_nor_captured_twice(server: ServerProcess) -> None:
    discard(server)
    body = touch_and_capture(server, "glass", 40.0)
    assert body["captured"]["seq"] == last_seq(server) and body["captured"]["name"] == "glass"
    assert body["captured"]["effusivity"] == pytest.approx(MATERIALS["glass"].effusivity)
    assert body["captured"]["duration_s"] >= 1.0
    status, body = capture(server, {"material": "glass"})
    assert status == 409 and "already captured" in detail(body), body
    status, body = fit(server)
    assert status == 409 and "have 1" in detail(body), body
    status, body = server.request("DELETE", CONTACTS)
    assert status == 200 and body["discarded"] == 1 and body["pending"] == []
    assert not (server.data_dir / "identification").exists()


def listen_for_identification(
    server: ServerProcess, material: str, temp_c: float
) -> dict[str, Any]:
    async def run() -> dict[str, Any]:
        async with connect(url(server.ws, history=0, rate=10), max_size=None) as ws:
            await ws.recv()  # hello
            await asyncio.to_thread(touch, server, material, temp_c)
            end = time.monotonic() + 60
            while time.monotonic() < end:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
                if msg.get("type") == "identification":
                    return msg  # type: ignore[no-any-return]
        raise AssertionError("no identification event")

    try:
        # In a thread of its own: a browser test earlier in the session (playwright's sync API)
        # leaves an event loop running in this one.
        with ThreadPoolExecutor(1) as pool:
            return pool.submit(asyncio.run, run()).result()
    finally:
        release(server)
        free_for_a_second(server)


def test_calibrate_save_and_apply(server: ServerProcess) -> None:
    discard(server)
    for material, temp_c in (("aluminum", 22.0), ("glass", 42.0), ("acrylic", 15.0)):
        touch_and_capture(server, material, temp_c)
    assert [p["name"] for p in state(server)["pending"]] == ["aluminum", "glass", "acrylic"]

    status, body = fit(server)
    assert status == 200, body
    fitted = body["fitted"]
    assert fitted["station"] == STATION and fitted["contacts"] == ["aluminum", "glass", "acrylic"]
    assert fitted["flux_gain"] == pytest.approx(1.0, abs=0.05)  # the exact simulated sensor
    assert fitted["r_series_m2k_w"] == pytest.approx(R_SIM, rel=0.3)
    for r in fitted["r_per_contact_m2k_w"]:
        assert r == pytest.approx(R_SIM, rel=0.3)
    assert fitted["chi2_per_point"] < 3.0 and body["warnings"] == []
    assert body["pending"] == [] and body["applied"] is True

    # On disk, atomically written, in the calibration module's own format.
    path = server.data_dir / "identification" / f"{STATION}.json"
    stored = StationCalibration.from_json(path.read_text())
    assert stored.model.flux_gain == fitted["flux_gain"]
    assert stored.extra["effusivity"] == [
        pytest.approx(MATERIALS[m].effusivity) for m in ("aluminum", "glass", "acrylic")
    ]
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temp file left

    got = state(server)
    assert got["calibrated"] is True and got["fitted_at"] == fitted["fitted_at"]
    assert got["flux_gain"] == fitted["flux_gain"] and got["applied"] is True

    # Applied live: the next contact is identified (with the new model, swapped in before it).
    ev = listen_for_identification(server, "glass", 12.0)
    assert "glass" in [c["name"] for c in ev["candidates"][:3]], ev
    got = state(server)
    assert got["model_pending"] is False
    assert got["live_model"] == got["model"] == fitted["model"]


def test_a_mislabelled_set_is_refused_and_nothing_changes(server: ServerProcess) -> None:
    path = server.data_dir / "identification" / f"{STATION}.json"
    before = path.read_bytes() if path.exists() else None  # (run alone: no calibration yet)
    live_before = state(server)["live_model"]
    discard(server)
    touch_and_capture(server, "aluminum", 22.0, {"name": "cork tile?", "effusivity": 400.0})
    touch_and_capture(server, "glass", 42.0, {"material": "aluminum"})
    status, body = fit(server)
    assert status == 422, body
    assert "nothing saved" in detail(body) and "search bound" in detail(body), body
    assert (path.read_bytes() if path.exists() else None) == before
    got = state(server)
    assert got["live_model"] == live_before and len(got["pending"]) == 2  # kept, to discard
    discard(server)


@pytest.mark.process
def test_the_saved_calibration_is_used_after_a_restart(
    server: ServerProcess, tmp_path: Path
) -> None:
    src = server.data_dir / "identification" / f"{STATION}.json"
    (tmp_path / "identification").mkdir()
    shutil.copy(src, tmp_path / "identification" / src.name)
    stored = StationCalibration.from_json(src.read_text())
    with ServerProcess(
        tmp_path, env={"TELETHERM_RATE": "200", "TELETHERM_STATION": STATION}
    ) as other:
        got = other.get(CAL)
    assert got["calibrated"] is True and got["applied"] is True
    assert got["live_model"]["flux_gain"] == stored.model.flux_gain
    assert got["live_model"]["r_series_m2k_w"] == stored.model.r_series_m2k_w


# ---- the subscriber's part of the step (no server): what a capture is made of ---------------

RATE_HZ = 500.0
LOOP_COLUMNS = ("t_s", "T_robot_c", "phi_slave_w", "contact")


def rows(free_s: float, contact_s: float, after_s: float, drop_first: int = 0) -> np.ndarray:
    """(t_s, face_temp_c, flux_w, contact) at 500 Hz: free, touching, free again."""
    n0, n1, n2 = (round(x * RATE_HZ) for x in (free_s, contact_s, after_s))
    t = np.arange(n0 + n1 + n2) / RATE_HZ
    touching = np.r_[np.zeros(n0), np.ones(n1), np.zeros(n2)]
    out = np.column_stack((t, 30.0 + 0.01 * np.sin(t), -0.05 * touching, touching))
    return np.delete(out, range(n0, n0 + drop_first), axis=0)


def feed(recorder: ContactRecorder, data: np.ndarray, size: int = 7) -> None:
    for i in range(0, data.shape[0], size):
        recorder.feed(data[i : i + size])


def test_the_recorder_keeps_the_second_before_and_the_contact_to_its_release() -> None:
    rec = ContactRecorder()
    feed(rec, rows(2.0, 0.8, 0.5))
    c = rec.last
    assert c is not None and c.seq == 1 and c.released
    assert c.first_contact_t_s == pytest.approx(2.0)
    assert c.duration_s == pytest.approx(0.8 - 1 / RATE_HZ)
    assert int(c.contact.sum()) == 400
    pre = c.time_s[~c.contact]
    assert pre.min() >= 1.0 - 1e-9 and pre.max() == pytest.approx(2.0 - 1 / RATE_HZ)
    assert np.all(np.diff(c.time_s) > 0)
    assert c.period_s == pytest.approx(1 / RATE_HZ) and c.touch_gap_s == pytest.approx(1 / RATE_HZ)


def test_a_held_contact_is_complete_after_post_s_and_the_release_adds_nothing() -> None:
    rec = ContactRecorder(post_s=1.2)
    data = rows(1.5, 3.0, 0.5)
    feed(rec, data[: round(2.0 * RATE_HZ)])  # 0.5 s into the contact
    assert rec.last is None and rec.recording
    feed(rec, data[round(2.0 * RATE_HZ) :])
    c = rec.last
    assert c is not None and c.seq == 1 and not c.released and not rec.recording
    assert c.duration_s == pytest.approx(1.2, abs=1 / RATE_HZ)


def test_a_late_first_contact_sample_shows_as_the_touch_gap() -> None:
    rec = ContactRecorder()
    feed(rec, rows(1.5, 0.8, 0.2, drop_first=2))
    assert rec.last is not None
    assert rec.last.touch_gap_s == pytest.approx(3 / RATE_HZ)
    assert rec.last.period_s == pytest.approx(1 / RATE_HZ)


def test_a_hole_in_the_samples_abandons_the_contact_in_progress() -> None:
    rec = ContactRecorder()
    data = rows(1.5, 0.8, 0.2)
    feed(rec, data[:900])
    rec.abandon()
    feed(rec, data[900:])
    assert rec.last is None


def test_a_new_model_waits_for_the_contact_in_progress_to_end() -> None:
    old, new = SensorModel(), SensorModel(flux_gain=1.1, r_series_m2k_w=4e-4)
    ident = TelemetryIdentifier(LOOP_COLUMNS, lambda ev: None, OnlineIdentifier(old)).start()
    data = rows(1.5, 0.8, 0.5)
    try:
        ident.offer(data[:800])  # 0.1 s into the contact
        wait_until(lambda: ident.contacts.recording)
        ident.set_model(new)
        assert ident.model == new and ident.model_pending
        ident.offer(data[800:1000])
        wait_until(lambda: ident.contacts.last is None and ident._queue.empty())
        assert ident.identifier.model == old  # the contact keeps the model it began with
        ident.offer(data[1000:])
        wait_until(lambda: not ident.model_pending)
        assert ident.identifier.model == new and ident.model == new
    finally:
        ident.close()
    assert ident.errors == 0


@pytest.mark.parametrize("bad", ["", "../etc", "a b", "x" * 65, "lab/2"])
def test_the_station_setting_must_be_a_file_name(bad: str) -> None:
    with pytest.raises(ValidationError, match="use 1-64 letters"):
        Settings(station=bad)
    assert Settings(station="lab-2.b_3").station == "lab-2.b_3"


def test_a_declared_object_temperature_survives_the_model_swap() -> None:
    """The experiments runner declares each presented object's temperature (the T0 prior);
    swapping in a calibration between contacts must not forget it."""
    events: list[dict[str, Any]] = []
    ident = TelemetryIdentifier(LOOP_COLUMNS, events.append, OnlineIdentifier()).start()
    first, second = rows(1.5, 0.8, 0.5), rows(1.5, 0.8, 0.5)
    second[:, 0] += first[-1, 0] + 1 / RATE_HZ
    try:
        ident.declare_object_temperature(18.0)
        ident.set_model(SensorModel(flux_gain=1.1))
        ident.offer(first)
        wait_until(lambda: len(events) == 1 and not ident.model_pending)
        assert ident.identifier.model.flux_gain == 1.1  # renewed...
        ident.offer(second)
        wait_until(lambda: len(events) == 2)
        ident.declare_object_temperature(None)
        assert ident.object_temperature is None  # the worker hands it on with its next batch
    finally:
        ident.close()
    # ...and both contacts used the declared prior.
    assert [e["object_temp_declared_c"] for e in events] == [18.0, 18.0], events
    with pytest.raises(ValueError, match=r"-20\.\.80 C"):
        ident.declare_object_temperature(150.0)
