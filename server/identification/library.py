"""The lab's own object library on disk: `<data_dir>/identification/library.json`.

A lab that measured its own objects (each touched under a declared object temperature, so the
effusivity is pinned to ~1-2 %: `classifier.CALIBRATED_REL_SD`) classifies against them instead
of the handbook catalogue, whose values for one named material scatter by ~8 % (REFERENCES
sec. 1). The file is `classifier.library_from_json`'s format, a JSON list of

    {"name": str, "group": one of classifier.OBJECT_GROUPS,
     "effusivity": W s^0.5 m^-2 K^-1 (> 0), "rel_sd": relative sd, 0 < rel_sd < 1}

When the file is absent the identifier uses the handbook catalogue. A file that cannot be used
(not JSON, a bad row, an unknown group, a duplicate name, an empty list) raises `LibraryError`:
the server logs it and uses the handbook, and never overwrites it (the lab fixes or removes it).
Writes are atomic (a temp file in the same directory, fsync, rename); saving an empty library
removes the file (back to the handbook).

It sits beside the station calibrations (`<station>.json`, server.identification.calibration),
so "library" is not a station name (server.settings refuses it). Imports: the standard library,
the classifier and `files` (atomic writes).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from server.identification.classifier import (
    OBJECT_GROUPS,
    UNKNOWN,
    Candidate,
    Classifier,
    library_from_json,
)
from server.identification.errors import InvalidArgument
from server.identification.files import write_atomically

LIBRARY_FILE = "library.json"
#: The station name that would collide with the library file.
RESERVED_STATION = LIBRARY_FILE.removesuffix(".json")
MAX_NAME_CHARS = 64


class LibraryError(InvalidArgument):
    """The library file exists but cannot be used (the message says why, with its path)."""


def library_path(data_dir: Path) -> Path:
    return Path(data_dir) / "identification" / LIBRARY_FILE


def check_candidates(candidates: Sequence[Candidate]) -> tuple[Candidate, ...]:
    """The library's own rules beyond `Candidate`'s: known groups, unique non-reserved names."""
    seen: set[str] = set()
    for c in candidates:
        if not c.name.strip() or len(c.name) > MAX_NAME_CHARS:
            raise LibraryError(f"object name {c.name!r}: use 1-{MAX_NAME_CHARS} characters")
        if c.name == UNKNOWN:
            raise LibraryError(f"{UNKNOWN!r} is the classifier's own answer, not an object name")
        if c.group not in OBJECT_GROUPS:
            raise LibraryError(
                f"{c.name}: group {c.group!r} is not one of {', '.join(OBJECT_GROUPS)}"
            )
        if c.name in seen:
            raise LibraryError(f"object {c.name!r} appears twice")
        seen.add(c.name)
    return tuple(candidates)


def load_library(data_dir: Path | None) -> tuple[Candidate, ...] | None:
    """The lab's objects, or None when there is no library file. Raises LibraryError."""
    if data_dir is None:
        return None
    path = library_path(data_dir)
    if not path.exists():
        return None
    try:
        candidates = library_from_json(path)
        if not candidates:
            raise LibraryError("the list is empty")
        return check_candidates(candidates)
    except ValueError as exc:
        raise LibraryError(f"{path}: {exc}") from exc


def candidate_dict(c: Candidate) -> dict[str, Any]:
    return {"name": c.name, "group": c.group, "effusivity": c.effusivity, "rel_sd": c.rel_sd}


def save_library(data_dir: Path, candidates: Sequence[Candidate]) -> Path | None:
    """Write atomically and return the path; an empty library removes the file (None)."""
    path = library_path(data_dir)
    rows = check_candidates(candidates)
    if not rows:
        path.unlink(missing_ok=True)
        return None
    text = json.dumps([candidate_dict(c) for c in rows], indent=1) + "\n"
    return write_atomically(path, text, ".library-")


def classifier_for(candidates: Sequence[Candidate] | None) -> Classifier:
    """A classifier over the lab's objects, or over the handbook catalogue (None or empty)."""
    return Classifier(candidates) if candidates else Classifier()
