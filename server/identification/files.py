"""Atomic writes of the identification's small JSON files (station calibrations, the lab library).

Temp file in the same directory, fsync, rename: a crash or a full disk leaves either the old file
or the new one, never half of either (POSIX rename(2) is atomic within a file system).
Imports the standard library only.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path


def write_atomically(path: Path, text: str, prefix: str = ".tmp-") -> Path:
    """Replace `path` by `text` atomically (its directory is created); returns `path`."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=prefix, suffix=path.suffix)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
