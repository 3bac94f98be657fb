"""The control runtime: PID, four-channel couplings, safety supervisor, the loop.

Pure: imports no FastAPI, SQLAlchemy or pyserial (import-linter contract), so it runs with a fake
clock in tests and inside a dedicated control process in production.
"""
