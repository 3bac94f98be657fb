"""`GET /api/sim/materials`: the simulator's material catalogue (experimenter only).

The console's touch controls offer these names (a virtual touch names one of them) and its
identification panel can show a candidate's tabulated effusivity beside the estimate. The
figures are `drivers.sim.materials.MATERIALS` as they are, each with its handbook `source`
(that module's docstring gives the full references). Units: conductivity W/(m K), density
kg/m^3, specific heat J/(kg K), effusivity W s^0.5 m^-2 K^-1, diffusivity m^2/s.

Experimenter only: the subject must never learn which materials exist to be touched.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from drivers.sim.materials import MATERIALS
from server.api.deps import Experimenter

router = APIRouter(tags=["simulator"])


def catalogue() -> list[dict[str, Any]]:
    """Every material, in the catalogue's order (metals first, by the module's layout)."""
    return [
        {
            "name": m.name,
            "group": m.group,
            "conductivity": m.conductivity,
            "density": m.density,
            "specific_heat": m.specific_heat,
            "effusivity": m.effusivity,
            "diffusivity": m.diffusivity,
            "source": m.source,
        }
        for m in MATERIALS.values()
    ]


@router.get("/api/sim/materials", summary="The simulator's material catalogue")
def materials(_: Experimenter) -> list[dict[str, Any]]:
    return catalogue()
