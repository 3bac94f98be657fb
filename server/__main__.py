"""`python -m server` is the `teletherm` command."""

from server.cli import main

raise SystemExit(main())
