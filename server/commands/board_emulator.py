"""`teletherm board-emulator`: serve the board protocol on pseudo-terminals, from the simulator.

    $ teletherm board-emulator                      # two one-channel boards
    master /dev/pts/7
    slave /dev/pts/8
    $ teletherm serve --master-port /dev/pts/7 --slave-port /dev/pts/8     # elsewhere

`--layout one` serves one two-channel board instead (one line: `board /dev/pts/N`; give the
server that path as both ports). Each line is `NAME PATH`, flushed at once, so a script can
read them; after an unplug/replug (injected, or `unplug` on stdin) a new line for that board
is printed (with `--link-dir DIR` the path is a stable symlink DIR/NAME that follows it; with
`--disconnect-every` and no `--link-dir`, a temporary link directory is made and removed).

The slave's object is scripted by contact events, from a scenario file (`--scenario FILE`,
one event per line, `TIME_S EVENT ARGS...`, `#` comments) and/or from commands on stdin
(the same events without the time):

    touch MATERIAL OBJECT_TEMP_C    the slave touches a fresh object (catalogue name)
    release                         the slave lets go
    stall SECONDS [BOARD]           freeze the link(s) both ways
    unplug SECONDS [BOARD]          pull the cable; a new pty appears after SECONDS
    faults KEY=VALUE... [BOARD]     set injected faults (keys as the --flags below, e.g. drop=0.1)
    status                          one line of counters per board on stderr
    quit                            stop

Runs until interrupted (Ctrl-C, SIGTERM), `quit`, or `--duration` seconds. Bad flags and a
bad scenario file are reported before any pty is opened (exit status 2).
"""

from __future__ import annotations

import argparse
import shutil
import signal
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from server.commands.errors import UsageError

FAULT_KEYS = {
    "garbage": "garbage_p",
    "bitflip": "bitflip_p",
    "drop": "drop_p",
    "rx-bitflip": "rx_bitflip_p",
    "stall-every": "stall_every_s",
    "stall-for": "stall_s",
    "disconnect-every": "disconnect_every_s",
    "disconnect-for": "disconnect_s",
}


FAULT_HELP = {
    "garbage": "probability per telemetry frame of a random garbage burst before it",
    "bitflip": "probability per telemetry frame of one flipped bit",
    "drop": "probability per telemetry frame that it is not sent",
    "rx-bitflip": "probability per received chunk of one flipped bit (host -> board)",
    "stall-every": "freeze the link both ways every S seconds",
    "stall-for": "... for S seconds (default 0.3)",
    "disconnect-every": "unplug every S seconds",
    "disconnect-for": "... for S seconds (default 1.0)",
}


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "board-emulator",
        help="serve the board protocol on pseudo-terminals, backed by the simulator",
        description=(
            "Serve the Peltier board protocol (docs/protocol.md) on pseudo-terminals, backed by "
            "the simulator: prints one 'NAME PATH' line per virtual board, then runs until "
            "interrupted. Contact events come from --scenario and/or stdin."
        ),
        epilog="stdin/scenario events: touch MATERIAL TEMP_C | release | stall S [BOARD] | "
        "unplug S [BOARD] | faults KEY=VALUE... [BOARD] | status | quit",
    )
    add = parser.add_argument
    add(
        "--layout",
        choices=("one", "two"),
        default="two",
        help="one two-channel board, or "
        "two one-channel boards master and slave (default: %(default)s)",
    )
    add("--rate", type=float, default=1000.0, metavar="HZ", help="telemetry rate (default 1000)")
    add(
        "--watchdog-ms",
        type=int,
        default=100,
        metavar="MS",
        help="board watchdog: drive off after MS without a valid command (default 100)",
    )
    add("--link-dir", metavar="DIR", help="keep stable symlinks DIR/NAME to the ptys")
    add("--scenario", metavar="FILE", help="timed contact/fault events, 'TIME_S EVENT ARGS'")
    add("--no-stdin", action="store_true", help="do not read commands from stdin")
    add("--duration", type=float, metavar="S", help="stop after S seconds (default: never)")
    add("--seed", type=int, default=0, help="seed of the injected faults and sensor noise")
    add(
        "--station",
        metavar="PROFILE",
        help="simulate this rig (a station profile written by "
        "'teletherm identify-plant', docs/bringup.md part 2) instead of the nominal one",
    )
    add(
        "--no-finger",
        action="store_true",
        help="no finger on the display (the rig as 'identify-plant' wants it)",
    )
    group = parser.add_argument_group("fault injection (all boards)")
    for flag, attr in FAULT_KEYS.items():
        metavar = "P" if attr.endswith("_p") else "S"
        group.add_argument(f"--{flag}", type=float, default=None, metavar=metavar,
                           help=FAULT_HELP[flag])  # fmt: skip
    parser.set_defaults(func=run)


