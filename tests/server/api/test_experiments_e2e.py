"""A whole protocol end to end on the real server: virtual objects touched by the simulated
slave, a scripted subject answering over the real subject websocket, and the exports reloaded
into pandas/numpy with the right numbers."""

from __future__ import annotations

import asyncio
import contextlib
import io
import itertools
import json
import time
import urllib.request
import zipfile
from collections.abc import Iterator
from typing import Any

import numpy as np
import pandas as pd
import pytest
from websockets.asyncio.client import connect

from tests.support.server import TOKEN, ServerProcess

pytestmark = pytest.mark.process  # the real `teletherm serve` subprocess

RATE_HZ = 200.0
FORBIDDEN = (
    "copper",
    "oak",
    "glass",
    "material",
    "temp",
    "effusiv",
    "condition",
    "correct",
    "stimul",
)

PROTOCOL = {
    "kind": "nafc",
    "name": "which-is-metal",
    "prompt": {"question": "Which felt colder?", "confidence": {"min": 1, "max": 3}},
    "timing": {"stimulus_window_s": 0.3, "iti_s": 0.1, "interval_gap_s": 0.1},
    "design": {"practice_trials": 1},
    "conditions": [
        {
            "name": "cu-oak",
            "target": {"type": "virtual", "material": "copper", "temp_c": 24},
            "foils": [{"type": "virtual", "material": "oak", "temp_c": 24}],
            "repetitions": 3,
        },
        {
            "name": "cu-glass",
            "target": {"type": "virtual", "material": "copper", "temp_c": 24},
            "foils": [{"type": "virtual", "material": "glass", "temp_c": 24}],
            "repetitions": 2,
        },
    ],
}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServerProcess]:
    srv = ServerProcess(tmp_path_factory.mktemp("e2e"), env={"TELETHERM_RATE": str(RATE_HZ)})
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()
        srv.kill()


def raw_get(server: ServerProcess, path: str) -> bytes:
    req = urllib.request.Request(server.base + path)
    req.add_header("Authorization", f"Bearer {TOKEN}")
    with urllib.request.urlopen(req, timeout=30) as resp:
        return resp.read()


def diagnose(server: ServerProcess, session_id: int) -> str:
    """What to read when a run on this shared machine goes wrong: the runner, the loop, the log."""
    try:
        live = server.get(f"/api/sessions/{session_id}")
        health = server.get("/api/health", auth=False)
    except Exception as exc:  # the server itself may be gone
        live, health = {"error": repr(exc)}, {}
    return f"session: {live}\nhealth: {health}\nlog: {server.log()[-3000:]}"


def post(server: ServerProcess, path: str, body: Any = None, want: int = 200) -> Any:
    status, out = server.request("POST", path, body if body is not None else {})
    assert status == want, (status, out, server.log()[-4000:])
    return out


async def scripted_subject(
    server: ServerProcess,
    code: str,
    answers: list[dict[str, Any]],
    seen: list[str],
    ready: asyncio.Event,
    deadline_s: float = 240.0,
) -> None:
    """Answer every prompt: always the first interval, after ~50 ms, confidence 2. `ready` is
    set once the server has spoken to this subject (its first message)."""
    async with connect(f"{server.ws}/ws/subject/{code}") as ws:
        t_end = time.monotonic() + deadline_s
        while time.monotonic() < t_end:
            raw = await asyncio.wait_for(ws.recv(), timeout=max(0.1, t_end - time.monotonic()))
            ready.set()
            seen.append(str(raw))
            msg = json.loads(raw)
            if msg["type"] == "done":
                return
            assert msg["type"] != "error", msg
            if msg["type"] == "prompt":
                rt = 0.05 + 0.01 * len(answers)
                await asyncio.sleep(0.05)
                answer = {
                    "type": "answer",
                    "prompt_id": msg["prompt_id"],
                    "answer": "1",
                    "reaction_time_s": rt,
                }
                if msg.get("confidence"):  # rate only when the protocol asks
                    answer["confidence"] = 2
                await ws.send(json.dumps(answer))
                answers.append({**answer, "trial_number": msg["trial_number"]})
        raise AssertionError("the session did not finish in time")


