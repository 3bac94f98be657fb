"""The real-time set-up, read back from the kernel (each case in a fresh interpreter: it changes
the process it runs in). Root may set SCHED_FIFO and mlockall; elsewhere the refusal must be
reported as a warning, never raised."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from server.runtime import realtime


def in_child(code: str) -> dict[str, object]:
    """Run `code` in a fresh interpreter with the control process's malloc environment."""
    out = subprocess.run(
        [sys.executable, "-c", f"import json\nfrom server.runtime import realtime\n{code}"],
        env={**os.environ, **realtime.MALLOC_ENV},
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def test_a_loop_without_real_time_is_left_where_it_is() -> None:
    report = in_child("print(json.dumps(realtime.setup('auto', False, 50)))")
    assert report["policy"] == "SCHED_OTHER" and report["priority"] == 0
    assert report["cpus"] == sorted(os.sched_getaffinity(0))  # "auto" pins real-time loops only
    assert report["warnings"] == []
    assert {"locked_kb", "rt_runtime_us", "rt_period_us"} <= set(report)


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root or CAP_SYS_NICE")
@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="one CPU: nothing to pin to")
def test_a_real_time_loop_is_fifo_alone_on_the_last_cpu_with_its_memory_locked() -> None:
    report = in_child(
        "r = realtime.setup('auto', True, 50)\n"
        "refused = realtime.lock_memory()\n"
        "print(json.dumps({**realtime.check(r['warnings']), 'refused': refused}))"
    )
    assert report["policy"] == "SCHED_FIFO" and report["priority"] == 50
    assert report["cpus"] == [max(os.sched_getaffinity(0))]
    assert report["refused"] is None
    # the heap reserve stays mapped and locked after it is freed (glibc keeps it: MALLOC_ENV)
    assert report["locked_kb"] >= realtime.HEAP_RESERVE_BYTES // 1024  # type: ignore[operator]


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="one CPU: nothing to pin to")
def test_the_server_is_moved_off_the_loops_cpu_with_every_thread() -> None:
    report = in_child(
        "import threading, os\n"
        "e = threading.Event()\n"
        "t = threading.Thread(target=e.wait); t.start()\n"
        "loop = realtime.loop_cpu('auto')\n"
        "left = realtime.pin_server(loop)\n"
        "tids = [int(x) for x in os.listdir('/proc/self/task')]\n"
        "per = {tid: sorted(os.sched_getaffinity(tid)) for tid in tids}\n"
        "e.set(); t.join()\n"
        "print(json.dumps({'loop': loop, 'left': left, 'per': list(per.values())}))"
    )
    assert report["loop"] == max(os.sched_getaffinity(0))
    assert report["loop"] not in report["left"]  # type: ignore[operator]
    assert all(cpus == report["left"] for cpus in report["per"])  # type: ignore[union-attr]


def test_a_cpu_the_process_may_not_use_is_refused_by_name() -> None:
    if len(os.sched_getaffinity(0)) < 2:
        assert realtime.loop_cpu("0") is None
        return
    with pytest.raises(ValueError, match="loop CPU 4096"):
        realtime.loop_cpu("4096")
    assert realtime.loop_cpu("none") is None
