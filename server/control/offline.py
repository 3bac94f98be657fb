"""The offline simulator behind `teletherm simulate`: the real `ControlLoop` on a `SimBoard`.

A `Scenario` says what happens (initial temperatures, the object, when contact is made and broken,
the coupling, the loop rate); `run_scenario` runs it faster than real time and returns a
`SimulationResult` with the sample columns, the transparency metrics and the summary that
`--json` prints.

Each tick is `ControlLoop.tick` itself (server.control.loop), the one the control process runs
under `teletherm serve`: read the `SimBoard` -> `Supervisor.check` (and the loop's overrun rule)
-> `controller.update` (-> `master_override`, a display hold, when set) -> `Supervisor.filter` ->
command. The parts are built as the control process builds them (`build_loop`), so a scheme,
a rendering mode or a supervisor change is judged here on exactly the code the live loop runs.
The only differences are the clock and what is kept: tick k runs at t = k / rate_hz and is never
late (the overrun rule sees lateness 0), and each sample also keeps the plant's ground truth.
`coupling="none"` goes through the same loop (both drives off unless the supervisor acts).

Two stations apart (issue 17): `link_delay_s` not None splits the coupling in a master and a slave
half (remote.py) that see each other through a simulated link (delay.py: one-way delay, uniform
jitter +-`link_jitter_s`, loss `link_loss`, each direction apart); `link_guard` adds the exergy
passivity guard (passivity.py) on both halves. The seed's four schemes and `model-mediated`
(remote.py) can be run so. Both halves still go through the one Supervisor, as each station's own
supervisor would filter its side.

Sample k is taken at t = k / rate_hz, before the tick's command reaches the plant; the CSV
columns are `COLUMNS` (`i_*_a`: the current the tick's command drives, `SimBoard.drive_currents`).

Imports drivers (base, sim), numpy and server.control only (no web, database or serial).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.sim.board import SimBoard
from drivers.sim.materials import MATERIALS, Material
from drivers.sim.plant import OUTPUTS, Plant, PlantConfig
from server.control.delay import DelayedPair, LinkModel
from server.control.errors import InvalidArgument
from server.control.loop import Controller, ControlLoop, SupervisorLike
from server.control.metrics import transparency
from server.control.remote import REMOTE_COUPLINGS
from server.control.rendering import MODEL_NAME as RENDERING_MODEL
from server.control.rendering import ImpedanceRendering
from server.control.schemes import COUPLING_CHOICES, make_controller
from server.control.supervisor import Supervisor

#: The CSV columns, in order: the issue's ten first, then extras (docs/interfaces.md).
COLUMNS: tuple[str, ...] = (
    "t_s",
    "T_finger_c",
    "T_display_c",
    "T_robot_c",
    "T_object_c",
    "phi_master_w",
    "phi_slave_w",
    "i_master_a",
    "i_slave_a",
    "contact",
    "T_display_plate_c",
    "T_robot_plate_c",
    "v_master_v",
    "v_slave_v",
    "phi_master_true_w",
    "phi_slave_true_w",
)

#: What the model covers (flag, low, high, unit). Outside it the physics is not trusted.
RANGES: dict[str, tuple[float, float]] = {
    "object_temp_c": (-40.0, 150.0),
    "finger_temp_c": (20.0, 42.0),
    "display_temp_c": (5.0, 48.0),  # the absolute safety range of the display (limits.py)
    "robot_temp_c": (-40.0, 150.0),
    "ambient_c": (-10.0, 45.0),
    "rate_hz": (1.0, 100_000.0),
}
FLAGS: dict[str, str] = {
    "object_temp_c": "--object-temp",
    "finger_temp_c": "--finger-temp",
    "display_temp_c": "--display-temp",
    "robot_temp_c": "--robot-temp",
    "ambient_c": "--ambient",
    "rate_hz": "--rate",
    "duration_s": "--duration",
    "contact_at_s": "--contact-at",
    "release_at_s": "--release-at",
    "seed": "--seed",
    "material": "--material",
    "coupling": "--coupling",
    "link_delay_s": "--link-delay",
    "link_jitter_s": "--link-jitter",
    "link_loss": "--link-loss",
}
MAX_LINK_DELAY_S = 5.0  # beyond what the issue asks (0.5 s); keeps the in-flight queue small
MAX_STEPS = 4_000_000  # ~1 GB of samples at most


class ScenarioError(InvalidArgument):
    """A scenario value outside what the simulator covers. The message names the flag and value."""


@dataclass(frozen=True, slots=True)
class Scenario:
    """One simulated contact. Temperatures deg C; `contact_at_s=None` means no contact."""

    coupling: str = "none"
    material: str = "aluminum"
    object_temp_c: float = 22.0
    finger_temp_c: float = 34.0
    display_temp_c: float = 32.0
    robot_temp_c: float = 32.0
    ambient_c: float = 25.0
    contact_at_s: float | None = 1.0
    release_at_s: float | None = None
    duration_s: float = 10.0
    rate_hz: float = 1000.0
    seed: int = 0
    #: Two stations (module docstring): one-way delay s (None: one host, as before), jitter s,
    #: loss probability, the exergy guard.
    link_delay_s: float | None = None
    link_jitter_s: float = 0.0
    link_loss: float = 0.0
    link_guard: bool = False

    @property
    def remote(self) -> bool:
        return self.link_delay_s is not None

    def link(self) -> LinkModel:
        """The simulated link (the scenario's seed seeds it too)."""
        return LinkModel(
            delay_s=self.link_delay_s or 0.0,
            jitter_s=self.link_jitter_s,
            loss=self.link_loss,
            seed=self.seed,
        )

    def validate(self) -> None:
        """Raise ScenarioError naming the first bad value."""
        if self.remote:
            if self.coupling not in REMOTE_COUPLINGS:
                raise ScenarioError(
                    f"--coupling {self.coupling!r} cannot run over a link; one of: "
                    f"{', '.join(REMOTE_COUPLINGS)}"
                )
            self._validate_link()
        elif self.coupling not in COUPLING_CHOICES:
            raise ScenarioError(
                f"--coupling {self.coupling!r} is not one of: {', '.join(COUPLING_CHOICES)}"
            )
        if self.material not in MATERIALS or self.material == "skin":
            known = ", ".join(sorted(m for m in MATERIALS if m != "skin"))
            raise ScenarioError(f"--material {self.material!r} is unknown; known: {known}")
        for name, (low, high) in RANGES.items():
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ScenarioError(f"{FLAGS[name]} {value} is not a finite number")
            if not low <= value <= high:
                raise ScenarioError(
                    f"{FLAGS[name]} {value:g} is outside what the model covers ({low:g}..{high:g})"
                )
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ScenarioError(f"--duration {self.duration_s:g} must be a positive number of s")
        steps = round(self.duration_s * self.rate_hz)
        if steps < 1:
            raise ScenarioError(f"--duration {self.duration_s:g} is shorter than one tick")
        if steps > MAX_STEPS:
            raise ScenarioError(
                f"--duration {self.duration_s:g} at --rate {self.rate_hz:g} is {steps:,} ticks;"
                f" at most {MAX_STEPS:,}"
            )
        for name in ("contact_at_s", "release_at_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ScenarioError(f"{FLAGS[name]} {value:g} must be a time >= 0 s")
        if self.release_at_s is not None:
            if self.contact_at_s is None:
                raise ScenarioError(f"--release-at {self.release_at_s:g} needs --contact-at")
            if self.release_at_s <= self.contact_at_s:
                raise ScenarioError(
                    f"--release-at {self.release_at_s:g} must be after --contact-at"
                    f" {self.contact_at_s:g}"
                )
        if self.seed < 0:
            raise ScenarioError(f"--seed {self.seed} must be >= 0")

    def _validate_link(self) -> None:
        for name in ("link_delay_s", "link_jitter_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0 <= value <= MAX_LINK_DELAY_S):
                raise ScenarioError(
                    f"{FLAGS[name]} {value:g} must be a time in 0..{MAX_LINK_DELAY_S:g} s"
                )
        if not (math.isfinite(self.link_loss) and 0 <= self.link_loss < 1):
            raise ScenarioError(f"--link-loss {self.link_loss:g} must be a probability in [0, 1)")

    @property
    def steps(self) -> int:
        return round(self.duration_s * self.rate_hz)

    @property
    def object_material(self) -> Material:
        return MATERIALS[self.material]

    def plant_config(self, base: PlantConfig | None = None) -> PlantConfig:
        """The plant of this scenario; `base` (a station profile's rig, drivers/sim/station.py)
        supplies everything the scenario does not set."""
        return (base or PlantConfig()).with_(
            finger_temp_c=self.finger_temp_c,
            display_temp_c=self.display_temp_c,
            robot_temp_c=self.robot_temp_c,
            ambient_c=self.ambient_c,
            material=self.object_material,
            object_temp_c=self.object_temp_c,
        )


@dataclass
class SimulationResult:
    """Columns (name -> array, `COLUMNS` order), the metrics, and what `--json` prints."""

    scenario: Scenario
    columns: dict[str, np.ndarray]
    wall_s: float
    metrics: dict[str, Any]
    safety_events: list[dict[str, Any]] = field(default_factory=list)
    limited_events: list[dict[str, Any]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """The `--json` object: the issue's keys first, then the rest of the metrics."""
        s = self.scenario
        display = self.columns["T_display_c"]
        sim_s = s.steps / s.rate_hz
        out: dict[str, Any] = {
            "coupling": s.coupling,
            "material": s.material,
            "duration_s": s.duration_s,
            "rate_hz": s.rate_hz,
            "steps": s.steps,
            "wall_s": self.wall_s,
            "realtime_factor": sim_s / self.wall_s if self.wall_s > 0 else math.inf,
            "stable": bool(self.metrics["stable"]),
            "safety_events": len(self.safety_events),
            # Stretches where the supervisor clipped the rendering (server/control/limiting.py);
            # an `ongoing` report of a long stretch is not counted twice.
            "limited_events": sum(
                1 for e in self.limited_events if not e.get("values", {}).get("ongoing")
            ),
            "limited_s": float(
                sum(
                    e.get("values", {}).get("duration_s", 0.0)
                    for e in self.limited_events
                    if not e.get("values", {}).get("ongoing")
                )
            ),
            "display_temp_min_c": float(np.min(display)),
            "display_temp_max_c": float(np.max(display)),
            "rms_temperature_error_c": self.metrics["rms_temperature_error_c"],
            "rms_flux_error_w": self.metrics["rms_flux_error_w"],
        }
        for key, value in self.metrics.items():
            out.setdefault(key, value)
        out["scenario"] = asdict(s)
        out["safety_event_list"] = self.safety_events
        out["limited_event_list"] = self.limited_events
        return _json_safe(out)

    def write_csv(self, path: str | Path) -> None:
        """CSV with a header and `COLUMNS`; 9 significant digits; `contact` as 0/1."""
        cols = [self.columns[name] for name in COLUMNS]
        fmt = ",".join("%d" if name == "contact" else "%.9g" for name in COLUMNS) + "\n"
        n = len(cols[0])
        with open(path, "w", newline="") as fh:
            fh.write(",".join(COLUMNS) + "\n")
            chunk = 20_000
            for start in range(0, n, chunk):
                block = np.column_stack([c[start : start + chunk] for c in cols])
                fh.write("".join([fmt % tuple(row) for row in block.tolist()]))


def _json_safe(value: Any) -> Any:
    """NaN and infinities become None (JSON has no NaN); numpy scalars become Python numbers."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


Progress = Callable[[int, int], None]


def run_scenario(
    scenario: Scenario,
    progress: Progress | None = None,
    *,
    controller: Controller | None = None,
    supervisor: SupervisorLike | None = None,
    on_tick: TickHook | None = None,
    plant_config: PlantConfig | None = None,
) -> SimulationResult:
    """Run a scenario (validated first) through the real `ControlLoop`.

    `progress(done, total)` is called every ~1 % of ticks. `controller` / `supervisor` replace
    the scenario's defaults (`build_loop`); `on_tick` runs before every tick (`TickHook`);
    `plant_config` is the rig to simulate (a station profile's; default the nominal one).
    """
    scenario.validate()
    start = time.perf_counter()
    loop, board = build_loop(scenario, controller, supervisor, plant_config)
    columns, events = _run_loop(scenario, loop, board, progress, on_tick)
    wall = time.perf_counter() - start
    metrics = transparency(
        columns["t_s"],
        columns["T_display_c"],
        columns["T_robot_c"],
        columns["phi_master_w"],
        columns["phi_slave_w"],
        columns["contact"],
    )
    limited = [e for e in events if e.get("kind") == "limited"]
    safety = [e for e in events if e.get("kind") != "limited"]
    return SimulationResult(scenario, columns, wall, metrics, safety, limited)


def _event_ticks(s: Scenario) -> tuple[int | None, int | None]:
    """Ticks at which contact is made and broken (first tick at or after the given time)."""

    def tick(t: float | None) -> int | None:
        if t is None:
            return None
        k = math.ceil(t * s.rate_hz - 1e-9)
        return k if k < s.steps else None

    return tick(s.contact_at_s), tick(s.release_at_s)


def build_loop(
    s: Scenario,
    controller: Controller | None = None,
    supervisor: SupervisorLike | None = None,
    plant_config: PlantConfig | None = None,
) -> tuple[ControlLoop, SimBoard]:
    """The scenario's loop, built as the control process builds it (server.runtime.parts): a
    `SimBoard` over the scenario's `Plant`, the coupling's controller with its default gains and
    a `Supervisor` with the default limits, in a `ControlLoop` at the scenario's rate. A
    `controller` or `supervisor` given replaces the default one (a rendering mode under test).
    The board is connected."""
    plant = Plant(s.plant_config(plant_config), seed=s.seed)
    board = SimBoard(plant, step_s=1.0 / s.rate_hz)
    if controller is None and s.remote:
        controller = DelayedPair(s.coupling, rate_hz=s.rate_hz, link=s.link(), guard=s.link_guard)
    if controller is None:
        controller = make_controller(s.coupling, rate_hz=s.rate_hz)
        if isinstance(controller, ImpedanceRendering) and s.coupling == RENDERING_MODEL:
            # model-mediated: the object as identification would report it (rendering.py)
            controller.set_object(s.object_temp_c, s.object_material.effusivity)
    if supervisor is None:
        supervisor = Supervisor(rate_hz=s.rate_hz)
    loop = ControlLoop([board], controller, supervisor, rate_hz=s.rate_hz)
    board.connect()
    return loop, board


#: Called before tick k as `hook(k, loop, board)`: touch, release, hold the display, change
#: gains... whatever the runtime's commands do between two ticks (docs/interfaces.md).
TickHook = Callable[[int, ControlLoop, SimBoard], None]


def _run_loop(
    s: Scenario,
    loop: ControlLoop,
    board: SimBoard,
    progress: Progress | None,
    on_tick: TickHook | None,
) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """Tick k at t = k / rate_hz, never late: the scenario's contact events, then `loop.tick`."""
    plant = board.plant
    dt = 1.0 / s.rate_hz
    n_steps = s.steps
    touch_k, release_k = _event_ticks(s)
    rows = np.empty((n_steps, len(COLUMNS)))
    events: list[dict[str, Any]] = []
    report = max(1, n_steps // 100)
    sup = loop.supervisor
    pop_events = sup.pop_events if isinstance(sup, Supervisor) else None
    truth = plant.truth_values
    # Every column found by name, once, before the loop (docs/interfaces.md "Sample columns"):
    # the loop's row (`loop.columns`) and the plant's truth (`OUTPUTS`) are read by these indices,
    # and each row is written in COLUMNS order.
    at, true_at = loop.columns.index, OUTPUTS.index
    l_display, l_robot = at("T_display_c"), at("T_robot_c")
    l_phi_m, l_phi_s, l_contact = at("phi_master_w"), at("phi_slave_w"), at("contact")
    l_plate_d, l_plate_r = at("T_display_plate_c"), at("T_robot_plate_c")
    l_v_m, l_v_s = at("v_master_v"), at("v_slave_v")
    y_finger, y_object = true_at("T_finger_c"), true_at("T_object_c")
    y_phi_m, y_phi_s = true_at("phi_master_w"), true_at("phi_slave_w")
    try:
        for k in range(n_steps):
            now = k * dt
            if k == touch_k:
                board.touch(s.object_material, s.object_temp_c)
            elif k == release_k:
                board.release()
            if on_tick is not None:
                on_tick(k, loop, board)
            row = loop.tick(now, now, 0.0)
            if pop_events is not None:
                for event in pop_events():
                    events.append(event.as_dict())
            y = truth()
            i_m, i_s = board.drive_currents
            rows[k] = (
                now,
                y[y_finger],
                row[l_display],
                row[l_robot],
                y[y_object],
                row[l_phi_m],
                row[l_phi_s],
                i_m,
                i_s,
                row[l_contact],
                row[l_plate_d],
                row[l_plate_r],
                row[l_v_m],
                row[l_v_s],
                y[y_phi_m],
                y[y_phi_s],
            )
            if progress is not None and k % report == 0:
                progress(k, n_steps)
    finally:
        loop.safe_off()
        board.close()
    if progress is not None:
        progress(n_steps, n_steps)
    if isinstance(sup, Supervisor):  # a stretch of clipping still going at the end of the run
        sup.finish_limiting(n_steps * dt)
        events.extend(event.as_dict() for event in sup.pop_events())
    return {name: rows[:, i].copy() for i, name in enumerate(COLUMNS)}, events