def test_nafc_session_end_to_end(server: ServerProcess) -> None:
    subject = post(server, "/api/subjects", {"code": "S-e2e-01", "consent": True}, want=201)
    proto = post(server, "/api/protocols", {"definition": PROTOCOL}, want=201)
    assert proto["version"] == 1 and not proto["locked"]
    session = post(
        server,
        "/api/sessions",
        {
            "subject_id": subject["id"],
            "protocol_id": proto["id"],
            "seed": 12345,
            "experimenter": "e2e",
        },
        want=201,
    )
    code = session["join_code"]
    assert len(code) == 8 and session["device_mode"] == "sim"
    status, msg = server.request("GET", f"/api/subject/{code}", auth=False)
    assert status == 200 and msg["type"] == "wait"

    answers: list[dict[str, Any]] = []
    seen: list[str] = []

    async def scenario() -> None:
        ready = asyncio.Event()
        subject_task = asyncio.create_task(scripted_subject(server, code, answers, seen, ready))
        await asyncio.wait_for(ready.wait(), 60)
        await asyncio.to_thread(post, server, f"/api/sessions/{session['id']}/start")
        await subject_task

    asyncio.run(scenario())
    done = server.get(f"/api/sessions/{session['id']}")
    assert len(answers) == 1 + 3 + 2, diagnose(server, session["id"])  # practice + repetitions
    assert done["state"] == "complete"

    # the subject saw nothing about the stimuli
    for frame in seen:
        low = frame.lower()
        assert not any(word in low for word in FORBIDDEN), frame

    # a used protocol is immutable
    status, _ = server.request("PUT", f"/api/protocols/{proto['id']}", {"definition": PROTOCOL})
    assert status == 409

    # CSV export reloads with the right numbers
    csv_bytes = raw_get(server, f"/api/sessions/{session['id']}/export?format=csv")
    df = pd.read_csv(io.BytesIO(csv_bytes))
    assert len(df) == len(answers)
    assert df["practice"].tolist() == [1] + [0] * (len(df) - 1)
    assert (df["answer"].astype(str) == "1").all()
    expected_correct = (df["correct_answer"].astype(str) == "1").astype(int)
    assert df["correct"].tolist() == expected_correct.tolist()
    np.testing.assert_allclose(df["reaction_time_s"], [a["reaction_time_s"] for a in answers])
    assert (df["confidence"] == 2).all()
    assert set(df.loc[df.practice == 0, "condition"]) == {"cu-oak", "cu-glass"}
    assert df.loc[df.practice == 0, "condition"].value_counts().to_dict() == {
        "cu-oak": 3,
        "cu-glass": 2,
    }
    target_col = [f"stimulus_{int(c)}_material" for c in df["correct_answer"]]
    assert all(df.loc[i, col] == "copper" for i, col in enumerate(target_col))
    assert (df["stimulus_1_effusivity"] > 0).all() and (df["state"] == "complete").all()
    assert (df["coupling"] == "flux-temperature").all()

    # the report agrees with the CSV
    report = server.get(f"/api/sessions/{session['id']}/report")
    scored = df[df.practice == 0]
    for cond, group in scored.groupby("condition"):
        assert report["percent_correct"][cond]["n"] == len(group)
        assert report["percent_correct"][cond]["p"] == pytest.approx(group["correct"].mean())

    # events: every transition of a trial, in order, with monotonic ns
    trials = server.get(f"/api/sessions/{session['id']}/trials")
    events = server.get(f"/api/sessions/{session['id']}/events?kind=transition")
    first = [e for e in events if e["trial_id"] == trials[1]["id"]]
    assert [e["name"] for e in first] == [
        "preparing",
        "waiting_contact",
        "stimulus",
        "preparing",
        "waiting_contact",
        "stimulus",
        "response",
        "inter_trial",
        "complete",
    ]
    assert all(b["mono_ns"] >= a["mono_ns"] for a, b in itertools.pairwise(first))

    # a trial's samples: lossless floats at the loop rate, in contact during the windows
    samples = raw_get(server, f"/api/trials/{trials[1]['id']}/samples?format=csv")
    sdf = pd.read_csv(io.BytesIO(samples))
    t = sdf["t_s"].to_numpy()
    assert len(t) > 0.8 * RATE_HZ * 0.6 and np.all(np.diff(t) > 0)
    assert np.median(np.diff(t)) == pytest.approx(1 / RATE_HZ, rel=0.05)
    assert sdf["contact"].max() == 1.0 and sdf["contact"].min() == 0.0
    assert trials[1]["metrics"].get("contact_windows", 0) >= 1

    # JSON and zip exports
    doc = json.loads(raw_get(server, f"/api/sessions/{session['id']}/export?format=json"))
    assert (
        len(doc["trials"]) == len(df) and doc["protocol"]["definition"]["name"] == PROTOCOL["name"]
    )
    assert doc["trials"][1]["response"]["answer"] == "1"
    zbytes = raw_get(server, f"/api/sessions/{session['id']}/export?format=zip")
    with zipfile.ZipFile(io.BytesIO(zbytes)) as zf:
        names = zf.namelist()
        assert any(n.endswith("trials.csv") for n in names)
        assert any(n.endswith("_beh.tsv") for n in names)
        assert sum("samples/" in n for n in names) == len(df)
        tsv = next(n for n in names if n.endswith("_beh.tsv"))
        bids = pd.read_csv(zf.open(tsv), sep="\t", na_values="n/a")
        assert len(bids) == len(df)


