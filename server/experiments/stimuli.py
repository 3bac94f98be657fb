"""Stimuli: what touches the slave (or what the display does) in one interval of a trial.

Two kinds, both plain data validated by pydantic:

- `PhysicalStimulus`: a real object the experimenter places at the slave; the console tells them
  which (`label`) and they confirm before the trial waits for contact.
- `VirtualStimulus`: the simulated slave touches a material of any effusivity and temperature
  (`drivers.sim.materials`); a staircase can so vary effusivity continuously.

A virtual stimulus given by effusivity alone gets the volumetric heat capacity rho*c of the
catalogue material nearest in log-effusivity, and k = e^2/(rho c), so that sqrt(k rho c) = e
exactly (e = sqrt(k rho c), Carslaw & Jaeger 1959) and its diffusivity is plausible for its class.

Nothing here may reach the subject: labels, materials and temperatures go to the experimenter.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.sim.materials import MATERIALS, Material, get_material

#: Object temperatures a stimulus may ask for, C: the station's absolute limits (REFERENCES §3:
#: 5-48 C; the supervisor enforces the display's own, tighter, continuous limits).
OBJECT_TEMP_MIN_C = 5.0
OBJECT_TEMP_MAX_C = 48.0
#: Effusivities a virtual object may have, W s^0.5 m^-2 K^-1 (foam ~37 .. copper ~37,100).
EFFUSIVITY_MIN = 10.0
EFFUSIVITY_MAX = 100_000.0


class _Frozen(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class PhysicalStimulus(_Frozen):
    """A real object placed at the slave. `material` (catalogue name) is for analysis only."""

    type: Literal["physical"] = "physical"
    label: str = Field(min_length=1, max_length=128)
    material: str | None = None
    temp_c: float | None = Field(default=None, ge=OBJECT_TEMP_MIN_C, le=OBJECT_TEMP_MAX_C)

    @model_validator(mode="after")
    def _known_material(self) -> PhysicalStimulus:
        if self.material is not None and self.material not in MATERIALS:
            raise ValueError(f"unknown material {self.material!r}; known: {sorted(MATERIALS)}")
        return self

    @property
    def name(self) -> str:
        return self.label

    @property
    def effusivity_value(self) -> float | None:
        return get_material(self.material).effusivity if self.material else None

    def instruction(self) -> str:
        temp = f" at {self.temp_c:g} C" if self.temp_c is not None else ""
        return f"place {self.label}{temp} at the slave finger, then confirm"


class VirtualStimulus(_Frozen):
    """A simulated object: a catalogue `material`, or any `effusivity`, at `temp_c`."""

    type: Literal["virtual"] = "virtual"
    label: str | None = Field(default=None, max_length=128)
    material: str | None = None
    effusivity: float | None = Field(default=None, ge=EFFUSIVITY_MIN, le=EFFUSIVITY_MAX)
    temp_c: float = Field(default=23.0, ge=OBJECT_TEMP_MIN_C, le=OBJECT_TEMP_MAX_C)

    @model_validator(mode="after")
    def _material_or_effusivity(self) -> VirtualStimulus:
        if self.material is None and self.effusivity is None:
            raise ValueError("a virtual stimulus needs a material or an effusivity")
        if self.material is not None and self.material not in MATERIALS:
            raise ValueError(f"unknown material {self.material!r}; known: {sorted(MATERIALS)}")
        return self

    @property
    def name(self) -> str:
        if self.label:
            return self.label
        if self.effusivity is not None:
            return f"e={self.effusivity:.6g}"
        return str(self.material)

    @property
    def effusivity_value(self) -> float:
        if self.effusivity is not None:
            return self.effusivity
        return get_material(str(self.material)).effusivity

    def to_material(self) -> Material:
        """The `Material` the simulator's slave touches."""
        if self.effusivity is None:
            return get_material(str(self.material))
        return material_with_effusivity(self.effusivity, like=self.material)

    def instruction(self) -> str:
        return f"virtual object {self.name} at {self.temp_c:g} C (the simulator presents it)"


Stimulus = Annotated[PhysicalStimulus | VirtualStimulus, Field(discriminator="type")]


def material_with_effusivity(effusivity: float, like: str | None = None) -> Material:
    """A material of exactly `effusivity`, with rho*c of `like` or of the nearest catalogue one."""
    if not (math.isfinite(effusivity) and effusivity > 0):
        raise ValueError(f"effusivity must be a positive number, got {effusivity!r}")
    if like is not None:
        template = get_material(like)
    else:
        candidates = [m for name, m in MATERIALS.items() if name != "skin"]
        template = min(candidates, key=lambda m: abs(math.log(m.effusivity / effusivity)))
    rho_c = template.volumetric_heat_capacity
    return Material(
        name=f"virtual e={effusivity:.6g}",
        conductivity=effusivity**2 / rho_c,
        density=template.density,
        specific_heat=template.specific_heat,
        group=template.group,
        source=f"effusivity set by the protocol; rho*c of {template.name} ({template.source})",
    )


def with_parameter(stimulus: VirtualStimulus, parameter: str, value: float) -> VirtualStimulus:
    """A copy of `stimulus` with `parameter` ("effusivity" or "temp_c") set to `value`."""
    if parameter not in ("effusivity", "temp_c"):
        raise ValueError(f"cannot vary {parameter!r}; use 'effusivity' or 'temp_c'")
    data: dict[str, Any] = stimulus.model_dump()
    data[parameter] = float(value)
    data["label"] = None if stimulus.label is None else stimulus.label
    return VirtualStimulus.model_validate(data)


def parameter_value(stimulus: PhysicalStimulus | VirtualStimulus, parameter: str) -> float | None:
    """The value of `parameter` for a stimulus (effusivity from the catalogue when needed)."""
    if parameter == "effusivity":
        return stimulus.effusivity_value
    if parameter == "temp_c":
        return stimulus.temp_c
    raise ValueError(f"unknown parameter {parameter!r}")
