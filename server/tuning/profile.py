"""The station profile `identify-plant` writes and `simulate --station` reads.

Format `teletherm-station/1` (drivers/sim/station.py reads it; docs/bringup.md part 2):

    {
      "format": "teletherm-station/1",
      "created": "2026-12-22T09:00:00Z",
      "source": "sim" | "serial /dev/ttyACM0 [/dev/ttyACM1]",
      "excitation": {amplitude_a, duration_s, rate_hz, band_c, seed, probe: {...}},
      "plant": {PLANT_KEYS: the mean of the two sides' estimates},
      "sides": {"master": SideFit.as_dict(), "slave": SideFit.as_dict()},
      "usable": true, "reasons": []
    }

`usable` is False (with the sides' reasons) when either side's fit is not; `autotune` refuses
such a profile. Pure apart from `write_profile`.
"""

from __future__ import annotations

import datetime as dt
import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

from drivers.sim.station import FORMAT, PLANT_KEYS
from server.tuning.excitation import ExcitationPlan
from server.tuning.fit import SideFit


def build_profile(
    fits: dict[str, SideFit], plan: ExcitationPlan, source: str, probe: dict[str, Any]
) -> dict[str, Any]:
    plant = {key: sum(f.values[key] for f in fits.values()) / len(fits) for key in PLANT_KEYS}
    reasons = [f"{side}: {r}" for side, f in fits.items() for r in f.reasons]
    return {
        "format": FORMAT,
        "created": dt.datetime.now(dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "source": source,
        "excitation": {**asdict(plan), "probe": probe},
        "plant": plant,
        "sides": {side: f.as_dict() for side, f in fits.items()},
        "usable": not reasons,
        "reasons": reasons,
    }


def write_profile(profile: dict[str, Any], path: str | Path) -> None:
    Path(path).write_text(json.dumps(profile, indent=2, allow_nan=False) + "\n")
