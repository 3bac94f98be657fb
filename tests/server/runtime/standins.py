"""Stand-ins for parts other helpers are still writing (used only until the real ones land).

A two-sided board with a first-order thermal model, a proportional controller and a latching
supervisor: just enough behaviour for the runtime's tests (commands reach the drive, e-stop
turns it off). Named by `LoopSpec` factories ("tests.server.runtime.standins:...").
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from drivers.base import (
    BoardInfo,
    ChannelLimits,
    ChannelReading,
    DriveCommand,
    DriveMode,
    LinkStats,
    Side,
)

LIMITS = ChannelLimits(max_current_a=2.8, max_voltage_v=3.7, min_temp_c=5.0, max_temp_c=48.0)


class StandinBoard:
    def __init__(self) -> None:
        self.info = BoardInfo(
            "standin",
            1,
            (Side.MASTER, Side.SLAVE),
            {Side.MASTER: LIMITS, Side.SLAVE: LIMITS},
            simulated=True,
        )
        self.temp_c = {Side.MASTER: 30.0, Side.SLAVE: 30.0}
        self.cmd = {Side.MASTER: DriveCommand.off(), Side.SLAVE: DriveCommand.off()}
        self.contact = False
        self.last_s: float | None = None
        self.seq = 0
        self._stats = LinkStats(connected=False)

    def connect(self) -> None:
        self._stats.connected = True

    def read(self, now_s: float) -> Mapping[Side, ChannelReading]:
        dt = 0.0 if self.last_s is None else now_s - self.last_s
        self.last_s = now_s
        self.seq += 1
        out = {}
        for side in (Side.MASTER, Side.SLAVE):
            i = self.cmd[side].value if self.cmd[side].mode is DriveMode.CURRENT else 0.0
            self.temp_c[side] += dt * (-2.0 * i + 0.1 * (30.0 - self.temp_c[side]))
            out[side] = ChannelReading(
                side,
                now_s,
                self.temp_c[side],
                25.0,
                0.1 * i,
                i,
                i,
                side is Side.SLAVE and self.contact,
                received_s=now_s,
                seq=self.seq,
            )
        self._stats.frames_rx += 1
        return out

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        self.cmd.update(commands)

    def safe_off(self) -> None:
        self.cmd = {Side.MASTER: DriveCommand.off(), Side.SLAVE: DriveCommand.off()}

    def close(self) -> None:
        self.safe_off()
        self._stats.connected = False

    def stats(self) -> LinkStats:
        return self._stats

    def touch(self, material: Any, object_temp_c: float) -> None:
        if material not in ("aluminum", "copper", "nylon"):
            raise KeyError(material)
        self.contact = True

    def release(self) -> None:
        self.contact = False


class StandinController:
    def __init__(self, current_a: float) -> None:
        self.current_a = current_a
        self.gains = {"current_a": current_a}

    def update(
        self, master: ChannelReading, slave: ChannelReading
    ) -> tuple[DriveCommand, DriveCommand]:
        return DriveCommand.current(self.current_a), DriveCommand.current(-self.current_a)

    def set_gains(self, gains: dict[str, float]) -> None:
        self.current_a = float(gains["current_a"])

    def set_neutral(self, temp_c: float) -> None:
        pass


class StandinSupervisor:
    def __init__(self) -> None:
        from server.control.limits import SafetyLimits

        self.limits = SafetyLimits()
        self.state = "ok"
        self.faults: list[str] = []

    def check(self, now_s: float, readings: Mapping[Side, ChannelReading]) -> None:
        pass

    def filter(
        self, now_s: float, readings: Any, commands: Mapping[Side, DriveCommand]
    ) -> Mapping[Side, DriveCommand]:
        if self.state != "ok":
            return {side: DriveCommand.off() for side in commands}
        return commands

    def estop(self, reason: str) -> None:
        self.state = "estop"
        self.faults.append(reason)

    def reset(self) -> bool:
        self.state = "ok"
        return True

    def set_limits(self, limits: Any) -> None:
        self.limits = limits


def boards(spec: Any) -> list[StandinBoard]:
    return [StandinBoard()]


def controller(
    coupling: str, rate_hz: float = 1000.0, gains: Any = None, neutral_c: float = 32.0
) -> StandinController:
    if coupling not in (
        "none",
        "flux-flux",
        "flux-temperature",
        "temperature-temperature",
        "temperature-flux",
    ):
        raise ValueError(f"unknown coupling {coupling!r}")
    return StandinController(0.0 if coupling == "none" else 0.5)


def supervisor(spec: Any) -> StandinSupervisor:
    return StandinSupervisor()


FACTORIES = {
    "boards_factory": "tests.server.runtime.standins:boards",
    "controller_factory": "tests.server.runtime.standins:controller",
    "supervisor_factory": "tests.server.runtime.standins:supervisor",
}
