"""Declared object temperature and the lab's object library, over HTTP on the real server.

The experimenter declares the objects' temperature (`/api/identification/object-temperature`),
touches through `POST /api/sim/touch`, and reads the identification event on `/ws/telemetry`;
then turns a well-determined contact into a lab object (`/api/identification/library`).

References, not the code's own output: the declared temperature is what the event must report
(`object_temp_declared_c`, the prior its contact used) and the simulator's object really is at
it (`object_temp_c` of the touch); knowing T0 removes the direction along which e and T0 trade
off (the transient fixes e (T_face - T0), bench/identification_limits.py), so the posterior of e
can only narrow: for cork, whose flux is small and noisy, by ~2x on this simulator. The bounds
(-20..80 C, 0.01..20 K) are `ObjectTemperature`'s; the groups `classifier.OBJECT_GROUPS`; the
handbook library is the catalogue minus skin (drivers/sim/materials.py).

The tests share one server and run in file order (the library tests use the events the earlier
ones leave).
"""

from __future__ import annotations

import asyncio
import json
import time
import urllib.parse
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError
from websockets.asyncio.client import connect

from drivers.sim.materials import MATERIALS
from server.identification.classifier import (
    CALIBRATED_REL_SD,
    Candidate,
    Classifier,
    library_from_json,
)
from server.identification.library import LibraryError, load_library, save_library
from server.identification.online import OnlineIdentifier
from server.identification.subscriber import TelemetryIdentifier
from server.settings import Settings
from tests.server.api.wsclient import url
from tests.support.server import ServerProcess
from tests.support.tiers import tier
from tests.support.wait import wait_until

DECL = "/api/identification/object-temperature"
LIB = "/api/identification/library"
HANDBOOK = [name for name, m in MATERIALS.items() if m.group != "tissue"]
#: Cold objects against the ~32 C robot finger: a >20 K step, the flux well above the noise.
COLD_C = 10.0


@pytest.fixture(scope="module")
@tier("process")  # the real `teletherm serve` subprocess: its users are `process` tests
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    data: Path = tmp_path_factory.mktemp("serve-declare")
    # Accuracy is judged here, not promptness (identification/test_budget.py tests the deadline).
    env = {"TELETHERM_RATE": "500", "TELETHERM_IDENT_DEADLINE_S": "10"}
    with ServerProcess(data, env=env) as srv:
        yield srv


def ok(server: ServerProcess, method: str, path: str, body: Any = None, code: int = 200) -> Any:
    status, got = server.request(method, path, body)
    assert status == code, (method, path, status, got)
    return got


def detail(body: Any) -> str:
    return json.dumps(body["detail"], ensure_ascii=False) if isinstance(body, dict) else str(body)


def lib_item(name: str) -> str:
    return f"{LIB}/{urllib.parse.quote(name)}"


def identify(server: ServerProcess, material: str, temp_c: float) -> dict[str, Any]:
    """Touch `material` at `temp_c`, return the contact's identification event, release."""

    async def run() -> dict[str, Any]:
        async with connect(url(server.ws, history=0, rate=10), max_size=None) as ws:
            await ws.recv()  # hello
            await asyncio.to_thread(
                ok,
                server,
                "POST",
                "/api/sim/touch",
                {"material": material, "object_temp_c": temp_c},
            )
            end = time.monotonic() + 60
            while time.monotonic() < end:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
                if msg.get("type") == "identification":
                    return msg  # type: ignore[no-any-return]
        raise AssertionError("no identification event")

    try:
        # In a thread of its own: a browser test earlier in the session (playwright's sync
        # API) leaves an event loop running in this one.
        with ThreadPoolExecutor(1) as pool:
            return pool.submit(asyncio.run, run()).result()
    finally:
        ok(server, "POST", "/api/sim/release", {})
        server.wait_loop_time(1.25)  # the next contact's pre-contact second, of the loop's time


def test_every_endpoint_needs_the_experimenter(server: ServerProcess) -> None:
    for method, path, body in (
        ("GET", DECL, None),
        ("PUT", DECL, {"temp_c": 20.0}),
        ("DELETE", DECL, None),
        ("GET", LIB, None),
        ("POST", LIB, {"name": "x", "group": "wood", "effusivity": 400.0}),
        ("DELETE", lib_item("x"), None),
    ):
        status, _ = server.request(method, path, body, auth=False)
        assert status == 401, (method, path)