@dataclass(frozen=True, slots=True)
class Event:
    """One scripted action; `time_s` is None for a stdin command."""

    time_s: float | None
    verb: str
    args: tuple[str, ...]


VERBS = {"touch": (2, 2), "release": (0, 0), "stall": (1, 2), "unplug": (1, 2),
         "faults": (1, 99), "status": (0, 0), "quit": (0, 0)}  # fmt: skip


def parse_event(text: str, *, timed: bool) -> Event | None:
    """Parse one line; None for a blank or comment line. Raises ValueError with the reason."""
    words = text.split("#", 1)[0].split()
    if not words:
        return None
    time_s = None
    if timed:
        try:
            time_s = float(words.pop(0))
        except ValueError:
            raise ValueError(f"expected 'TIME_S EVENT ...', got {text.strip()!r}") from None
        if not time_s >= 0:
            raise ValueError(f"time must be >= 0 s, got {time_s}")
        if not words:
            raise ValueError("missing event after the time")
    verb, args = words[0].lower(), tuple(words[1:])
    if verb not in VERBS:
        raise ValueError(f"unknown event {verb!r}; events: {', '.join(VERBS)}")
    lo, hi = VERBS[verb]
    if not lo <= len(args) <= hi:
        raise ValueError(f"{verb} takes {lo}-{hi} arguments, got {len(args)}")
    if verb == "touch":
        from drivers.sim.materials import get_material

        try:
            get_material(args[0])
            float(args[1])
        except KeyError as exc:
            raise ValueError(str(exc.args[0])) from None
        except ValueError:
            raise ValueError(f"object temperature must be a number, got {args[1]!r}") from None
    if verb in ("stall", "unplug"):
        try:
            if not float(args[0]) >= 0:
                raise ValueError
        except ValueError:
            raise ValueError(f"{verb} needs a duration in seconds >= 0, got {args[0]!r}") from None
    if verb == "faults":
        _fault_changes(args)
    return Event(time_s, verb, args)


def _fault_changes(args: tuple[str, ...]) -> tuple[dict[str, float], str | None]:
    changes: dict[str, float] = {}
    board = None
    for arg in args:
        if "=" not in arg:
            if board is not None:
                raise ValueError(f"faults: expected KEY=VALUE, got {arg!r}")
            board = arg
            continue
        key, _, value = arg.partition("=")
        if key not in FAULT_KEYS:
            raise ValueError(f"unknown fault {key!r}; faults: {', '.join(FAULT_KEYS)}")
        try:
            changes[FAULT_KEYS[key]] = float(value)
        except ValueError:
            raise ValueError(f"fault {key} needs a number, got {value!r}") from None
    from drivers.emulator import FaultConfig

    FaultConfig(**changes)  # raises ValueError naming a value out of range
    return changes, board


def load_scenario(path: str) -> list[Event]:
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"--scenario {path}: {exc}") from exc
    events = []
    for number, line in enumerate(lines, 1):
        try:
            event = parse_event(line, timed=True)
        except ValueError as exc:
            raise UsageError(f"--scenario {path}:{number}: {exc}") from None
        if event is not None:
            events.append(event)
    return sorted(events, key=lambda e: e.time_s or 0.0)


