"""`teletherm board-check`: a conformance test of a board against docs/protocol.md, over its
serial port. Imports pyserial and drivers.protocol only (never server.*)."""
