"""A station's controller: its half of the delay-robust coupling (server/control/remote.py).

The control loop calls `controller.update(master, slave)` with both sides' readings; on a
station one of them is the peer's, from `RemoteSideBoard` (its `board_time_s` is the peer's
sampling time mapped onto this station's monotonic clock). `StationController` turns that
reading into `RemoteSignals` (None when it is stale: the half then holds the neutral zone),
calls the local half's `step(local, remote, now_s)` and returns its command for the local side
(the peer's side is commanded by the peer's own loop: off here). The half's own extras — the
slave's object model in `model-mediated`, each side's cumulative exergy for the passivity guard
— go out through the feed to the server (`FEED_ENV` + `OUT`, 50 Hz), across the link as `est`,
and into the peer's remote board; `RemoteSignals` carries the latest one received.

Factories (`LoopSpec.controller_factory`, set by server/app.py on a station):
`make_master_controller` / `make_slave_controller(coupling, rate_hz=, gains=, neutral_c=)`. A
coupling `server.control.remote` does not split (`none`, the one-host impedance renderings)
runs the one-host controller over the held remote reading, as before this module.
"""

from __future__ import annotations

import math
import os
from typing import Any

from drivers.base import ChannelReading, DriveCommand, Side
from server.control.remote import (
    MODEL_MEDIATED,
    REMOTE_COUPLINGS,
    MasterCoupling,
    RemoteSignals,
    SlaveCoupling,
    nearest_material,
)
from server.control.schemes import COUPLING_CHOICES
from server.control.schemes import make_controller as one_host_controller
from server.remote import board as remote_board
from server.remote.feed import OUT, Estimate, FeedSender

#: What a station accepts as its coupling: every one-host choice, and `model-mediated`.
STATION_COUPLINGS: tuple[str, ...] = (*COUPLING_CHOICES, MODEL_MEDIATED)
#: How often a half's extras (model estimate, exergy) go to the peer, s.
ESTIMATE_PERIOD_S = 0.02

_OFF = DriveCommand.off()


def _nan_none(value: float) -> float | None:
    return value if math.isfinite(value) else None


class StationController:
    """The local half of a split coupling, behind the loop's `Controller` interface."""

    def __init__(self, local: Side, half: MasterCoupling | SlaveCoupling, rate_hz: float) -> None:
        self.local = local
        self.half = half
        self.every = max(1, round(rate_hz * ESTIMATE_PERIOD_S))
        self._k = 0
        feed = os.environ.get(remote_board.FEED_ENV)
        self._out = FeedSender(feed + OUT) if feed else None

    @property
    def gains(self) -> Any:
        return self.half.controller.gains

    @property
    def mode(self) -> str:
        return self.half.mode

    def remote_signals(self, far: ChannelReading) -> RemoteSignals | None:
        """The peer's reading as `RemoteSignals` (None when stale: never act on it)."""
        if far.stale or not (math.isfinite(far.face_temp_c) and math.isfinite(far.flux_w)):
            return None
        board = remote_board.active_remote()
        est = board.estimate if board is not None else None
        e = _nan_none(est.effusivity) if est is not None else None
        return RemoteSignals(
            time_s=far.board_time_s,
            temp_c=far.face_temp_c,
            flux_w=far.flux_w,
            contact=far.contact,
            material=nearest_material(e) if e is not None else None,
            object_temp_c=_nan_none(est.object_temp_c) if est is not None else None,
            effusivity=e,
            exergy_in_j=est.exergy_in_j if est is not None else 0.0,
        )

    def update(
        self, master: ChannelReading, slave: ChannelReading
    ) -> tuple[DriveCommand, DriveCommand]:
        local, far = (master, slave) if self.local is Side.MASTER else (slave, master)
        now_s = local.received_s  # this tick's monotonic time (the remote board's axis)
        cmd = self.half.step(local, self.remote_signals(far), now_s)
        self._k += 1
        if self._out is not None and self._k % self.every == 0:
            sig = self.half.signals(local, now_s)
            self._out.send(
                Estimate(
                    now_s,
                    sig.object_temp_c if sig.object_temp_c is not None else math.nan,
                    sig.effusivity if sig.effusivity is not None else math.nan,
                    sig.exergy_in_j,
                )
            )
        return (cmd, _OFF) if self.local is Side.MASTER else (_OFF, cmd)

    def reset(self) -> None:
        self.half.reset()

    def set_gains(self, gains: Any = None, **loops: Any) -> None:
        self.half.set_gains(gains, **loops)

    def set_neutral(self, temp_c: float) -> None:
        self.half.set_neutral(temp_c)

    def set_guard(self, on: bool) -> None:
        """The exergy passivity guard on this half (server/control/remote.py `set_guard`)."""
        self.half.set_guard(on)

    @property
    def guard_on(self) -> bool:
        return self.half.guard is not None


def _make(local: Side, coupling: str, *, rate_hz: float, gains: Any, neutral_c: float) -> Any:
    if coupling not in REMOTE_COUPLINGS:  # "none", the one-host renderings: as on one host
        return one_host_controller(coupling, rate_hz=rate_hz, gains=gains, neutral_c=neutral_c)
    cls = MasterCoupling if local is Side.MASTER else SlaveCoupling
    half = cls(coupling, rate_hz=rate_hz, gains=gains, neutral_c=neutral_c)
    return StationController(local, half, rate_hz)


def make_master_controller(
    coupling: str, *, rate_hz: float, gains: Any = None, neutral_c: float = 32.0
) -> Any:
    return _make(Side.MASTER, coupling, rate_hz=rate_hz, gains=gains, neutral_c=neutral_c)


def make_slave_controller(
    coupling: str, *, rate_hz: float, gains: Any = None, neutral_c: float = 32.0
) -> Any:
    return _make(Side.SLAVE, coupling, rate_hz=rate_hz, gains=gains, neutral_c=neutral_c)
