"""Bench: 1 kHz telemetry and commands on both sides through real pseudo-terminals.

Starts `teletherm board-emulator` (a separate process, as a real board would be) and runs a
host loop at `--rate` Hz that, every tick, reads both sides and commands both sides through
`Rig.from_ports` / `SerialBoard` — the same path the server uses. Prints, per layout:

- telemetry received per side (frames/s) and commands sent (frames/s);
- link round trip (Heartbeat -> HeartbeatAck, answered at once by the board) p50 / p99;
- command -> acknowledging telemetry p50 / p99 (includes waiting for the board's next
  telemetry period, up to 1 ms at 1 kHz: the latency the control loop actually sees);
- losses and errors; CPU of the host process and of the emulator process (% of one core).

    .venv/bin/python bench/serial_link.py                 # both layouts, 10 s each
    .venv/bin/python bench/serial_link.py --layout one --seconds 20
    .venv/bin/python bench/serial_link.py --ping-pong     # round trips/s, one at a time

Figures are medians/percentiles of one run; this machine is shared, so compare in one run.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time
from collections.abc import Callable
from typing import Any

from drivers.base import DriveCommand, Side
from drivers.rig import Rig
from drivers.serial_board import SerialBoard

CLK_TCK = os.sysconf("SC_CLK_TCK")


def proc_cpu_s(pid: int) -> float:
    """utime + stime of a process, s (from /proc/PID/stat)."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def start_emulator(layout: str, rate_hz: float) -> tuple[subprocess.Popen[str], dict[str, str]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "server", "board-emulator", "--layout", layout, "--no-stdin",
         "--rate", str(rate_hz)],
        stdout=subprocess.PIPE,
        text=True,
    )  # fmt: skip
    assert proc.stdout is not None
    paths: dict[str, str] = {}
    while len(paths) < (1 if layout == "one" else 2):
        line = proc.stdout.readline()
        if not line:
            raise SystemExit("board-emulator exited before printing its ports")
        name, path = line.split()
        paths[name] = path
    return proc, paths


def run(layout: str, seconds: float, rate_hz: float, spin: bool, poll: bool) -> dict[str, float]:
    proc, paths = start_emulator(layout, rate_hz)
    kw: dict[str, Any] = {"heartbeat_period_s": 0.01, "thread": not poll}
    if layout == "one":
        rig = Rig.from_ports(paths["board"], **kw)
    else:
        rig = Rig.from_ports(paths["master"], paths["slave"], **kw)
    rig.connect()
    period = 1.0 / rate_hz
    late: list[float] = []
    try:
        time.sleep(0.5)  # let both ends settle before counting
        before = {name: b.stats() for name, b in rig.boards.items()}
        cpu0, emu0, t0 = time.process_time(), proc_cpu_s(proc.pid), time.monotonic()
        deadline = t0
        ticks = 0
        while True:
            deadline += period
            now = time.monotonic()
            if now >= t0 + seconds:
                break
            if spin:  # sleep, then spin the last 200 us (holds the GIL: see --spin's help)
                if deadline - now > 250e-6:
                    time.sleep(deadline - now - 200e-6)
                while time.monotonic() < deadline:
                    pass
            elif deadline > now:
                time.sleep(deadline - now)
            now = time.monotonic()
            late.append(now - deadline)
            readings = rig.read(now)
            i_a = 0.25 if readings[Side.MASTER].face_temp_c > 30.0 else 0.0
            rig.command({Side.MASTER: DriveCommand.current(i_a), Side.SLAVE: DriveCommand.off()})
            ticks += 1
        wall = time.monotonic() - t0
        cpu = time.process_time() - cpu0
        emu_cpu = proc_cpu_s(proc.pid) - emu0
        after = {name: b.stats() for name, b in rig.boards.items()}
    finally:
        rig.close()
        proc.terminate()
        proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    per_side_frames = []
    for name, board in rig.boards.items():
        assert isinstance(board, SerialBoard)
        frames = after[name].frames_rx - before[name].frames_rx
        per_side_frames.append(frames / wall)
    stats = [after[n] for n in rig.boards]
    late.sort()
    return {
        "ticks_per_s": ticks / wall,
        "telemetry_per_s": min(per_side_frames),
        "rtt_p50_ms": max(s.rtt_p50_s for s in stats) * 1e3,
        "rtt_p99_ms": max(s.rtt_p99_s for s in stats) * 1e3,
        "ack_p50_ms": max(s.extra["cmd_ack_p50_s"] for s in stats) * 1e3,
        "ack_p99_ms": max(s.extra["cmd_ack_p99_s"] for s in stats) * 1e3,
        "lost": float(sum(a.lost_frames - before[n].lost_frames for n, a in after.items())),
        "errors": float(sum(a.crc_errors + a.decode_errors for a in after.values())),
        "stale_reads": float(sum(a.stale_reads - before[n].stale_reads for n, a in after.items())),
        "late_p99_ms": late[int(0.99 * (len(late) - 1))] * 1e3 if late else math.nan,
        "host_cpu_pct": 100.0 * cpu / wall,
        "emulator_cpu_pct": 100.0 * emu_cpu / wall,
    }


