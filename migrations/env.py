"""Alembic environment: runs migrations against teletherm's models (server.storage.models).

The engine comes from `config.attributes["engine"]` when called from `server.storage.db`, else
from `sqlalchemy.url`, else the URL `teletherm` itself would use ($TELETHERM_DB or the data dir).
SQLite gets batch mode ("move and copy"), which is how Alembic alters tables there.
"""

from __future__ import annotations

from typing import Any, Literal

from alembic import context
from sqlalchemy import Engine

from server.storage.db import make_engine, resolve_url
from server.storage.models import Base, UTCDateTime

config = context.config
target_metadata = Base.metadata


def _render_item(type_: str, obj: Any, autogen_context: Any) -> str | Literal[False]:
    """Render teletherm's UTCDateTime as a plain DateTime: migrations never import the models."""
    if type_ == "type" and isinstance(obj, UTCDateTime):
        return "sa.DateTime()"
    return False


def _engine() -> tuple[Engine, bool]:
    engine = config.attributes.get("engine")
    if engine is not None:
        return engine, False
    url = config.get_main_option("sqlalchemy.url") or resolve_url()
    return make_engine(url), True


def run_migrations_offline() -> None:
    url = config.get_main_option("sqlalchemy.url") or resolve_url()
    context.configure(
        url=url,
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=url.startswith("sqlite"),
        render_item=_render_item,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    engine, owned = _engine()
    try:
        with engine.connect() as connection:
            context.configure(
                connection=connection,
                target_metadata=target_metadata,
                render_as_batch=connection.dialect.name == "sqlite",
                compare_type=True,
                render_item=_render_item,
            )
            with context.begin_transaction():
                context.run_migrations()
    finally:
        if owned:
            engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
