"""The headless closed-loop runner behind `teletherm simulate`: one sample per control tick.

A `Scenario` says what happens (initial temperatures, the object, when contact is made and broken,
the coupling, the loop rate); `run_scenario` runs it faster than real time and returns a
`SimulationResult` with the sample columns, the transparency metrics and the summary that
`--json` prints.

Two paths, the same physics (drivers.sim.plant.Plant):
- `coupling="none"`, the seed's "no control law" (Fig. 5): both drives off, so nothing depends on
  the readings; each stretch between contact events is solved in closed form at every tick's time
  (`Plant.run_held`), and the sensed columns (with the sensors' noise and resolution) are computed
  from the true ones afterwards, in numpy.
- any coupling: each tick is exactly the runtime's (docs/interfaces.md): read both sides of a
  `SimBoard` -> `Supervisor.check` -> `controller.update` -> `Supervisor.filter` -> command. The
  controllers and the supervisor come from server.control.schemes / supervisor.

Sample k is taken at t = k / rate_hz, before the tick's command; the CSV columns are `COLUMNS`.

Imports drivers, numpy and server.control only (no web, database or serial).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import DriveCommand, Side
from drivers.sim.board import SimBoard
from drivers.sim.materials import MATERIALS, Material
from drivers.sim.plant import OUTPUTS, Plant, PlantConfig
from server.control.metrics import transparency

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

COUPLING_CHOICES: tuple[str, ...] = (
    "none",
    "flux-flux",
    "flux-temperature",
    "temperature-temperature",
    "temperature-flux",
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
}
MAX_STEPS = 4_000_000  # ~1 GB of samples at most
_HELD_CHUNK = 100_000


class ScenarioError(ValueError):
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

    def validate(self) -> None:
        """Raise ScenarioError naming the first bad value."""
        if self.coupling not in COUPLING_CHOICES:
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

    @property
    def steps(self) -> int:
        return round(self.duration_s * self.rate_hz)

    @property
    def object_material(self) -> Material:
        return MATERIALS[self.material]

    def plant_config(self) -> PlantConfig:
        return PlantConfig(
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
            "display_temp_min_c": float(np.min(display)),
            "display_temp_max_c": float(np.max(display)),
            "rms_temperature_error_c": self.metrics["rms_temperature_error_c"],
            "rms_flux_error_w": self.metrics["rms_flux_error_w"],
        }
        for key, value in self.metrics.items():
            out.setdefault(key, value)
        out["scenario"] = asdict(s)
        out["safety_event_list"] = self.safety_events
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


def run_scenario(scenario: Scenario, progress: Progress | None = None) -> SimulationResult:
    """Run a scenario (validated first). `progress(done, total)` is called every ~1 % of ticks."""
    scenario.validate()
    start = time.perf_counter()
    if scenario.coupling == "none":
        columns, events = _run_open_loop(scenario, progress)
    else:
        columns, events = _run_closed_loop(scenario, progress)
    wall = time.perf_counter() - start
    metrics = transparency(
        columns["t_s"],
        columns["T_display_c"],
        columns["T_robot_c"],
        columns["phi_master_w"],
        columns["phi_slave_w"],
        columns["contact"],
    )
    return SimulationResult(scenario, columns, wall, metrics, events)


def _event_ticks(s: Scenario) -> tuple[int | None, int | None]:
    """Ticks at which contact is made and broken (first tick at or after the given time)."""

    def tick(t: float | None) -> int | None:
        if t is None:
            return None
        k = math.ceil(t * s.rate_hz - 1e-9)
        return k if k < s.steps else None

    return tick(s.contact_at_s), tick(s.release_at_s)


def _run_open_loop(
    s: Scenario, progress: Progress | None
) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """Drives off: each stretch between contact events in closed form, sensors added after."""
    plant = Plant(s.plant_config(), seed=s.seed)
    n_steps, dt = s.steps, 1.0 / s.rate_hz
    touch_k, release_k = _event_ticks(s)
    truth = np.empty((n_steps, len(OUTPUTS)))
    # Segments between contact events, each solved in closed form (Plant.run_held).
    cuts = sorted({0, n_steps, *(k for k in (touch_k, release_k) if k is not None)})
    for k0, k1 in itertools.pairwise(cuts):
        if k0 == touch_k:
            plant.touch(s.object_material, s.object_temp_c)
        elif k0 == release_k:
            plant.release()
        for j0 in range(k0, k1, _HELD_CHUNK):  # in pieces, for the progress bar
            j1 = min(k1, j0 + _HELD_CHUNK)
            truth[j0:j1] = plant.run_held(dt, j1 - j0, 0.0, 0.0)
            if progress is not None:
                progress(j1, n_steps)
    y = {name: truth[:, i] for i, name in enumerate(OUTPUTS)}
    cfg = plant.config
    tc, fs = cfg.thermocouple, cfg.flux_sensor
    rng = np.random.default_rng(s.seed)
    noise = rng.standard_normal((6, n_steps))
    t = np.arange(n_steps, dtype=np.float64) * dt
    switch = np.zeros(n_steps, dtype=bool)
    if touch_k is not None:
        # The pressure switch follows the true contact after its debounce (sensors.py).
        debounce = cfg.contact_switch.debounce_s - 1e-12
        switch = t >= t[touch_k] + debounce
        if release_k is not None:
            switch &= t < t[release_k] + debounce
    alpha = cfg.module.seebeck_v_per_k
    columns = {
        "t_s": t,
        "T_finger_c": y["T_finger_c"],
        "T_display_c": tc.measure_array(y["T_display_c"], noise[0]),
        "T_robot_c": tc.measure_array(y["T_robot_c"], noise[1]),
        "T_object_c": y["T_object_c"],
        "phi_master_w": fs.measure_array(y["flux_sensor_master_w"], noise[2]),
        "phi_slave_w": fs.measure_array(y["flux_sensor_slave_w"], noise[3]),
        "i_master_a": np.zeros(n_steps),
        "i_slave_a": np.zeros(n_steps),
        "contact": switch.astype(np.float64),
        "T_display_plate_c": tc.measure_array(y["T_display_plate_c"], noise[4]),
        "T_robot_plate_c": tc.measure_array(y["T_robot_plate_c"], noise[5]),
        "v_master_v": alpha * (y["T_display_plate_c"] - y["T_display_face_c"]),
        "v_slave_v": alpha * (y["T_robot_plate_c"] - y["T_robot_face_c"]),
        "phi_master_true_w": y["phi_master_w"],
        "phi_slave_true_w": y["phi_slave_w"],
    }
    return columns, []


def load_control(coupling: str, rate_hz: float) -> tuple[Any, Any]:
    """(controller, supervisor) for a coupling, from server.control; ScenarioError if missing."""
    try:
        from server.control.schemes import make_controller
        from server.control.supervisor import Supervisor
    except ImportError as exc:
        raise ScenarioError(
            f"--coupling {coupling}: the controllers are not available yet ({exc})"
        ) from exc
    return make_controller(coupling, rate_hz=rate_hz), Supervisor(rate_hz=rate_hz)


def _run_closed_loop(
    s: Scenario, progress: Progress | None
) -> tuple[dict[str, np.ndarray], list[dict[str, Any]]]:
    """Each tick as the runtime does it: read -> check -> update -> filter -> command."""
    controller, supervisor = load_control(s.coupling, s.rate_hz)
    plant = Plant(s.plant_config(), seed=s.seed)
    dt = 1.0 / s.rate_hz
    board = SimBoard(plant, step_s=dt)
    n_steps = s.steps
    touch_k, release_k = _event_ticks(s)
    rows = np.empty((n_steps, len(COLUMNS)))
    events: list[dict[str, Any]] = []
    report = max(1, n_steps // 100)
    board.connect()
    try:
        for k in range(n_steps):
            now = k * dt
            if k == touch_k:
                board.touch(s.object_material, s.object_temp_c)
            elif k == release_k:
                board.release()
            readings = board.read(now)
            master, slave = readings[Side.MASTER], readings[Side.SLAVE]
            supervisor.check(now, readings)
            cmd_m, cmd_s = controller.update(master, slave)
            safe = supervisor.filter(now, readings, {Side.MASTER: cmd_m, Side.SLAVE: cmd_s})
            board.command(safe)
            for event in supervisor.pop_events():
                events.append(event.as_dict())
            truth = plant.truth_vector()
            rows[k] = (
                now,
                truth[0],
                master.face_temp_c,
                slave.face_temp_c,
                truth[3],
                master.flux_w,
                slave.flux_w,
                board.current_for(Side.MASTER, safe.get(Side.MASTER, DriveCommand.off())),
                board.current_for(Side.SLAVE, safe.get(Side.SLAVE, DriveCommand.off())),
                1.0 if slave.contact else 0.0,
                master.plate_temp_c,
                slave.plate_temp_c,
                master.voltage_v,
                slave.voltage_v,
                truth[4],
                truth[5],
            )
            if progress is not None and k % report == 0:
                progress(k, n_steps)
    finally:
        board.safe_off()
        board.close()
    return {name: rows[:, i].copy() for i, name in enumerate(COLUMNS)}, events


def plot(result: SimulationResult, path: str | Path, title: str | None = None) -> None:
    """A PNG like the seed's Figs. 5-6: master and slave temperatures, both fluxes, contact
    shaded."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from server.control.metrics import contact_windows

    c = result.columns
    t = c["t_s"]
    fig, axes = plt.subplots(3, 1, figsize=(8, 8.5), sharex=True, constrained_layout=True)
    ax_m, ax_s, ax_f = axes
    ax_m.plot(t, c["T_finger_c"], color="tab:red", label="finger skin surface (true)")
    ax_m.plot(t, c["T_display_c"], color="tab:orange", label="display face (sensed)")
    ax_m.set_ylabel("master  [°C]")
    ax_s.plot(t, c["T_robot_c"], color="tab:blue", label="robot finger face (sensed)")
    ax_s.plot(t, c["T_object_c"], color="tab:cyan", label="object surface (true)")
    ax_s.set_ylabel("slave  [°C]")
    ax_f.plot(t, c["phi_master_w"], color="tab:red", label="φm finger → display (sensed)")
    ax_f.plot(t, c["phi_slave_w"], color="tab:blue", label="φs robot → object (sensed)")
    ax_f.set_ylabel("heat flux  [W]")
    ax_f.set_xlabel("time  [s]")
    for a, b in contact_windows(c["contact"]):
        for ax in axes:
            ax.axvspan(t[a], t[b - 1], color="0.9", zorder=0)
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    s = result.scenario
    fig.suptitle(
        title
        or f"coupling {s.coupling}, {s.material} at {s.object_temp_c:g} °C (shaded: slave contact)"
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
