"""How fast the simulator runs: realtime factors of the full two-sided model at 1 kHz.

Prints medians of several repetitions, as realtime factors on the wall clock and on the process's
CPU time (this machine is shared and noisy: when other work holds the cores the wall figure drops,
the CPU figure much less; compare figures taken in one run). Figures:

- step: `Plant.step` once per 1 ms tick for a 120 s run (the path a closed loop uses), drive off
  and drive on; and with the sample recorded (`truth_vector`) each tick;
- board: `SimBoard.read` + `command` per tick (what the runtime's loop calls, no controller);
- closed loop: `run_scenario` (`teletherm simulate` without the CLI: the live loop's
  `ControlLoop.tick` on a SimBoard) for each `--coupling`, aluminum, contact at 1 s, 10 s;
- batch: `BatchPlant.step` over S scenarios: scenario-steps per second and the aggregate realtime
  factor (scenario-seconds simulated per wall second).

Usage: .venv/bin/python bench/sim_speed.py [--quick]
"""

from __future__ import annotations

import os

# Small matrices: OpenBLAS threads only add overhead and contend for the cores (set before numpy).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drivers.base import DriveCommand, Side
from drivers.sim.batch import BatchPlant
from drivers.sim.board import SimBoard
from drivers.sim.materials import MATERIALS
from drivers.sim.plant import Plant, PlantConfig
from server.control.offline import COUPLING_CHOICES, Scenario, run_scenario

FIG5 = PlantConfig(finger_temp_c=37, display_temp_c=25, robot_temp_c=17, object_temp_c=15)


CPU: list[float] = []  # the CPU time of the last median_wall, s (less sensitive to a busy machine)


def median_wall(fn: Callable[[], None], repeat: int) -> float:
    """Median wall time of `fn` over `repeat` runs; its median CPU time goes to CPU[0]."""
    walls, cpus = [], []
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    CPU[:] = [statistics.median(cpus)]
    return statistics.median(walls)


def bench_step(seconds: float, current: float, record: bool, repeat: int) -> float:
    steps = round(seconds * 1000)

    def run() -> None:
        plant = Plant(FIG5)
        plant.touch(MATERIALS["aluminum"], 15.0)
        step, truth = plant.step, plant.truth_vector
        if record:
            for _ in range(steps):
                truth()
                step(1e-3, current, -current)
        else:
            for _ in range(steps):
                step(1e-3, current, -current)

    return median_wall(run, repeat)


def bench_board(seconds: float, repeat: int) -> float:
    steps = round(seconds * 1000)
    cmd = {Side.MASTER: DriveCommand.current(0.5), Side.SLAVE: DriveCommand.current(-0.5)}

    def run() -> None:
        board = SimBoard(Plant(FIG5))
        board.connect()
        board.touch("aluminum", 15.0)
        for k in range(steps):
            board.read(k * 1e-3)
            board.command(cmd)

    return median_wall(run, repeat)


def bench_batch(size: int, steps: int, repeat: int) -> float:
    names = ["aluminum", "nylon", "pine", "copper", "glass", "cork"]
    configs = [PlantConfig(material=MATERIALS[names[k % len(names)]]) for k in range(size)]
    batch = BatchPlant(configs)
    batch.touch([True] * size)

    def run() -> None:
        for _ in range(steps):
            batch.step(0.5, -0.5)

    return median_wall(run, repeat)


def main() -> None:
    quick = "--quick" in sys.argv
    repeat = 3 if quick else 5
    run_s = 20.0 if quick else 120.0
    print(f"simulator speed, 1 kHz ticks, medians of {repeat} (load: {os.getloadavg()[0]:.1f})")
    print(f"{'path':<58} {'wall':>9} {'realtime':>9} {'on CPU':>8}")

    def line(label: str, wall_s: float, sim_s: float) -> None:
        print(f"{label:<58} {wall_s:8.3f}s {sim_s / wall_s:8.0f}x {sim_s / CPU[0]:7.0f}x")

    for current, label in ((0.0, "drive off"), (0.8, "drive on")):
        wall = bench_step(run_s, current, record=False, repeat=repeat)
        line(f"Plant.step, {run_s:g} s, {label}", wall, run_s)
    wall = bench_step(run_s, 0.8, record=True, repeat=repeat)
    line(f"Plant.step + truth_vector each tick, {run_s:g} s", wall, run_s)
    board_s = 5.0 if quick else 20.0
    wall = bench_board(board_s, repeat)
    line(f"SimBoard.read + command per tick, {board_s:g} s", wall, board_s)
    # The closed loop: `teletherm simulate` = the live loop's ControlLoop.tick on a SimBoard,
    # per scheme (aluminum, contact at 1 s). Target (issue 15 item 5): >= 300x at 1 kHz.
    loop_s = 3.0 if quick else 10.0
    for coupling in COUPLING_CHOICES:
        closed = Scenario(coupling=coupling, material="aluminum", duration_s=loop_s)
        wall = median_wall(lambda closed=closed: run_scenario(closed), max(1, repeat // 2))
        line(f"simulate --coupling {coupling}, {loop_s:g} s (ControlLoop)", wall, loop_s)
    print()
    print(
        "batched closed loop (controllers + supervisor over many scenarios): not implemented;"
        " the batch below steps the plant only"
    )
    print(
        f"{'batch (BatchPlant.step, drive on)':<40} {'scenario-steps/s':>17} {'aggregate':>10}"
        f" {'on CPU':>8}"
    )
    steps = 500 if quick else 2000
    for size in (1, 16, 64, 256, 1024):
        wall = bench_batch(size, steps, repeat)  # construction not timed
        rate = size * steps / wall
        cpu_rate = size * steps / CPU[0]
        print(
            f"{f'S = {size} scenarios':<40} {rate:17,.0f} {rate / 1000:9.0f}x"
            f" {cpu_rate / 1000:7.0f}x"
        )


if __name__ == "__main__":
    main()
