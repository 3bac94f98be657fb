"""The trial state machine, driven by hand with a fake clock (no sleeping)."""

from __future__ import annotations

from itertools import pairwise

import pytest

from server.experiments.definitions import load_definition
from server.experiments.errors import InvalidArgument
from server.experiments.protocols import ExperimentProtocol
from server.experiments.trial import NS, TrialError, TrialMachine
from server.states import TrialState as S


def plan(definition: dict, **timing: float):  # type: ignore[no-untyped-def]
    d = load_definition(
        {
            **definition,
            "timing": {"stimulus_window_s": 2.0, "iti_s": 1.0, "interval_gap_s": 0.5, **timing},
        }
    )
    trial = ExperimentProtocol(d, seed=0).next_stimulus()
    assert trial is not None
    return trial


V2AFC = {
    "kind": "nafc",
    "name": "n",
    "conditions": [
        {
            "name": "c",
            "target": {"type": "virtual", "material": "copper"},
            "foils": [{"type": "virtual", "material": "oak"}],
        }
    ],
}
P2AFC = {
    "kind": "nafc",
    "name": "n",
    "conditions": [
        {
            "name": "c",
            "target": {"type": "physical", "label": "copper block"},
            "foils": [{"type": "physical", "label": "oak block"}],
        }
    ],
}


def ops(effects):  # type: ignore[no-untyped-def]
    return [e.op for e in effects]


def test_virtual_two_interval_trial() -> None:
    m = TrialMachine(plan(V2AFC))
    t = 1_000 * NS
    assert ops(m.start(t)) == ["instruct", "present"]
    assert m.state is S.WAITING_CONTACT
    assert m.tick(t + 10 * NS) == []  # no contact timeout configured: it waits
    m.contact(True, t + 1 * NS)
    assert m.state is S.STIMULUS
    assert m.tick(t + int(2.9 * NS)) == []
    assert ops(m.tick(t + 3 * NS)) == ["withdraw", "instruct"]  # window over; the gap runs
    assert m.state is S.PREPARING and m.interval == 1
    assert ops(m.tick(t + int(3.5 * NS))) == ["present"]
    m.contact(False, t + int(3.6 * NS))  # a release bounce is ignored
    m.contact(True, t + 4 * NS)
    assert ops(m.tick(t + 6 * NS)) == ["withdraw", "prompt"]
    assert m.state is S.RESPONSE
    with pytest.raises(InvalidArgument, match="not one of the choices"):
        m.answer_given("3", t + 7 * NS)
    assert ops(m.answer_given("1", t + int(6.75 * NS))) == ["clear_prompt"]
    assert m.answer.reaction_time_s == pytest.approx(0.75)
    with pytest.raises(TrialError):
        m.answer_given("1", t + 7 * NS)  # a double click is refused, not overwritten
    m.tick(t + int(7.75 * NS))
    assert m.state is S.COMPLETE and m.outcome == "answered"
    path = [tr.to_state for tr in m.transitions]
    assert path == [
        S.PREPARING,
        S.WAITING_CONTACT,
        S.STIMULUS,
        S.PREPARING,
        S.WAITING_CONTACT,
        S.STIMULUS,
        S.RESPONSE,
        S.INTER_TRIAL,
        S.COMPLETE,
    ]
    assert all(b.mono_ns >= a.mono_ns for a, b in pairwise(m.transitions))


def test_physical_needs_confirm_and_skip_withdraws() -> None:
    m = TrialMachine(plan(P2AFC))
    effects = m.start(0)
    assert effects[0].args["confirm"] and "block" in effects[0].args["text"]
    m.contact(True, 1)  # contact before the confirm does not start the window
    assert m.state is S.PREPARING
    assert ops(m.confirm(2)) == ["present"]  # in place: the runner declares its temperature
    m.contact(True, 3)
    assert m.state is S.STIMULUS
    assert ops(m.skip(4)) == ["withdraw"]
    assert m.state is S.SKIPPED and m.done and m.skip(5) == []


def test_timeouts() -> None:
    m = TrialMachine(plan(V2AFC, contact_timeout_s=1.0))
    m.start(0)
    m.tick(NS)
    assert m.state is S.SKIPPED and m.outcome == "no_contact"
    m = TrialMachine(plan(V2AFC, response_timeout_s=1.0))
    m.start(0)
    m.contact(True, 0)
    m.tick(2 * NS)
    m.tick(int(2.5 * NS))
    m.contact(True, int(2.5 * NS))
    m.tick(int(4.5 * NS))
    assert m.state is S.RESPONSE
    m.tick(int(5.5 * NS))
    assert m.state is S.INTER_TRIAL and m.outcome == "timeout" and m.answer is None


def test_ramp_stop_and_cutoff() -> None:
    mol = {
        "kind": "method_of_limits",
        "name": "m",
        "adapt_s": 1.0,
        "ramp_rate_c_per_s": 1.0,
        "return_rate_c_per_s": 2.0,
        "cutoff_cold_c": 28.0,
        "ramps": [{"direction": "cold"}],
    }
    m = TrialMachine(plan(mol))
    assert m.start(0)[0].args == {"temp_c": 32.0}
    assert ops(m.tick(NS)) == ["prompt"]  # adapted; the ramp starts
    effects = m.tick(int(2.5 * NS))
    assert effects[0].args["temp_c"] == pytest.approx(30.5)
    m.answer_given("stop", int(2.5 * NS))
    assert m.answer.value == pytest.approx(30.5) and m.outcome == "stopped"
    assert m.answer.reaction_time_s == pytest.approx(1.5)
    back = m.tick(int(3.0 * NS))  # returns at 2 C/s
    assert back[0].args["temp_c"] == pytest.approx(31.5)
    assert m.tick(int(3.5 * NS))[0].args["temp_c"] == 32.0  # back at baseline, clamped
    # 0.75 s to return + 1 s ITI after the stop at 2.5 s: complete at 4.25 s
    assert m.tick(int(4.2 * NS)) == [] and m.state is S.INTER_TRIAL
    assert ops(m.tick(int(4.3 * NS))) == ["display_release"]
    assert m.state is S.COMPLETE
    # nobody stops it: the cut-off ends the ramp
    m = TrialMachine(plan(mol))
    m.start(0)
    m.tick(NS)
    m.tick(6 * NS)
    assert m.state is S.INTER_TRIAL and m.outcome == "cutoff" and m.answer is None
