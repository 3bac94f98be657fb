"""Issue 17's done-when on two real processes: every scheme x material x delay, then the pull.

Two `teletherm serve` stations on loopback (simulator, 200 Hz, SCHED_OTHER: as tests/remote),
the master dialing the slave through `teletherm relay` (one-way delay d, +-10 % of it as jitter,
1 % loss). Per delay only the relay is restarted (same port; the master redials), the stations
are reused. For each scheme (server/control/remote.py REMOTE_COUPLINGS, set on the master with
`PUT /api/control/coupling` as the console does; the master forwards it) and each catalogue
material (skin excluded), a touch/release through the master's `POST /api/sim/touch` (object
22 C, as tools/compare_delay.py), hold `--hold` s, `POST /api/sim/release`, settle `--settle` s;
then the last seconds of both stations' `/ws/telemetry` history are read and reduced to:

- limits: the master's display stayed inside the display limits (SafetyLimits: 15-43 C);
- stable: server/control/metrics.transparency's divergence detector over the master's samples
  from the touch on finds no oscillation or growing swing/error in the contact window, and
  after the release the display is back within 0.5 C of neutral (robot 1.5 C) within
  `--settle` + `--settle-max` s (its drift rule is reported, not counted: a 3 s hold ends
  mid-transient on slow materials);
- Q2: heat drawn from the finger through the display in the 2 s after the robot's touch, J:
  the master's sensed flux `phi_master_w` (finger -> display) minus its mean over the 0.1 s
  before, integrated (tools/compare_delay.py, which uses the simulator's true flux; the
  stations' telemetry carries the sensed one). The robot's touch is the slave's own contact
  edge, mapped onto the master's axis through the master's clock-offset estimate;
- first sensation: s from the robot's touch until the display (20 ms mean) is 0.3 C from where
  it was (tools/compare_delay.py `onset_s`: half the 0.67 C cold threshold, REFERENCES.md 3).

"Q2 kept" is the median over materials of Q2(d)/Q2(0 ms) of the same scheme (materials with
|Q2(0)| < 0.05 J left out, as tools/compare_delay.py). At the end of each delay the link is
pulled mid-contact (aluminium, model-mediated; SIGSTOP on the relay, as bench/remote_link.py)
and each station's own report is printed: last message -> drive off, against the watchdog.

    .venv/bin/python bench/remote_sweep.py [--quick | --full] [--delays 0,50,200,500]
        [--schemes a,b] [--materials a,b] [--hold 3] [--settle 2] [--settle-max 8] [--watchdog 1]
        [--guard on|off] [--json-out FILE] | --from-json FILE (reprint the tables of an earlier run)

`--quick` (default): all materials for model-mediated, aluminum, pine, nylon for the other four
(~17 min on this shared 2-core VM at load 5-8). `--full`: every material for every scheme. Print
`uptime` with the figures: on a loaded machine the stations add delay and may trip.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._harness import Server, Stations, wait
from drivers.sim.materials import MATERIALS
from server.control.limits import SafetyLimits
from server.control.metrics import transparency
from server.control.remote import MODEL_MEDIATED, REMOTE_COUPLINGS

CATALOGUE = tuple(m for m in MATERIALS if m != "skin")
QUICK_MATERIALS = ("aluminum", "pine", "nylon")
CHOSEN = MODEL_MEDIATED  # the delay-robust scheme docs/remote.md argues for
OBJECT_C = 22.0
NEUTRAL_C = 32.0  # the stations' default neutral setpoint (server/control/remote.py)
SETTLED_DISPLAY_C = 0.5  # "settled": the display this close to neutral after the release
WINDOW_S = 2.0  # Q2's window after the robot's touch (tools/physical_limit.py WINDOW_S)
BASELINE_S = 0.1  # the flux's baseline before the touch (tools/compare_delay.py)
ONSET_C = 0.3  # tools/compare_delay.py ONSET_C
Q2_MIN_J = 0.05  # below this at 0 ms a ratio is noise (tools/compare_delay.py)


# -- the figures of one trial (pure; tests/bench/test_remote_sweep.py) ---------------------------
def q2_j(t_s: np.ndarray, phi_w: np.ndarray, touch_s: float) -> float:
    """Heat from the finger in [touch, touch + 2 s], J, less the mean flux of the 0.1 s before."""
    t, phi = np.asarray(t_s, float), np.asarray(phi_w, float)
    kb, k0, k2 = np.searchsorted(t, [touch_s - BASELINE_S, touch_s, touch_s + WINDOW_S])
    if k0 <= kb or k2 <= k0:
        return math.nan
    base = float(np.mean(phi[kb:k0]))
    # trapezoid over the window's samples (a telemetry row may be missing: use the real dt)
    return float(np.trapezoid(phi[k0:k2] - base, t[k0:k2]))


def onset_s(t_s: np.ndarray, display_c: np.ndarray, touch_s: float) -> float:
    """Seconds from `touch_s` until the display's 20 ms mean is ONSET_C away; inf if never."""
    t, d = np.asarray(t_s, float), np.asarray(display_c, float)
    if t.size < 3:
        return math.inf
    n = max(1, round(0.02 / float(np.median(np.diff(t)))))
    # trailing mean of the last n samples (not numpy's "same", whose zero padding pulls the
    # record's last samples away from any level and would count as a sensation)
    smooth = np.convolve(d, np.ones(n) / n, mode="full")[: d.size]
    k0 = max(int(np.searchsorted(t, touch_s)), n - 1)
    ref = float(np.mean(d[max(0, k0 - n) : max(k0, 1)]))
    away = np.flatnonzero(np.abs(smooth[k0:] - ref) > ONSET_C)
    return float(t[k0 + away[0]] - touch_s) if away.size else math.inf


