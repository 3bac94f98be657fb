"""The whole chain on the simulator: plant -> SimBoard -> coupling controller -> OnlineIdentifier.

Unlike the analytic tests, these contacts come from the finite-volume plant with its sensor layer,
thermocouple noise (0.02 C) and contact switch: the references are the catalogue's effusivities
(drivers/sim/materials.py, their sources there), not anything the estimator computes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers.base import Side
from drivers.sim.board import SimBoard
from drivers.sim.materials import MATERIALS
from drivers.sim.plant import Plant, PlantConfig
from server.control.schemes import make_controller
from server.identification.classifier import CALIBRATED_REL_SD, Classifier, catalogue_library
from server.identification.estimator import SensorModel
from server.identification.online import ObjectTemperature, OnlineIdentifier

#: A station calibrated as bench/identification_eval.py's is (flux gain 1, R prior 9e-4 +- 6e-4).
STATION = SensorModel(r_series_m2k_w=9e-4, r_series_sd_m2k_w=6e-4)


def touch(
    material: str,
    object_c: float,
    ident: OnlineIdentifier,
    scheme: str = "flux-temperature",
    rate_hz: float = 250.0,
    finger_c: float = 32.0,
    rc_m2k_w: float = 8e-4,
    seed: int = 0,
) -> dict | None:  # type: ignore[type-arg]
    """One touch 1 s into the run; the identification event, or None."""
    mat = MATERIALS[material]
    cfg = PlantConfig(
        material=mat,
        object_temp_c=object_c,
        robot_temp_c=finger_c,
        display_temp_c=finger_c,
        object_contact_resistance_m2k_per_w=rc_m2k_w,
    )
    board = SimBoard(Plant(cfg, seed=seed), step_s=1e-3, watchdog_s=None)
    board.connect()
    ctl = make_controller(scheme, rate_hz=rate_hz, neutral_c=finger_c)
    dt = 1.0 / rate_hz
    n_pre = round(rate_hz)
    try:
        for k in range(n_pre + round(1.2 * rate_hz)):
            now = k * dt
            if k == n_pre:
                board.advance_to(now - 0.37 * dt)  # the touch falls inside a sample period
                board.touch(mat, object_c)
            readings = board.read(now)
            slave = readings[Side.SLAVE]
            board.command(
                dict(
                    zip(
                        (Side.MASTER, Side.SLAVE),
                        ctl.update(readings[Side.MASTER], slave),
                        strict=True,
                    )
                )
            )
            event = ident.feed(now, slave.face_temp_c, slave.flux_w, slave.contact)
            if event is not None:
                return event
    finally:
        board.close()
    return None


@pytest.mark.parametrize(
    "material, object_c",
    [
        ("copper", 20.0),
        ("glass", 15.0),
        ("nylon", 40.0),
        ("cork", 18.0),
        ("polystyrene_foam", 12.0),
    ],
)
def test_far_apart_materials_are_named_within_a_second(material: str, object_c: float) -> None:
    ident = OnlineIdentifier(STATION, Classifier(catalogue_library(rel_sd=CALIBRATED_REL_SD)))
    ident.set_object_temperature(ObjectTemperature(object_c + 0.1, 0.3))
    event = touch(material, object_c, ident)
    assert event is not None
    true_group = MATERIALS[material].group
    assert event["group"] == true_group
    assert event["after_s"] <= 0.96
    e = event["effusivity"]
    if true_group == "metal":
        assert e > 5000.0  # behind the interface a metal's e is "large", not which metal
    else:
        assert e == pytest.approx(MATERIALS[material].effusivity, rel=0.2)
        assert event["best"] == material
    assert event["object_temp_declared_c"] == pytest.approx(object_c + 0.1)
    assert abs(event["object_temp_c"] - object_c) < 1.0
    # The finger sat at ~32 C before the touch: the contrast that drove the transient.
    assert event["contrast_k"] == pytest.approx(abs(32.0 - object_c), abs=1.0)


@pytest.mark.slow  # many simulated contacts
def test_declaring_the_temperature_sharpens_an_open_loop_oak() -> None:
    """Open loop at 100 Hz is where T0 and e trade most (docs/identification.md): declared, the
    uncertainty shrinks several-fold and the estimate lands near oak's 470."""
    undeclared, declared = [], []
    for seed in range(3):
        a = touch("oak", 18.0, OnlineIdentifier(STATION), "none", 100.0, 34.0, seed=seed)
        ident = OnlineIdentifier(STATION)
        ident.set_object_temperature(ObjectTemperature(18.0, 0.2))
        b = touch("oak", 18.0, ident, "none", 100.0, 34.0, seed=seed)
        assert a is not None and b is not None
        undeclared.append(a["uncertainty"])
        declared.append(b)
    assert np.median([d["uncertainty"] for d in declared]) < np.median(undeclared) / 2
    errors = [abs(math.log(d["effusivity"] / MATERIALS["oak"].effusivity)) for d in declared]
    assert np.median(errors) < 0.05
    assert all(d["group"] in ("wood", "polymer") for d in declared)
