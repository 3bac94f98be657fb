"""The subject's channel: the one message the subject page should show now, and its changes.

The runner `publish`es a small dict — a prompt (question, choices, confidence scale, an opaque
`prompt_id`), "wait" between trials, or "done" — and subject connections `wait_change` for the
next version. The messages carry NOTHING about the stimulus: no material, temperature, label,
condition, correct answer or telemetry (`SUBJECT_KEYS` is the whole vocabulary; `publish`
refuses anything else, so a later edit cannot leak by accident).

Lives on the server's event loop; no I/O.
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Any

SUBJECT_KEYS = frozenset(
    {"type", "prompt_id", "question", "choices", "confidence", "trial_number", "message", "version"}
)
CHOICE_KEYS = frozenset({"value", "label"})


class SubjectChannel:
    def __init__(self) -> None:
        self.version = 0
        self.message: dict[str, Any] = {"type": "wait", "message": "please wait", "version": 0}
        self._changed = asyncio.Event()

    def publish(self, message: dict[str, Any]) -> None:
        extra = set(message) - SUBJECT_KEYS
        for choice in message.get("choices") or []:
            extra |= set(choice) - CHOICE_KEYS
        if extra:
            raise ValueError(f"not for the subject's eyes: {sorted(extra)}")
        self.version += 1
        self.message = {**message, "version": self.version}
        self._changed.set()
        self._changed = asyncio.Event()

    async def wait_change(self, after_version: int, timeout_s: float) -> dict[str, Any]:
        """The current message once its version exceeds `after_version` (or at the timeout)."""
        if self.version > after_version:
            return self.message
        event = self._changed
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(event.wait(), timeout_s)
        return self.message
