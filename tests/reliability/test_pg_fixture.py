"""The `db_url` fixture really gives a fresh, isolated database on each backend."""

from __future__ import annotations

import sqlalchemy as sa


def test_db_url_is_fresh_and_writable(db_url: str) -> None:
    engine = sa.create_engine(db_url)
    try:
        with engine.begin() as conn:
            # A fresh database: no tables from any earlier test.
            assert sa.inspect(conn).get_table_names() == []
            conn.execute(sa.text("CREATE TABLE probe (id INTEGER PRIMARY KEY, v TEXT)"))
            conn.execute(sa.text("INSERT INTO probe (id, v) VALUES (1, 'x')"))
        with engine.connect() as conn:
            assert conn.execute(sa.text("SELECT v FROM probe")).scalar_one() == "x"
            if db_url.startswith("postgresql"):
                version = conn.execute(sa.text("SHOW server_version")).scalar_one()
                assert int(str(version).split(".")[0]) >= 13
    finally:
        engine.dispose()
