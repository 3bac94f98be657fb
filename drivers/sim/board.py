"""SimBoard: the simulator behind the same `drivers.base.Board` interface as a real board.

One two-channel board (the seed's Fig. 8: one I/O board for both Peltier pumps) over a `Plant`.
`read(now_s)` advances the physics to `now_s` in whole internal steps (`step_s`, default 1 ms),
holding the last command (zero-order hold, as a real board's DAC does); `command()` stores
setpoints, clipped to the module's limits as the board's driver stage would. The first `read` after
`connect` sets the time origin, so any monotonic clock works. Like a real board it has a command
watchdog: when drive is on and no command has arrived for `watchdog_s`, it turns the drive off and
reports `Fault.WATCHDOG` until the next command. A face temperature outside the channel's declared
limits turns that channel off and reports `Fault.OVERTEMP` while it lasts.

Drive modes (DriveMode in drivers.base; positive cools the contact face):
- CURRENT: I = value, clipped to +-max_current_a;
- VOLTAGE: V = value clipped to +-max_voltage_v, I = (V - alpha (Th - Tc)) / R (peltier.py eq. 3),
  then clipped to +-max_current_a;
- PWM: an H-bridge on `supply_v`: V = duty * supply_v, then as VOLTAGE.

Imports drivers only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from drivers.base import (
    BoardInfo,
    BoardNotConnected,
    ChannelLimits,
    ChannelReading,
    DriveCommand,
    DriveMode,
    Fault,
    LinkStats,
    Side,
)
from drivers.sim.materials import MATERIALS, Material, get_material
from drivers.sim.plant import Plant, PlantConfig
from drivers.sim.prepare import Preparer

#: Catch-up beyond this many internal steps in one read uses coarse steps (a paused host).
_MAX_FINE_STEPS = 200_000
_COARSE_STEP_S = 0.05
_CHECK_PERIOD_S = 0.01
_VOLTAGE_MODES = (DriveMode.VOLTAGE, DriveMode.PWM)
_DISABLED = Fault.DRIVE_DISABLED


def default_limits(plant: Plant) -> dict[Side, ChannelLimits]:
    """The Table I module's limits at a 300 K hot side, rounded down (peltier.py eq. 5).

    Board-side temperature trip: 0-60 C on the display (above the supervisor's absolute 48 C, a
    last line of defence), -40-150 C on the robot finger (the range of objects the model covers).
    """
    mod = plant.config.module
    i_max = math.floor(mod.current_max(300.0) * 10) / 10  # 2.8 A
    v_max = math.floor(mod.voltage_max(300.0) * 10) / 10  # 3.7 V
    return {
        Side.MASTER: ChannelLimits(i_max, v_max, min_temp_c=0.0, max_temp_c=60.0),
        Side.SLAVE: ChannelLimits(i_max, v_max, min_temp_c=-40.0, max_temp_c=150.0),
    }


class SimBoard:
    """A `Board` carrying both sides, backed by a `Plant`. Not thread-safe."""

    def __init__(
        self,
        plant: Plant | None = None,
        *,
        step_s: float = 1e-3,
        watchdog_s: float | None = 0.5,
        supply_v: float = 5.0,
        limits: Mapping[Side, ChannelLimits] | None = None,
        board_id: str = "sim-0",
    ) -> None:
        self.plant = plant if plant is not None else Plant(PlantConfig())
        if not step_s > 0:
            raise ValueError(f"step_s must be positive, got {step_s}")
        self.step_s = step_s
        self.watchdog_s = watchdog_s
        self.supply_v = supply_v
        self._limits: dict[Side, ChannelLimits] = dict(limits or default_limits(self.plant))
        self._info = BoardInfo(
            board_id=board_id,
            protocol_version=1,
            sides=(Side.MASTER, Side.SLAVE),
            limits=self._limits,
            firmware="teletherm-sim",
            simulated=True,
        )
        self._connected = False
        self._prepared = False
        self._t0: float | None = None
        self._commands: dict[Side, DriveCommand] = {s: DriveCommand.off() for s in Side}
        self._last_command_s: float = 0.0
        self._faults: dict[Side, Fault] = {s: Fault.NONE for s in Side}
        self._overtemp: dict[Side, bool] = {s: False for s in Side}
        self._next_check_s = 0.0
        self._watchdog_tripped = False
        self._reported: dict[Side, Fault] = {}
        self._voltage = False
        self._currents = (0.0, 0.0)
        self._changed()
        self._seq = 0
        self._stats = LinkStats()
        self._preparer: Preparer | None = None

    # -- Board interface --------------------------------------------------------------------
    @property
    def info(self) -> BoardInfo:
        return self._info

    def connect(self) -> None:
        """Start-up: also prepares every catalogue material's matrices (Plant.prepare, ~30 ms
        in all), so `touch`/`release` of a catalogue object never computes inside a tick (a
        first use cost 1-80 ms, a missed deadline at 1 kHz). Virtual objects of arbitrary
        properties still compute on their first touch."""
        if not self._prepared:
            objects = [m for m in MATERIALS.values() if m.name != "skin"]
            self.plant.prepare(objects, self.step_s)
            self._prepared = True
        self._connected = True
        self._t0 = None
        self._stats.connected = True

    def read(self, now_s: float) -> Mapping[Side, ChannelReading]:
        if not self._connected:
            raise BoardNotConnected("SimBoard.read before connect()")
        if self._t0 is None:
            self._t0 = now_s - self.plant.time_s
            self._last_command_s = self.plant.time_s
        if self._preparer is not None and self._preparer.pending:
            for key, lay, discs in self._preparer.collect():
                self.plant.install(key, lay, discs, self.step_s)
        self.advance_to(now_s - self._t0)
        plant = self.plant
        dm, pm, fm, ds, ps, fs, vm, vs, switch = plant.sense_values()
        i_m, i_s = plant.currents
        self._seq += 1
        t, seq = plant.time_s, self._seq
        f_m, f_s = self._reported[Side.MASTER], self._reported[Side.SLAVE]
        present = plant.config.finger_present
        out = {
            Side.MASTER: ChannelReading(
                Side.MASTER, t, dm, pm, fm, i_m, vm, present, f_m, now_s, False, seq
            ),
            Side.SLAVE: ChannelReading(
                Side.SLAVE, t, ds, ps, fs, i_s, vs, switch, f_s, now_s, False, seq
            ),
        }
        self._stats.frames_rx += 1
        self._stats.last_seen_age_s = 0.0
        return out

    def command(self, commands: Mapping[Side, DriveCommand]) -> None:
        if not self._connected:
            raise BoardNotConnected("SimBoard.command before connect()")
        changed = False
        held = self._commands
        for side, cmd in commands.items():
            if side not in held:
                raise ValueError(f"SimBoard has no side {side!r}")
            if held[side] != cmd:
                held[side] = cmd
                changed = True
        if self._watchdog_tripped:
            self._watchdog_tripped = False
            for side in self._faults:
                self._faults[side] &= ~Fault.WATCHDOG
            changed = True
        self._last_command_s = self.plant.time_s
        self._stats.frames_tx += 1
        if changed:
            self._changed()

    def safe_off(self) -> None:
        for side in self._commands:
            self._commands[side] = DriveCommand.off()
        self._changed()

    def _changed(self) -> None:
        """Commands or faults changed: refresh the faults reported and the drive currents."""
        cmds, faults = self._commands, self._faults
        self._reported = {
            side: faults[side] if cmd.mode is not DriveMode.OFF else faults[side] | _DISABLED
            for side, cmd in cmds.items()
        }
        cm, cs = cmds[Side.MASTER], cmds[Side.SLAVE]
        self._voltage = cm.mode in _VOLTAGE_MODES or cs.mode in _VOLTAGE_MODES
        self._currents = (self._drive(Side.MASTER), self._drive(Side.SLAVE))

    def close(self) -> None:
        self.safe_off()
        if self._preparer is not None:
            self._preparer.close()
        self._connected = False
        self._stats.connected = False

    def stats(self) -> LinkStats:
        return self._stats

    # -- simulation controls ------------------------------------------------------------------
    def prepare(self, materials: Iterable[Material | str]) -> int:
        """Announce objects a later `touch` will use: their matrices are computed in a worker
        process (drivers/sim/prepare.py) and adopted at a later `read`, so that touch does not
        compute inside a real-time tick. Returns how many were new (queued); never blocks on
        the computation. Unknown names raise KeyError (nothing queued)."""
        mats = [get_material(m) if isinstance(m, str) else m for m in materials]
        new = [m for m in mats if not self.plant.knows(m, self.step_s)]
        if new and self._preparer is None:
            self._preparer = Preparer(self.plant.config, self.step_s)
        queued = 0
        for mat in new:
            assert self._preparer is not None
            queued += self._preparer.submit(mat)
        return queued

    def start_preparer(self) -> None:
        """Start the preparation worker now (in the background) instead of at the first
        `prepare`: a served simulator does, so a session's first objects find it up."""
        if self._preparer is None:
            self._preparer = Preparer(self.plant.config, self.step_s)
        self._preparer.start()

    @property
    def preparer(self) -> Preparer | None:
        """The preparation worker, once an object was announced (its counters: `prepared`,
        `failures`, `pending`)."""
        return self._preparer

    def touch(self, material: Material | str, object_temp_c: float) -> None:
        """The slave touches a fresh object (a catalogue name or a Material) at a temperature."""
        mat = get_material(material) if isinstance(material, str) else material
        self.plant.touch(mat, float(object_temp_c))

    def release(self) -> None:
        self.plant.release()

    @property
    def drive_currents(self) -> tuple[float, float]:
        """The currents (master, slave) the held commands drive now, A: clipped to the
        channels' limits, 0 on a side its over-temperature trip holds off."""
        return self._currents

    @property
    def commands(self) -> Mapping[Side, DriveCommand]:
        """The setpoints currently held (after any watchdog or fault turned a side off)."""
        return dict(self._commands)

    # -- physics --------------------------------------------------------------------------
    def current_for(self, side: Side, cmd: DriveCommand) -> float:
        """The current a command drives now, A, clipped to the channel's limits."""
        lim = self._limits[side]
        if cmd.mode is DriveMode.OFF or not math.isfinite(cmd.value):
            return 0.0
        if cmd.mode is DriveMode.CURRENT:
            current = cmd.value
        else:
            volts = cmd.value if cmd.mode is DriveMode.VOLTAGE else cmd.value * self.supply_v
            volts = max(-lim.max_voltage_v, min(lim.max_voltage_v, volts))
            mod = self.plant.config.module
            current = mod.current_for_voltage(volts, self.plant.plate_difference_k(side))
        return max(-lim.max_current_a, min(lim.max_current_a, current))

    def _check_faults(self) -> None:
        changed = False
        y = self.plant.truth_values()
        for side, face_c in ((Side.MASTER, y[1]), (Side.SLAVE, y[2])):
            lim = self._limits[side]
            hot = not lim.min_temp_c <= face_c <= lim.max_temp_c
            if hot != self._overtemp[side]:
                self._overtemp[side] = hot
                if hot:
                    self._faults[side] |= Fault.OVERTEMP
                else:
                    self._faults[side] &= ~Fault.OVERTEMP
                changed = True
        drive_on = any(c.enabled for c in self._commands.values())
        if (
            drive_on
            and self.watchdog_s is not None
            and self.plant.time_s - self._last_command_s > self.watchdog_s
        ):
            for side in self._commands:
                if self._commands[side].enabled:
                    self._faults[side] |= Fault.WATCHDOG
                self._commands[side] = DriveCommand.off()
            self._watchdog_tripped = True
            changed = True
        if changed:
            self._changed()

    def advance_to(self, plant_time_s: float) -> None:
        """Step the plant in whole `step_s` steps up to `plant_time_s` (plant seconds)."""
        remaining = plant_time_s - self.plant.time_s
        steps = math.floor(remaining / self.step_s + 1e-9)
        if steps <= 0:
            return
        if steps > _MAX_FINE_STEPS:
            coarse = int((steps - _MAX_FINE_STEPS) * self.step_s / _COARSE_STEP_S)
            self._run(coarse, _COARSE_STEP_S)
            steps = math.floor((plant_time_s - self.plant.time_s) / self.step_s + 1e-9)
        self._run(steps, self.step_s)

    def _run(self, steps: int, dt_s: float) -> None:
        plant = self.plant
        for _ in range(steps):
            # Faults and the watchdog every 10 ms of plant time (a board's slow loop).
            if plant.time_s >= self._next_check_s:
                self._next_check_s = plant.time_s + _CHECK_PERIOD_S
                self._check_faults()
            if self._voltage:  # the back-EMF moves with the plates' temperatures
                self._currents = (self._drive(Side.MASTER), self._drive(Side.SLAVE))
            i_m, i_s = self._currents
            plant.step(dt_s, i_m, i_s)

    def _drive(self, side: Side) -> float:
        if self._overtemp[side]:
            return 0.0
        return self.current_for(side, self._commands[side])
