"""`GET /api/sim/materials` on the real app (in-process: the HTTP contract is the point): the
catalogue as drivers/sim/materials.py has it, to the experimenter only.

The expected effusivities are recomputed here from the handbook triples (e = sqrt(k rho c),
Carslaw & Jaeger 1959) and checked against hand values for two materials, so a wrong property
in the API's mapping (say conductivity and density swapped) cannot pass.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest

from drivers.sim.materials import MATERIALS
from tests.support.inprocess import InProcessServer

FIELDS = {
    "name",
    "group",
    "conductivity",
    "density",
    "specific_heat",
    "effusivity",
    "diffusivity",
    "source",
}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[InProcessServer]:
    data: Path = tmp_path_factory.mktemp("materials")
    with InProcessServer(data, rate=200, loop_runner="thread") as srv:
        yield srv


def test_lists_the_catalogue(server: InProcessServer) -> None:
    body = server.get("/api/sim/materials")
    assert isinstance(body, list)
    assert [m["name"] for m in body] == list(MATERIALS)
    for item in body:
        assert set(item) == FIELDS, item
        m = MATERIALS[item["name"]]
        assert item["group"] == m.group
        assert item["source"] == m.source
        assert item["conductivity"] == m.conductivity
        assert item["density"] == m.density
        assert item["specific_heat"] == m.specific_heat
        k, rho, c = item["conductivity"], item["density"], item["specific_heat"]
        assert item["effusivity"] == pytest.approx(math.sqrt(k * rho * c), rel=1e-12)
        assert item["diffusivity"] == pytest.approx(k / (rho * c), rel=1e-12)
    by_name = {m["name"]: m for m in body}
    # Hand-computed from Incropera Table A.1 (300 K): Cu sqrt(401*8933*385) = 37 137,
    # Al sqrt(237*2702*903) = 24 047 W s^0.5 m^-2 K^-1; Cu diffusivity 1.166e-4 m^2/s.
    assert by_name["copper"]["effusivity"] == pytest.approx(37_137, rel=1e-3)
    assert by_name["aluminum"]["effusivity"] == pytest.approx(24_047, rel=1e-3)
    assert by_name["copper"]["diffusivity"] == pytest.approx(1.166e-4, rel=2e-3)
    assert by_name["copper"]["group"] == "metal"


def test_refuses_without_token(server: InProcessServer) -> None:
    status, body = server.request("GET", "/api/sim/materials", auth=False)
    assert status == 401, (status, body)
    assert "copper" not in str(body)


def test_refuses_a_wrong_token(server: InProcessServer) -> None:
    r = server.response(
        "GET", "/api/sim/materials", auth=False, headers={"Authorization": "Bearer not-the-token"}
    )
    assert r.status_code == 401, r.text
    assert "copper" not in r.text
