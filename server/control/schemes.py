"""The seed's four coupling schemes as presets of the four-channel architecture; `make_controller`.

Section III of the seed, with Fig. 9's channels (fourchannel.py) and unity channel gains:

=======================  ===========  ==========================  ===========================
coupling                 channels     master law                  slave law
=======================  ===========  ==========================  ===========================
flux-flux                C2 = C3 = 0  tau_m = Cm (phi_s - phi_m)  tau_s = Cs (phi_m - phi_s)
                                      (18)                        (19)
flux-temperature         C1 = C2 = 0  tau_m = Cm (phi_s - phi_m)  tau_s = Cs (T_m - T_s) (21)
                                      (20)
temperature-temperature  C1 = C4 = 0  tau_m = Cm (T_s - T_m) (22) tau_s = Cs (T_m - T_s) (23)
temperature-flux         C3 = C4 = 0  tau_m = Cm (T_o - T_m) (24) tau_s = Cs (phi_m - phi_s)
                                                                  (25)
=======================  ===========  ==========================  ===========================

Eq. 24 writes T_o, "the slave contact temperature" (section III-D); the only contact temperature
the slave senses is its own face thermocouple at the contact, so T_o is read as the slave's
`face_temp_c`, exactly as T_s in eq. 22. The names of the couplings are the CLI's.

`DEFAULT_GAINS` were chosen by `bench/gain_sweep.py` (a reproducible sweep over the whole
material catalogue, see docs/couplings.md); rerun it after any change of the plant model.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import replace
from typing import Any

from drivers.base import ChannelReading, DriveCommand
from server.control.fourchannel import LOOPS, Channels, CouplingGains, FourChannel
from server.control.limits import check_neutral
from server.control.pid import PIDGains
from server.control.rendering import MODEL_NAME as RENDERING_MODEL
from server.control.rendering import NAME as RENDERING
from server.control.rendering import ImpedanceRendering

COUPLINGS: tuple[str, ...] = (
    "flux-flux",
    "flux-temperature",
    "temperature-temperature",
    "temperature-flux",
)
"""The four schemes, named as on the CLI (`teletherm simulate --coupling`); "none": drive off."""

COUPLING_CHOICES: tuple[str, ...] = ("none", *COUPLINGS, RENDERING, RENDERING_MODEL)
"""Every coupling a loop can run, "none" (both drives off) first, then the seed's four and the
two impedance renderings (rendering.py, not seed laws): the one list that settings,
the REST API (`GET /api/control` "couplings"), protocol definitions, `teletherm simulate` and the
console (which reads it from the API) accept."""

CHANNELS: dict[str, Channels] = {
    "flux-flux": Channels(c1=1.0, c2=0.0, c3=0.0, c4=1.0),
    "flux-temperature": Channels(c1=0.0, c2=0.0, c3=1.0, c4=1.0),
    "temperature-temperature": Channels(c1=0.0, c2=1.0, c3=1.0, c4=0.0),
    "temperature-flux": Channels(c1=1.0, c2=1.0, c3=0.0, c4=0.0),
}

# Gains: temperature loops A/K, A/(K s), A s/K; flux loops A/W, A/(W s), A s/W.
# The loops a scheme does not use in contact keep these; master_temp is also the neutral
# regulation before contact, slave_temp the slave's pre-contact loop.
_TEMP = PIDGains(kp=1.0, ki=1.0)
_FLUX = PIDGains(kp=0.1, ki=0.5)

DEFAULT_GAINS: dict[str, CouplingGains] = {
    # bench/gain_sweep.py, Dec 2026 (docs/couplings.md, "Default gains"): each pair stable for all
    # 15 catalogue materials; flux-flux, temperature-* also with both gains doubled.
    "flux-flux": CouplingGains(
        master_temp=_TEMP,
        master_flux=PIDGains(kp=0.025, ki=0.125),
        slave_temp=_TEMP,
        slave_flux=PIDGains(kp=0.0125, ki=0.0625),
    ),
    "flux-temperature": CouplingGains(
        master_temp=_TEMP,
        master_flux=PIDGains(kp=0.025, ki=0.125),
        slave_temp=PIDGains(kp=1.0, ki=1.0),
        slave_flux=_FLUX,
    ),
    "temperature-temperature": CouplingGains(
        master_temp=PIDGains(kp=0.5, ki=0.5),
        master_flux=_FLUX,
        slave_temp=PIDGains(kp=0.125, ki=0.125),
        slave_flux=_FLUX,
    ),
    "temperature-flux": CouplingGains(
        master_temp=PIDGains(kp=1.0, ki=1.0),
        master_flux=_FLUX,
        slave_temp=_TEMP,
        slave_flux=PIDGains(kp=0.1, ki=0.5),
    ),
}
"""Default local-controller gains per scheme (see bench/gain_sweep.py and docs/couplings.md)."""


GainsLike = CouplingGains | Mapping[str, PIDGains | Mapping[str, float]]


def merge_gains(base: CouplingGains, gains: GainsLike | None = None, **loops: Any) -> CouplingGains:
    """`base` with some loops replaced: by a CouplingGains, a mapping loop -> PIDGains or
    loop -> {"kp": .., "ki": .., "kd": .., "tau_d_s": ..} (missing keys keep base's values).
    Unknown loop or gain names raise ValueError naming them."""
    if isinstance(gains, CouplingGains):
        base = gains
        gains = None
    changes: dict[str, Any] = dict(gains or {})
    changes.update(loops)
    new: dict[str, PIDGains] = {}
    for loop, value in changes.items():
        if loop not in LOOPS:
            raise ValueError(f"unknown control loop {loop!r}; known: {', '.join(LOOPS)}")
        if isinstance(value, PIDGains):
            new[loop] = value
        elif isinstance(value, Mapping):
            current = getattr(base, loop).as_dict()
            unknown = set(value) - set(current)
            if unknown:
                raise ValueError(
                    f"{loop}: unknown gain(s) {sorted(unknown)}; known: kp ki kd tau_d_s"
                )
            current.update({k: float(v) for k, v in value.items()})
            new[loop] = PIDGains(**current)
        else:
            raise ValueError(f"{loop}: expected PIDGains or a mapping of gains, got {value!r}")
    return replace(base, **new)


class CouplingController:
    """One of the seed's schemes: a FourChannel with its preset channels and default gains."""

    def __init__(
        self,
        coupling: str,
        *,
        rate_hz: float,
        gains: GainsLike | None = None,
        neutral_c: float = 32.0,
        max_current_a: float = 2.5,
    ) -> None:
        self.name = coupling
        self._core = FourChannel(
            CHANNELS[coupling],
            merge_gains(DEFAULT_GAINS[coupling], gains),
            dt_s=1.0 / rate_hz,
            max_current_a=max_current_a,
            neutral_c=neutral_c,
            name=coupling,
        )

    @property
    def mode(self) -> str:
        return self._core.mode

    @property
    def core(self) -> FourChannel:
        return self._core

    @property
    def gains(self) -> CouplingGains:
        return self._core.gains

    def update(
        self, master: ChannelReading, slave: ChannelReading
    ) -> tuple[DriveCommand, DriveCommand]:
        return self._core.update(master, slave)

    def reset(self) -> None:
        self._core.reset()

    def set_gains(self, gains: GainsLike | None = None, **loops: Any) -> None:
        self._core.set_gains(merge_gains(self._core.gains, gains, **loops))

    def set_neutral(self, temp_c: float) -> None:
        self._core.set_neutral(temp_c)


class NoCoupling:
    """`--coupling none`, the seed's "without any control law" (Fig. 5): both drives off."""

    name = "none"
    mode = "off"
    gains: CouplingGains | None = None  # no loops, no gains

    def __init__(self, neutral_c: float = 32.0) -> None:
        self.neutral_c = check_neutral(neutral_c)

    def update(
        self, master: ChannelReading, slave: ChannelReading
    ) -> tuple[DriveCommand, DriveCommand]:
        return DriveCommand.off(), DriveCommand.off()

    def reset(self) -> None:
        pass

    def set_gains(self, gains: Any = None, **loops: Any) -> None:
        pass

    def set_neutral(self, temp_c: float) -> None:
        self.neutral_c = check_neutral(temp_c)


def make_controller(
    coupling: str,
    *,
    rate_hz: float,
    gains: GainsLike | None = None,
    neutral_c: float = 32.0,
) -> CouplingController | NoCoupling | ImpedanceRendering:
    """The controller for a coupling name (`COUPLINGS`, "impedance" - rendering.py - or
    "none"); ValueError names a bad one."""
    if not (isinstance(rate_hz, int | float) and 0 < rate_hz <= 100_000):
        raise ValueError(f"rate_hz must be a positive number of hertz, got {rate_hz!r}")
    if coupling == "none":
        return NoCoupling(neutral_c)
    if coupling in (RENDERING, RENDERING_MODEL):
        ctl = ImpedanceRendering(rate_hz=rate_hz, neutral_c=neutral_c, name=coupling)
        if gains:
            ctl.set_gains(gains)
        return ctl
    if coupling not in CHANNELS:
        raise ValueError(f"unknown coupling {coupling!r}; known: none, {', '.join(COUPLINGS)}")
    return CouplingController(coupling, rate_hz=rate_hz, gains=gains, neutral_c=neutral_c)
