"""The classifier's Bayes rule on hand-made posteriors (catalogue effusivities, REFERENCES 1)."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from drivers.sim.materials import MATERIALS
from server.identification.classifier import (
    CALIBRATED_REL_SD,
    LOOKALIKE_ODDS,
    UNKNOWN,
    Candidate,
    Classifier,
    catalogue_library,
    library_from_json,
)
from server.identification.estimator import EffusivityEstimate


def posterior(e: float, rel_sd: float, chi2: float = 1.0) -> EffusivityEstimate:
    return EffusivityEstimate(1 / e, rel_sd / e, 23.0, 0.1, 1e-3, 0.01, chi2, 90, 1.0)


def test_catalogue_library_has_every_object_and_no_skin() -> None:
    names = {c.name for c in catalogue_library()}
    assert "skin" not in names
    assert names == {m.name for m in MATERIALS.values() if m.group != "tissue"}


def test_a_sharp_posterior_at_nylon_names_nylon() -> None:
    r = Classifier().classify(posterior(MATERIALS["nylon"].effusivity, 0.03))
    assert r.best.name == "nylon"
    assert r.best.probability > 0.8
    assert r.best_group == "polymer"
    assert sum(c.probability for c in r.candidates) == pytest.approx(1.0)
    assert [c.probability for c in r.candidates] == sorted(
        (c.probability for c in r.candidates), reverse=True
    )


def test_copper_and_aluminum_split_when_the_estimate_cannot_tell() -> None:
    # A 25 % posterior spread around 30,000 (between Al 24,000 and Cu 37,100): both plausible.
    r = Classifier().classify(posterior(30000.0, 0.25))
    assert r.best_group == "metal"
    assert r.groups["metal"] > 0.9
    assert r.probability("copper") > 0.2 and r.probability("aluminum") > 0.2


def test_marble_and_granite_are_not_told_apart() -> None:
    # 5 % apart in effusivity, inside the catalogue spread: neither may claim certainty.
    r = Classifier().classify(posterior(2450.0, 0.03))
    assert r.best_group == "stone_glass"
    assert max(r.probability("marble"), r.probability("granite")) < 0.75


def test_a_confident_estimate_between_materials_is_unknown() -> None:
    # 12,000 lies between stainless (7,500) and aluminum (24,000), > 5 sd from both.
    r = Classifier().classify(posterior(12000.0, 0.05))
    assert r.best.name == UNKNOWN


def test_a_bad_fit_is_unknown() -> None:
    r = Classifier().classify(posterior(MATERIALS["nylon"].effusivity, 0.03, chi2=500.0))
    assert r.best.name == UNKNOWN and r.best.probability == 1.0


def test_an_uninformative_posterior_commits_to_nothing() -> None:
    r = Classifier().classify(posterior(500.0, 5.0))
    assert r.best.name == UNKNOWN
    assert r.lookalikes == ()
    # Broad but informative: e is "about 30,000, give or take 60 %": a metal, not which.
    r = Classifier().classify(posterior(30000.0, 0.6))
    assert r.best_group == "metal" and r.best.probability < 0.6


def test_lookalikes_are_what_the_estimate_cannot_separate() -> None:
    oak, pvc = MATERIALS["oak"].effusivity, MATERIALS["pvc"].effusivity
    # Handbook values (8 % spread): oak and PVC, 4 % apart, are the same thing thermally.
    handbook = Classifier().classify(posterior(oak, 0.01))
    assert "pvc" in handbook.lookalikes
    assert handbook.best.name not in handbook.lookalikes
    # A lab's calibrated objects (2 %) and a 0.5 % estimate: PVC is ~12:1 against, not alike.
    calibrated = Classifier(catalogue_library(rel_sd=CALIBRATED_REL_SD))
    sharp = calibrated.classify(posterior(oak, 0.005))
    assert sharp.best.name == "oak"
    assert "pvc" not in sharp.lookalikes
    assert sharp.probability("oak") > LOOKALIKE_ODDS * sharp.probability("pvc")
    # Glass is 3.4x oak: never a look-alike of it.
    assert "glass" not in handbook.lookalikes
    assert pvc < oak


def test_lab_library_from_json(tmp_path: Path) -> None:
    path = tmp_path / "lib.json"
    path.write_text(
        json.dumps(
            [
                {"name": "mug", "group": "stone_glass", "effusivity": 1500},
                {"name": "desk", "group": "wood", "effusivity": 400, "rel_sd": 0.1},
            ]
        )
    )
    lib = library_from_json(path)
    assert lib == (Candidate("mug", "stone_glass", 1500.0), Candidate("desk", "wood", 400.0, 0.1))
    assert Classifier(lib).classify(posterior(1500.0, 0.03)).best.name == "mug"
    path.write_text('[{"name": "x"}]')
    with pytest.raises(ValueError, match="not a candidate library"):
        library_from_json(path)
    with pytest.raises(ValueError, match="effusivity"):
        Candidate("bad", "foam", -1.0)


def test_a_one_sided_profile_names_the_group_not_the_member() -> None:
    # A metal behind a dominant interface resistance: the likelihood is flat for e above
    # ~8,000 and falls off below (chi^2 +25 at e = 2,500), which no Gaussian in log e describes.
    grid = np.arange(math.log(10.0), math.log(2e5), 0.15)
    dchi2 = np.where(grid > math.log(8000.0), 0.0, 25.0 * ((math.log(8000.0) - grid) / 1.16) ** 2)
    est = replace(posterior(60000.0, 5.0), profile_log_e=grid, profile_dchi2=dchi2)
    r = Classifier().classify(est)
    assert r.best_group == "metal" and r.groups["metal"] > 0.85
    assert r.best.probability < 0.5  # copper, aluminum, stainless: the data cannot say which
    assert set(r.lookalikes) | {r.best.name} == {"copper", "aluminum", "stainless_steel"}
    # The same posterior as a Gaussian is uninformative: "unknown".
    assert Classifier().classify(posterior(60000.0, 5.0)).best.name == UNKNOWN