STAIRCASE = {
    "kind": "staircase",
    "name": "effusivity-staircase",
    "parameter": "effusivity",
    "template": {"type": "virtual", "effusivity": 3000.0, "temp_c": 24.0},
    "reference": {"type": "virtual", "effusivity": 1000.0, "temp_c": 24.0},
    "timing": {"stimulus_window_s": 0.2, "iti_s": 0.05, "interval_gap_s": 0.05},
    "staircases": [
        {
            "name": "s",
            "start_val": 3000.0,
            "step_sizes": [500.0],
            "n_up": 1,
            "n_down": 1,
            "n_reversals": None,
            "n_trials": 6,
            "min_val": 1100.0,
        }
    ],
}


def test_staircase_on_continuous_effusivity(server: ServerProcess) -> None:
    """Virtual objects of any effusivity reach the simulated slave; the levels follow the rule."""
    subject = post(server, "/api/subjects", {"code": "S-e2e-02"}, want=201)
    proto = post(server, "/api/protocols", {"definition": STAIRCASE}, want=201)
    session = post(
        server,
        "/api/sessions",
        {"subject_id": subject["id"], "protocol_id": proto["id"], "seed": 7},
        want=201,
    )
    answers: list[dict[str, Any]] = []
    seen: list[str] = []

    async def scenario() -> None:
        ready = asyncio.Event()
        task = asyncio.create_task(
            scripted_subject(server, session["join_code"], answers, seen, ready)
        )
        await asyncio.wait_for(ready.wait(), 60)
        await asyncio.to_thread(post, server, f"/api/sessions/{session['id']}/start")
        await task

    asyncio.run(scenario())
    df = pd.read_csv(
        io.BytesIO(raw_get(server, f"/api/sessions/{session['id']}/export?format=csv"))
    )
    assert len(df) == 6 and (df["state"] == "complete").all(), diagnose(server, session["id"])
    levels, correct = df["intensity"].tolist(), df["correct"].tolist()
    assert levels[0] == 3000.0
    for i in range(5):  # 1-up/1-down, 500 per step, floor 1100 (worked by hand, not replayed)
        step = -500.0 if correct[i] else 500.0
        assert levels[i + 1] == max(1100.0, levels[i] + step)
    for _, row in df.iterrows():  # the test object has the level's effusivity, the other 1000
        effs = sorted([row["stimulus_1_effusivity"], row["stimulus_2_effusivity"]])
        assert effs == sorted([row["intensity"], 1000.0])
    report = server.get(f"/api/sessions/{session['id']}/report")
    track = report["adaptive"][-1]["handlers"]["s"]["intensities"]
    assert track == levels


def test_a_killed_server_loses_no_answer(server: ServerProcess) -> None:
    """SIGKILL mid-session: every acknowledged answer survives; the run is marked interrupted
    at the next start and the trial's samples stop less than a second before the kill."""
    long_protocol = {
        **PROTOCOL,
        "name": "kill-me",
        "design": {"practice_trials": 0},
        "conditions": [{**PROTOCOL["conditions"][0], "repetitions": 50}],
    }
    subject = post(server, "/api/subjects", {"code": "S-e2e-03"}, want=201)
    proto = post(server, "/api/protocols", {"definition": long_protocol}, want=201)
    session = post(
        server,
        "/api/sessions",
        {"subject_id": subject["id"], "protocol_id": proto["id"], "seed": 3},
        want=201,
    )
    acked: list[str] = []
    ready = asyncio.Event()

    async def subject_until(n: int) -> None:
        async with connect(f"{server.ws}/ws/subject/{session['join_code']}") as ws:
            while len(acked) < n:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
                ready.set()
                if msg["type"] == "prompt":
                    await ws.send(
                        json.dumps(
                            {
                                "type": "answer",
                                "prompt_id": msg["prompt_id"],
                                "answer": "2",
                                "confidence": 1,
                            }
                        )
                    )
                elif msg["type"] == "ack":
                    acked.append(msg["prompt_id"])

    async def scenario() -> None:
        task = asyncio.create_task(subject_until(3))
        await asyncio.wait_for(ready.wait(), 60)
        await asyncio.to_thread(post, server, f"/api/sessions/{session['id']}/start")
        await task
        # the next trial runs (and waits for its answer) for 2 s of the loop's own time
        await asyncio.to_thread(server.wait_loop_time, 2.0)

    asyncio.run(scenario())
    # The loop's clock just before the kill (a lower bound: its stats come every 0.25 s); the
    # samples' t_s run on the same clock, so what is lost is judged on the loop's own time.
    loop_t_at_kill_s = server.health()["loop"]["uptime_s"]
    server.kill9()  # SIGKILL: no shutdown code runs in the server
    server.start()  # same data directory: recovery at start-up
    after = server.get(f"/api/sessions/{session['id']}")
    assert after["state"] == "interrupted"
    trials = server.get(f"/api/sessions/{session['id']}/trials")
    answered = [t for t in trials if t["response"] is not None]
    assert len(answered) == len(acked) == 3
    assert all(t["state"] == "complete" for t in trials[:2])
    assert trials[-1]["state"] == "interrupted"
    samples = raw_get(server, f"/api/trials/{trials[-1]['id']}/samples?format=csv")
    stored = pd.read_csv(io.BytesIO(samples))
    assert len(stored) > 0
    lost_s = loop_t_at_kill_s - float(stored["t_s"].iloc[-1])
    assert lost_s < 1.0, f"{lost_s:.3f} s of samples lost before the kill (bound: 1 s)"
    jumps = stored["tick"].diff().dropna()
    assert (jumps == 1).all(), f"samples missing inside the trial: tick jumps {jumps.max()}"


