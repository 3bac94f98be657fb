"""Reliability, security and deployment tests (issue 8): faults, bad input, access."""