def rising_edge_s(t_s: np.ndarray, contact: np.ndarray) -> float | None:
    """The time of the first 0 -> 1 of `contact`, or None."""
    c = np.asarray(contact, float) > 0.5
    k = np.flatnonzero(~c[:-1] & c[1:])
    return float(t_s[k[0] + 1]) if k.size else None


def trial_figures(master: dict[str, np.ndarray], touch_s: float) -> dict[str, Any]:
    """The figures of one trial from the master's samples, the robot's touch on its axis."""
    lim = SafetyLimits()
    t, disp = master["t_s"], master["T_display_c"]
    keep = t >= touch_s - 0.5
    tr = transparency(
        t[keep],
        disp[keep],
        master["T_robot_c"][keep],
        master["phi_master_w"][keep],
        master["phi_slave_w"][keep],
        master["contact"][keep] > 0.5,
    )
    finite = disp[np.isfinite(disp)]
    return {
        "display_min_c": float(finite.min()) if finite.size else math.nan,
        "display_max_c": float(finite.max()) if finite.size else math.nan,
        "in_limits": bool(
            finite.size == disp.size
            and finite.min() >= lim.display_min_c
            and finite.max() <= lim.display_max_c
        ),
        # a 3 s hold ends mid-transient on slow materials: the detector's drift rule fires on a
        # display still cooling; what stability needs is no oscillation or growth in contact
        # and the display back at neutral after the release (Sweep.wait_neutral)
        "no_growth": not str(tr["divergence"]).startswith(("oscillation", "growing", "not ")),
        "stable": bool(tr["stable"]),
        "divergence": str(tr["divergence"]),
        "q2_j": q2_j(t, master["phi_master_w"], touch_s),
        "onset_s": onset_s(t, disp, touch_s),
        "display_end_c": float(np.nanmean(disp[-max(1, disp.size // 20) :])),
    }


# -- the processes (bench/_harness.py: Stations, Relay) -----------------------------------------
def history(server: Server, seconds: int) -> dict[str, np.ndarray]:
    """The station's last `seconds` of samples, from /ws/telemetry's history frames."""
    from websockets.sync.client import connect

    cols: dict[str, list[list[float]]] = {}
    with connect(server.ws(history=seconds), max_size=None, compression=None) as ws:
        hello = json.loads(ws.recv(timeout=30))
        want, got = int(hello["history_samples"]), 0
        while got < want:
            msg = json.loads(ws.recv(timeout=30))
            if msg.get("type") != "samples":
                continue
            for k, v in msg["data"].items():
                cols.setdefault(k, []).append(v)
            got += len(msg["data"]["t_s"])
    return {
        k: np.array([math.nan if x is None else x for part in v for x in part], dtype=float)
        for k, v in cols.items()
    }


class Sweep(Stations):
    def __init__(self, args: argparse.Namespace) -> None:
        guard = None if args.guard is None else args.guard == "on"
        super().__init__(rate_hz=args.rate, watchdog_s=args.watchdog, guard=guard)
        self.args = args
        self.delay_s = 0.0
        self.scheme = ""
        self.restarts: list[dict[str, Any]] = []

    def link_up(self, delay_ms: float) -> None:
        self.delay_s = delay_ms / 1000.0
        self.link(delay_ms, delay_ms * self.args.jitter, self.args.loss)

    def reset_both(self) -> int:
        """As Stations.reset_both; a station that refuses every reset for 60 s (a latched
        `loop_overrun` on a starved host) is restarted, both of them, and the link redialled:
        counted in `restarts`, the trial goes on from fresh stations."""
        try:
            return self._reset(60.0)
        except TimeoutError:
            faults = wait(lambda: [x.health()["safety"] for x in self.pair], what="health")
            print(f"reset refused for 60 s ({faults}): restarting the stations", flush=True)
            self.restarts.append({"delay_ms": self.delay_s * 1000, "safety": faults})
            super().stop()
            self.relay = None
            self.start()
            self.link_up(self.delay_s * 1000.0)
            if self.scheme:
                self.set_coupling(self.scheme)
            return self._reset(180.0)

    def _reset(self, timeout_s: float) -> int:
        m, n = self.pair[0], 0

        def ok() -> bool:
            nonlocal n
            if all(s.health()["safety"]["state"] == "ok" for s in self.pair):
                return True
            n += 1
            m.request("POST", "/api/control/reset")
            return False

        wait(ok, timeout_s, "both stations reset")
        return n

    def set_coupling(self, scheme: str) -> None:
        self.scheme = scheme
        m, s = self.pair
        wait(
            lambda: m.request("PUT", "/api/control/coupling", {"coupling": scheme})[0] == 200,
            what=f"coupling {scheme}",
        )
        wait(lambda: s.request("GET", "/api/control")[1]["coupling"] == scheme, what="forwarded")

    def slave_contact(self) -> bool:
        """The slave's own contact switch now (its last sample)."""
        return bool(history(self.pair[1], 1)["contact"][-1] > 0.5)

    def command(self, path: str, body: Any, contact: bool) -> float:
        """POST the sim command once; returns the seconds until the slave's contact is
        `contact`. The relay drops commands too; the link retries them until acknowledged
        (server/remote/reliable.py), so one POST is enough whatever the loss."""
        m = self.pair[0]
        wait(lambda: m.request("POST", path, body)[0] == 200, what=path)
        t0 = time.monotonic()
        wait(lambda: self.slave_contact() == contact, 4 * self.delay_s + 30.0, path)
        return time.monotonic() - t0

    def safety(self) -> list[dict[str, Any]]:
        # (a starved station may leave a request unanswered for 10 s: ask again)
        return wait(lambda: [dict(x.health()["safety"]) for x in self.pair], what="safety")  # type: ignore[no-any-return]

    def trial(self, material: str) -> dict[str, Any]:
        a = self.args
        self.reset_both()  # (may restart the stations: take the pair after it)
        m, s = self.pair
        body = {"material": material, "object_temp_c": OBJECT_C}
        t_post = time.monotonic()
        try:
            followed = [self.command("/api/sim/touch", body, True)]
            time.sleep(max(0.0, a.hold - self.delay_s))
            followed.append(self.command("/api/sim/release", None, False))
        except TimeoutError as exc:
            diagnosis = self.diagnose()
            print(f"{material}: the slave did not follow {exc}:", json.dumps(diagnosis), flush=True)
            return {"material": material, "error": f"the slave did not follow {exc}",
                    "tripped": True, "diagnosis": diagnosis}  # fmt: skip
        time.sleep(a.settle)
        settled, settle_extra = self.wait_neutral()
        after = self.safety()
        tripped = [x for x in after if x.get("state") != "ok"]
        offset = wait(lambda: m.health()["link"]["clock"], what="clock")["offset_s"]  # s - m, s
        span = min(60, math.ceil(time.monotonic() - t_post + 2.0))
        ms, ss = history(m, span), history(s, span)
        edge = rising_edge_s(ss["t_s"], ss["contact"])
        out: dict[str, Any] = {
            "material": material, "followed_s": followed, "settle_extra_s": settle_extra,
            "settled": settled, "tripped": bool(tripped),
            "safety_after": tripped,
        }  # fmt: skip
        if tripped:
            out["diagnosis"] = self.diagnose()
            print(f"{material}: tripped:", json.dumps(out["diagnosis"]), flush=True)
        if edge is None or offset is None:
            out.update(error="no contact edge on the slave")
            return out
        touch_m = edge - offset
        out.update(trial_figures(ms, touch_m))
        out["stable"] = bool(out["no_growth"] and settled)
        return out

    def diagnose(self) -> dict[str, Any]:
        """After a trip, where the silence came from (server/remote/gaps.py): each station's
        gaps in the signals it received and sent and in its own event loop's wake-ups, its
        clock offset, and its control loop's late ticks (> 50 ms) over the last 30 s."""
        out: dict[str, Any] = {"load": os.getloadavg()}
        for name, x in zip(("master", "slave"), self.pair, strict=True):
            link = x.health()["link"]
            keep = ("state", "sessions", "losses", "last_loss", "commands")
            status, trace = x.request("GET", "/api/health/trace?seconds=30")
            late: list[list[float]] = []
            if status == 200:
                d = trace["data"]
                late = [
                    [round(t, 3), round(us / 1e6, 3)]
                    for t, us in zip(d["t_s"], d["lateness_us"], strict=True)
                    if us > 50_000
                ]
            out[name] = {
                "gaps": link.get("gaps"), "stalls": link.get("stalls"),
                "feed": link.get("feed"), "offset_s": link["clock"]["offset_s"],
                "clock_now_s": time.monotonic() - link["t0_monotonic_s"],
                "late_ticks": late[-40:], **{k: link.get(k) for k in keep},
            }  # fmt: skip
        return out

    def wait_neutral(self) -> tuple[bool, float]:
        """Wait (up to `--settle-max` s) until the display and the robot are back at neutral.

        The next touch must start from the state the first one did, or its Q2 baseline and its
        onset are another trial's tail (model-mediated's robot overshoots after a release:
        docs/remote.md). Returns (settled, the seconds waited beyond `--settle`).
        """
        m = self.pair[0]
        t0 = time.monotonic()

        def near() -> bool:
            h = history(m, 1)
            last = max(1, int(0.2 * self.args.rate))
            disp = float(np.nanmean(h["T_display_c"][-last:]))
            robot = float(np.nanmean(h["T_robot_c"][-last:]))
            return abs(disp - NEUTRAL_C) < SETTLED_DISPLAY_C and abs(robot - NEUTRAL_C) < 1.5

        try:
            wait(near, self.args.settle_max, "neutral")
        except TimeoutError:
            return False, time.monotonic() - t0
        return True, time.monotonic() - t0

    def pull(self) -> dict[str, Any]:
        m = self.pair[0]
        assert self.relay is not None
        self.set_coupling(CHOSEN)
        self.reset_both()
        body = {"material": "aluminum", "object_temp_c": OBJECT_C}
        wait(lambda: m.request("POST", "/api/sim/touch", body)[0] == 200, what="touch")
        wait(lambda: (m.health()["link"]["peer_signal"] or {}).get("contact"), what="contact")
        time.sleep(0.5)
        n0 = [x.health()["link"]["losses"] for x in self.pair]
        self.relay.pull()
        try:
            wait(
                lambda: all(
                    x.health()["link"]["losses"] > n
                    and (x.health()["link"]["last_loss"] or {}).get("drive_off_after_s")
                    for x, n in zip(self.pair, n0, strict=True)
                ),
                what="both report the loss",
            )
            losses = [x.health()["link"]["last_loss"] for x in self.pair]
            drive = [x.health()["loop"].get("drive_on") for x in self.pair]
        finally:
            self.relay.restore()
        m.request("POST", "/api/sim/release")
        return {"master": losses[0], "slave": losses[1], "watchdog_s": self.args.watchdog,
                "drive_on_after": drive}  # fmt: skip


def plan(args: argparse.Namespace) -> list[tuple[str, tuple[str, ...]]]:
    schemes = tuple(x for x in args.schemes.split(",") if x) or REMOTE_COUPLINGS
    bad = [x for x in schemes if x not in REMOTE_COUPLINGS]
    if bad:
        raise SystemExit(f"unknown scheme(s) {bad}; known: {', '.join(REMOTE_COUPLINGS)}")
    mats = tuple(x for x in args.materials.split(",") if x)
    bad = [x for x in mats if x not in CATALOGUE]
    if bad:
        raise SystemExit(f"unknown material(s) {bad}; known: {', '.join(CATALOGUE)}")
    out = []
    for sc in schemes:
        if mats:
            out.append((sc, mats))
        elif args.full or sc == CHOSEN:
            out.append((sc, CATALOGUE))
        else:
            out.append((sc, QUICK_MATERIALS))
    return out


def _f(x: float | None, nd: int = 2) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{nd}f}"


def table(delay_ms: float, rows: list[dict[str, Any]], zero: dict[tuple[str, str], float]) -> str:
    out = [
        f"one way {delay_ms:g} ms:",
        "| scheme | runs | limits ok | stable | display min..max C | Q2 J (median) "
        "| Q2 kept vs 0 ms | first sensation s | trips | drift | not stable |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for sc in dict.fromkeys(r["scheme"] for r in rows):
        rs = [r for r in rows if r["scheme"] == sc and "error" not in r]
        n_all = sum(r["scheme"] == sc for r in rows)
        if not rs:
            out.append(f"| {sc} | 0/{n_all} | - | - | - | - | - | - | - | - | no contact |")
            continue
        n = len(rs)
        kept = [
            r["q2_j"] / zero[(sc, r["material"])]
            for r in rs
            if abs(zero.get((sc, r["material"]), 0.0)) >= Q2_MIN_J and math.isfinite(r["q2_j"])
        ]
        ons = [r["onset_s"] for r in rs if math.isfinite(r["onset_s"])]
        bad = [r["material"] for r in rs if not r["stable"]]
        out.append(
            f"| {sc} | {n}/{n_all} | {sum(r['in_limits'] for r in rs)}/{n} "
            f"| {sum(r['stable'] for r in rs)}/{n} "
            f"| {min(r['display_min_c'] for r in rs):.1f}.."
            f"{max(r['display_max_c'] for r in rs):.1f} "
            f"| {_f(statistics.median(r['q2_j'] for r in rs), 3)} "
            f"| {_f(statistics.median(kept)) if kept else '-'} "
            f"| {_f(statistics.median(ons)) if ons else '-'} "
            f"| {sum(bool(r.get('tripped')) for r in rs)} "
            f"| {sum(r['divergence'].startswith('drift') for r in rs)} "
            f"| {', '.join(bad[:4]) + (' ...' if len(bad) > 4 else '')} |"
        )
    return "\n".join(out)


def pull_line(pull: dict[str, Any]) -> str:
    ml, sl = pull["master"], pull["slave"]
    return (
        f"pulled mid-contact ({CHOSEN}, aluminum; watchdog {pull['watchdog_s']:g} s): "
        f"master detect {ml['detected_after_s']:.3f} s / drive off "
        f"{ml['drive_off_after_s']:.3f} s, slave detect {sl['detected_after_s']:.3f} s / "
        f"drive off {sl['drive_off_after_s']:.3f} s"
    )


def report(result: dict[str, Any]) -> None:
    """Print every delay's table and pull line from a --json-out file's contents."""
    trials = result["trials"]
    zero = {
        (r["scheme"], r["material"]): r["q2_j"]
        for r in trials
        if r["delay_ms"] == 0.0 and "error" not in r
    }
    pulls = {p["delay_ms"]: p for p in result["pulls"]}
    for d in dict.fromkeys(r["delay_ms"] for r in trials):
        print(table(d, [r for r in trials if r["delay_ms"] == d], zero))
        if d in pulls:
            print(pull_line(pulls[d]))
        print()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = p.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="the default")
    g.add_argument("--full", action="store_true", help="every material for every scheme")
    p.add_argument("--delays", default="0,50,200,500")
    p.add_argument("--schemes", default="", help=f"comma-separated (default: {REMOTE_COUPLINGS})")
    p.add_argument("--materials", default="", help="comma-separated (default: by --quick/--full)")
    p.add_argument("--hold", type=float, default=3.0)
    p.add_argument("--settle", type=float, default=2.0)
    p.add_argument("--settle-max", type=float, default=8.0, help="then wait up to this for neutral")
    p.add_argument("--rate", type=float, default=200.0)
    p.add_argument("--watchdog", type=float, default=1.0)
    p.add_argument("--jitter", type=float, default=0.1, help="fraction of the delay")
    p.add_argument("--loss", type=float, default=0.01)
    p.add_argument(
        "--guard", choices=("on", "off"), help="the stations' passivity guard (default: theirs)"
    )
    p.add_argument("--json-out", type=Path)
    p.add_argument("--from-json", type=Path, help="print the tables of an earlier --json-out")
    args = p.parse_args()
    if args.from_json:
        report(json.loads(args.from_json.read_text()))
        return 0
    work = plan(args)
    delays = [float(x) for x in args.delays.split(",")]
    result: dict[str, Any] = {
        "argv": sys.argv[1:], "load_before": os.getloadavg(), "trials": [], "pulls": [],
    }  # fmt: skip
    print(f"load before: {result['load_before']}", flush=True)
    signal.signal(signal.SIGTERM, signal.default_int_handler)  # a kill runs the finally too
    sweep = Sweep(args)
    t_start = time.monotonic()
    zero: dict[tuple[str, str], float] = {}
    try:
        sweep.start()
        for d in delays:
            sweep.link_up(d)
            sweep.pair[0].request("POST", "/api/sim/release")  # after a pull: let go first
            rows: list[dict[str, Any]] = []
            for scheme, mats in work:
                sweep.reset_both()
                sweep.set_coupling(scheme)
                for mat in mats:
                    r = {"delay_ms": d, "scheme": scheme, **sweep.trial(mat)}
                    rows.append(r)
                    result["trials"].append(r)
                    if d == 0.0 and "error" not in r:
                        zero[(scheme, mat)] = r["q2_j"]
            pull = {"delay_ms": d, **sweep.pull()}
            result["pulls"].append(pull)
            print(table(d, rows, zero), flush=True)
            print(
                f"{pull_line(pull)}  [{time.monotonic() - t_start:.0f} s, "
                f"load {os.getloadavg()[0]:.1f}]\n",
                flush=True,
            )
    finally:
        sweep.stop()
        result["load_after"] = os.getloadavg()
        result["restarts"] = sweep.restarts
        result["wall_s"] = time.monotonic() - t_start
        print(f"load after: {result['load_after']}; wall {result['wall_s']:.0f} s")
        if args.json_out:
            args.json_out.write_text(json.dumps(result, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
