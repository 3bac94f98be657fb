"""SimBoard prepares every catalogue material at start-up: a touch or release inside a tick
switches to cached matrices and computes nothing (a first use cost 1-80 ms, a missed deadline)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import drivers.sim.plant as plant_mod
from drivers.base import DriveCommand, Side
from drivers.sim.board import SimBoard
from drivers.sim.materials import MATERIALS


def test_touch_and_release_compute_nothing_after_connect(monkeypatch: pytest.MonkeyPatch) -> None:
    board = SimBoard()
    board.connect()
    calls: list[str] = []

    def forbidden(name: str) -> Any:
        def fail(*_a: Any, **_k: Any) -> Any:
            calls.append(name)
            raise AssertionError(f"{name} called inside a tick")

        return fail

    monkeypatch.setattr(plant_mod, "discretize", forbidden("discretize"))
    monkeypatch.setattr(plant_mod, "_build", forbidden("_build"))
    t = 0.0
    board.read(t)
    board.command({Side.MASTER: DriveCommand.current(0.5), Side.SLAVE: DriveCommand.current(-0.5)})
    for name in MATERIALS:
        if name == "skin":
            continue
        board.touch(name, 23.0)
        t = _read_until(board, t, closed=True)  # the contact switch closes (its delay: ms)
        board.release()
        t = _read_until(board, t, closed=False)
    assert calls == []


def _read_until(board: SimBoard, t: float, closed: bool) -> float:
    """Read at 1 kHz until the slave's contact switch reads `closed` (at most 0.2 s of sim
    time); the time then."""
    for _ in range(200):
        t += 1e-3
        if board.read(t)[Side.SLAVE].contact is closed:
            return t
    raise AssertionError(f"the contact switch never read {closed} within 0.2 s")


def test_prepared_plant_steps_exactly_as_an_unprepared_one() -> None:
    """Same matrices, same numbers: preparing changes when the work is done, not the physics."""
    cfg = plant_mod.PlantConfig()
    fresh = plant_mod.Plant(cfg, seed=1)
    fresh._layouts, fresh._disc = {}, {}  # private caches: computed on first use, as before
    fresh._set_material(cfg.material)
    prepared = plant_mod.Plant(cfg, seed=1)
    prepared.prepare([MATERIALS["oak"], MATERIALS["copper"]], 1e-3)
    for p in (fresh, prepared):
        for k in range(300):
            if k == 100:
                p.touch(MATERIALS["oak"], 20.0)
            if k == 200:
                p.release()
            p.step(1e-3, 0.4, -0.3)
    assert np.array_equal(fresh.truth_vector(), prepared.truth_vector())
