"""The suite's tiers (a pytest plugin, loaded by tests/conftest.py).

Markers (declared in pyproject.toml):

- `process`  starts a real `teletherm serve` (or another long-lived process) where the process is
             the point: signals, kill -9, the CLI, the loop keeping real time. Enforced: starting a
             `ServerProcess` from a test without the marker fails that test (`require_marker`).
- `browser`  drives the pages in headless Chromium (also a `process`: the pages need a server).
- `postgres` needs a PostgreSQL server.
- `slow`     a longer soak or sweep.

A fixture that starts such a thing is declared with `@tier("process")` (beneath
`@pytest.fixture`): every test that uses it, however indirectly, gets the marker at collection.

`make check` runs everything else (unit tests and in-process contract tests):
`pytest -m "not process and not browser and not postgres and not slow"` (CHECK_MARKERS);
`make test` runs the whole suite.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import TypeVar

import pytest

F = TypeVar("F", bound=Callable[..., object])

#: The marker expression `make check` selects with (the fast tier).
CHECK_MARKERS = "not process and not browser and not postgres and not slow"

_current: pytest.Item | None = None
_TIER_ATTR = "__teletherm_tier__"


def tier(name: str) -> Callable[[F], F]:
    """Declare that a fixture puts its users in tier `name` (`process`, `browser`, ...)."""

    def mark(fn: F) -> F:
        setattr(fn, _TIER_ATTR, name)
        return fn

    return mark


@pytest.hookimpl(tryfirst=True)  # before `-m` deselects
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None:
            continue
        for name in item.fixturenames:
            for fixturedef in info.name2fixturedefs.get(name, ()):
                marker = getattr(fixturedef.func, _TIER_ATTR, None)
                if marker is not None and item.get_closest_marker(marker) is None:
                    item.add_marker(marker)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    global _current
    _current = item
    try:
        return (yield)
    finally:
        _current = None


def require_marker(name: str, what: str) -> None:
    """Fail the running test unless it carries marker `name` (so the tiers stay honest: a test
    that starts a process cannot slip into `make check`). Outside pytest this does nothing."""
    item = _current
    if item is None:
        return
    if item.get_closest_marker(name) is None and item.get_closest_marker("browser") is None:
        pytest.fail(
            f"{item.nodeid} starts {what} but is not marked `{name}`: add "
            f"`pytestmark = pytest.mark.{name}` (or @pytest.mark.{name}) so `make check` skips it",
            pytrace=False,
        )
