"""A first-order thermal stand-in Board, so the emulator and driver tests do not depend on
the simulator's physics: each face temperature relaxes to ambient with time constant
`tau_s` and is pumped by the drive current, dT/dt = (T_amb - T)/tau - k I (k in K/(A s)).
Deterministic (no noise), so a test can predict what it reads."""

from __future__ import annotations

import math
from collections.abc import Mapping

from drivers.base import (
    BoardInfo,
    ChannelLimits,
    ChannelReading,
    DriveCommand,
    DriveMode,
    Fault,
    LinkStats,
    Side,
)

LIMITS = ChannelLimits(max_current_a=2.5, max_voltage_v=3.5, min_temp_c=5.0, max_temp_c=48.0)
R_OHM = 1.0  # module resistance for the voltage reading: V = R I


class StandInBoard:
    def __init__(self, ambient_c: float = 25.0, tau_s: float = 2.0, k: float = 1.0) -> None:
        self.ambient_c = ambient_c
        self.tau_s = tau_s
        self.k = k
        self.temp_c = {Side.MASTER: ambient_c, Side.SLAVE: ambient_c}
        self.cmd = {Side.MASTER: DriveCommand.off(), Side.SLAVE: DriveCommand.off()}
        self.contact = False
        self.object = ""
        self.time_s: float | None = None
        self.commands_seen: list[Mapping[Side, DriveCommand]] = []
        self.info = BoardInfo(
            board_id="standin",
            protocol_version=1,
            sides=(Side.MASTER, Side.SLAVE),
            limits={Side.MASTER: LIMITS, Side.SLAVE: LIMITS},
            simulated=True,
        )

    def connect(self) -> None:
        self.time_s = None

    def current(self, side: Side) -> float:
        cmd = self.cmd[side]
        if cmd.mode is DriveMode.CURRENT:
            return cmd.value
        if cmd.mode is DriveMode.VOLTAGE:
            return cmd.value / R_OHM
        return 0.0

    def read(self, now_s: float) -> Mapping[Side, ChannelReading]:
        if self.time_s is None:
            self.time_s = now_s
        dt = max(0.0, now_s - self.time_s)
        self.time_s = now_s
        out = {}
        for side in (Side.MASTER, Side.SLAVE):
            i_a = self.current(side)
            # exact solution of the linear ODE over dt with the current held
            target = self.ambient_c - self.k * i_a * self.tau_s
            self.temp_c[side] = target + (self.temp_c[side] - target) * math.exp(-dt / self.tau_s)
            out[side] = ChannelReading(
                side=side,
                board_time_s=now_s,
                face_temp_c=self.temp_c[side],
                plate_temp_c=self.ambient_c,
                flux_w=0.1 * (self.temp_c[side] - self.ambient_c),
                current_a=i_a,
                voltage_v=i_a * R_OHM,
                contact=self.contact if side is Side.SLAVE else True,
                faults=Fault.NONE if self.cmd[side].enabled else Fault.DRIVE_DISABLED,
            )
        return out

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        self.commands_seen.append(dict(commands))
        self.cmd.update(commands)

    def safe_off(self) -> None:
        self.cmd = {s: DriveCommand.off() for s in self.cmd}

    def close(self) -> None:
        self.safe_off()

    def stats(self) -> LinkStats:
        return LinkStats(connected=True)

    def touch(self, material: object, object_temp_c: float) -> None:
        self.contact = True
        self.object = f"{material}@{object_temp_c}"

    def release(self) -> None:
        self.contact = False