def test_declare_read_and_forget(server: ServerProcess) -> None:
    assert ok(server, "GET", DECL) == {"declared": False, "temp_c": None, "sd_c": None}
    got = ok(server, "PUT", DECL, {"temp_c": 18.5})
    assert got == {"declared": True, "temp_c": 18.5, "sd_c": 0.3}  # the default sd
    assert ok(server, "GET", DECL) == got
    got = ok(server, "PUT", DECL, {"temp_c": -20.0, "sd_c": 20.0})  # both bounds included
    assert got == {"declared": True, "temp_c": -20.0, "sd_c": 20.0}
    assert ok(server, "DELETE", DECL) == {"declared": False, "temp_c": None, "sd_c": None}
    assert ok(server, "GET", DECL)["declared"] is False


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"temp_c": 80.5}, "temp_c", "-20..80 C"),
        ({"temp_c": -21.0}, "temp_c", "-20..80 C"),
        ({"temp_c": float("nan")}, "temp_c", "-20..80 C"),
        ({"temp_c": float("inf")}, "temp_c", "-20..80 C"),
        ({"temp_c": "warm"}, "temp_c", "number"),
        ({}, "temp_c", "required"),
        ({"sd_c": 0.5}, "temp_c", "required"),
        ({"temp_c": 20.0, "sd_c": 0.005}, "sd_c", "0.01..20 K"),
        ({"temp_c": 20.0, "sd_c": 25.0}, "sd_c", "0.01..20 K"),
        ({"temp_c": 20.0, "sd_c": -1.0}, "sd_c", "0.01..20 K"),
        ({"temp_c": 20.0, "sd_c": float("nan")}, "sd_c", "0.01..20 K"),
        ({"temp_c": 20.0, "kelvin": True}, "kelvin", "xtra"),
    ],
)
def test_a_bad_declaration_is_422_naming_the_field_and_changes_nothing(
    server: ServerProcess, body: dict[str, Any], field: str, words: str
) -> None:
    before = ok(server, "PUT", DECL, {"temp_c": 21.0, "sd_c": 0.5})
    status, got = server.request("PUT", DECL, body)
    assert status == 422, got
    (err,) = got["detail"]
    assert err["loc"] == ["body", field] and words in err["msg"], err
    assert ok(server, "GET", DECL) == before
    ok(server, "DELETE", DECL)


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"name": "tile", "group": "ceramic", "effusivity": 1500.0}, "group", "one of metal"),
        ({"name": "tile", "group": "tissue", "effusivity": 1500.0}, "group", "one of metal"),
        ({"name": "  ", "group": "wood", "effusivity": 400.0}, "name", "1-64 characters"),
        ({"name": "x" * 65, "group": "wood", "effusivity": 400.0}, "name", "1-64 characters"),
        ({"name": "unknown", "group": "wood", "effusivity": 400.0}, "name", "own answer"),
        ({"name": "tile", "group": "wood", "effusivity": -4.0}, "effusivity", "positive"),
        ({"name": "tile", "group": "wood", "effusivity": float("nan")}, "effusivity", "positive"),
        (
            {"name": "tile", "group": "wood", "effusivity": 400.0, "rel_sd": 1.5},
            "rel_sd",
            "0 and 1",
        ),
        (
            {"name": "tile", "group": "wood", "effusivity": 400.0, "rel_sd": 0.0},
            "rel_sd",
            "0 and 1",
        ),
        ({"group": "wood", "effusivity": 400.0}, "name", "required"),
        ({"name": "tile", "group": "wood", "colour": "red"}, "colour", "xtra"),
    ],
)
def test_a_bad_library_object_is_422_naming_the_field(
    server: ServerProcess, body: dict[str, Any], field: str, words: str
) -> None:
    status, got = server.request("POST", LIB, body)
    assert status == 422, got
    (err,) = got["detail"]
    assert err["loc"] == ["body", field] and words in err["msg"], err
    assert ok(server, "GET", LIB)["source"] == "handbook"
    assert not (server.data_dir / "identification" / "library.json").exists()


def test_the_handbook_is_the_library_without_a_lab_file(server: ServerProcess) -> None:
    got = ok(server, "GET", LIB)
    assert got["source"] == "handbook" and got["path"] is None and got["error"] is None
    assert [c["name"] for c in got["candidates"]] == HANDBOOK
    oak = next(c for c in got["candidates"] if c["name"] == "oak")
    assert oak["effusivity"] == pytest.approx(MATERIALS["oak"].effusivity)


