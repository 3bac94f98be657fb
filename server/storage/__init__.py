"""Persistence: SQLAlchemy models, engine/session set-up, sample recorder, exports."""
