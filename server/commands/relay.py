"""`teletherm relay`: a faulty network between a master and a slave station, on one machine.

    teletherm relay --upstream http://127.0.0.1:8001 --port 8002 --delay-ms 200 --jitter-ms 20 \\
        --loss 0.01
    teletherm serve --role master --slave http://127.0.0.1:8002

Prints `relay: listening on HOST:PORT -> UPSTREAM` once ready, and its counters when stopped
(SIGINT/SIGTERM). SIGSTOP pulls the link (silent, connections open); SIGCONT restores it.
server/remote/relay.py has the model.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import signal
from typing import Any


def register(sub: Any) -> None:
    parser = sub.add_parser(
        "relay",
        help="relay a master-slave link with delay, jitter, loss and reordering (tests, demos)",
        description="relay a master-slave link with delay, jitter, loss and reordering.",
    )
    parser.add_argument("--upstream", required=True, metavar="URL", help="the slave station")
    parser.add_argument("--host", default="127.0.0.1", help="listen address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=0, help="listen port (default: any free)")
    parser.add_argument("--delay-ms", type=float, default=0.0, help="one-way delay, ms")
    parser.add_argument("--jitter-ms", type=float, default=0.0, help="+- uniform jitter, ms")
    parser.add_argument("--loss", type=float, default=0.0, help="message loss probability 0-1")
    parser.add_argument("--reorder", type=float, default=0.0, help="hold-back probability 0-1")
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from server.commands.errors import UsageError
    from server.remote.client import link_url
    from server.remote.relay import Relay, RelayConfig

    for name in ("delay_ms", "jitter_ms"):
        if not 0 <= getattr(args, name) <= 60_000:
            raise UsageError(f"--{name.replace('_', '-')} must be 0-60000 ms")
    for name in ("loss", "reorder"):
        if not 0 <= getattr(args, name) <= 1:
            raise UsageError(f"--{name} must be a probability 0-1")
    config = RelayConfig(
        delay_s=args.delay_ms / 1000.0,
        jitter_s=args.jitter_ms / 1000.0,
        loss=args.loss,
        reorder=args.reorder,
        seed=args.seed,
    )
    upstream = link_url(args.upstream)
    relay = Relay(upstream, config)

    async def main() -> None:
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, task.cancel)

        def ready(port: int) -> None:
            print(f"relay: listening on {args.host}:{port} -> {upstream}", flush=True)

        with contextlib.suppress(asyncio.CancelledError):
            await relay.serve(args.host, args.port, ready)

    asyncio.run(main())
    s = relay.stats
    print(
        f"relay: {s.connections} connections, {s.refused} refused, {s.forwarded} forwarded, "
        f"{s.dropped} dropped, {s.held} held back",
        flush=True,
    )
    return 0
