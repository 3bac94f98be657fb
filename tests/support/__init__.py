"""The test harness: one way to start a server, one way to wait, and the suite's tiers.

- `server.ServerProcess`: the real `teletherm serve` in a subprocess (its own session, a free
  loopback port, a known token, one log file), for tests where the process is the point: signals,
  kill -9, the CLI, real-time behaviour, the pages in Chromium. Every test that starts one must be
  marked `process` (enforced: `tiers.require_marker`).
- `inprocess.InProcessServer`: the same app (`server.app.create_app`, its lifespan and its real
  control loop) driven in this process through `httpx.ASGITransport`, for HTTP contract tests.
  It answers the same `request`/`get` calls as `ServerProcess`.
- `wait.wait_until`: poll a condition with a generous deadline instead of sleeping.
- `tiers`: the markers (`process`, `browser`, `postgres`, `slow`) and what `make check` runs.
"""
