"""The trial state machine: prepare -> wait for contact -> stimulus -> response -> inter-trial.

Sans-I/O (STYLE principle 3): `TrialMachine` is fed events — `start`, `confirm` (the
experimenter placed the object), `contact(bool)`, `answer`, `tick(now_ns)` — and returns
`Effect`s for the runner to carry out (present a virtual object, withdraw it, show the prompt,
set the display...). It never sleeps, never reads a clock: every call carries `now_ns` (the
host's monotonic clock, ns). Each state change is appended to `transitions` as it happens.

Interval trials (N-AFC, same-different, identification, levels), per interval i:
    PREPARING(i)   physical: wait for the experimenter's confirm; virtual: present (after
                   `interval_gap_s` for the second and later intervals)
    WAITING_CONTACT(i)   until the loop reports contact (a virtual object is touched at once)
    STIMULUS(i)    for `stimulus_window_s` from contact; then withdraw; the next interval, or
    RESPONSE       prompt shown; the answer (or `response_timeout_s`) ends it
    INTER_TRIAL    for `iti_s`, then COMPLETE.
Ramp trials (method of limits): PREPARING holds the display at baseline for `adapt_s`;
STIMULUS ramps it (the prompt, a single "stop", is shown from the ramp's start) until the answer
or the cut-off; INTER_TRIAL returns to baseline at the return rate, then waits `iti_s`.

Terminal states: COMPLETE, SKIPPED, ABORTED (also used for "repeat": the runner re-presents).
Any event in a state that does not expect it is ignored and returns no effects (a late contact
bounce, a double click), except `answer` outside RESPONSE/ramp-STIMULUS, which raises
`TrialError` (a Conflict), and an answer that is not a choice (InvalidArgument), so that the
API can say so and nothing is silently lost.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from server.experiments.errors import Conflict, InvalidArgument
from server.experiments.plan import PlannedTrial
from server.states import TERMINAL_TRIAL_STATES, TrialState

NS = 1_000_000_000


class TrialError(Conflict):
    """An action the trial cannot take in its current state."""


@dataclass(frozen=True)
class Effect:
    """Something the runner must do. `op` is one of:

    present {stimulus} (virtual: touch it; physical: it is in place); withdraw {};
    instruct {text}; prompt {}; clear_prompt {};
    display {temp_c}; display_release {} (hand the display back to the coupling).
    """

    op: str
    args: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Transition:
    from_state: TrialState
    to_state: TrialState
    mono_ns: int
    cause: str
    interval: int


@dataclass
class Answer:
    answer: str
    value: float | None
    mono_ns: int
    reaction_time_s: float | None  # server-side: prompt shown -> answer received
    timeout: bool = False


class TrialMachine:
    def __init__(self, plan: PlannedTrial) -> None:
        self.plan = plan
        self.state = TrialState.PLANNED
        self.interval = 0
        self.transitions: list[Transition] = []
        self.answer: Answer | None = None
        self.outcome: str | None = None
        self.prompt_ns: int | None = None
        self.contact_ns: int | None = None
        self._deadline_ns: int | None = None
        self._phase_start_ns = 0
        self._ramp_value_c: float | None = None
        self._return_from_c = 0.0

    # -- queries --------------------------------------------------------------------------------
    @property
    def done(self) -> bool:
        return self.state in TERMINAL_TRIAL_STATES

    @property
    def stimulus(self) -> Any:
        return self.plan.stimuli[self.interval] if self.plan.stimuli else None

    @property
    def ramp_setpoint_c(self) -> float | None:
        return self._ramp_value_c

    def _go(self, to: TrialState, now_ns: int, cause: str) -> None:
        self.transitions.append(Transition(self.state, to, now_ns, cause, self.interval))
        self.state = to
        self._phase_start_ns = now_ns
        self._deadline_ns = None

    def _after(self, now_ns: int, seconds: float | None) -> None:
        self._deadline_ns = None if seconds is None else now_ns + round(seconds * NS)

    # -- events ---------------------------------------------------------------------------------
    def start(self, now_ns: int) -> list[Effect]:
        if self.state is not TrialState.PLANNED:
            raise TrialError(f"trial already {self.state.value}")
        return self._prepare(now_ns, "start")

    def _prepare(self, now_ns: int, cause: str) -> list[Effect]:
        self._go(TrialState.PREPARING, now_ns, cause)
        ramp = self.plan.ramp
        if ramp is not None:
            self._ramp_value_c = ramp.baseline_c
            self._after(now_ns, ramp.adapt_s)
            return [
                Effect("display", {"temp_c": ramp.baseline_c}),
                Effect("instruct", {"text": f"{ramp.direction} ramp: finger on the display"}),
            ]
        stim = self.stimulus
        if stim.type == "physical":
            return [Effect("instruct", {"text": stim.instruction(), "confirm": True})]
        effects = [Effect("instruct", {"text": stim.instruction()})]
        if self.interval > 0 and self.plan.interval_gap_s > 0:
            self._after(now_ns, self.plan.interval_gap_s)  # the gap between intervals
            return effects
        return effects + self._wait_contact(now_ns, "virtual object ready", present=True)

    def _wait_contact(self, now_ns: int, cause: str, present: bool) -> list[Effect]:
        self._go(TrialState.WAITING_CONTACT, now_ns, cause)
        self._after(now_ns, self.plan.contact_timeout_s)
        return [Effect("present", {"stimulus": self.stimulus})] if present else []

    def confirm(self, now_ns: int) -> list[Effect]:
        """The experimenter placed the physical object."""
        if self.state is not TrialState.PREPARING or self.plan.ramp is not None:
            raise TrialError(f"nothing to confirm while {self.state.value}")
        if self.stimulus.type != "physical":
            return []
        # "present" for a physical object: it is in place (the runner touches nothing, but
        # tells the identifier its stated temperature).
        return self._wait_contact(now_ns, "experimenter confirmed", present=True)

    def contact(self, touching: bool, now_ns: int) -> list[Effect]:
        if touching and self.state is TrialState.WAITING_CONTACT:
            self.contact_ns = self.contact_ns or now_ns
            self._go(TrialState.STIMULUS, now_ns, "contact")
            self._after(now_ns, self.plan.stimulus_window_s)
        return []

    def answer_given(self, answer: str, now_ns: int, value: float | None = None) -> list[Effect]:
        ramp_stop = self.plan.ramp is not None and self.state is TrialState.STIMULUS
        if self.state is not TrialState.RESPONSE and not ramp_stop:
            raise TrialError(f"no answer expected while {self.state.value}")
        if answer not in {c.value for c in self.plan.choices}:
            raise InvalidArgument(f"answer {answer!r} is not one of the choices")
        if ramp_stop and value is None:
            value = self._ramp_value_c
        rt = None if self.prompt_ns is None else (now_ns - self.prompt_ns) / NS
        self.answer = Answer(answer, value, now_ns, rt)
        self.outcome = "stopped" if ramp_stop else "answered"
        return self._inter_trial(now_ns, "answer")

    def tick(self, now_ns: int) -> list[Effect]:
        """Advance on time: ends windows, ramps the display, times out."""
        ramp = self.plan.ramp
        if ramp is not None and self.state is TrialState.STIMULUS:
            self._ramp_value_c = ramp.setpoint_c((now_ns - self._phase_start_ns) / NS)
            if self._ramp_value_c == ramp.cutoff_c:
                self.outcome = "cutoff"
                last = Effect("display", {"temp_c": ramp.cutoff_c})
                return [last, *self._inter_trial(now_ns, "cut-off reached")]
            return [Effect("display", {"temp_c": self._ramp_value_c})]
        returning: list[Effect] = []
        if ramp is not None and self.state is TrialState.INTER_TRIAL and self._returning(now_ns):
            returning = [Effect("display", {"temp_c": self._ramp_value_c})]
        if self._deadline_ns is None or now_ns < self._deadline_ns:
            return returning
        return returning + self._on_deadline(now_ns)

    def _on_deadline(self, now_ns: int) -> list[Effect]:
        ramp = self.plan.ramp
        state = self.state
        if state is TrialState.PREPARING and ramp is not None:
            self._go(TrialState.STIMULUS, now_ns, "adapted")
            self.prompt_ns = now_ns
            return [Effect("prompt")]
        if state is TrialState.PREPARING:
            return self._wait_contact(now_ns, "interval gap ended", present=True)
        if state is TrialState.WAITING_CONTACT:
            self.outcome = "no_contact"
            return self.skip(now_ns, "no contact in time")
        if state is TrialState.STIMULUS:
            effects = [Effect("withdraw")]
            if self.interval + 1 < len(self.plan.stimuli):
                self.interval += 1
                return effects + self._prepare(now_ns, "window ended")
            self._go(TrialState.RESPONSE, now_ns, "window ended")
            self.prompt_ns = now_ns
            self._after(now_ns, self.plan.response_timeout_s)
            return [*effects, Effect("prompt")]
        if state is TrialState.RESPONSE:
            self.outcome = "timeout"
            self.answer = None
            return self._inter_trial(now_ns, "no answer in time")
        if state is TrialState.INTER_TRIAL:
            self._go(TrialState.COMPLETE, now_ns, "inter-trial interval ended")
            return [Effect("display_release")] if ramp is not None else []
        return []

    def _returning(self, now_ns: int) -> bool:
        ramp = self.plan.ramp
        assert ramp is not None
        if self._ramp_value_c is None or self._ramp_value_c == ramp.baseline_c:
            return False
        elapsed_s = (now_ns - self._phase_start_ns) / NS
        sign = 1.0 if self._ramp_value_c < ramp.baseline_c else -1.0
        step = sign * ramp.return_rate_c_per_s * elapsed_s
        start = self._return_from_c
        value = start + step
        if (sign > 0 and value >= ramp.baseline_c) or (sign < 0 and value <= ramp.baseline_c):
            value = ramp.baseline_c
        self._ramp_value_c = value
        return True

    def _inter_trial(self, now_ns: int, cause: str) -> list[Effect]:
        effects = [Effect("clear_prompt")]
        ramp = self.plan.ramp
        self._go(TrialState.INTER_TRIAL, now_ns, cause)
        if ramp is not None:
            self._return_from_c = self._ramp_value_c or ramp.baseline_c
            back_s = abs(self._return_from_c - ramp.baseline_c) / ramp.return_rate_c_per_s
            self._after(now_ns, back_s + self.plan.iti_s)
        else:
            self._after(now_ns, self.plan.iti_s)
        return effects

    # -- experimenter actions ---------------------------------------------------------------------
    def skip(self, now_ns: int, cause: str = "skipped by the experimenter") -> list[Effect]:
        return self._end(TrialState.SKIPPED, now_ns, cause, self.outcome or "skipped")

    def abort(self, now_ns: int, cause: str = "aborted", outcome: str = "aborted") -> list[Effect]:
        return self._end(TrialState.ABORTED, now_ns, cause, outcome)

    def interrupt(self, now_ns: int, cause: str = "server shutting down") -> list[Effect]:
        return self._end(TrialState.INTERRUPTED, now_ns, cause, "interrupted")

    def cut_short(self, now_ns: int, cause: str) -> list[Effect]:
        """End the inter-trial interval now: the stimulus was rendered and the answer (or its
        timeout) is in, so the trial completes with its outcome (a safety hold, holds.py)."""
        if self.state is not TrialState.INTER_TRIAL:
            raise TrialError(f"no inter-trial interval to cut short while {self.state.value}")
        self._go(TrialState.COMPLETE, now_ns, cause)
        return [Effect("display_release")] if self.plan.ramp is not None else []

    def _end(self, to: TrialState, now_ns: int, cause: str, outcome: str) -> list[Effect]:
        if self.done:
            return []
        was = self.state
        self.outcome = outcome
        self._go(to, now_ns, cause)
        effects: list[Effect] = []
        if was in (TrialState.WAITING_CONTACT, TrialState.STIMULUS) and self.plan.ramp is None:
            effects.append(Effect("withdraw"))
        if was is TrialState.RESPONSE or (
            self.plan.ramp is not None and was is TrialState.STIMULUS
        ):
            effects.append(Effect("clear_prompt"))
        if self.plan.ramp is not None:
            effects.append(Effect("display_release"))
        return effects