def test_a_declared_temperature_narrows_the_estimate(server: ServerProcess) -> None:
    """The same cork at the same temperature, without and then with its temperature declared."""
    ok(server, "DELETE", DECL)
    blind = identify(server, "cork", COLD_C)
    assert blind["object_temp_declared_c"] is None and blind["object_temp_declared_sd_c"] is None

    # Without a declaration, no lab object from it: the server says why, with the figure.
    status, got = server.request("POST", LIB, {"name": "lab cork", "group": "foam"})
    assert status == 409, got
    assert "declare the object's temperature and touch it again" in detail(got), got
    assert f"±{100 * blind['uncertainty']:.0f} %" in detail(got), got

    ok(server, "PUT", DECL, {"temp_c": COLD_C, "sd_c": 0.2})
    told = identify(server, "cork", COLD_C)
    assert told["object_temp_declared_c"] == COLD_C and told["object_temp_declared_sd_c"] == 0.2
    assert told["uncertainty"] < blind["uncertainty"], (told, blind)
    assert told["best"] == "cork", told
    assert isinstance(told["lookalikes"], list)
    # The declaration stays for the next contacts until forgotten.
    assert ok(server, "GET", DECL) == {"declared": True, "temp_c": COLD_C, "sd_c": 0.2}


def test_a_lab_object_from_the_last_contact(server: ServerProcess) -> None:
    path = server.data_dir / "identification" / "library.json"
    ok(server, "PUT", DECL, {"temp_c": COLD_C})
    ev = identify(server, "oak", COLD_C)
    assert ev["object_temp_declared_c"] == COLD_C and ev["uncertainty"] <= 0.05, ev

    got = ok(server, "POST", LIB, {"name": "lab oak", "group": "wood"}, code=201)
    expect_sd = max(CALIBRATED_REL_SD, ev["uncertainty"])
    assert got["added"] == {
        "name": "lab oak",
        "group": "wood",
        "effusivity": ev["effusivity"],
        "rel_sd": expect_sd,
    }
    assert got["from_event"]["contact_t_s"] == ev["contact_t_s"]
    assert got["source"] == "lab" and [c["name"] for c in got["candidates"]] == ["lab oak"]
    # On disk, in the classifier's own library format, atomically written.
    assert library_from_json(path) == (Candidate("lab oak", "wood", ev["effusivity"], expect_sd),)
    assert [p.name for p in path.parent.iterdir()] == ["library.json"]
    assert ok(server, "GET", LIB)["source"] == "lab"

    status, got = server.request("POST", LIB, {"name": "lab oak", "group": "wood"})
    assert status == 409 and "already has an object named 'lab oak'" in detail(got), got

    # Applied live: the next contact is classified against the lab's objects only.
    again = identify(server, "oak", COLD_C)
    assert again["best"] == "lab oak", again
    assert [c["name"] for c in again["candidates"]] == ["lab oak", "unknown"], again

    # An object whose effusivity the lab knows: the calibrated spread by default.
    got = ok(
        server, "POST", LIB, {"name": "tile/2", "group": "stone_glass", "effusivity": 1500.0}, 201
    )
    assert got["added"]["rel_sd"] == CALIBRATED_REL_SD
    assert [c.name for c in library_from_json(path)] == ["lab oak", "tile/2"]

    got = ok(server, "DELETE", lib_item("tile/2"))
    assert got["source"] == "lab" and [c["name"] for c in got["candidates"]] == ["lab oak"]
    got = ok(server, "DELETE", lib_item("lab oak"))
    assert got["source"] == "handbook" and [c["name"] for c in got["candidates"]] == HANDBOOK
    assert not path.exists() and got["path"] is None
    status, got = server.request("DELETE", lib_item("lab oak"))
    assert status == 404 and "handbook is in use" in detail(got), got
    ok(server, "DELETE", DECL)


def test_a_loose_estimate_is_no_lab_object(server: ServerProcess) -> None:
    """A last event looser than 5 %, even under a declaration: refused with its figure."""
    ok(server, "PUT", DECL, {"temp_c": COLD_C, "sd_c": 5.0})  # a poorly known temperature
    ev = identify(server, "cork", COLD_C)
    ok(server, "DELETE", DECL)
    assert ev["uncertainty"] > 0.05, ev
    status, got = server.request("POST", LIB, {"name": "lab cork", "group": "foam"})
    assert status == 409 and "at most 5 %" in detail(got), got
    assert f"±{100 * ev['uncertainty']:.0f} %" in detail(got), got
    assert ok(server, "GET", LIB)["source"] == "handbook"


