"""Objects announced ahead are computed in the worker process, so their touch computes nothing.

The worker is a real spawned process (drivers/sim/prepare.py); the plant's `discretizations`
counter says whether a touch or a step had to compute an `expm` itself.
"""

from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from drivers.sim.board import SimBoard
from drivers.sim.materials import Material
from drivers.sim.plant import Plant, PlantConfig
from tests.support.wait import wait_until


def _virtual(i: int) -> Material:
    return Material(
        name=f"virtual-{i}",
        conductivity=0.3 + 1.7 * i,
        density=1200.0,
        specific_heat=1100.0,
        group="virtual",
        source="test",
    )


def _ready(board: SimBoard) -> bool:
    board.read(time.monotonic())  # the board adopts finished results on a read
    assert board.preparer is not None
    return board.preparer.pending == 0


def test_announced_objects_touch_without_computing_and_match_inline_physics() -> None:
    board = SimBoard(Plant(PlantConfig(), seed=1))
    board.connect()
    try:
        mats = [_virtual(i) for i in range(3)]
        assert board.prepare(mats) == 3
        assert board.prepare(mats) == 3  # pending ones are not queued twice (still pending/known)
        wait_until(lambda: _ready(board), what="the worker's results")
        assert board.preparer is not None and board.preparer.prepared == 3
        before = board.plant.discretizations
        for m in mats:
            board.touch(m, 23.0)
            board.read(time.monotonic())
            board.release()
            board.read(time.monotonic())
        assert board.plant.discretizations == before  # nothing computed in a "tick"
        assert board.prepare(mats) == 0  # known now

        # the worker's matrices are the ones the plant would have built itself
        inline = Plant(PlantConfig(), seed=1)
        inline._layouts, inline._disc = {}, {}  # its own caches, not the shared ones
        lay_inline = inline._layout_for(mats[1])
        lay_worker = board.plant._layouts[(mats[1].name, mats[1].effusivity, mats[1].diffusivity)]
        for contact in (False, True):
            np.testing.assert_array_equal(
                inline._disc_for(lay_inline, contact, board.step_s),
                board.plant._disc_for(lay_worker, contact, board.step_s),
            )
    finally:
        board.close()


def test_a_dead_worker_turns_preparation_off_and_touch_still_works() -> None:
    board = SimBoard(Plant(PlantConfig(), seed=2))
    board.connect()
    try:
        board.prepare([_virtual(7)])
        wait_until(lambda: _ready(board), what="the first result")
        pool = board.preparer._pool  # type: ignore[union-attr]
        assert pool is not None
        for pid in list(pool._processes):  # the real worker process
            os.kill(pid, signal.SIGKILL)
        board.prepare([_virtual(8)])
        wait_until(
            lambda: _ready(board) or not board.preparer.available,  # type: ignore[union-attr]
            what="the broken worker noticed",
        )
        board.touch(_virtual(8), 23.0)  # computes inline, as without a worker
        board.read(time.monotonic())
        assert board.plant.material.name == "virtual-8"
    finally:
        board.close()


def test_unknown_names_are_refused_before_anything_is_queued() -> None:
    board = SimBoard()
    board.connect()
    with pytest.raises(KeyError):
        board.prepare([_virtual(3), "unobtainium"])
    assert board.preparer is None  # nothing started
    board.close()
