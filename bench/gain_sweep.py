"""Reproducible gain sweep: default gains for each coupling, stable for EVERY catalogue material.

    .venv/bin/python bench/gain_sweep.py            # sweep, print the tables and the choice
    .venv/bin/python bench/gain_sweep.py --verify   # check the shipped DEFAULT_GAINS end to end
    .venv/bin/python bench/gain_sweep.py --station PROFILE --json-out chosen.json
                                                    # the same sweep on a station profile's rig

What it does (deterministic: fixed seeds, no wall clock in the results) — the sweep itself is
server/tuning/sweep.py (also `teletherm autotune --method sweep`'s design):

1. For each coupling, a grid of the two local controllers the coupling law uses in contact (master
   loop x slave loop; factor-2 spacing in kp, ki = kp x a fixed ratio): temperature loops kp
   0.125-2 A/K with ki/kp = 1 /s, flux loops kp 0.0125-0.2 A/W with ki/kp = 5 /s; the neutral
   regulation keeps the shipped temperature gains. Every grid point is run against every material
   of the catalogue (objects at 22 C, finger 34 C, ambient 25 C: contact at 1 s, release at 9 s,
   end at 11 s, 1 kHz) on the batched plant (drivers/sim/batch.py: the same physics as Plant, all
   scenarios in one numpy step) with a vectorised copy of the four-channel law (same difference
   equations as server/control/pid.py and fourchannel.py, including the bumpless hand-over) and
   the thermocouple's noise and resolution on the inputs. No supervisor here: the law alone must
   be stable (current limited to +-2.5 A like the controllers).
2. A grid point is *stable* when, for every material, server.control.metrics.transparency says
   `stable` (finite, no divergence in the contact window) and the display stays within 15-43 C.
   It is *chosen* among points whose gains doubled (both loops) are also stable for every
   material (a gain margin of 2), by the lowest score = mean over materials of
   rms_temperature_error_c / 1 C + rms_flux_error_w / 1 W. Where no point has that margin, among
   the points stable for every material, the one with the most stable grid neighbours (each
   loop's gain halved or doubled alone), then the lowest score.
3. `--verify` runs `server.control.offline.run_scenario` (SimBoard + make_controller + Supervisor,
   exactly as `teletherm simulate`) for every coupling and material with the shipped defaults
   and prints stable / safety events / errors for each.

Prints the table it chose from, per coupling. Takes ~1-3 minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import functools
from concurrent.futures import ProcessPoolExecutor

from drivers.sim.plant import PlantConfig
from server.control.schemes import COUPLINGS
from server.tuning.sweep import MATERIAL_NAMES, format_sweep, sweep
from server.tuning.verify import run_one


def _rig(station: str | None) -> PlantConfig:
    """The rig of a station profile (drivers/sim/station.py), or the nominal one."""
    if not station:
        return PlantConfig()
    from drivers.sim.station import load_station

    return load_station(station)


def sweep_table(coupling: str, station: str | None = None) -> tuple[str, str]:
    """Sweep one coupling (in a worker); returns (printed table, chosen-gains line)."""
    return format_sweep(sweep(coupling, _rig(station)))


def verify_one(args: tuple[str, str, str | None]) -> str:
    """The shipped gains in the real loop (server/tuning/verify.py's scenario and check)."""
    coupling, material, station = args
    v = run_one(coupling, material, {}, _rig(station))
    return f"{coupling:24} {material:17} stable={v.ok!s:5} {v.why}"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--verify", action="store_true", help="check the shipped defaults")
    parser.add_argument("--coupling", choices=COUPLINGS, action="append")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--station", help="sweep the rig of this station profile")
    parser.add_argument("--json-out", help="write the chosen gains, {coupling: {loop: gains}}")
    args = parser.parse_args()
    if args.station:
        _rig(args.station)  # a bad file stops here, with its name
    couplings = args.coupling or list(COUPLINGS)
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        if args.verify:
            jobs = [(c, m, args.station) for c in couplings for m in MATERIAL_NAMES]
            bad = 0
            for line in pool.map(verify_one, jobs):
                print(line, flush=True)
                bad += "stable=False" in line
            print(f"{len(jobs) - bad}/{len(jobs)} runs stable without a safety event")
            return 0 if bad == 0 else 1
        choices = []
        for table, choice in pool.map(
            functools.partial(sweep_table, station=args.station), couplings
        ):
            print(table, flush=True)
            print()
            choices.append(choice)
    print("\n".join(["chosen defaults:", *choices]))
    if args.json_out:
        import json
        import re

        chosen: dict[str, dict[str, dict[str, float]]] = {}
        for line in choices:
            coupling, _, rest = line.partition(": ")
            for loop, kp, ki in re.findall(r"(\w+)=PIDGains\(kp=([\d.e-]+), ki=([\d.e-]+)\)", rest):
                chosen.setdefault(coupling, {})[loop] = {"kp": float(kp), "ki": float(ki)}
        with open(args.json_out, "w") as fh:
            json.dump(chosen, fh, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