@pytest.mark.process
def test_a_lab_file_is_loaded_at_start_and_a_corrupt_one_ignored(tmp_path: Path) -> None:
    lib_dir = tmp_path / "good" / "identification"
    lib_dir.mkdir(parents=True)
    rows = [{"name": "my oak", "group": "wood", "effusivity": 470.0, "rel_sd": 0.03}]
    (lib_dir / "library.json").write_text(json.dumps(rows))
    with ServerProcess(tmp_path / "good", env={"TELETHERM_RATE": "200"}) as srv:
        got = ok(srv, "GET", LIB)
    assert got["source"] == "lab" and got["candidates"] == rows and got["error"] is None

    bad_dir = tmp_path / "bad" / "identification"
    bad_dir.mkdir(parents=True)
    corrupt = b'[{"name": "my oak", "group": "wood"'  # cut short
    (bad_dir / "library.json").write_bytes(corrupt)
    with ServerProcess(tmp_path / "bad", env={"TELETHERM_RATE": "200"}) as srv:
        got = ok(srv, "GET", LIB)
        assert got["source"] == "handbook" and [c["name"] for c in got["candidates"]] == HANDBOOK
        assert "library.json" in got["error"], got
        status, body = srv.request("POST", LIB, {"name": "x", "group": "wood", "effusivity": 4e2})
        assert status == 409 and "left as it is" in detail(body), body
        status, body = srv.request("DELETE", lib_item("my oak"))
        assert status == 409, body
        log = srv.log()
    assert (bad_dir / "library.json").read_bytes() == corrupt  # never overwritten
    assert "lab object library unusable" in log


# ---- the subscriber's part (no server) ---------------------------------------------------


def test_library_is_no_station_name() -> None:
    with pytest.raises(ValidationError, match="reserved"):
        Settings(station="library")


def test_a_new_classifier_waits_for_the_contact_in_progress_to_end() -> None:
    rate_hz = 500.0
    n0, n1, n2 = 750, 400, 250  # free 1.5 s, touching 0.8 s, free 0.5 s
    t = np.arange(n0 + n1 + n2) / rate_hz
    touching = np.r_[np.zeros(n0), np.ones(n1), np.zeros(n2)]
    data = np.column_stack((t, 30.0 + 0.01 * np.sin(t), -0.05 * touching, touching))
    old = Classifier()
    new = Classifier([Candidate("lab oak", "wood", 470.0, 0.03)])
    ident = TelemetryIdentifier(
        ("t_s", "T_robot_c", "phi_slave_w", "contact"), lambda ev: None, OnlineIdentifier(None, old)
    ).start()
    try:
        ident.offer(data[:800])  # 0.1 s into the contact
        wait_until(lambda: ident.identifier.in_contact, what="the worker to see the contact")
        ident.set_classifier(new, "lab")
        assert ident.classifier is new and ident.library_source == "lab"
        assert ident.identifier.classifier is old  # the contact keeps the classifier it began with
        ident.offer(data[800:])
        wait_until(
            lambda: ident.identifier.classifier is new,
            what="the new classifier once the contact ended",
        )
    finally:
        ident.close()
    assert ident.errors == 0


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[]", "empty"),
        ("not json", "not a candidate library"),
        ('[{"name": "a", "group": "wood"}]', "not a candidate library"),
        ('[{"name": "a", "group": "wood", "effusivity": -1}]', "effusivity must be positive"),
        ('[{"name": "a", "group": "liquid", "effusivity": 400}]', "not one of metal"),
        ('[{"name": "unknown", "group": "wood", "effusivity": 400}]', "own answer"),
        (
            '[{"name": "a", "group": "wood", "effusivity": 400},'
            ' {"name": "a", "group": "foam", "effusivity": 90}]',
            "appears twice",
        ),
    ],
)
def test_an_unusable_library_file_says_why(tmp_path: Path, text: str, words: str) -> None:
    path = tmp_path / "identification" / "library.json"
    path.parent.mkdir()
    path.write_text(text)
    with pytest.raises(LibraryError, match=words) as err:
        load_library(tmp_path)
    assert str(path) in str(err.value)
    assert path.read_text() == text


def test_the_library_file_round_trips_and_empties_to_nothing(tmp_path: Path) -> None:
    assert load_library(tmp_path) is None and load_library(None) is None
    lab = (Candidate("lab oak", "wood", 470.0, 0.03), Candidate("tile", "stone_glass", 1500.0))
    save_library(tmp_path, lab)
    assert load_library(tmp_path) == lab
    assert save_library(tmp_path, ()) is None
    assert not (tmp_path / "identification" / "library.json").exists()
