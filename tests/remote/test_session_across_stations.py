"""A 2AFC session on the master station with the robot finger on the slave station (issue 17
"Done when"): the subject answers over the real subject websocket, the stimuli are touched by
the slave (forwarded over the link, through the relay), and a trial's samples export carries
both sides on the master's axis (`peer_t_s`)."""

from __future__ import annotations

import asyncio
import io
from typing import Any

import pandas as pd

from tests.remote.stations import DELAY_MS, JITTER_MS, Pair
from tests.server.api.test_experiments_e2e import post, raw_get, scripted_subject

PROTOCOL = {
    "kind": "nafc",
    "name": "two-stations-2afc",
    "prompt": {"question": "Which felt colder?"},
    "timing": {"stimulus_window_s": 0.5, "iti_s": 0.2, "interval_gap_s": 0.2},
    "conditions": [
        {
            "name": "cu-oak",
            "target": {"type": "virtual", "material": "copper", "temp_c": 24},
            "foils": [{"type": "virtual", "material": "oak", "temp_c": 24}],
            "repetitions": 2,
        }
    ],
}


def test_a_2afc_session_runs_on_the_master_with_the_slave_on_another_process(
    pair: Pair,
) -> None:
    master = pair.master
    pair.reset_both()
    subject = post(master, "/api/subjects", {"code": "S-remote-01", "consent": True}, want=201)
    proto = post(master, "/api/protocols", {"definition": PROTOCOL}, want=201)
    session = post(
        master,
        "/api/sessions",
        {"subject_id": subject["id"], "protocol_id": proto["id"], "seed": 7},
        want=201,
    )
    answers: list[dict[str, Any]] = []
    seen: list[str] = []

    async def scenario() -> None:
        ready = asyncio.Event()
        task = asyncio.create_task(
            scripted_subject(master, session["join_code"], answers, seen, ready, 400.0)
        )
        await asyncio.wait_for(ready.wait(), 60)
        await asyncio.to_thread(pair.reset_both)
        await asyncio.to_thread(post, master, f"/api/sessions/{session['id']}/start")
        await task

    asyncio.run(scenario())
    done = master.get(f"/api/sessions/{session['id']}")
    assert done["state"] == "complete", done
    assert len(answers) == 2
    trials = master.get(f"/api/sessions/{session['id']}/trials")
    df = pd.read_csv(io.BytesIO(raw_get(master, f"/api/trials/{trials[-1]['id']}/samples")))
    assert {"t_s", "peer_t_s", "T_display_c", "T_robot_c", "contact"} <= set(df.columns)
    assert (df["contact"] == 1).any()  # the slave touched, in the master's trial record
    age = (df["t_s"] - df["peer_t_s"]).dropna()
    assert age.min() >= (DELAY_MS - JITTER_MS) / 1000.0 - 2e-3  # slave samples, aligned
