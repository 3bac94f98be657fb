"""Wire protocol between host and Peltier board: sans-I/O framing, CRC and message codec."""
