"""`teletherm simulate`: run the thermal teleoperator headless, faster than real time.

Flags, CSV columns and JSON keys are a public interface (issue 2 section 3); the runner is
server.control.offline (the real ControlLoop on a SimBoard); the plot is drawn here, with
matplotlib imported only when --plot asks for one. Every bad value is one line naming it, exit
status 2 (server.commands.errors.UsageError), checked before anything runs or any file is
written, so a typo loses nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from server.commands.errors import UsageError

if TYPE_CHECKING:
    from server.control.offline import SimulationResult

D = {
    "coupling": "none",
    "material": "aluminum",
    "object_temp": 22.0,
    "finger_temp": 34.0,
    "display_temp": 32.0,
    "robot_temp": 32.0,
    "ambient": 25.0,
    "contact_at": 1.0,
    "duration": 10.0,
    "rate": 1000.0,
    "seed": 0,
}


def register(sub: Any) -> None:
    from server.control.schemes import COUPLING_CHOICES  # pure and light: no numpy

    parser = sub.add_parser(
        "simulate",
        help="run the thermal teleoperator headless, faster than real time",
        description=(
            "Run the thermal teleoperator headless, faster than real time: the master (finger on "
            "the display Peltier) and the slave (robot Peltier finger touching an object), one "
            "sample per control tick. --coupling none is the seed's 'no control law' (Fig. 5)."
        ),
        epilog=(
            "Fig. 5 of the seed: teletherm simulate --finger-temp 37 --display-temp 25 "
            "--robot-temp 17 --object-temp 15 --contact-at 0 --plot fig5.png"
        ),
    )
    # Values are parsed here rather than by argparse so that every bad one gets one line.
    add = parser.add_argument
    add(
        "--coupling",
        default=D["coupling"],
        metavar="SCHEME",
        help=f"{'|'.join(COUPLING_CHOICES)} (default: %(default)s)",
    )
    add(
        "--material",
        default=D["material"],
        metavar="NAME",
        help="object material from the catalogue, e.g. aluminum, copper, nylon, pine, cork "
        "(default: %(default)s)",
    )
    add(
        "--object-temp",
        default=D["object_temp"],
        metavar="C",
        help="object temperature, -40..150 C (default: %(default)s)",
    )
    add(
        "--finger-temp",
        default=D["finger_temp"],
        metavar="C",
        help="operator's skin surface temperature at the start, 20..42 C (default: %(default)s)",
    )
    add(
        "--display-temp",
        default=D["display_temp"],
        metavar="C",
        help="display face temperature at the start, 5..48 C (default: %(default)s)",
    )
    add(
        "--robot-temp",
        default=D["robot_temp"],
        metavar="C",
        help="robot finger face temperature at the start, -40..150 C (default: %(default)s)",
    )
    add(
        "--ambient",
        default=D["ambient"],
        metavar="C",
        help="room and heat-sink temperature, -10..45 C (default: %(default)s)",
    )
    add(
        "--contact-at",
        default=D["contact_at"],
        metavar="S",
        help="time the slave touches the object, s; 'never' for no contact (default: %(default)s)",
    )
    add(
        "--release-at",
        default=None,
        metavar="S",
        help="time the slave lets go, s (default: holds contact to the end)",
    )
    add(
        "--duration",
        default=D["duration"],
        metavar="S",
        help="simulated time, s (default: %(default)s)",
    )
    add(
        "--rate",
        default=D["rate"],
        metavar="HZ",
        help="control rate, one sample per tick, 1..100000 Hz (default: %(default)s)",
    )
    add(
        "--seed",
        default=D["seed"],
        metavar="N",
        help="seed of the sensors' noise (default: %(default)s)",
    )
    add(
        "--station",
        default=None,
        metavar="PROFILE",
        help="simulate the rig of this station profile ('teletherm identify-plant', "
        "docs/bringup.md part 2) instead of the nominal one (default: none)",
    )
    add("--out", default=None, metavar="FILE.csv", help="write every sample as CSV (default: none)")
    add(
        "--plot",
        default=None,
        metavar="FILE.png",
        help="write temperatures and fluxes of both sides as PNG (default: none)",
    )
    add(
        "--json",
        action="store_true",
        help="print one JSON object (the run's summary and metrics) last on stdout",
    )
    parser.set_defaults(func=run)


def _number(flag: str, text: object) -> float:
    try:
        value = float(str(text))
    except ValueError:
        raise UsageError(f"{flag} {text!r} is not a number") from None
    if not math.isfinite(value):
        raise UsageError(f"{flag} {text!r} is not a finite number")
    return value


def _optional_time(flag: str, text: object) -> float | None:
    if text is None or str(text).lower() in ("never", "none"):
        return None
    return _number(flag, text)


def _seed(text: object) -> int:
    try:
        return int(str(text))
    except ValueError:
        raise UsageError(f"--seed {text!r} is not an integer") from None


def _writable(flag: str, path: str | None, suffix: str) -> Path | None:
    if path is None:
        return None
    p = Path(path)
    if p.suffix.lower() != suffix:
        raise UsageError(f"{flag} {path!r} must end in {suffix}")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError(f"{flag} {path!r}: directory {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise UsageError(f"{flag} {path!r} is not writable")
    return p


class _ProgressBar:
    """A bar on stderr, only on a terminal and only once the run has taken over 2 s."""

    def __init__(self) -> None:
        self.enabled = sys.stderr.isatty()
        self.start = time.perf_counter()
        self.shown = False

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        elapsed = time.perf_counter() - self.start
        if elapsed < 2.0 and not self.shown:
            return
        self.shown = True
        frac = done / total if total else 1.0
        eta = elapsed / frac - elapsed if frac > 0 else math.inf
        bar = "#" * int(30 * frac)
        sys.stderr.write(
            f"\r  [{bar:<30}] {100 * frac:3.0f}%  {elapsed:5.1f} s, ~{eta:4.0f} s left"
        )
        sys.stderr.flush()

    def close(self) -> None:
        if self.shown:
            sys.stderr.write("\r" + " " * 72 + "\r")
            sys.stderr.flush()


def run(args: argparse.Namespace) -> int:
    if "numpy" not in sys.modules:
        # The simulator's matrices are small (~50 x 50): OpenBLAS threads only add overhead, and
        # on a shared machine they contend for the cores (measured 2-3x slower).
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    from server.control.offline import Scenario, ScenarioError, run_scenario

    scenario = Scenario(
        coupling=str(args.coupling),
        material=str(args.material),
        object_temp_c=_number("--object-temp", args.object_temp),
        finger_temp_c=_number("--finger-temp", args.finger_temp),
        display_temp_c=_number("--display-temp", args.display_temp),
        robot_temp_c=_number("--robot-temp", args.robot_temp),
        ambient_c=_number("--ambient", args.ambient),
        contact_at_s=_optional_time("--contact-at", args.contact_at),
        release_at_s=_optional_time("--release-at", args.release_at),
        duration_s=_number("--duration", args.duration),
        rate_hz=_number("--rate", args.rate),
        seed=_seed(args.seed),
    )
    station = None
    if args.station is not None:
        from drivers.sim.station import load_station

        try:
            station = load_station(args.station)
        except ValueError as exc:
            raise UsageError(f"--station: {exc}") from None
    out = _writable("--out", args.out, ".csv")
    png = _writable("--plot", args.plot, ".png")
    if png is not None:
        _require_matplotlib()
    bar = _ProgressBar()
    try:
        scenario.validate()
        result = run_scenario(scenario, progress=bar, plant_config=station)
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None
    finally:
        bar.close()
    if out is not None:
        result.write_csv(out)
    if png is not None:
        plot(result, png)
    summary = result.summary()
    summary["station"] = args.station
    if args.json:
        print(json.dumps(summary, allow_nan=False))
    else:
        _print_summary(summary, out, png)
    return 0


PLOT_EXTRA_HINT = "--plot needs matplotlib, an optional extra: pip install 'teletherm[plot]'"


def _require_matplotlib() -> None:
    """Refuse --plot before anything runs when matplotlib is missing (it is the `plot` extra,
    not a runtime dependency: only --plot and the benchmarks draw)."""
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise UsageError(PLOT_EXTRA_HINT) from None


def plot(result: SimulationResult, path: str | Path, title: str | None = None) -> None:
    """A PNG like the seed's Figs. 5-6: master and slave temperatures, both fluxes, contact
    shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from server.control.metrics import contact_windows

    c = result.columns
    t = c["t_s"]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True, constrained_layout=True)
    ax_m, ax_s, ax_f = axes
    ax_m.plot(t, c["T_finger_c"], color="tab:red", label="finger skin surface (true)")
    ax_m.plot(t, c["T_display_c"], color="tab:orange", label="display face (sensed)")
    ax_m.set_ylabel("master  [°C]")
    ax_s.plot(t, c["T_robot_c"], color="tab:blue", label="robot finger face (sensed)")
    ax_s.plot(t, c["T_object_c"], color="tab:cyan", label="object surface (true)")
    ax_s.set_ylabel("slave  [°C]")
    ax_f.plot(t, c["phi_master_w"], color="tab:red", label="φm finger → display (sensed)")
    ax_f.plot(t, c["phi_slave_w"], color="tab:blue", label="φs robot → object (sensed)")
    ax_f.set_ylabel("heat flux  [W]")
    ax_f.set_xlabel("time  [s]")
    for a, b in contact_windows(c["contact"]):
        for ax in axes:
            ax.axvspan(t[a], t[b - 1], color="0.9", zorder=0)
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    s = result.scenario
    fig.suptitle(
        title
        or f"coupling {s.coupling}, {s.material} at {s.object_temp_c:g} °C (shaded: slave contact)"
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _print_summary(s: dict[str, Any], out: Path | None, png: Path | None) -> None:
    def fmt(v: Any, unit: str) -> str:
        return "n/a" if v is None else f"{v:.3f} {unit}"

    print(
        f"simulated {s['duration_s']:g} s of {s['material']} with coupling {s['coupling']} at "
        f"{s['rate_hz']:g} Hz: {s['steps']:,} ticks in {s['wall_s']:.2f} s "
        f"({s['realtime_factor']:.0f}x real time)"
    )
    print(
        f"  display {s['display_temp_min_c']:.2f}..{s['display_temp_max_c']:.2f} C; "
        f"stable: {'yes' if s['stable'] else 'NO'}; safety events: {s['safety_events']}; "
        f"limited: {s['limited_events']} ({s['limited_s']:.2f} s clipped by the supervisor)"
    )
    print(
        f"  in contact: rms temperature error {fmt(s['rms_temperature_error_c'], 'C')}, "
        f"rms flux error {fmt(s['rms_flux_error_w'], 'W')}"
    )
    for label, path in (("samples", out), ("plot", png)):
        if path is not None:
            print(f"  {label}: {path}")
