"""`ControlSession`: one running teleoperator's control state, and every way to change it.

The session owns the `ControlLoop` (boards, controller, supervisor), the coupling in force with
its gains and neutral setpoint, and the display hold. Its methods are the operations the server
may ask of a running loop (server/runtime/commands.py maps the wire's op names onto them):
`estop`, `reset`, `set_coupling`, `set_gains`, `set_neutral`, `set_limits`, `hold_display`,
`touch` / `release` (the simulator's object). Each either changes the state completely or raises
a `ControlError` (server/control/errors.py) naming the argument and changes nothing; each reports
what it did through `on_event(name, **data)` (the runtime sends those to the server).

Invariants:
- the e-stop latches first, whatever follows (an unknown `cause` is refused *after* the latch);
- after a successful `reset` the controller and the display hold restart from zero, so no
  integrator carries over a trip;
- a display hold is only accepted inside the supervisor's display limits in force, and still
  passes the supervisor every tick (`ControlLoop.master_override`).

Single-threaded: call between two ticks (the runtime does it at the start of a tick). Pure:
imports drivers (base, sim) and server.control only.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from drivers.base import Board
from drivers.sim.board import SimBoard
from drivers.sim.materials import MATERIALS, Material, get_material
from drivers.sim.plant import OUTPUTS
from drivers.sim.slave_board import VirtualSlaveBoard
from server.control.errors import InvalidArgument, NotSupported
from server.control.events import Cause
from server.control.fourchannel import CouplingGains
from server.control.hold import DEFAULT_HOLD_GAINS, DisplayHold
from server.control.limits import LimitsError, SafetyLimits, check_neutral
from server.control.loop import Controller, ControlLoop
from server.control.schemes import make_controller
from server.control.supervisor import Supervisor

#: `factory(coupling, rate_hz=, gains=, neutral_c=)` -> a controller (schemes.make_controller).
ControllerFactory = Callable[..., Controller]
EventSink = Callable[..., None]


def _no_events(name: str, **data: Any) -> None:
    pass


def _truth_of(boards: Sequence[Board]) -> Callable[[], tuple[float, float]] | None:
    """(T_finger_c, T_object_c) of the simulator's plant, when a board is one."""
    i_f, i_o = OUTPUTS.index("T_finger_c"), OUTPUTS.index("T_object_c")
    for board in boards:
        if isinstance(board, SimBoard):

            def truth(values: Any = board.plant.truth_values) -> tuple[float, float]:
                y = values()  # the read's own product, shared
                return (y[i_f], y[i_o])

            return truth
    return None


