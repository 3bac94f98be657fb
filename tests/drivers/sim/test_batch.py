"""The batched path reproduces the single plant scenario by scenario."""

from __future__ import annotations

import numpy as np

from drivers.sim.batch import BatchPlant
from drivers.sim.materials import MATERIALS
from drivers.sim.plant import Plant, PlantConfig


def test_batch_matches_individual_plants() -> None:
    configs = [
        PlantConfig(material=MATERIALS[name], object_temp_c=temp, robot_temp_c=30.0)
        for name, temp in (("aluminum", 15.0), ("nylon", 40.0), ("cork", 22.0), ("nylon", 10.0))
    ]
    batch = BatchPlant(configs)
    assert batch.groups == 3  # the two nylon scenarios share their matrices
    singles = [Plant(cfg, seed=None) for cfg in configs]
    currents_m = np.array([0.5, -0.3, 0.0, 0.2])
    currents_s = np.array([0.0, 1.0, -2.0, 0.7])
    for k in range(300):
        if k == 50:
            batch.touch([True, True, False, False])
            for p, cfg in zip(singles[:2], configs[:2], strict=True):
                p.touch(cfg.material, cfg.object_temp_c)
        if k == 120:
            batch.touch([False, False, False, True], 45.0)
            singles[3].touch(configs[3].material, 45.0)
        if k == 200:
            batch.release([True, False, False, False])
            singles[0].release()
        batch.step(currents_m, currents_s)
        for p, im, i_s in zip(singles, currents_m, currents_s, strict=True):
            p.step(1e-3, float(im), float(i_s))
    expected = np.array([p.truth_vector() for p in singles])
    assert np.max(np.abs(batch.truth() - expected)) < 1e-9
    assert list(batch.contact) == [False, True, False, True]
