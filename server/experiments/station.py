"""What a session runner needs of the station, and the adapter over the real runtime.

`Station` is the runner's whole view of the hardware side: present/withdraw a virtual object
(the simulated slave touches it), drive the display for a method-of-limits ramp, switch the
coupling for a block, record a trial's samples, and go safe. `RuntimeStation` implements it over
`server.runtime.service.Runtime` (commands to the control process) and
`server.storage.recorder.Recorder`, both duck-typed here so this package stays below the API,
and tells the material identifier (server.identification.subscriber, duck-typed too) the
temperature of the object a trial presents.

Runtime commands used (docs/interfaces.md, "Experiment station"):
    touch {material: name | {name, conductivity, density, specific_heat}, object_temp_c}
    prepare {materials: [material, ...]}      (the next trials' objects; simulator only)
    release {}
    set_control {coupling}
    display_setpoint {temp_c: float | null}   (null hands the display back to the coupling)
"""

from __future__ import annotations

import logging
import time
from typing import Any, Protocol

from drivers.sim.materials import MATERIALS
from server.experiments.errors import ExperimentError
from server.experiments.stimuli import VirtualStimulus
from server.runtime.errors import LoopTimedOut

log = logging.getLogger("teletherm.experiments")
RETRIES = 3


class StationError(ExperimentError):
    """The station refused or failed an action the trial needs."""


class StationTimeout(StationError):
    """The control loop did not answer in time (stalled or starved): the runner pauses the
    session instead of ending it, since the loop may recover (issue 14 item 3)."""


class Station(Protocol):
    async def present(self, stimulus: VirtualStimulus) -> bool | None:
        """Touch the virtual object; True when the station knows the slave now touches it."""
        ...

    async def withdraw(self) -> None: ...
    async def prepare(self, stimuli: list[Any]) -> None:
        """Objects the next trials will present, so the station can get ready for them
        ahead (the simulator computes their physics off the real-time tick). Never raises:
        a station that cannot prepare presents them all the same."""
        ...

    async def declare_object_temperature(self, temp_c: float | None) -> None:
        """The next object's temperature (C) for the identifier's T0 prior, or None (unknown).
        Never raises: identification is optional."""
        ...

    async def set_display(self, temp_c: float) -> None: ...
    async def release_display(self) -> None: ...
    async def set_coupling(self, coupling: str) -> None: ...
    async def start_recording(self, session_id: int, trial_id: int) -> int | None: ...
    async def stop_recording(self) -> None: ...
    async def safe(self) -> None: ...
    def safety_state(self) -> dict[str, Any]:
        """The supervisor's last reported state, `{state, estop, faults}` (cached, never blocks)."""
        ...

    def loop_progress(self) -> dict[str, Any]:
        """Whether the loop ticks (server.runtime.progress: `{state, since_tick_s, reasons...}`;
        `state` "stalled" when its ticks stopped advancing). Cached, never blocks."""
        ...


def material_payload(stimulus: VirtualStimulus) -> str | dict[str, Any]:
    """A catalogue name when the material is in the catalogue, else its properties."""
    if stimulus.effusivity is None and stimulus.material in MATERIALS:
        return str(stimulus.material)
    m = stimulus.to_material()
    return {
        "name": m.name,
        "conductivity": m.conductivity,
        "density": m.density,
        "specific_heat": m.specific_heat,
        "group": m.group,
    }


class RuntimeStation:
    """`Station` over the runtime's command channel and the recorder."""

    def __init__(
        self,
        runtime: Any,
        recorder: Any | None = None,
        timeout_s: float = 5.0,
        identifier: Any | None = None,
    ) -> None:
        self.runtime = runtime
        self.recorder = recorder
        self.identifier = identifier
        # The loop applies a command at its next tick; the wait covers a starved host (a loaded
        # machine can hold a process off the CPU for seconds), not the loop's own latency.
        self.timeout_s = timeout_s

    async def _command(self, op: str, **args: Any) -> dict[str, Any]:
        """A command, tried up to `RETRIES` times when its reply does not come in time.

        Every op used here is safe to repeat (release, touch, set_control, display_setpoint).
        """
        for attempt in range(RETRIES):
            try:
                reply: dict[str, Any] = await self.runtime.command(
                    op, timeout_s=self.timeout_s, **args
                )
                return reply
            except LoopTimedOut as exc:
                stalled = self.loop_progress().get("state") == "stalled"
                if attempt + 1 < RETRIES and not stalled:
                    log.warning("%s: no reply from the loop, retrying", op)
                    continue
                raise StationTimeout(f"{op}: {exc}") from exc
            except Exception as exc:  # refused, loop down, anything: one error for the runner
                raise StationError(f"{op}: {exc}") from exc
        raise StationError(f"{op}: no reply")  # pragma: no cover (the loop above returns)

    async def present(self, stimulus: VirtualStimulus) -> bool:
        """The simulator's slave touches the object at the tick that applies the command."""
        await self._command(
            "touch", material=material_payload(stimulus), object_temp_c=stimulus.temp_c
        )
        return True

    async def withdraw(self) -> None:
        await self._command("release")

    async def prepare(self, stimuli: list[Any]) -> None:
        materials = [material_payload(s) for s in stimuli if isinstance(s, VirtualStimulus)]
        if not materials:
            return
        try:
            await self.runtime.command("prepare", timeout_s=self.timeout_s, materials=materials)
        except Exception as exc:  # hardware (not supported), a busy loop: touch computes then
            log.info("prepare %d objects: %s", len(materials), exc)

    async def declare_object_temperature(self, temp_c: float | None) -> None:
        if self.identifier is None:  # identification is off
            return
        try:
            self.identifier.declare_object_temperature(temp_c)
        except Exception as exc:  # a bad value or a closed identifier must not stop a trial
            log.warning("object temperature %r not declared to the identifier: %s", temp_c, exc)

    async def set_display(self, temp_c: float) -> None:
        await self._command("display_setpoint", temp_c=float(temp_c))

    async def release_display(self) -> None:
        await self._command("display_setpoint", temp_c=None)

    async def set_coupling(self, coupling: str) -> None:
        await self._command("set_control", coupling=coupling)

    async def start_recording(self, session_id: int, trial_id: int) -> int | None:
        if self.recorder is None:
            return None
        return int(await self.recorder.astart(session_id=session_id, trial_id=trial_id))

    async def stop_recording(self) -> None:
        if self.recorder is not None:
            await self.recorder.astop()

    def safety_state(self) -> dict[str, Any]:
        status = self.runtime.status()
        return dict(status.get("safety") or {})

    def loop_progress(self) -> dict[str, Any]:
        progress = getattr(self.runtime, "progress", None)
        if progress is None:
            return {"state": "unknown", "reasons": []}
        return dict(progress.assess(time.monotonic()))

    async def safe(self) -> None:
        """Withdraw any virtual object and hand the display back; never raises."""
        for op, args in (("release", {}), ("display_setpoint", {"temp_c": None})):
            try:
                await self.runtime.command(op, timeout_s=self.timeout_s, **args)
            except Exception as exc:
                log.info("teardown %s: %s", op, exc)
        try:
            await self.stop_recording()
        except Exception as exc:
            log.info("teardown stop_recording: %s", exc)
