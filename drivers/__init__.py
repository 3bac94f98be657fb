"""The hardware boundary: board interface, wire protocol, serial driver, emulator, simulator.

Knows nothing of `server` (enforced by import-linter).
"""
