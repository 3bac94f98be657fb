"""`teletherm identify-plant`: identify the rig's plant and write its station profile.

    $ teletherm identify-plant --out station.json                        # the simulator
    $ teletherm identify-plant --master-port /dev/ttyACM0 --out station.json   # one 2-ch board
    $ teletherm identify-plant --master-port /dev/pts/7 --slave-port /dev/pts/8 --out s.json
    $ teletherm simulate --station station.json ...                      # simulate that rig

Drives a bounded excitation of the Peltier current on both sides (server/tuning/excitation.py:
rest, a polarity probe, then a random multi-level sequence of +-amplitude, every command through
the safety supervisor), with the finger OFF the display and nothing touching the robot finger,
then fits each side's stack model by least squares (server/tuning/fit.py) and writes the
profile (server/tuning/profile.py). Exit status 0 when both sides' fits are usable, 1 when the
run was refused (the reason is printed; no file written) or a fit is not usable (the profile is
written with "usable": false and the reasons), 2 for bad arguments.

On the simulator, `--station PROFILE` simulates a rig from a profile and `--perturb F` draws
every plant parameter uniformly within +-F of it (seeded by --seed): the validation of
docs/bringup.md part 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from server.commands.errors import UsageError


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "identify-plant",
        help="identify the rig's plant (modules, stack, sensors) and write a station profile",
        description="Drive a bounded excitation of both sides' Peltier current (finger off the "
        "display, robot finger free), fit the plant model by least squares, write a station "
        "profile that 'teletherm simulate --station' loads. Without ports: the simulator.",
    )
    add = parser.add_argument
    add("--out", required=True, metavar="PROFILE.json", help="the station profile to write")
    add("--master-port", metavar="PORT", help="the master's board (or the two-channel board)")
    add("--slave-port", metavar="PORT", help="the slave's board (default: the master's)")
    add("--baud", type=int, default=921_600, help="UART baud rate (default %(default)s)")
    add("--amplitude", type=float, default=0.8, metavar="A",
        help="excitation current amplitude, A (default %(default)s)")  # fmt: skip
    add("--duration", type=float, default=60.0, metavar="S",
        help="excitation length, s (default %(default)s)")  # fmt: skip
    add("--rate", type=float, default=100.0, metavar="HZ",
        help="sampling/command rate, Hz (default %(default)s)")  # fmt: skip
    add("--seed", type=int, default=0, help="seed of the excitation sequence (and the sim)")
    add("--station", metavar="PROFILE", help="simulator only: simulate this profile's rig")
    add("--perturb", type=float, default=0.0, metavar="F",
        help="simulator only: perturb every plant parameter by up to +-F (e.g. 0.3)")  # fmt: skip
    add("--json", action="store_true", help="print the profile as JSON on stdout")
    parser.set_defaults(func=run)


def _sim_board(args: argparse.Namespace) -> tuple[Any, dict[str, float] | None]:
    import numpy as np

    from drivers.sim.board import SimBoard
    from drivers.sim.plant import Plant, PlantConfig
    from drivers.sim.station import config_from_plant_values, load_station, plant_values

    cfg = PlantConfig(finger_present=False)
    if args.station:
        try:
            cfg = load_station(args.station, cfg)
        except ValueError as exc:
            raise UsageError(f"--station: {exc}") from None
    truth = None
    if args.perturb:
        rng = np.random.default_rng(args.seed)
        truth = {
            k: v * float(rng.uniform(1 - args.perturb, 1 + args.perturb))
            for k, v in plant_values(cfg).items()
        }
        cfg = config_from_plant_values(truth, cfg)
    board = SimBoard(Plant(cfg, seed=args.seed), step_s=1e-3)
    return board, truth


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from drivers.base import BoardError
    from server.tuning.errors import InvalidArgument, Refused
    from server.tuning.excitation import ExcitationPlan, run_excitation
    from server.tuning.fit import fit_side
    from server.tuning.profile import build_profile, write_profile

    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise UsageError(f"--out {args.out!r} must end in .json")
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise UsageError(f"--out {args.out!r}: the directory does not exist")
    if not 0.0 <= args.perturb < 1.0:
        raise UsageError(f"--perturb must be in [0, 1), got {args.perturb}")
    hardware = args.master_port is not None
    if args.slave_port and not hardware:
        raise UsageError("--slave-port needs --master-port")
    if hardware and (args.station or args.perturb):
        raise UsageError("--station and --perturb are for the simulator (no --master-port)")
    plan = ExcitationPlan(
        amplitude_a=args.amplitude, duration_s=args.duration, rate_hz=args.rate, seed=args.seed
    )
    truth = None
    if hardware:
        from drivers.rig import Rig

        board = Rig.from_ports(
            args.master_port, args.slave_port, baudrate=args.baud, stale_after_s=0.25
        )
        source = f"serial {args.master_port}" + (f" {args.slave_port}" if args.slave_port else "")
    else:
        board, truth = _sim_board(args)
        source = "sim" + (f" (perturbed +-{args.perturb:g}, seed {args.seed})" if truth else "")
    print(
        f"identify-plant: {plan.duration_s:g} s of +-{plan.amplitude_a:g} A on both sides; "
        "finger OFF the display, nothing touching the robot finger",
        file=sys.stderr,
        flush=True,
    )
    try:
        board.connect()
    except BoardError as exc:
        raise UsageError(str(exc)) from None
    try:
        rec = run_excitation(board, plan)
    except InvalidArgument as exc:
        raise UsageError(str(exc)) from None
    except Refused as exc:
        print(f"identify-plant: refused: {exc}", file=sys.stderr)
        return 1
    finally:
        board.close()
    fits = {
        side.value: fit_side(side.value, r.arrays(), rec.rate_hz) for side, r in rec.sides.items()
    }
    profile = build_profile(fits, plan, source, rec.probe)
    if truth is not None:
        profile["truth"] = truth  # the validation's answer key (simulator only)
    write_profile(profile, out)
    if args.json:
        print(json.dumps(profile, indent=2))
    else:
        _print(profile, truth, out)
    return 0 if profile["usable"] else 1


def _print(profile: dict[str, Any], truth: dict[str, float] | None, out: Path) -> None:
    print(f"station profile {out} ({profile['source']}): "
          f"{'usable' if profile['usable'] else 'NOT usable'}")  # fmt: skip
    for side, fit in profile["sides"].items():
        print(f"  {side}: rms residual / noise "
              + ", ".join(f"{k} {v:.2f}" for k, v in fit["rms_weighted"].items()))  # fmt: skip
        for key, value in fit["values"].items():
            se = 100 * fit["stderr_rel"][key]
            line = f"    {key:28} {value:10.4g}  +-{se:4.1f} %"
            if truth is not None:
                line += (
                    f"   true {truth[key]:10.4g}  error {100 * (value / truth[key] - 1):+5.1f} %"
                )
            print(line)
    for reason in profile["reasons"]:
        print(f"  ! {reason}")
