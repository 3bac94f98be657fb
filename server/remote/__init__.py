"""Teleoperation across a network: the link between a master and a slave station.

The two stations are two `teletherm serve` processes (`--role master --slave URL`, `--role
slave`), each with its own 1 kHz loop and supervisor. This package is their link (docs/remote.md
"Link"): the messages and their codec (`messages`), the clock-offset and round-trip estimate
(`clock`), the link's quality figures (`quality`), the session with its watchdog (`session`),
the master's connector (`client`), the feed of the peer's signals into the control process
(`feed`, `board`) and the fault-injecting relay the tests run (`relay`). The coupling
algorithms are not here: they are pure, in server/control/.
"""
