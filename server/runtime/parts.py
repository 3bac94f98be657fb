"""What the control process is built from: boards, controller and supervisor, from a `LoopSpec`.

The control process is a second composition root (the first is `server.app`): it runs in its
own interpreter, so it builds its parts itself from a JSON-able spec. The boards and the
controller come from factories named `"module:attribute"`, so a test or a bench can substitute
one without patching (tests/reliability/slow_controller.py does); the defaults are the real parts:

- boards: `build_boards(spec)` — the simulator (`drivers.sim.board.SimBoard` over a `Plant`)
  when no port is given, else `drivers.serial_board.SerialBoard` on the master/slave ports
  (one board when both sides are on the same port, or a two-channel board on a lone
  `master_port`); a one-channel master board on a lone `master_port` gets the simulator's
  robot finger (`drivers.sim.slave_board.VirtualSlaveBoard`) as its slave: "hybrid".
- controller: `server.control.schemes.make_controller(coupling, rate_hz, gains, neutral_c)`.
- supervisor: `build_supervisor(spec)` — `Supervisor(SafetyLimits(**spec.limits), rate_hz)`
  (always the real one: the supervisor is not a part to substitute).

The controller, supervisor, display hold and coupling state live in a
`server.control.session.ControlSession`, which the control process builds from these parts.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from drivers.base import Board, Side
from server.control.limits import SafetyLimits
from server.control.supervisor import Supervisor

if TYPE_CHECKING:
    from drivers.sim.board import SimBoard


@dataclass(slots=True)
class LoopSpec:
    """Everything the control process needs, as plain JSON-able values."""

    rate_hz: float = 1000.0
    spin_us: float = 200.0
    realtime: bool = True  # try SCHED_FIFO (needs root or CAP_SYS_NICE); else SCHED_OTHER, logged
    rt_priority: int = 50
    publish_period_s: float = 0.005  # sample batches to the server this often
    stats_period_s: float = 0.25
    stats_window_s: float = 5.0
    #: The tick trace's shared-memory file (server.runtime.tracefile; the server names it) and
    #: how many seconds of ticks it keeps; a tick at least `trace_late_us` late gets a cause
    #: (None: a tenth of the period).
    #: Real-time set-up (server.runtime.realtime): the loop's CPU ("auto", "none" or a number),
    #: mlockall with a pre-faulted heap, and a spin window chosen from the measured wake-ups
    #: (`spin_us` is then its maximum).
    cpu: str = "auto"
    mlock: bool = True
    spin_adapt: bool = True
    trace_path: str | None = None
    trace_s: float = 60.0
    trace_late_us: float | None = None
    master_port: str | None = None
    slave_port: str | None = None
    baudrate: int | None = None
    seed: int = 0
    coupling: str = "none"
    gains: dict[str, Any] | None = None
    neutral_c: float = 32.0
    #: a station's exergy passivity guard (server/control/session.py); None on one host
    guard: bool | None = None
    limits: dict[str, float] = field(default_factory=dict)
    boards_factory: str = "server.runtime.parts:build_boards"
    controller_factory: str = "server.control.schemes:make_controller"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LoopSpec:
        return cls(**data)

    @property
    def simulated(self) -> bool:
        return self.master_port is None and self.slave_port is None


def resolve(name: str) -> Callable[..., Any]:
    """Import `"package.module:attribute"`."""
    module_name, _, attr = name.partition(":")
    if not attr:
        raise ValueError(f"factory {name!r} is not of the form 'module:attribute'")
    obj = getattr(importlib.import_module(module_name), attr)
    if not callable(obj):
        raise TypeError(f"factory {name!r} is not callable")
    return obj  # type: ignore[no-any-return]


def build_boards(spec: LoopSpec) -> Sequence[Board]:
    """The real boards: the simulator, or serial boards on the given ports.

    Serial boards are returned not yet connected, except the one on a lone `master_port`: it is
    connected here to learn its sides. A two-channel board there carries both sides, as before;
    a one-channel master board gets the simulator's robot finger as its slave
    (`drivers.sim.slave_board.VirtualSlaveBoard`, the "hybrid" station: virtual objects on a
    real display)."""
    if spec.simulated:
        return [_simulator(spec)]
    from drivers.serial_board import SerialBoard

    kwargs: dict[str, Any] = {}
    if spec.baudrate is not None:
        kwargs["baudrate"] = spec.baudrate
    ports = [p for p in (spec.master_port, spec.slave_port) if p]
    if len(ports) == 2 and ports[0] != ports[1]:
        return [SerialBoard(ports[0], **kwargs), SerialBoard(ports[1], **kwargs)]
    board = SerialBoard(ports[0], **kwargs)
    if spec.slave_port or spec.master_port is None:
        return [board]
    board.connect()  # the runtime's connect is then a no-op
    if Side.SLAVE in board.info.sides:
        return [board]
    from drivers.sim.slave_board import VirtualSlaveBoard

    return [board, VirtualSlaveBoard(_simulator(spec))]


def _simulator(spec: LoopSpec) -> SimBoard:
    from drivers.sim.board import SimBoard
    from drivers.sim.plant import Plant, PlantConfig

    board = SimBoard(Plant(PlantConfig(), seed=spec.seed))
    # the worker that computes a new virtual object's physics off the tick starts now
    # (~1.5 s, in the background), so a session's first objects find it ready
    board.start_preparer()
    return board


def station_mode(spec: LoopSpec, boards: Sequence[Board]) -> str:
    """What the station is (health's `mode`): "sim" (all simulator), "hybrid" (a real display
    and the simulator's robot finger) or "hardware"."""
    if spec.simulated:
        return "sim"
    from drivers.sim.slave_board import VirtualSlaveBoard

    return "hybrid" if any(isinstance(b, VirtualSlaveBoard) for b in boards) else "hardware"


def build_supervisor(spec: LoopSpec) -> Supervisor:
    return Supervisor(SafetyLimits(**spec.limits), rate_hz=spec.rate_hz)
