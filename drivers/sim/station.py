"""Station profiles: a rig's identified plant parameters, loaded as the simulator's `PlantConfig`.

A station profile is a JSON file (written by `teletherm identify-plant`, server/tuning/profile.py;
format documented in docs/bringup.md part 2) whose `"plant"` object holds the identified values
of the fields below, SI units. `config_from_station` lays them over `PlantConfig()`'s defaults, so
`teletherm simulate --station PROFILE` simulates that rig instead of the seed's nominal one; the
loads (finger, objects) stay the simulator's models. Per-side estimates live in `"sides"` for
the reader; the simulator has one module and one stack for both sides, so the writer puts their
mean here.

    "plant": {
      "seebeck_v_per_k": 0.0125, "resistance_ohm": 1.0, "conductance_w_per_k": 0.0585,
      "face_plate_capacity_j_per_k": 0.6, "sink_plate_capacity_j_per_k": 0.6,
      "plate_to_sink_w_per_k": 10.0, "sink_capacity_j_per_k": 30.0,
      "sink_to_ambient_w_per_k": 0.5, "sensor_capacity_j_per_k": 0.078,
      "sensor_conductance_w_per_k": 0.281, "flux_gain": 1.0,
      "convection_w_per_k": 0.00225
    }

Missing keys keep the defaults; an unknown key or a non-positive value is a `ValueError` naming
it (a typo must not silently simulate the nominal rig). The sensor layer's capacity and
conductance map onto the flux sensor's copper thickness and R'' over the contact area
(assembly.py: C = rho c_copper t A, G = A / R''), the convection onto h over the area.

Imports json, dataclasses and drivers.sim only.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from drivers.sim.assembly import COPPER, PlantConfig
from drivers.sim.peltier import PeltierModule

FORMAT = "teletherm-station/1"

#: The keys of a profile's "plant" object, with their units (all must be > 0).
PLANT_KEYS: dict[str, str] = {
    "seebeck_v_per_k": "V/K",
    "resistance_ohm": "ohm",
    "conductance_w_per_k": "W/K",
    "face_plate_capacity_j_per_k": "J/K",
    "sink_plate_capacity_j_per_k": "J/K",
    "plate_to_sink_w_per_k": "W/K",
    "sink_capacity_j_per_k": "J/K",
    "sink_to_ambient_w_per_k": "W/K",
    "sensor_capacity_j_per_k": "J/K",
    "sensor_conductance_w_per_k": "W/K",
    "flux_gain": "1",
    "convection_w_per_k": "W/K",
}


def plant_values(cfg: PlantConfig) -> dict[str, float]:
    """The `PLANT_KEYS` values of a config (the inverse of `config_from_plant_values`)."""
    fs = cfg.flux_sensor
    area = cfg.area_m2
    return {
        "seebeck_v_per_k": cfg.module.seebeck_v_per_k,
        "resistance_ohm": cfg.module.resistance_ohm,
        "conductance_w_per_k": cfg.module.conductance_w_per_k,
        "face_plate_capacity_j_per_k": cfg.face_plate_capacity_j_per_k,
        "sink_plate_capacity_j_per_k": cfg.sink_plate_capacity_j_per_k,
        "plate_to_sink_w_per_k": cfg.plate_to_sink_w_per_k,
        "sink_capacity_j_per_k": cfg.sink_capacity_j_per_k,
        "sink_to_ambient_w_per_k": cfg.sink_to_ambient_w_per_k,
        "sensor_capacity_j_per_k": COPPER.volumetric_heat_capacity * fs.copper_thickness_m * area,
        "sensor_conductance_w_per_k": area / fs.resistance_m2k_per_w,
        "flux_gain": 1.0 + fs.gain_error,
        "convection_w_per_k": cfg.convection_w_per_m2k * area,
    }


def config_from_plant_values(
    values: dict[str, Any], base: PlantConfig | None = None
) -> PlantConfig:
    """`base` (default `PlantConfig()`) with the given `PLANT_KEYS` values laid over it."""
    cfg = base or PlantConfig()
    v = plant_values(cfg)
    for key, value in values.items():
        if key not in PLANT_KEYS:
            raise ValueError(
                f"station plant key {key!r} is unknown; known: {', '.join(PLANT_KEYS)}"
            )
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"station plant {key}: expected a number, got {value!r}")
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"station plant {key}: must be a finite number > 0, got {value!r}")
        v[key] = float(value)
    area = cfg.area_m2
    module = PeltierModule(
        v["seebeck_v_per_k"],
        v["resistance_ohm"],
        v["conductance_w_per_k"],
        name=f"identified ({cfg.module.name})" if values else cfg.module.name,
    )
    flux = replace(
        cfg.flux_sensor,
        copper_thickness_m=v["sensor_capacity_j_per_k"] / (COPPER.volumetric_heat_capacity * area),
        resistance_m2k_per_w=area / v["sensor_conductance_w_per_k"],
        gain_error=v["flux_gain"] - 1.0,
    )
    return replace(
        cfg,
        module=module,
        flux_sensor=flux,
        face_plate_capacity_j_per_k=v["face_plate_capacity_j_per_k"],
        sink_plate_capacity_j_per_k=v["sink_plate_capacity_j_per_k"],
        plate_to_sink_w_per_k=v["plate_to_sink_w_per_k"],
        sink_capacity_j_per_k=v["sink_capacity_j_per_k"],
        sink_to_ambient_w_per_k=v["sink_to_ambient_w_per_k"],
        convection_w_per_m2k=v["convection_w_per_k"] / area,
    )


def config_from_station(profile: dict[str, Any], base: PlantConfig | None = None) -> PlantConfig:
    """The simulator's config for a parsed station profile (module docstring)."""
    if not isinstance(profile, dict) or profile.get("format") != FORMAT:
        got = profile.get("format") if isinstance(profile, dict) else type(profile).__name__
        raise ValueError(f"not a station profile: format {got!r}, expected {FORMAT!r}")
    plant = profile.get("plant")
    if not isinstance(plant, dict):
        raise ValueError("station profile has no 'plant' object")
    return config_from_plant_values(plant, base)


def load_station(path: str | Path, base: PlantConfig | None = None) -> PlantConfig:
    """Read a station profile file; ValueError (naming the file) when it is not one."""
    p = Path(path)
    try:
        profile = json.loads(p.read_text())
    except OSError as exc:
        raise ValueError(f"{p}: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"{p}: not JSON ({exc.msg} at line {exc.lineno})") from None
    try:
        return config_from_station(profile, base)
    except ValueError as exc:
        raise ValueError(f"{p}: {exc}") from None
