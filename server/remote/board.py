"""A station's boards: its own side, and the peer's side as a board fed by the link.

The control loop (server/control/loop.py) reads a master and a slave reading every tick and
commands both. On a station of a two-station teleoperator only one side is here; the other is
`RemoteSideBoard`: its readings are the peer's latest signals (zero-order hold), fed by the
server process through `server.remote.feed`, and its commands go nowhere (the peer's own loop
drives its own side). So the supervisor, the couplings and the recorder work unchanged, and
the safety rule of a link is the supervisor's own rule for a board: a reading that is not fresh
trips it and both drives go off.

Stale, here: no new signal for `stale_after_s` (the link's watchdog time), or a signal older
than `max_age_s` on arrival (a link queueing seconds of data is as bad as a dead one). A stale
reading carries `Fault.LINK` and `stale=True` (drivers/base.py: "a stale reading must never be
used to drive").

`build_master_station(spec)` / `build_slave_station(spec)` are the control process's boards
factories for a station (`LoopSpec.boards_factory`, set by server/app.py): the simulator
carrying only the local side (its plant still simulates both; the other half stays idle), or
the serial board on the local side's port; then the peer's side, fed by the link's feed named in
`$TELETHERM_LINK_FEED`, stale after the supervisor's `stale_s` (the link's watchdog time).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from drivers.base import (
    Board,
    BoardInfo,
    ChannelLimits,
    ChannelReading,
    DriveCommand,
    Fault,
    LinkStats,
    Side,
)
from drivers.sim.board import SimBoard
from drivers.sim.materials import Material, get_material
from server.remote.feed import Estimate, FeedReceiver, FeedSample, FeedSender

#: The module limits the remote side is judged by (the seed's TEC1-12706-class module; the
#: peer's own board enforces its real ones).
REMOTE_LIMITS = ChannelLimits(max_current_a=6.0, max_voltage_v=15.4, min_temp_c=-40, max_temp_c=150)


class RemoteSideBoard:
    """The peer's side as a `Board`: latest signal from the feed, stale when the link is."""

    def __init__(
        self, side: Side, feed: str, *, stale_after_s: float = 0.25, max_age_s: float = 1.0
    ) -> None:
        self.side = side
        self.feed_name = feed
        self.stale_after_s = stale_after_s
        self.max_age_s = max_age_s
        self._info = BoardInfo(
            board_id=f"remote-{side.value}",
            protocol_version=1,
            sides=(side,),
            limits={side: REMOTE_LIMITS},
            firmware="teletherm-link",
            simulated=False,
        )
        self._rx: FeedReceiver | None = None
        self._last: FeedSample | None = None
        self._arrived_s = -math.inf
        self._stats = LinkStats()
        self.late_dropped = 0  # samples older than the one held (reordered on the way)
        self.last_command: DriveCommand = DriveCommand.off()

    @property
    def info(self) -> BoardInfo:
        return self._info

    def connect(self) -> None:
        global _ACTIVE
        if self._rx is None:
            self._rx = FeedReceiver(self.feed_name)
        self._stats.connected = True
        _ACTIVE = self

    @property
    def estimate(self) -> Estimate | None:
        """The peer's latest model estimate and exergy (server/remote/feed.py), or None."""
        return self._rx.estimate if self._rx is not None else None

    def read(self, now_s: float) -> Mapping[Side, ChannelReading]:
        if self._rx is not None:
            for sample in self._rx.drain():
                self._stats.frames_rx += 1
                if self._last is not None and sample.time_mono_s <= self._last.time_mono_s:
                    self.late_dropped += 1
                    continue
                self._last = sample
                self._arrived_s = now_s
        s = self._last
        age = now_s - self._arrived_s
        if s is None:
            stale = True
            reading = ChannelReading(
                self.side, 0.0, math.nan, math.nan, math.nan, 0.0, 0.0, False,
                Fault.LINK, 0.0, True, 0,
            )  # fmt: skip
        else:
            stale = age > self.stale_after_s or now_s - s.time_mono_s > self.max_age_s
            faults = Fault(s.faults & 0xFF) | (Fault.LINK if stale else Fault.NONE)
            reading = ChannelReading(
                self.side, s.time_mono_s, s.temp_c, s.plate_c, s.flux_w, s.current_a,
                s.voltage_v, s.contact, faults, self._arrived_s, stale, s.seq,
            )  # fmt: skip
        if stale:
            self._stats.stale_reads += 1
        self._stats.last_seen_age_s = age
        return {self.side: reading}

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        """The peer drives its own side: kept for the record, sent nowhere."""
        cmd = commands.get(self.side)
        if cmd is not None:
            self.last_command = cmd

    def safe_off(self) -> None:
        self.last_command = DriveCommand.off()

    def close(self) -> None:
        if self._rx is not None:
            self._rx.close()
            self._rx = None
        self._stats.connected = False

    def stats(self) -> LinkStats:
        st = self._stats
        st.extra = {
            "late_dropped": float(self.late_dropped),
            "feed_bad": float(self._rx.bad if self._rx is not None else 0),
        }
        return st


#: The remote board connected in this process (a control process runs one station's loop): the
#: station's coupling half reads the peer's estimate from it (server/remote/coupling.py).
_ACTIVE: RemoteSideBoard | None = None


def active_remote() -> RemoteSideBoard | None:
    return _ACTIVE


