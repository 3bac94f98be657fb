"""Subcommands of `teletherm`; each module exposes `register(subparsers)`."""