class ControlSession:
    """Loop, controller, supervisor, display hold and coupling state of one run."""

    def __init__(
        self,
        boards: Sequence[Board],
        supervisor: Supervisor,
        *,
        rate_hz: float,
        coupling: str = "none",
        gains: Mapping[str, Any] | None = None,
        neutral_c: float = 32.0,
        controller_factory: ControllerFactory = make_controller,
        on_event: EventSink = _no_events,
        guard: bool | None = None,
    ) -> None:
        self.rate_hz = float(rate_hz)
        self._factory = controller_factory
        self._on_event = on_event
        #: The exergy passivity guard of a station's split coupling (docs/remote.md): on, off,
        #: or None on one host (no coupling here has one). Kept across couplings: each new
        #: controller that has `set_guard` gets it.
        self.guard = guard
        controller = self._build(coupling, gains, neutral_c)
        self.loop = ControlLoop(
            boards, controller, supervisor, truth=_truth_of(boards), rate_hz=rate_hz
        )
        self.supervisor = supervisor
        self.coupling = coupling
        self.gains: Mapping[str, Any] | None = gains
        self.neutral_c = float(neutral_c)
        self._hold: DisplayHold | None = None

    # -- state ---------------------------------------------------------------------------------
    @property
    def controller(self) -> Controller:
        return self.loop.controller

    @property
    def display_hold_c(self) -> float | None:
        """The held display temperature, C, or None when the coupling has the display."""
        return self._hold.setpoint_c if self._hold is not None else None

    def control_state(self) -> dict[str, Any]:
        """Coupling, gains, neutral setpoint, limits and display hold in force (JSON-able)."""
        gains = self.controller.gains
        return {
            "coupling": self.coupling,
            "gains": gains.as_dict() if isinstance(gains, CouplingGains) else self.gains,
            "neutral_c": self.neutral_c,
            "limits": self.supervisor.limits.as_dict(),
            "display_setpoint_c": self.display_hold_c,
            "guard": self.guard,
        }

    def safety(self) -> dict[str, Any]:
        sup = self.supervisor
        return {"state": sup.state.value, "estop": sup.estopped, "faults": sup.faults}

    # -- operations ----------------------------------------------------------------------------
    def estop(self, reason: str = "e-stop", cause: str | None = None) -> None:
        """Latch the e-stop (drives off until `reset`); `cause` also latches that fault cause
        (shown in `safety()["faults"]`), InvalidArgument if it is not a `Cause`."""
        self.supervisor.estop(reason)  # first: whatever follows, the e-stop holds
        if cause is not None:
            try:
                latched = Cause(cause)
            except ValueError:
                known = ", ".join(c.value for c in Cause)
                raise InvalidArgument(
                    f"unknown fault cause {cause!r}; known: {known}", "cause"
                ) from None
            self.supervisor.trip(None, latched, reason)
        self._on_event("estop", reason=reason, tick=self.loop.ticks + 1)

    def reset(self) -> bool:
        """Clear a latched trip if the supervisor allows it; on success restart the controller
        and the display hold from zero. Returns whether the latch was cleared."""
        ok = self.supervisor.reset()
        if ok:
            self.controller.reset()
            if self._hold is not None:
                self._hold.reset()
        self._on_event("reset", ok=ok, tick=self.loop.ticks + 1)
        return ok

    def set_control(
        self,
        coupling: str | None = None,
        gains: Mapping[str, Any] | None = None,
        neutral_c: float | None = None,
        guard: bool | None = None,
    ) -> None:
        """Coupling, gains, neutral setpoint and passivity guard at once, all or nothing, one
        "mode" event.

        A new `coupling` builds a fresh controller (integrators from zero) with `gains`, else
        the gains in force; `gains` or `neutral_c` alone update the current controller
        without a bump; `guard` switches a station's exergy guard (NotSupported on one host).
        None leaves a value as it is."""
        if guard is not None and self.guard is None:
            raise NotSupported("the passivity guard runs on a station of two (--role)", "guard")
        neutral = self.neutral_c if neutral_c is None else self._neutral(neutral_c)
        if coupling is not None and coupling != self.coupling:
            self.loop.controller = self._build(
                coupling, gains if gains is not None else self.gains, neutral
            )
            self.coupling = coupling
        else:
            if gains is not None:
                try:
                    self.controller.set_gains(gains)
                except (ValueError, TypeError, KeyError) as exc:
                    raise InvalidArgument(str(exc), "gains") from exc
            if neutral != self.neutral_c:
                self.controller.set_neutral(neutral)
        if gains is not None:
            self.gains = gains
        self.neutral_c = neutral
        if guard is not None and guard != self.guard:
            self.guard = guard
            self._apply_guard(self.controller)
        self._on_event("mode", **self.control_state())

    def set_coupling(self, coupling: str, gains: Mapping[str, Any] | None = None) -> None:
        """A fresh controller for `coupling`, with `gains` or the gains in force."""
        self.set_control(coupling=coupling, gains=gains)

    def set_gains(self, gains: Mapping[str, Any]) -> None:
        """Change the current controller's gains without a bump (loop -> {kp, ki, kd, tau_d_s})."""
        self.set_control(gains=gains)

    def set_neutral(self, neutral_c: float) -> None:
        """The neutral (adaptation) setpoint, C (29-35, limits.check_neutral)."""
        self.set_control(neutral_c=neutral_c)

    def set_limits(self, **fields: float) -> SafetyLimits:
        """New operating limits (start-up-only fields refused); the limits now in force."""
        sup = self.supervisor
        try:
            new = sup.limits.with_operating(**fields)
            sup.set_limits(new)
        except LimitsError as exc:
            raise InvalidArgument(str(exc), exc.field) from exc
        self._on_event("limits", limits=new.as_dict())
        return new

    def hold_display(self, temp_c: float | None) -> None:
        """Hold the display face at `temp_c` (inside the display limits in force; the caller
        ramps it); None hands the display back to the coupling, whose neutral regulation
        ramps from where the display is."""
        loop = self.loop
        if temp_c is None:
            if self._hold is not None:
                self._hold = None
                loop.master_override = None
                self.controller.reset()
                self._on_event("display_setpoint", temp_c=None)
            return
        if not math.isfinite(temp_c):
            raise InvalidArgument(
                f"temp_c must be a finite number or null, got {temp_c!r}", "temp_c"
            )
        limits = self.supervisor.limits
        lo, hi = float(limits.display_min_c), float(limits.display_max_c)
        if not lo <= temp_c <= hi:
            raise InvalidArgument(
                f"{temp_c:g} C is outside the display limits in force {lo:g}-{hi:g} C", "temp_c"
            )
        if self._hold is not None:
            self._hold.set(temp_c)
            return
        gains = self.controller.gains
        hold_gains = gains.master_temp if isinstance(gains, CouplingGains) else DEFAULT_HOLD_GAINS
        self._hold = DisplayHold(temp_c, self.rate_hz, hold_gains)
        loop.master_override = self._hold
        self._on_event("display_setpoint", temp_c=float(temp_c))

    def touch(self, material: Material | str, object_temp_c: float) -> str:
        """The simulated slave touches a fresh object (a catalogue name or a `Material`) at
        `object_temp_c`, C. NotSupported on hardware. Returns the material's name."""
        board = self._sim_board()
        if isinstance(material, str):
            try:
                material = get_material(material)
            except KeyError as exc:
                raise InvalidArgument(f"unknown material {material!r}", "material") from exc
        if not math.isfinite(object_temp_c):
            raise InvalidArgument(
                f"object_temp_c {object_temp_c!r} is not a number", "object_temp_c"
            )
        try:
            board.touch(material, object_temp_c)
        except ValueError as exc:
            raise InvalidArgument(str(exc), "object_temp_c") from exc
        self._on_event("touch", material=material.name, object_temp_c=object_temp_c)
        return material.name

    def prepare(self, materials: list[Material | str]) -> int:
        """Announce objects later `touch`es will use, so their plant matrices are computed in
        the simulator's worker process, not inside a tick (drivers/sim/prepare.py). Returns how
        many were queued; NotSupported on hardware; nothing queued on an unknown name."""
        board = self._sim_board()
        for material in materials:
            if isinstance(material, str) and material not in MATERIALS:
                raise InvalidArgument(f"unknown material {material!r}", "materials")
        return board.prepare(materials)

    def release(self) -> None:
        """The simulated slave lets go of its object. NotSupported on hardware."""
        self._sim_board().release()
        self._on_event("release")

    # -- helpers -------------------------------------------------------------------------------
    def _build(self, coupling: str, gains: Any, neutral_c: float) -> Controller:
        try:
            controller = self._factory(
                coupling, rate_hz=self.rate_hz, gains=gains, neutral_c=neutral_c
            )
        except (ValueError, TypeError, KeyError) as exc:
            raise InvalidArgument(str(exc), "coupling" if gains is None else "gains") from exc
        self._apply_guard(controller)
        return controller

    def _apply_guard(self, controller: Controller) -> None:
        """A station's split coupling has `set_guard` (server/remote/coupling.py); the others
        (one host, `none`, the one-host renderings on a station) have no guard to switch."""
        set_guard = getattr(controller, "set_guard", None)
        if self.guard is not None and set_guard is not None:
            set_guard(self.guard)

    @staticmethod
    def _neutral(neutral_c: float) -> float:
        try:
            return check_neutral(neutral_c)
        except LimitsError as exc:
            raise InvalidArgument(str(exc), "neutral_c") from exc

    def _sim_board(self) -> SimBoard:
        """The simulator whose robot finger touches the virtual objects: the all-simulated
        station's board, or the one behind a hybrid station's `VirtualSlaveBoard`."""
        for board in self.loop.boards:
            if isinstance(board, SimBoard):
                return board
            if isinstance(board, VirtualSlaveBoard):
                return board.sim
        raise NotSupported("touch/release need the simulator's robot finger", "mode")