def _properties(mat: Material) -> dict[str, Any]:
    """A material as the link carries it (messages.py kind "m")."""
    return {
        "name": mat.name,
        "conductivity": mat.conductivity,
        "density": mat.density,
        "specific_heat": mat.specific_heat,
        "group": mat.group,
    }


class OneSideSimBoard(SimBoard):
    """The simulator showing one side only (a `SimBoard`, so touch/release and the plant's
    truth columns still work); the plant's other half is never commanded and stays idle."""

    def __init__(self, side: Side, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.local_side = side
        self._touch_out: FeedSender | None = None
        info = self._info
        self._info = BoardInfo(
            board_id=info.board_id,
            protocol_version=info.protocol_version,
            sides=(side,),
            limits={side: info.limits[side]},
            sensors=info.sensors,
            firmware=info.firmware,
            simulated=True,
        )

    def read(self, now_s: float) -> Mapping[Side, ChannelReading]:
        return {self.local_side: super().read(now_s)[self.local_side]}

    def touch(self, material: Any, object_temp_c: float) -> None:
        """On the master's station the object is the slave's: its properties go out through the
        feed (the server forwards them over the link, server/remote/station.py), so a virtual
        object of any effusivity reaches the slave, not only a catalogue name. The local plant
        touches it too (its slave half is idle; it keeps the session's touch reply the same)."""
        super().touch(material, object_temp_c)
        if self.local_side is not Side.MASTER:
            return
        mat = get_material(material) if isinstance(material, str) else material
        self._send_out(
            {"event": "touch", "material": _properties(mat), "object_temp_c": object_temp_c}
        )

    def prepare(self, materials: Iterable[Material | str]) -> int:
        """On the master's station the next objects are the slave's: announced to it through
        the feed (forwarded over the link as `prepare`), so the slave computes them off its
        own tick; the local plant prepares them too (its touch reply stays the same)."""
        mats = [get_material(m) if isinstance(m, str) else m for m in materials]
        queued = super().prepare(mats)
        if self.local_side is Side.MASTER and mats:
            self._send_out({"event": "prepare", "materials": [_properties(m) for m in mats]})
        return queued

    def _send_out(self, event: dict[str, Any]) -> None:
        import os

        from server.remote.feed import OUT, json_datagram

        feed = os.environ.get(FEED_ENV)
        if not feed:
            return
        if self._touch_out is None:
            self._touch_out = FeedSender(feed + OUT)
        self._touch_out.send(json_datagram(event))

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        cmd = commands.get(self.local_side)
        super().command({self.local_side: cmd} if cmd is not None else {})


class SideView:
    """One side of a two-sided hardware board (the other side is the peer's)."""

    def __init__(self, board: Board, side: Side) -> None:
        self.board = board
        self.side = side

    @property
    def info(self) -> BoardInfo:
        info = self.board.info
        return BoardInfo(
            info.board_id, info.protocol_version, (self.side,),
            {self.side: info.limits[self.side]}, info.sensors, info.firmware, info.simulated,
        )  # fmt: skip

    def connect(self) -> None:
        self.board.connect()

    def read(self, now_s: float) -> Mapping[Side, ChannelReading]:
        return {self.side: self.board.read(now_s)[self.side]}

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        cmd = commands.get(self.side)
        if cmd is not None:
            self.board.command({self.side: cmd})

    def safe_off(self) -> None:
        self.board.safe_off()

    def close(self) -> None:
        self.board.close()

    def stats(self) -> LinkStats:
        return self.board.stats()


#: The environment variable naming the feed (server/app.py sets it before the loop starts; the
#: control process inherits it, a `runner="thread"` loop shares it).
FEED_ENV = "TELETHERM_LINK_FEED"


def build_master_station(spec: Any) -> Sequence[Board]:
    """The display's station: the local master side, the slave's side fed by the link."""
    return build_boards(spec, Side.MASTER)


def build_slave_station(spec: Any) -> Sequence[Board]:
    """The robot finger's station: the local slave side, the master's side fed by the link."""
    return build_boards(spec, Side.SLAVE)


def build_boards(spec: Any, local: Side) -> Sequence[Board]:
    """The station's boards: its own `local` side, then the peer's. The link's watchdog time is
    the supervisor's `stale_s` (server/app.py sets it); the feed's name is in `FEED_ENV`."""
    import os

    peer = Side.SLAVE if local is Side.MASTER else Side.MASTER
    feed = os.environ.get(FEED_ENV)
    if not feed:
        raise ValueError(f"a station's loop needs its link feed (${FEED_ENV} is not set)")
    if spec.simulated:
        from drivers.sim.plant import Plant, PlantConfig

        own: Board = OneSideSimBoard(local, Plant(PlantConfig(), seed=spec.seed))
    else:
        from drivers.serial_board import SerialBoard

        port = spec.master_port if local is Side.MASTER else spec.slave_port
        port = port or spec.master_port or spec.slave_port
        kwargs: dict[str, Any] = {}
        if spec.baudrate is not None:
            kwargs["baudrate"] = spec.baudrate
        own = SideView(SerialBoard(port, **kwargs), local)
    stale_s = float(spec.limits.get("stale_s", 0.3))
    far = RemoteSideBoard(peer, feed, stale_after_s=stale_s, max_age_s=max(1.0, 2 * stale_s))
    return [own, far]
