"""The plant's matrices for a new object, computed in a worker process, off the real-time tick.

Touching an object the plant has not seen (a virtual object of arbitrary properties: a
constant-stimuli level, a staircase's next effusivity) needs its network and two exact
discretisations (network.discretize: an `expm` of a ~55x55 matrix each). Measured on this 2-core
VM: 1.5-12 ms per discretisation quiet, tens of ms loaded — inside a 1 ms tick that is dozens of
missed deadlines per new object, and enough of them at a session's start tripped the loop's
overrun rule (issue 18; the browser report test failed on it under CI load). The catalogue is
prepared at `SimBoard.connect`; for everything else the experiment runner announces the objects
ahead (`prepare` command, docs/interfaces.md) and this module computes them in one worker process
while the loop ticks on. `collect()` (called by the board every tick: a `done()` check per
pending object) installs finished results into the plant's caches; a `touch` that comes before
its result is ready computes inline exactly as before, so the physics never depends on timing:
the worker runs the same code on the same `PlantConfig` and returns the very matrices the plant
would have built.

Scheduling: the control process runs SCHED_FIFO, and a child inherits its parent thread's
policy. The worker is therefore started from a short-lived thread that first drops itself to
SCHED_OTHER (Linux: `sched_setscheduler(0, ...)` applies to the calling thread), so neither the
worker nor the pool's management thread ever competes with the loop at real-time priority; the
worker also lowers its nice value. If the worker dies, preparation is off (counted) and every
new object computes inline again.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import threading
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from drivers.sim.assembly import PlantConfig, _Layout
from drivers.sim.materials import Material
from drivers.sim.network import FloatArray
from drivers.sim.plant import _material_key

log = logging.getLogger("teletherm.sim")

#: Objects waiting at once, beyond which `submit` refuses more (a runaway caller cannot queue
#: unbounded work; a protocol's distinct objects are typically 2-20).
MAX_PENDING = 64

_WORKER_PLANTS: dict[PlantConfig, Any] = {}  # in the worker: one Plant per config


def _ordinary_scheduling() -> None:
    """The calling thread (and what it starts) leaves SCHED_FIFO for SCHED_OTHER."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _lower_priority() -> None:
    """Worker initializer: ordinary scheduling, lower priority than the web server."""
    _ordinary_scheduling()
    with contextlib.suppress(OSError):
        os.nice(5)


def _compute(
    config: PlantConfig, material: Material, dt_s: float
) -> tuple[tuple[str, float, float], _Layout, dict[bool, FloatArray]]:
    """In the worker: the layout and both contact states' discretisations for `material`."""
    from drivers.sim.plant import Plant  # the worker's own import (spawned interpreter)

    plant = _WORKER_PLANTS.get(config)
    if plant is None:
        plant = _WORKER_PLANTS[config] = Plant(config)
    lay = plant._layout_for(material)
    discs = {contact: plant._disc_for(lay, contact, dt_s) for contact in (False, True)}
    return _material_key(material), lay, discs


class Preparer:
    """One worker process computing plant matrices for announced objects.

    Not thread-safe: `submit` and `collect` are called from the loop's thread only.
    """

    def __init__(self, config: PlantConfig, dt_s: float) -> None:
        self.config = config
        self.dt_s = dt_s
        self._pool: ProcessPoolExecutor | None = None
        self._started = False
        self._failed = False
        self._pending: dict[tuple[str, float, float], Future[Any]] = {}
        self._waiting: list[Material] = []  # submitted before the worker was up
        self.prepared = 0  # objects installed from the worker
        self.failures = 0  # results that failed (worker died, bad object): computed inline

    @property
    def available(self) -> bool:
        return not self._failed

    @property
    def pending(self) -> int:
        """Objects submitted and not yet collected."""
        return len(self._pending) + len(self._waiting)

    def start(self) -> None:
        """Start the worker from a SCHED_OTHER thread (module docstring); idempotent and never
        blocks: objects submitted before the worker is up wait in a list (`collect` hands them
        over), and a worker that fails to start turns preparation off."""
        if self._started:
            return
        self._started = True

        def spawn() -> None:
            _ordinary_scheduling()
            try:
                pool = ProcessPoolExecutor(
                    max_workers=1,
                    mp_context=multiprocessing.get_context("spawn"),
                    initializer=_lower_priority,
                )
                pool.submit(os.getpid).result(timeout=120)  # the worker exists now
                self._pool = pool
            except Exception as exc:  # no worker: every new object computes inline
                log.warning("plant preparation worker did not start: %s", exc)
                self._failed = True

        threading.Thread(target=spawn, name="plant-prepare-start", daemon=True).start()

    def submit(self, material: Material) -> bool:
        """Compute `material`'s matrices in the worker unless already pending. False when it
        was not queued (no worker, too many pending)."""
        key = _material_key(material)
        if key in self._pending or any(_material_key(m) == key for m in self._waiting):
            return True
        if self._failed or self.pending >= MAX_PENDING:
            return False
        self.start()
        self._waiting.append(material)
        self._hand_over()
        return True

    def _hand_over(self) -> None:
        pool = self._pool
        if pool is None:
            return
        while self._waiting:
            material = self._waiting.pop(0)
            try:
                self._pending[_material_key(material)] = pool.submit(
                    _compute, self.config, material, self.dt_s
                )
            except Exception as exc:  # a broken pool: off for good
                log.warning("plant preparation is off: %s", exc)
                self._failed = True
                self._waiting.clear()
                return

    def collect(self) -> list[tuple[tuple[str, float, float], _Layout, dict[bool, FloatArray]]]:
        """The results finished since the last call (cheap when nothing is pending)."""
        if self._waiting:
            if self._failed:
                self._waiting.clear()
            self._hand_over()
        if not self._pending:
            return []
        done = [key for key, fut in self._pending.items() if fut.done()]
        out = []
        for key in done:
            fut = self._pending.pop(key)
            try:
                out.append(fut.result())
                self.prepared += 1
            except BrokenProcessPool as exc:  # the worker died: off for good
                self.failures += 1
                self._failed = True
                log.warning("plant preparation is off (%s computes on its touch): %s", key[0], exc)
            except Exception as exc:
                self.failures += 1
                log.warning("preparing %s failed (it computes on its touch): %s", key[0], exc)
        return out

    def close(self) -> None:
        pool, self._pool = self._pool, None
        self._pending.clear()
        self._waiting.clear()
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