RAMPS = {
    "kind": "method_of_limits",
    "name": "qst-short",
    "baseline_c": 32.0,
    "ramp_rate_c_per_s": 3.0,
    "return_rate_c_per_s": 6.0,
    "adapt_s": 0.5,
    "cutoff_cold_c": 26.0,
    "cutoff_warm_c": 38.0,
    "ramps": [{"direction": "cold", "repetitions": 1}, {"direction": "warm", "repetitions": 1}],
}


def test_method_of_limits_ramps_the_real_display(server: ServerProcess) -> None:
    """The runner ramps the display through `display_setpoint`; the simulated display follows
    (telemetry), the subject's "stop" ends each ramp, and the session completes."""
    subject = post(server, "/api/subjects", {"code": "S-e2e-mol"}, want=201)
    proto = post(server, "/api/protocols", {"definition": RAMPS}, want=201)
    session = post(
        server,
        "/api/sessions",
        {"subject_id": subject["id"], "protocol_id": proto["id"], "seed": 1},
        want=201,
    )
    stops: list[float] = []
    display: list[float] = []

    ready = asyncio.Event()

    async def subject_stops() -> None:
        """Says "stop" 1 s after each ramp starts (~3 C from baseline at 3 C/s)."""
        async with connect(f"{server.ws}/ws/subject/{session['join_code']}") as ws:
            end = time.monotonic() + 240
            while time.monotonic() < end:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
                ready.set()
                if msg["type"] == "done":
                    return
                assert msg["type"] != "error", msg
                if msg["type"] == "prompt":
                    await asyncio.sleep(1.0)
                    stops.append(time.monotonic())
                    await ws.send(
                        json.dumps(
                            {"type": "answer", "prompt_id": msg["prompt_id"], "answer": "stop"}
                        )
                    )
            raise AssertionError("the session did not finish in time")

    async def watch_display(done: asyncio.Event) -> None:
        tel_url = f"{server.ws}/ws/telemetry?token={TOKEN}&rate=50&history=0"
        async with connect(tel_url, max_size=None) as ws:
            while not done.is_set():
                with contextlib.suppress(TimeoutError):
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
                    if msg["type"] == "samples":
                        display.extend(v for v in msg["data"]["T_display_c"] if v is not None)

    async def scenario() -> None:
        done = asyncio.Event()
        watcher = asyncio.create_task(watch_display(done))
        task = asyncio.create_task(subject_stops())
        await asyncio.wait_for(ready.wait(), 60)
        await asyncio.to_thread(post, server, f"/api/sessions/{session['id']}/start")
        try:
            await task
        finally:
            done.set()
            await watcher

    asyncio.run(scenario())
    live = server.get(f"/api/sessions/{session['id']}")
    assert live["state"] == "complete", diagnose(server, session["id"])
    df = pd.read_csv(
        io.BytesIO(raw_get(server, f"/api/sessions/{session['id']}/export?format=csv"))
    )
    assert len(df) == 2 and (df["state"] == "complete").all(), df.to_dict("records")
    assert len(stops) == 2
    # the display itself went ~3 C below and then above the 32 C baseline (hand-computed: 3 C/s
    # for ~1 s; wide bounds for a loaded machine, but far outside the neutral hold's +-0.5 C)
    temps = np.asarray(display)
    assert temps.size > 50
    assert temps.min() < 30.5 and temps.max() > 33.5, (temps.min(), temps.max())
    assert temps.min() > 26.0 - 0.5 and temps.max() < 38.0 + 0.5  # never past the cut-offs
    health = server.get("/api/health")  # the experimenter's view has the control block
    assert health["control"]["display_setpoint_c"] is None  # handed back to the coupling
    # tests/conftest.py: test servers inherit TELETHERM_REALTIME=false unless they ask (several
    # SCHED_FIFO spinning loops at once exhaust this 2-core machine's real-time budget)
    assert health["loop"]["policy"] == "SCHED_OTHER"
