"""The e-stop is never refused (issue 14 item 2): anyone may stop, nobody but the experimenter
may reset, a flood never reaches the loop and never leaves the drives on.

The real `teletherm serve` on the simulator (tests/support/server.py), over HTTP; the
drive's state is read from the loop's own reports (`/api/health`, the loop's reply) and who
stopped from the server's log.
"""

from __future__ import annotations

import json
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from typing import Any

import pytest

from server.api.estop import ESTOP_BURST
from server.api.ratelimit import RateLimiter
from tests.support.server import ServerProcess as Server

pytestmark = pytest.mark.process  # the real `teletherm serve` subprocess

TOKEN_HEADER = "Authorization"


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    with Server(tmp_path_factory.mktemp("estop"), env={"TELETHERM_RATE": "200"}) as srv:
        yield srv


def post(server: Server, path: str, headers: dict[str, str] | None = None, body: Any = None):  # type: ignore[no-untyped-def]
    """(status, JSON) of a POST with exactly these headers (no token unless given)."""
    data = json.dumps(body).encode() if body is not None else None
    req = urllib.request.Request(server.base + path, data=data, method="POST")
    if data is not None:
        req.add_header("Content-Type", "application/json")
    for key, value in (headers or {}).items():
        req.add_header(key, value)
    try:
        with urllib.request.urlopen(req, timeout=15) as resp:
            return resp.status, json.loads(resp.read() or b"null")
    except urllib.error.HTTPError as exc:
        return exc.code, exc.read().decode()


def _reset(server: Server) -> None:
    """Reset as the experimenter; a trip of the loaded machine (a stalled tick) may still be
    latched for a moment, so a refused reset is retried until the deadline."""
    deadline = time.monotonic() + 60
    while True:
        status, body = server.request("POST", "/api/control/reset", {})
        if status == 200 or time.monotonic() > deadline:
            assert status == 200, body
            break
        time.sleep(0.2)
    _wait_safety(server, estop=False)


def _wait_safety(server: Server, *, estop: bool) -> dict[str, Any]:
    deadline = time.monotonic() + 30
    while True:
        safety = server.get("/api/health", auth=False)["safety"]
        if bool(safety.get("estop")) is estop or time.monotonic() > deadline:
            assert bool(safety.get("estop")) is estop, safety
            return dict(safety)
        time.sleep(0.02)


def _estop_lines(server: Server, since: int) -> list[str]:
    return [line for line in server.log()[since:].splitlines() if "e-stop from" in line]


@pytest.fixture
def fresh(server: Server) -> Iterator[int]:
    """Un-stopped at the start and the end; yields the log's length at the start. Waits out
    the limiter's refill (ESTOP_BURST s at 1 token/s) so each test has a full bucket."""
    time.sleep(ESTOP_BURST)
    _reset(server)
    yield len(server.log())
    _reset(server)


def test_anyone_may_stop_and_only_the_experimenter_may_reset(server: Server, fresh: int) -> None:
    status, body = post(server, "/api/control/estop", body={"reason": "no cookie at all"})
    assert status == 200, body
    assert body["ok"] is True and body["safety"]["estop"] is True and body["tick"] > 0
    assert "control" not in body  # nothing about the stimulus for an anonymous caller
    _wait_safety(server, estop=True)
    assert post(server, "/api/control/reset")[0] == 401
    assert post(server, "/api/control/reset", {TOKEN_HEADER: "Bearer nope"})[0] == 401
    _wait_safety(server, estop=True)  # still stopped


def test_a_wrong_token_or_an_unknown_code_still_stops(server: Server, fresh: int) -> None:
    status, body = post(server, "/api/control/estop", {TOKEN_HEADER: "Bearer expired"})
    assert status == 200 and body["safety"]["estop"] is True
    _reset(server)
    status, body = post(server, "/api/control/estop?code=NOPE-NOPE")
    assert status == 200 and body["safety"]["estop"] is True
    _reset(server)
    status, body = server.request("POST", "/api/control/estop", {})
    assert status == 200 and "control" in body  # the experimenter gets the loop's reply


def test_every_stop_is_logged_with_who_and_where(server: Server, fresh: int) -> None:
    post(server, "/api/control/estop", body={"reason": "smoke"})
    post(server, "/api/control/estop", {TOKEN_HEADER: "Bearer wrong-one"})
    post(server, "/api/control/estop?code=ABCD-EFGH")
    deadline = time.monotonic() + 10
    while len(lines := _estop_lines(server, fresh)) < 3 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert len(lines) == 3, lines
    assert all("127.0.0.1" in line for line in lines)  # the client's address
    assert "anonymous: smoke" in lines[0]
    assert "invalid token" in lines[1] and "wrong-one" not in lines[1]  # never the token
    assert "ABCD-EFGH" in lines[2]


def test_a_flood_is_answered_already_stopped_without_reaching_the_loop(
    server: Server, fresh: int
) -> None:
    n = int(ESTOP_BURST) + 25
    answers = [post(server, "/api/control/estop") for _ in range(n)]
    assert all(status == 200 for status, _ in answers), answers
    assert all(body["safety"]["estop"] is True for _, body in answers)
    already = [body for _, body in answers if body.get("already_stopped")]
    time.sleep(0.5)
    forwarded = _estop_lines(server, fresh)
    assert len(already) >= n - ESTOP_BURST - 5  # a token may refill while the flood runs
    assert len(forwarded) == n - len(already), forwarded  # logged = sent to the loop
    _wait_safety(server, estop=True)


def test_a_rate_limited_stop_still_stops_once_someone_reset(server: Server, fresh: int) -> None:
    for _ in range(int(ESTOP_BURST) + 5):
        post(server, "/api/control/estop")
    _reset(server)  # the experimenter resets; the flooding client is out of tokens
    status, body = post(server, "/api/control/estop", body={"reason": "again, at once"})
    assert status == 200 and not body.get("already_stopped"), body
    _wait_safety(server, estop=True)  # the drives are off again


def test_the_limiter_per_client_and_in_total() -> None:
    limiter = RateLimiter(burst=2, rate_hz=1.0, total_burst=3, total_rate_hz=1.0)
    assert [limiter.allow("a", 0.0) for _ in range(3)] == [True, True, False]
    assert limiter.allow("b", 0.0) is True  # b has its own bucket ...
    assert limiter.allow("c", 0.0) is False  # ... but all together only 3
    assert limiter.allow("a", 1.0) is True  # a token back after 1 s
    assert limiter.take_refused("a") == 1 and limiter.take_refused("a") == 0
    small = RateLimiter(max_clients=2)
    for name in "xyz":
        small.allow(name, 0.0)
    assert len(small._clients) == 2
