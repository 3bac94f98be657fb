"""Two stations through the relay: clock-offset error, RTT, delay, jitter, loss, link-loss times.

For each one-way delay: a slave station, `teletherm relay` (delay, +-`jitter` of it, `loss`),
a master station, all on loopback. For `--seconds` the link's figures are read from both
stations' `/api/health` every 0.5 s. The true clock offset is known on one host (both loops'
t0 are on the same CLOCK_MONOTONIC): `offset err` is |estimated - true|, next to the estimate's
own bound (half the best exchange's RTT); `rtt-2d` is the best RTT minus the relay's two
delays (what the stations and their event loops add). Then the slave touches aluminium under
temperature-temperature coupling, the relay is stopped (SIGSTOP: the link pulled, silent), and
each station's own report is printed: last message -> detection, last message -> the loop's
first safe tick (`drive_off_after_s`, the supervisor's own event time), against the watchdog.

    .venv/bin/python bench/remote_link.py [--delays 0,50,200,500] [--seconds 10] [--rate 200]
        [--watchdog 0.3] [--jitter 0.1] [--loss 0.01]

Print `uptime` with the figures: on a loaded machine the stations' event loops add delay.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench._harness import Stations, wait


def run(delay_ms: float, args: argparse.Namespace) -> dict[str, Any]:
    stations = Stations(rate_hz=args.rate, watchdog_s=args.watchdog)
    try:
        stations.start()
        relay = stations.link(delay_ms, delay_ms * args.jitter, args.loss, exchanges=20)
        master, slave = stations.pair
        err: list[float] = []
        bound: list[float] = []
        extra: list[float] = []
        delay: list[float] = []
        jitter: list[float] = []
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            try:
                m, s = master.health()["link"], slave.health()["link"]
            except OSError:
                continue
            truth = m["t0_monotonic_s"] - s["t0_monotonic_s"]
            for link, t in ((m, truth), (s, -truth)):
                c = link["clock"]
                if c["offset_s"] is None:
                    continue
                err.append(abs(c["offset_s"] - t))
                bound.append(c["error_bound_s"])
                extra.append(c["rtt_min_s"] - 2 * delay_ms / 1000.0)
                if link["delay"]["p50"] is not None:
                    delay.append(link["delay"]["p50"])
                jitter.append(link["jitter_s"] or 0.0)
            time.sleep(0.5)
        loss = wait(lambda: [x.health()["link"]["loss_fraction"] for x in (master, slave)])

        wait(
            lambda: (
                master.request(
                    "PUT", "/api/control/coupling", {"coupling": "temperature-temperature"}
                )[0]
                == 200
            )
        )
        wait(
            lambda: (
                master.request(
                    "POST", "/api/sim/touch", {"material": "aluminum", "object_temp_c": 25.0}
                )[0]
                == 200
            )
        )
        wait(lambda: (master.health()["link"]["peer_signal"] or {}).get("contact"))
        stations.reset_both()
        n0 = wait(lambda: [x.health()["link"]["losses"] for x in (master, slave)])
        relay.pull()
        try:
            wait(
                lambda: all(
                    x.health()["link"]["losses"] > n
                    and (x.health()["link"]["last_loss"] or {}).get("drive_off_after_s")
                    for x, n in zip((master, slave), n0, strict=True)
                )
            )
            losses = wait(lambda: [x.health()["link"]["last_loss"] for x in (master, slave)])
        finally:
            relay.restore()
        return {
            "delay_ms": delay_ms,
            "offset_err_ms": (statistics.median(err) * 1e3, max(err) * 1e3),
            "bound_ms": statistics.median(bound) * 1e3,
            "rtt_extra_ms": (min(extra) * 1e3, statistics.median(extra) * 1e3),
            "delay_p50_ms": statistics.median(delay) * 1e3 if delay else float("nan"),
            "jitter_ms": statistics.median(jitter) * 1e3,
            "loss": loss,
            "losses": losses,
        }
    finally:
        stations.stop()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--delays", default="0,50,200,500")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--rate", type=float, default=200.0)
    p.add_argument("--watchdog", type=float, default=0.3)
    p.add_argument("--jitter", type=float, default=0.1, help="fraction of the delay")
    p.add_argument("--loss", type=float, default=0.01)
    args = p.parse_args()
    print(f"load before: {os.getloadavg()}")
    print(
        "delay  offset err med/max  bound   rtt-2d min/med  delay p50  jitter  loss m/s   "
        "| master: detect / drive off   slave: detect / drive off  (watchdog "
        f"{args.watchdog:g} s)"
    )
    for d in (float(x) for x in args.delays.split(",")):
        r = run(d, args)
        m, s = r["losses"]
        print(
            f"{d:5.0f}  {r['offset_err_ms'][0]:6.2f} /{r['offset_err_ms'][1]:6.2f} ms "
            f"{r['bound_ms']:6.2f}  {r['rtt_extra_ms'][0]:6.2f} /{r['rtt_extra_ms'][1]:6.2f} ms "
            f"{r['delay_p50_ms']:7.1f} ms {r['jitter_ms']:5.1f} ms "
            f"{r['loss'][0]:.3f}/{r['loss'][1]:.3f} | "
            f"{m['detected_after_s']:.3f} / {m['drive_off_after_s']:.3f} s   "
            f"{s['detected_after_s']:.3f} / {s['drive_off_after_s']:.3f} s",
            flush=True,
        )
    print(f"load after: {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
