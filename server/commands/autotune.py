"""`teletherm autotune`: propose PID gains for every loop of every scheme, as JSON to apply.

    $ teletherm autotune --station station.json --out gains.json          # from the model
    $ teletherm autotune --relay --out gains.json                         # relay, simulator
    $ teletherm autotune --relay --master-port /dev/ttyACM0 --out gains.json   # relay, the rig

From a station profile (`teletherm identify-plant`): server/tuning/proposal.py - each loop's
plant on the identified stack with its loads, PI gains for gain margin >= --gain-margin and
phase margin >= --phase-margin, heating and cooling reported apart, each scheme's pair checked
as a bilateral loop, the predicted step response of every loop. A profile whose fit is not
usable is refused (exit 1, with its reasons): use --relay. `--method sweep` chooses each
scheme's contact pair by bench/gain_sweep.py's transparency sweep on the profile's model instead
(server/tuning/sweep.py): the gains the rig's own sweep would choose, if the model is right.

--relay: server/tuning/relay.py on each side's temperature loop (finger off, robot finger
free): Astrom-Hagglund relay feedback, Tyreus-Luyben PI; the flux loops keep their gains.
Refused (exit 1, the reason printed) on a timeout, an irregular oscillation or an inverted drive.

Each scheme's entry carries `apply`: the body of `PUT /api/control/coupling` (docs/api.md), e.g.

    curl -X PUT -H "Authorization: Bearer $TOKEN" -H 'Content-Type: application/json' \\
         -d "$(jq '.schemes["flux-temperature"].apply.body' gains.json)" \\
         http://127.0.0.1:8000/api/control/coupling
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import sys
from pathlib import Path
from typing import Any

from server.commands.errors import UsageError


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "autotune",
        help="propose PID gains for every loop of every scheme, from a station profile",
        description="Propose PID gains for every loop of every coupling scheme with stated "
        "gain/phase margins and predicted step responses, from a station profile (model) or a "
        "relay experiment (--relay); writes JSON whose 'apply' bodies PUT /api/control/coupling "
        "takes.",
    )
    add = parser.add_argument
    add("--out", required=True, metavar="GAINS.json", help="the proposal to write")
    add("--station", metavar="PROFILE", help="station profile from 'teletherm identify-plant'")
    add("--relay", action="store_true", help="relay experiment instead of a model")
    add("--master-port", metavar="PORT", help="--relay on a board (default: the simulator)")
    add("--slave-port", metavar="PORT", help="the slave's board (default: the master's)")
    add("--baud", type=int, default=921_600, help="UART baud rate (default %(default)s)")
    add("--amplitude", type=float, default=0.5, metavar="A", help="relay amplitude (default 0.5)")
    add("--max-duration", type=float, default=120.0, metavar="S",
        help="relay: give up after S s per side (default %(default)s)")  # fmt: skip
    add("--rate", type=float, default=1000.0, metavar="HZ",
        help="the control loop's rate the gains are for (default %(default)s)")  # fmt: skip
    add("--gain-margin", type=float, default=2.0, help="target gain margin (default 2)")
    add("--phase-margin", type=float, default=45.0, help="target phase margin, deg (default 45)")
    add("--method", choices=("margin", "matched", "sweep"), default="margin",
        help="margin: temperature loops designed for the margins from the model (default); "
        "matched: the sweep's validated gains rescaled to this rig's plant; "
        "sweep: each scheme's contact pair chosen by the gain sweep's transparency on this "
        "rig's model, confirmed in the real loop (minutes)")  # fmt: skip
    add("--jobs", type=int, default=2, metavar="N",
        help="--method sweep: worker processes (default %(default)s)")  # fmt: skip
    add("--json", action="store_true", help="print the proposal on stdout")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    out = Path(args.out)
    if out.suffix.lower() != ".json":
        raise UsageError(f"--out {args.out!r} must end in .json")
    if not (out.parent if str(out.parent) else Path(".")).is_dir():
        raise UsageError(f"--out {args.out!r}: the directory does not exist")
    if bool(args.station) == bool(args.relay):
        raise UsageError("give either --station PROFILE or --relay")
    if args.master_port and not args.relay:
        raise UsageError("--master-port is for --relay")
    if not 1.2 <= args.gain_margin <= 10:
        raise UsageError(f"--gain-margin must be 1.2..10, got {args.gain_margin}")
    if not 20 <= args.phase_margin <= 80:
        raise UsageError(f"--phase-margin must be 20..80 deg, got {args.phase_margin}")
    if not 1 <= args.jobs <= 64:
        raise UsageError(f"--jobs must be 1..64, got {args.jobs}")
    if args.method != "margin" and args.relay:
        raise UsageError("--method is for --station (the relay has its own rule)")
    if not 10 <= args.rate <= 10_000:
        raise UsageError(f"--rate must be 10..10000 Hz, got {args.rate}")
    proposal = _from_relay(args) if args.relay else _from_station(args)
    if proposal is None:
        return 1
    out.write_text(json.dumps(proposal, indent=2, allow_nan=False) + "\n")
    if args.json:
        print(json.dumps(proposal, indent=2))
    else:
        _print(proposal, out)
    return 0


def _from_station(args: argparse.Namespace) -> dict[str, Any] | None:
    from drivers.sim.station import load_station
    from server.tuning.proposal import propose

    try:
        profile = json.loads(Path(args.station).read_text())
        cfg = load_station(args.station)
    except (OSError, ValueError) as exc:
        raise UsageError(f"--station: {exc}") from None
    if not profile.get("usable", False):
        reasons = "; ".join(profile.get("reasons") or ["marked not usable"])
        print(
            f"autotune: refused: bad_fit: the station profile is not usable ({reasons}); "
            "identify again (longer, larger amplitude) or use --relay",
            file=sys.stderr,
        )
        return None
    return propose(
        cfg,
        rate_hz=args.rate,
        gain_margin=args.gain_margin,
        phase_margin_deg=args.phase_margin,
        station=str(args.station),
        method=args.method,
        jobs=args.jobs,
    )


def _from_relay(args: argparse.Namespace) -> dict[str, Any] | None:
    from drivers.base import BoardError, Side
    from server.control.pid import PIDGains
    from server.control.schemes import COUPLINGS
    from server.tuning.errors import InvalidArgument, Refused
    from server.tuning.relay import RelayPlan, run_relay

    if args.master_port:
        from drivers.rig import Rig

        board: Any = Rig.from_ports(args.master_port, args.slave_port, baudrate=args.baud)
    else:
        from drivers.sim.board import SimBoard
        from drivers.sim.plant import Plant, PlantConfig

        board = SimBoard(Plant(PlantConfig(finger_present=False)))
    try:
        board.connect()
    except BoardError as exc:
        raise UsageError(str(exc)) from None
    results = {}
    try:
        for side in (Side.MASTER, Side.SLAVE):
            plan = RelayPlan(
                side=side, amplitude_a=args.amplitude, max_duration_s=args.max_duration
            )
            results[side.value] = run_relay(board, plan)
    except InvalidArgument as exc:
        raise UsageError(str(exc)) from None
    except Refused as exc:
        print(f"autotune: refused: {exc}", file=sys.stderr)
        return None
    finally:
        board.close()
    gains = {f"{side}_temp": PIDGains(kp=r.kp, ki=r.ki).as_dict() for side, r in results.items()}
    margins = {
        f"{side}_temp": {"gain_margin": r.gain_margin, "phase_margin_deg": None,
                         "note": "at the relay's point; one point gives no phase margin"}
        for side, r in results.items()
    }  # fmt: skip
    schemes = {
        c: {
            "gains": gains,
            "method": {loop: "relay" for loop in gains},
            "margins": margins,
            "apply": {"method": "PUT", "path": "/api/control/coupling",
                      "body": {"coupling": c, "gains": gains}},
        }
        for c in COUPLINGS
    }  # fmt: skip
    return {
        "format": "teletherm-gains-proposal/1",
        "created": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "station": None,
        "rate_hz": args.rate,
        "relay": {side: r.as_dict() for side, r in results.items()},
        "schemes": schemes,
    }


def _print(p: dict[str, Any], out: Path) -> None:
    print(f"gains proposal {out}:")
    for scheme, entry in p["schemes"].items():
        print(f"  {scheme}:")
        for loop, g in entry["gains"].items():
            m = entry["margins"][loop]
            gm, pm = m.get("gain_margin"), m.get("phase_margin_deg")
            gm_s = f"{gm:.2f}" if gm is not None else "-"
            pm_s = f"{pm:.0f} deg" if pm is not None else "-"
            print(f"    {loop:12} kp {g['kp']:.4g} ki {g['ki']:.4g}   gain margin {gm_s}, "
                  f"phase margin {pm_s} ({entry['method'][loop]})")  # fmt: skip
        bil = entry.get("bilateral")
        if bil:
            print(f"    bilateral loop: x{bil['scale']:.3g}, gain margin {bil['gain_margin']}")
