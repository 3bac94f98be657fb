"""Commands cross a lossy link reliably; the signals may be lost (server/remote/reliable.py).

Two real stations through `teletherm relay` dropping 30 % of the messages each way (and
jittering, so reordering them): every touch, release and coupling the experimenter gives on the
master reaches the slave, once and in order, while the signals go on being lost. Before the
commands were acknowledged and retried, a lost `touch` left the robot finger in the air and a
lost `control` left the two halves on different couplings.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest

from tests.remote.stations import Pair, RelayProcess, station
from tests.support.server import ServerProcess
from tests.support.tiers import tier
from tests.support.wait import wait_until

LOSS = 0.3


@pytest.fixture(scope="module")
@tier("process")
def lossy(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Pair]:
    root = tmp_path_factory.mktemp("lossy")
    slave = station(root / "slave", "slave")
    relay: RelayProcess | None = None
    master: ServerProcess | None = None
    try:
        slave.start()
        relay = RelayProcess(
            slave.base,
            ("--delay-ms", "20", "--jitter-ms", "10", "--loss", str(LOSS), "--seed", "17"),
        ).start()
        master = station(root / "master", "master", "--slave", relay.base).start()
        yield Pair(slave, relay, master)
    finally:
        for proc in (master, relay, slave):
            if proc is not None:
                proc.kill()


def link_up(pair: Pair) -> None:
    wait_until(
        lambda: all(
            link["state"] == "up" and link["clock"]["exchanges"] >= 5 for link in pair.links()
        ),
        what="the lossy link up on both stations",
    )


def slave_contact(pair: Pair) -> bool:
    """The slave's contact switch, as its own signals show it on the master."""
    return bool((pair.master.health()["link"]["peer_signal"] or {}).get("contact"))


def commands(link: dict[str, Any]) -> dict[str, Any]:
    return link["commands"]  # type: ignore[no-any-return]


def test_every_touch_and_release_reaches_the_slave_through_30_percent_loss(
    lossy: Pair,
) -> None:
    link_up(lossy)
    for i in range(6):
        lossy.master.call("POST", "/api/sim/touch", {"material": "aluminum", "object_temp_c": 25.0})
        wait_until(lambda: slave_contact(lossy), what=f"touch {i} followed on the slave")
        lossy.master.call("POST", "/api/sim/release")
        wait_until(lambda: not slave_contact(lossy), what=f"release {i} followed on the slave")
    m, s = lossy.links()
    # the signals were lost, as the relay was told; the commands were sent again until acked
    assert m["loss_fraction"] > LOSS / 3 and s["loss_fraction"] > LOSS / 3, (m, s)
    assert commands(m)["out"]["retransmitted"] > 0, commands(m)
    assert commands(s)["in"]["duplicates"] > 0 or commands(s)["in"]["held_total"] > 0


def test_a_burst_of_commands_lands_in_order_the_last_one_in_force(lossy: Pair) -> None:
    link_up(lossy)
    sequence = ["temperature-temperature", "flux-flux", "temperature-flux", "model-mediated"]
    for coupling in sequence * 2:  # no waiting between them: a reordered one would win
        lossy.master.call("PUT", "/api/control/coupling", {"coupling": coupling})
    for body in ({"material": "copper", "object_temp_c": 25.0}, None, {"material": "pine"}, None):
        if body is None:
            lossy.master.call("POST", "/api/sim/release")
        else:
            lossy.master.call("POST", "/api/sim/touch", body)

    def all_delivered() -> dict[str, Any] | None:
        m, s = lossy.links()
        out, got = commands(m)["out"], commands(s)["in"]
        return s if out["pending"] == 0 and got["delivered"] == out["sent"] else None

    s = wait_until(all_delivered, what="every command acknowledged by the slave")
    assert lossy.slave.get("/api/control")["coupling"] == "model-mediated"
    wait_until(lambda: lossy.slave.health()["link"]["state"] == "up", what="still linked")
    # the last command was a release: the robot finger is off the object, on both views
    wait_until(lambda: not slave_contact(lossy), what="the slave released last")
    assert commands(s)["in"]["held"] == 0


def test_the_passivity_guard_is_off_by_default_and_switched_on_both_stations(lossy: Pair) -> None:
    link_up(lossy)
    lossy.master.call("PUT", "/api/control/coupling", {"coupling": "model-mediated"})
    for station_ in (lossy.master, lossy.slave):
        assert station_.get("/api/control")["guard"] is False
    for on in (True, False):
        assert lossy.master.call("PUT", "/api/control/guard", {"on": on})["control"]["guard"] is on
        wait_until(
            lambda: lossy.slave.get("/api/control")["guard"] is on,  # noqa: B023
            what=f"the slave's guard {'on' if on else 'off'}, forwarded through the loss",
        )
    status, _ = lossy.master.request("PUT", "/api/control/guard", {"on": "maybe"})
    assert status == 422


def test_a_release_given_while_the_link_is_down_reaches_the_slave_on_reconnection(
    lossy: Pair,
) -> None:
    link_up(lossy)
    lossy.master.call("POST", "/api/sim/touch", {"material": "aluminum", "object_temp_c": 25.0})
    wait_until(lambda: slave_contact(lossy), what="the slave touching")
    sessions = [link["sessions"] for link in lossy.links()]
    lossy.relay.pull()
    try:
        wait_until(
            lambda: lossy.master.health()["link"]["state"] != "up", what="the master sees the loss"
        )
        lossy.master.call("POST", "/api/sim/release")  # nobody to forward it to
    finally:
        lossy.relay.restore()
    wait_until(  # a new session (the relay's old connections are dead: the master redials)
        lambda: all(
            link["state"] == "up" and link["sessions"] > n
            for link, n in zip(lossy.links(), sessions, strict=True)
        ),
        what="the link up again",
    )
    wait_until(lambda: not slave_contact(lossy), what="the slave released after reconnection")
    lossy.reset_both()  # the drives stay off until the experimenter's reset