def ping_pong(seconds: float) -> dict[str, float]:
    """Heartbeat -> HeartbeatAck flat out, one at a time: the link's round-trip capacity."""
    proc, paths = start_emulator("one", 1000.0)
    board = SerialBoard(paths["board"], heartbeat_period_s=0.0)
    board.connect()
    try:
        extra = board.stats().extra
        start_acks = extra["heartbeat_acks"]
        cpu0, emu0, t0 = time.process_time(), proc_cpu_s(proc.pid), time.monotonic()

        def acked_beyond(before: float) -> Callable[[], bool]:
            return lambda: board.stats().extra["heartbeat_acks"] > before

        while time.monotonic() - t0 < seconds:
            acks = board.stats().extra["heartbeat_acks"]
            board.heartbeat()
            board.wait_for(acked_beyond(acks), 1.0)
        wall = time.monotonic() - t0
        cpu, emu_cpu = time.process_time() - cpu0, proc_cpu_s(proc.pid) - emu0
        stats = board.stats()
    finally:
        board.close()
        proc.terminate()
        proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()
    return {
        "round_trips_per_s": (stats.extra["heartbeat_acks"] - start_acks) / wall,
        "rtt_p50_ms": stats.rtt_p50_s * 1e3,
        "rtt_p99_ms": stats.rtt_p99_s * 1e3,
        "host_cpu_pct": 100.0 * cpu / wall,
        "emulator_cpu_pct": 100.0 * emu_cpu / wall,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--layout", choices=("one", "two", "both"), default="both")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--rate", type=float, default=1000.0)
    parser.add_argument(
        "--spin",
        action="store_true",
        help="spin the last 200 us of each tick; a spinning thread holds the GIL, so the "
        "driver's reader thread waits up to sys.getswitchinterval() (5 ms) to run",
    )
    parser.add_argument("--switch-interval-us", type=float, default=None,
                        help="sys.setswitchinterval for the host process")  # fmt: skip
    parser.add_argument("--poll", action="store_true",
                        help="SerialBoard(thread=False): read() runs the link")  # fmt: skip
    parser.add_argument("--ping-pong", action="store_true",
                        help="measure Heartbeat round trips flat out instead")  # fmt: skip
    args = parser.parse_args()
    if args.switch_interval_us is not None:
        sys.setswitchinterval(args.switch_interval_us * 1e-6)
    if args.ping_pong:
        r = ping_pong(args.seconds)
        print(
            f"ping-pong flat out (board streaming 1 kHz meanwhile), {args.seconds:.0f} s: "
            f"{r['round_trips_per_s']:.0f} round trips/s; RTT p50 {r['rtt_p50_ms']:.3f} ms "
            f"p99 {r['rtt_p99_ms']:.3f} ms (last 2,000); CPU host {r['host_cpu_pct']:.0f} %, "
            f"emulator {r['emulator_cpu_pct']:.0f} %"
        )
        return
    layouts = ("one", "two") if args.layout == "both" else (args.layout,)
    for layout in layouts:
        r = run(layout, args.seconds, args.rate, args.spin, args.poll)
        label = "one 2-channel board" if layout == "one" else "two 1-channel boards"
        label += ", spinning loop" if args.spin else ""
        label += ", poll mode (no reader thread)" if args.poll else ""
        print(
            f"{label}, {args.rate:.0f} Hz, {args.seconds:.0f} s: "
            f"loop {r['ticks_per_s']:.0f}/s, telemetry {r['telemetry_per_s']:.0f}/s per board; "
            f"heartbeat RTT p50 {r['rtt_p50_ms']:.3f} ms p99 {r['rtt_p99_ms']:.3f} ms; "
            f"command->ack p50 {r['ack_p50_ms']:.3f} ms p99 {r['ack_p99_ms']:.3f} ms; "
            f"lost {r['lost']:.0f}, errors {r['errors']:.0f}, stale reads {r['stale_reads']:.0f}; "
            f"loop lateness p99 {r['late_p99_ms']:.3f} ms; "
            f"CPU host {r['host_cpu_pct']:.0f} %, emulator {r['emulator_cpu_pct']:.0f} %"
        )


if __name__ == "__main__":
    main()