class Runner:
    """Applies events to an emulator; prints board lines."""

    def __init__(self, emu: Any, out: Any = sys.stdout, err: Any = sys.stderr) -> None:
        self.emu = emu
        self.out = out
        self.err = err
        self.stop = threading.Event()

    def announce(self, name: str, path: str) -> None:
        print(f"{name} {path}", file=self.out, flush=True)

    def apply(self, event: Event) -> None:
        from drivers.emulator import FaultConfig

        verb, args = event.verb, event.args
        board = args[1] if len(args) > 1 else None
        if verb == "touch":
            self.emu.touch(args[0], float(args[1]))
        elif verb == "release":
            self.emu.release()
        elif verb == "stall":
            self.emu.stall(float(args[0]), board)
        elif verb == "unplug":
            self.emu.unplug(float(args[0]), board)
        elif verb == "faults":
            changes, name = _fault_changes(args)
            for target in [name] if name else list(self.emu.names):
                current = self.emu.fault_config(target)
                self.emu.set_faults(FaultConfig(**{**asdict(current), **changes}), target)
        elif verb == "status":
            for name in self.emu.names:
                stats = self.emu.stats(name)
                counts = " ".join(f"{f.name}={getattr(stats, f.name)}" for f in fields(stats))
                print(f"{name} {counts}", file=self.err, flush=True)
        elif verb == "quit":
            self.stop.set()

    def read_stdin(self) -> None:
        for line in sys.stdin:
            try:
                event = parse_event(line, timed=False)
                if event is not None:
                    self.apply(event)
            except (ValueError, KeyError, TypeError) as exc:
                print(f"board-emulator: {exc}", file=self.err, flush=True)
            if self.stop.is_set():
                return


def _faults_from_args(args: argparse.Namespace) -> Any:
    from drivers.emulator import FaultConfig

    values = {}
    for flag, attr in FAULT_KEYS.items():
        value = getattr(args, flag.replace("-", "_"))
        if value is None:
            continue
        if attr.endswith("_p") and not 0.0 <= value <= 1.0:
            raise UsageError(f"--{flag} must be a probability in [0, 1], got {value}")
        if not attr.endswith("_p") and not value >= 0.0:
            raise UsageError(f"--{flag} must be >= 0 s, got {value}")
        values[attr] = value
    return FaultConfig(**values)


def run(args: argparse.Namespace) -> int:
    from drivers.emulator import Emulator
    from drivers.sim.board import SimBoard
    from drivers.sim.plant import Plant, PlantConfig

    faults = _faults_from_args(args)
    events = load_scenario(args.scenario) if args.scenario else []
    if not 0 < args.rate <= 2000:
        raise UsageError(f"--rate must be in (0, 2000] Hz, got {args.rate}")
    if not 10 <= args.watchdog_ms <= 1000:
        raise UsageError(f"--watchdog-ms must be 10-1000 ms, got {args.watchdog_ms}")
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 s, got {args.duration}")
    if args.link_dir and not Path(args.link_dir).is_dir():
        raise UsageError(f"--link-dir {args.link_dir}: not a directory")
    link_dir, own_link_dir = args.link_dir, None
    if link_dir is None and faults.disconnect_every_s:
        # an unplugged pty never comes back under the same name: give the host a stable path
        link_dir = own_link_dir = tempfile.mkdtemp(prefix="teletherm-emu-")
    # The emulator runs the firmware watchdog; the simulator's own one is turned off.
    config = PlantConfig(finger_present=not args.no_finger)
    if args.station:
        from drivers.sim.station import load_station

        try:
            config = load_station(args.station, config)
        except ValueError as exc:
            raise UsageError(f"--station: {exc}") from None
    backend = SimBoard(Plant(config, seed=args.seed), watchdog_s=None)
    runner = Runner(None)
    try:
        emu = Emulator(
            backend,
            layout=args.layout,
            rate_hz=args.rate,
            watchdog_s=args.watchdog_ms / 1000.0,
            link_dir=link_dir,
            seed=args.seed,
            on_path=runner.announce,
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    runner.emu = emu
    signal.signal(signal.SIGTERM, lambda *_: runner.stop.set())
    emu.start()
    try:
        emu.set_faults(faults)
        for name, path in emu.paths().items():
            runner.announce(name, path)
        if not args.no_stdin:
            threading.Thread(target=runner.read_stdin, name="stdin", daemon=True).start()
        t0 = time.monotonic()
        end = t0 + args.duration if args.duration is not None else float("inf")
        pending = list(events)
        while not runner.stop.is_set() and emu.error is None:
            now = time.monotonic()
            while pending and (pending[0].time_s or 0.0) <= now - t0:
                runner.apply(pending.pop(0))
            if now >= end:
                break
            next_at = t0 + (pending[0].time_s or 0.0) if pending else end
            runner.stop.wait(min(max(next_at - now, 0.0), 0.2))
    except KeyboardInterrupt:
        pass
    finally:
        emu.stop()
        if own_link_dir is not None:
            shutil.rmtree(own_link_dir, ignore_errors=True)
    if emu.error is not None:
        print(f"board-emulator: stopped by {emu.error!r}", file=sys.stderr)
        return 1
    return 0
