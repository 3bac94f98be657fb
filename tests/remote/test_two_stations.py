"""Two real `teletherm serve` stations on loopback, through a relay adding 50 ms one way.

The figures are judged by the stations' own clocks and events: the clock offset against the
truth on one host (both loops' t0 are on the same CLOCK_MONOTONIC), the link-loss times from
the last message received to the loop's first safe tick (the supervisor's own event time).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from tests.remote.stations import DELAY_MS, JITTER_MS, LINK_TOKEN, WATCHDOG_S, Pair
from tests.support.wait import wait_until


def up(link: dict[str, Any]) -> bool:
    return link["state"] == "up" and link["clock"]["exchanges"] >= 10 and link["delay_s"]


def test_an_unauthenticated_peer_is_refused(pair: Pair) -> None:
    url = pair.slave.ws + "/ws/link"
    before = pair.slave.health()["link"]["refused"]
    for headers in ({}, {"Authorization": "Bearer not-the-link-token-at-all"}):
        with pytest.raises(InvalidStatus) as info:
            connect(url, additional_headers=headers, open_timeout=30).close()
        assert info.value.response.status_code == 403
    assert pair.slave.health()["link"]["refused"] >= before + 2
    # the experimenter's token is not the link's: a console login cannot drive the robot
    with pytest.raises(InvalidStatus):
        connect(url, additional_headers=pair.slave.auth, open_timeout=30).close()
    # and a one-host station (or the master) has no link endpoint to dial
    with pytest.raises(InvalidStatus):
        connect(pair.master.ws + "/ws/link", additional_headers={
            "Authorization": f"Bearer {LINK_TOKEN}"}, open_timeout=30).close()  # fmt: skip


def test_link_up_with_its_figures_in_health(pair: Pair) -> None:
    def both_up() -> tuple[dict[str, Any], dict[str, Any]] | None:
        links = pair.links()
        return links if up(links[0]) and up(links[1]) else None

    m, s = wait_until(both_up, what="the link up on both stations with clock figures")
    assert m["role"] == "master" and s["role"] == "slave"
    true_offset = m["t0_monotonic_s"] - s["t0_monotonic_s"]  # slave clock - master clock
    for link, truth in ((m, true_offset), (s, -true_offset)):
        clock = link["clock"]
        err = abs(clock["offset_s"] - truth)
        assert err <= clock["error_bound_s"] + 1e-3, (err, clock)
        # the relay adds DELAY_MS each way: the round trip cannot be shorter than that
        assert clock["rtt_min_s"] >= 2 * (DELAY_MS - JITTER_MS) / 1000.0 - 1e-3, clock
        assert link["delay"]["p50"] >= (DELAY_MS - JITTER_MS) / 1000.0 - 1e-3, link["delay"]
        assert link["jitter_s"] is not None
        assert link["peer_safety"]["state"] in ("ok", "tripped", "estop")

    # Nothing lost. The relay's jitter (+-JITTER_MS on each message) reorders messages sent
    # closer together than that, and a message overtaken is counted lost until it arrives
    # (RFC 3550 A.3, server/remote/quality.py): one snapshot may catch one in flight (a run at
    # load ~10 saw 1 of 602 "lost"). A lost message never arrives, so its gap stays: a link
    # that loses nothing shows no loss on a later snapshot, with messages reordered meanwhile.
    def nothing_lost() -> tuple[dict[str, Any], dict[str, Any]] | None:
        links = pair.links()
        return links if all(link["received"]["lost"] == 0 for link in links) else None

    wait_until(nothing_lost, what="no message lost on either side")
    pair.reset_both()
    assert pair.master.health()["link"]["peer_safety"]["state"] in ("ok", "tripped")


def test_pulling_the_link_mid_contact_puts_both_drives_off(pair: Pair) -> None:
    pair.master.call("PUT", "/api/control/coupling", {"coupling": "temperature-temperature"})
    pair.master.call("POST", "/api/sim/touch", {"material": "aluminum", "object_temp_c": 25.0})
    wait_until(  # the slave touches (forwarded), the master sees its contact through the link
        lambda: (pair.master.health()["link"]["peer_signal"] or {}).get("contact"),
        what="the slave's contact, seen on the master",
    )
    assert pair.slave.get("/api/control")["coupling"] == "temperature-temperature"
    pair.reset_both()  # both drives on, coupled, in contact
    losses = [link["losses"] for link in pair.links()]

    pair.relay.pull()
    try:

        def both_lost() -> tuple[dict[str, Any], dict[str, Any]] | None:
            links = pair.links()
            done = all(
                link["losses"] > n and (link["last_loss"] or {}).get("drive_off_after_s")
                for link, n in zip(links, losses, strict=True)
            )
            return links if done else None

        m, s = wait_until(both_lost, what="both stations report the link lost, drive off")
        for link, proc in ((m, pair.master), (s, pair.slave)):
            loss = link["last_loss"]
            # from the last message heard to the loop's first safe tick, on its own clock
            assert loss["drive_off_after_s"] <= WATCHDOG_S + 0.1, loss
            assert proc.health()["safety"]["state"] in ("tripped", "estop")
    finally:
        pair.relay.restore()
    # the link comes back by itself, but the drives stay off until the experimenter resets
    wait_until(lambda: all(up(link) for link in pair.links()), what="the link up again")
    for proc in (pair.master, pair.slave):
        assert proc.health()["safety"]["state"] in ("tripped", "estop")
    pair.reset_both()


def test_a_station_without_a_link_token_does_not_start(tmp_path: Path) -> None:
    import subprocess
    import sys

    done = subprocess.run(
        [sys.executable, "-m", "server", "serve", "--role", "slave", "--data-dir",
         str(tmp_path / "d"), "--port", "0"],
        capture_output=True, text=True, timeout=120,
        env={k: v for k, v in __import__("os").environ.items() if k != "TELETHERM_LINK_TOKEN"},
    )  # fmt: skip
    assert done.returncode == 2 and "link token" in done.stderr, done.stderr


def test_a_recording_puts_the_slaves_samples_on_the_masters_time_axis(pair: Pair) -> None:
    from server.storage.db import make_engine, session_factory
    from server.storage.samples import recording_csv

    pair.reset_both()
    wait_until(lambda: up(pair.links()[0]), what="the link up")
    rec = pair.master.call("POST", "/api/recording/start", {})["recording_id"]
    pair.master.call("POST", "/api/sim/touch", {"material": "pine", "object_temp_c": 24.0})
    pair.master.wait_loop_time(1.0)
    pair.master.call("POST", "/api/sim/release", {})
    pair.master.wait_loop_time(0.5)
    assert pair.master.call("POST", "/api/recording/stop")["n_samples"] > 0
    engine = make_engine(f"sqlite:///{pair.master.data_dir / 'teletherm.db'}")
    try:
        text = b"".join(recording_csv(session_factory(engine), [rec])).decode()
    finally:
        engine.dispose()
    header, *lines = [line.split(",") for line in text.strip().splitlines()]
    t, peer_t, contact = header.index("t_s"), header.index("peer_t_s"), header.index("contact")
    ages = [float(r[t]) - float(r[peer_t]) for r in lines if r[peer_t] not in ("", "nan")]
    assert len(ages) > 0.9 * len(lines)
    assert any(r[contact] == "1" for r in lines)  # the slave's touch, in the master's record
    ages.sort()
    # every slave sample in the master's row was taken at least one relay delay earlier
    assert ages[0] >= (DELAY_MS - JITTER_MS) / 1000.0 - 2e-3, ages[:5]
    # and the freshest ones about that delay: the mapping is not off (a starved machine may
    # hold older ones, which only lengthens the ages)
    assert ages[0] <= (DELAY_MS + JITTER_MS) / 1000.0 + 0.2, ages[:5]


def test_model_mediated_sends_the_slaves_object_model_to_the_master(pair: Pair) -> None:
    pair.reset_both()
    pair.master.call("PUT", "/api/control/coupling", {"coupling": "model-mediated"})
    wait_until(
        lambda: pair.slave.get("/api/control")["coupling"] == "model-mediated",
        what="the coupling forwarded to the slave",
    )
    pair.master.call("POST", "/api/sim/touch", {"material": "aluminum", "object_temp_c": 25.0})
    est = wait_until(
        lambda: (e := pair.master.health()["link"]["peer_estimate"]) and e["effusivity"] and e,
        what="the slave's object estimate on the master",
    )
    assert 10.0 < est["object_temp_c"] < 40.0 and est["effusivity"] > 0
    pair.master.call("POST", "/api/sim/release", {})
