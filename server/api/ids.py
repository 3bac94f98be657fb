"""Row ids as the API accepts them: positive and within the database's integer.

Every table's id is an `Integer` primary key (server/storage/models.py): 64-bit in SQLite, but
32-bit in PostgreSQL, so an id beyond 2**31 - 1 can name no row in either. A larger one used to
reach the driver (`OverflowError: Python int too large to convert to SQLite INTEGER`, a 500,
issue 14 item 10); declared here, it is a 422 naming the parameter or field, and the OpenAPI
schema says the range (so a client or a fuzzer sees it too).

May import: fastapi, pydantic.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Path, Query
from pydantic import Field

#: The largest id any table can hold (PostgreSQL INTEGER; SQLite's is larger).
MAX_ROW_ID = 2**31 - 1

_RANGE = f"a row id, 1..{MAX_ROW_ID}"

#: A path parameter naming a row: `/api/sessions/{session_id}`.
PathId = Annotated[int, Path(ge=1, le=MAX_ROW_ID, description=_RANGE)]
#: A query parameter naming a row (`?subject_id=`), optional.
QueryId = Annotated[int | None, Query(ge=1, le=MAX_ROW_ID, description=_RANGE)]
#: A body field naming a row (`{"protocol_id": 3}`).
BodyId = Annotated[int, Field(ge=1, le=MAX_ROW_ID, description=_RANGE)]
