"""A gains proposal checked in the real loop: `teletherm simulate`'s runner on the station's model.

The sweep (sweep.py) judges its grid on a vectorised copy of the four-channel law without the
supervisor; the live loop is `server.control.offline.run_scenario` (SimBoard, the controller of
server/control/schemes.py, the safety supervisor, the loop's own tick). A pair the copy finds
stable can still drift slowly in the real loop (flux-flux on the metals, by a few tenths of a
C/s at the end of an 8 s contact: bench/autotune_check.py, Dec 2026), so `autotune --method
sweep` runs its choice there, on every object of the sweep, before proposing it.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from drivers.sim.assembly import PlantConfig
from server.control.offline import Scenario, run_scenario
from server.control.pid import PIDGains
from server.control.schemes import make_controller
from server.tuning.sweep import CONTACT_S, END_S, OBJECT_C, RATE_HZ, RELEASE_S


@dataclass(frozen=True)
class Verdict:
    material: str
    ok: bool
    why: str  # "" when ok: the divergence, or the safety events


def run_one(
    coupling: str, material: str, gains: Mapping[str, PIDGains], rig: PlantConfig
) -> Verdict:
    """One contact (the sweep's scenario: object 22 C, contact 1-9 s, 11 s at 1 kHz) in the real
    loop with `gains` over the shipped ones: stable, and not a single safety event."""
    sc = Scenario(
        coupling=coupling,
        material=material,
        object_temp_c=OBJECT_C,
        contact_at_s=CONTACT_S,
        release_at_s=RELEASE_S,
        duration_s=END_S,
        rate_hz=RATE_HZ,
    )
    ctl = make_controller(
        coupling, rate_hz=RATE_HZ, gains={k: g.as_dict() for k, g in gains.items()}
    )
    s = run_scenario(sc, controller=ctl, plant_config=rig).summary()
    why = s.get("divergence") or ""
    if s["safety_events"]:
        why = f"{why}; {s['safety_events']} safety events".lstrip("; ")
    return Verdict(material, bool(s["stable"]) and not s["safety_events"], why)


def run_args(args: tuple[str, str, Mapping[str, PIDGains], PlantConfig]) -> Verdict:
    """`run_one` for a process pool's `map`."""
    return run_one(*args)
