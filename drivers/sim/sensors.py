"""The sensors of each side: type-T thermocouple, heat-flux sensor, contact (pressure) switch.

The seed (section II-E) puts a CAPTEC heat-flux sensor with an integrated type-T thermocouple,
15 x 15 mm x 420 um, at each contact interface, and an on/off pressure sensor under the slave
Peltier.

- Thermocouple: the reading is the true junction temperature plus white noise, quantised to the
  converter's resolution. Defaults: noise 0.02 C rms, resolution 0.01 C - a
  cold-junction-compensated 24-bit front end (type-T sensitivity ~40 uV/K near 25 C, NIST ITS-90
  tables; 0.4 uV per 0.01 C).
- Heat-flux sensor: a thermopile whose voltage is proportional to the flux density through it,
  V = S q'' (CAPTEC quotes S ~1-2 uV/(W/m^2) for this size); read through a converter of resolution
  `lsb_v` with input noise `noise_v`, converted back with the nominal sensitivity and reported in W
  over the sensor's area. Physically it is a thin layer with its own thermal mass (a copper foil the
  finger touches: the seed notes operators felt "the contact with the heat-flux sensor material (the
  copper)") and a thermal resistance R'' ~0.4-2.1e-3 m^2 K/W (420 um at an assumed k 0.2-1 W/(m K);
  REFERENCES section 2). The plant models those two as a node and a conductance and asks this class
  only for the measurement.
- Contact switch: on when contact is made, after a debounce delay; off at release, after the same.

All functions accept floats or numpy arrays (the batched path uses the same code).
Imports numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

#: Type-T Seebeck coefficient near 25 C, V/K (NIST ITS-90 thermocouple tables, type T).
TYPE_T_SEEBECK_V_PER_K = 40.7e-6


def quantize(value: float, step: float) -> float:
    """Round to the nearest multiple of `step` (no rounding when step is 0)."""
    if step <= 0:
        return value
    return round(value / step) * step


def quantize_array(values: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    if step <= 0:
        return values
    return np.round(values / step) * step


@dataclass(frozen=True, slots=True)
class ThermocoupleT:
    """Type-T thermocouple with its converter: noise [C rms], resolution [C], offset [C]."""

    noise_c: float = 0.02
    resolution_c: float = 0.01
    offset_c: float = 0.0

    def measure(self, true_temp_c: float, noise_unit: float) -> float:
        """Reading for a true temperature, `noise_unit` a standard-normal draw."""
        return quantize(true_temp_c + self.offset_c + self.noise_c * noise_unit, self.resolution_c)

    def measure_array(
        self, true_temp_c: NDArray[np.float64], noise_unit: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        return quantize_array(
            true_temp_c + self.offset_c + self.noise_c * noise_unit, self.resolution_c
        )


@dataclass(frozen=True, slots=True)
class HeatFluxSensor:
    """Thermopile heat-flux sensor (CAPTEC-like) and its converter.

    sensitivity_v_per_w_m2: S, V per W/m^2; area_m2: sensing area; noise_v: input noise rms, V;
    lsb_v: converter resolution, V; gain_error: relative calibration error (0 = exact);
    copper_thickness_m and resistance_m2k_per_w: the layer's thermal mass and resistance (plant.py).
    """

    sensitivity_v_per_w_m2: float = 1.5e-6
    area_m2: float = 15e-3 * 15e-3
    noise_v: float = 2e-6
    lsb_v: float = 0.2e-6
    gain_error: float = 0.0
    copper_thickness_m: float = 100e-6
    resistance_m2k_per_w: float = 0.8e-3

    @property
    def noise_w(self) -> float:
        """Flux noise, W rms: input noise over sensitivity, times area."""
        return self.noise_v / self.sensitivity_v_per_w_m2 * self.area_m2

    @property
    def resolution_w(self) -> float:
        return self.lsb_v / self.sensitivity_v_per_w_m2 * self.area_m2

    def measure(self, true_flux_w: float, noise_unit: float) -> float:
        """Reading [W] for a true flux through the thermopile, `noise_unit` a standard-normal
        draw."""
        return quantize(
            true_flux_w * (1.0 + self.gain_error) + self.noise_w * noise_unit, self.resolution_w
        )

    def measure_array(
        self, true_flux_w: NDArray[np.float64], noise_unit: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        return quantize_array(
            true_flux_w * (1.0 + self.gain_error) + self.noise_w * noise_unit, self.resolution_w
        )


@dataclass(frozen=True, slots=True)
class ContactSwitch:
    """On/off pressure switch: follows the true contact after `debounce_s` (both edges)."""

    debounce_s: float = 2e-3

    def state(self, contact: bool, since_change_s: float) -> bool:
        """Switch output, given the true contact and the time since it last changed."""
        if since_change_s >= self.debounce_s:
            return contact
        return not contact


class NormalStream:
    """Standard-normal draws served one at a time from pre-drawn blocks (cheap per call).

    `numpy.random.Generator.normal()` costs ~1 us per scalar call; a block of 8192 converted to a
    list costs ~20 ns per draw. Reproducible for a given seed.
    """

    __slots__ = ("_block", "_buf", "_i", "_rng")

    def __init__(self, seed: int | None, block: int = 8192) -> None:
        self._rng = np.random.default_rng(seed)
        self._block = block
        self._buf: list[float] = []
        self._i = 0

    def next(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(self._block).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v

    def take(self, k: int) -> list[float]:
        """The next k draws (k at most the block size)."""
        i = self._i
        if i + k > len(self._buf):
            self._buf = self._rng.standard_normal(self._block).tolist()
            i = 0
        self._i = i + k
        return self._buf[i : i + k]

    def array(self, n: int) -> NDArray[np.float64]:
        return self._rng.standard_normal(n)
