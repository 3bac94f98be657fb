"""Rigs with real faults for the tuning tests: real SimBoards, wired wrong or perturbed.

`Miswired` is a module connected backwards behind its current shunt: the board drives what it is
told and reports it, but the heat goes the other way (the TEC autotuner complaint "tuning drives
the wrong direction"). `perturbed_config` is the simulator's nominal rig with every station
parameter drawn within +-fraction (the validation of issue 16 item 4).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from drivers.base import ChannelReading, DriveCommand, Side
from drivers.sim.board import SimBoard
from drivers.sim.plant import PlantConfig
from drivers.sim.station import config_from_plant_values, plant_values


class Miswired(SimBoard):
    """A SimBoard whose `side` module is wired backwards (the reported current is the command)."""

    def __init__(self, *args: object, side: Side = Side.MASTER, **kw: object) -> None:
        self.inverted = side  # before SimBoard.__init__, which computes the drive currents
        super().__init__(*args, **kw)  # type: ignore[arg-type]

    def current_for(self, side: Side, cmd: DriveCommand) -> float:
        current = super().current_for(side, cmd)
        return -current if side is self.inverted else current

    def read(self, now_s: float) -> Mapping[Side, ChannelReading]:
        out = dict(super().read(now_s))
        r = out[self.inverted]
        out[self.inverted] = ChannelReading(
            r.side, r.board_time_s, r.face_temp_c, r.plate_temp_c, r.flux_w, -r.current_a,
            r.voltage_v, r.contact, r.faults, r.received_s, r.stale, r.seq,
        )  # fmt: skip
        return out


def perturbed_config(
    seed: int, fraction: float = 0.3, base: PlantConfig | None = None
) -> tuple[PlantConfig, dict[str, float]]:
    base = base or PlantConfig()
    rng = np.random.default_rng(seed)
    truth = {
        k: v * float(rng.uniform(1 - fraction, 1 + fraction)) for k, v in plant_values(base).items()
    }
    return config_from_plant_values(truth, base), truth
