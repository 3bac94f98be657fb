"""The control process's real-time set-up: its CPU, its scheduling policy, its memory — each
asked for, then read back from the kernel, and reported (health's `loop.realtime`).

- CPU (`LoopSpec.cpu`): "auto" puts a real-time loop alone on the machine's last CPU and the
  server process on the others (`pin_server`; a SCHED_OTHER loop is left to the scheduler: pinned
  beside other work it would only wait longer); "none" leaves both to the scheduler; a number
  puts the loop on that CPU and leaves the server to the scheduler. A loop that stays on one
  CPU keeps its caches and never waits for a migration; the server's threads (websockets, the
  export, SQLite) no longer enter the kernel on the loop's CPU.
- Policy: SCHED_FIFO at `rt_priority` where permitted (root or CAP_SYS_NICE), else SCHED_OTHER.
  Set before the boards connect: a serial reader thread inherits it.
- Memory (`LoopSpec.mlock`, for a real-time loop): `mlockall(MCL_CURRENT | MCL_FUTURE |
  MCL_ONFAULT)` once the loop is built, then a pre-faulted heap reserve. ONFAULT locks each page
  when first touched (the loop's pages are all touched in its first ticks): resident ~95 MiB,
  where locking every mapped page of numpy's and scipy's libraries made it ~380-460 MiB.
  Together with glibc told never to give memory back (`MALLOC_ENV`, set by the server when it
  starts the process), no page of the loop is faulted in or out once it has warmed up (health's
  `minor_faults`). (Locking before the imports made start-up take over a minute on this loaded VM:
  every later mapping — scipy's libraries, BLAS thread stacks — was faulted in as it came.)

Every setting is checked by reading it back; what the kernel refused is in `warnings`.

May import: the standard library.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
from pathlib import Path
from typing import Any

MCL_CURRENT, MCL_FUTURE, MCL_ONFAULT = 1, 2, 4
#: glibc's malloc in the control process: never trim the heap, never mmap a block (an mmap'd
#: block is unmapped at free and faulted in again at the next allocation: in a tick).
MALLOC_ENV = {"MALLOC_TRIM_THRESHOLD_": str(1 << 40), "MALLOC_MMAP_MAX_": "0"}
#: Heap reserve faulted in (and kept, with MALLOC_ENV) after the lock. The loop's steady heap
#: grows by well under this after start-up (its tick allocates only short-lived objects).
HEAP_RESERVE_BYTES = 32 << 20


def cpus() -> list[int]:
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []


def loop_cpu(setting: str) -> int | None:
    """The CPU the loop is to run on: None to leave it to the scheduler (one CPU, or "none")."""
    allowed = cpus()
    if setting == "none" or len(allowed) < 2:
        return None
    if setting == "auto":
        return allowed[-1]
    cpu = int(setting)
    if cpu not in allowed:
        raise ValueError(f"loop CPU {cpu} is not one this process may use ({allowed})")
    return cpu


def pin_server(loop: int | None) -> list[int] | None:
    """Move every thread of this (the server's) process off the loop's CPU; threads started
    later inherit it from their creator. The CPUs left, or None when not pinned."""
    if loop is None:
        return None
    others = set(cpus()) - {loop}
    if not others:
        return None
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setaffinity(int(tid), others)
        except OSError:  # a thread that just ended
            continue
    return sorted(others)


def setup(cpu: str, realtime: bool, priority: int) -> dict[str, Any]:
    """Pin and raise this process (before the boards connect); the report (`check`)."""
    warnings: list[str] = []
    fifo = False
    if realtime and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
            fifo = True
        except OSError as exc:
            warnings.append(f"SCHED_FIFO {priority} refused: {exc}")
    try:
        target = loop_cpu(cpu) if (fifo or cpu != "auto") else None
        if target is not None:
            os.sched_setaffinity(0, {target})
    except (ValueError, OSError) as exc:
        warnings.append(f"CPU affinity not set: {exc}")
    return check(warnings)


def lock_memory() -> str | None:
    """mlockall + a pre-faulted heap reserve; None, or why the lock was refused."""
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    if libc.mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT) != 0 and (
        libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0  # a kernel before 4.4: no ONFAULT
    ):
        return f"mlockall refused: {os.strerror(ctypes.get_errno())}"
    reserve = bytearray(HEAP_RESERVE_BYTES)  # zeroed, so every page is faulted in (and locked)
    del reserve  # back to glibc's heap, which keeps it (MALLOC_ENV)
    return None


def check(warnings: list[str] | None = None) -> dict[str, Any]:
    """What the kernel says this process has: policy, priority, CPUs, locked memory, and the
    machine's real-time throttling (RT tasks together get `rt_runtime_us` of every
    `rt_period_us`; past it the kernel parks them all: a ~50-130 ms stall)."""
    warnings = list(warnings or [])
    policy = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    names = {getattr(os, n, -1): n for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR")}
    status = _proc_status()
    out: dict[str, Any] = {
        "policy": names.get(policy, str(policy)),
        "priority": os.sched_getparam(0).sched_priority if policy is not None else 0,
        "cpus": cpus(),
        "locked_kb": status.get("VmLck", 0),
        "rss_kb": status.get("VmRSS", 0),
        "rt_runtime_us": _read_int("/proc/sys/kernel/sched_rt_runtime_us"),
        "rt_period_us": _read_int("/proc/sys/kernel/sched_rt_period_us"),
        "warnings": warnings,
    }
    return out


def this_process() -> dict[str, Any]:
    """This process's scheduling as the kernel has it: policy, nice, CPUs (the server's, in
    health: it must stay below the loop, SCHED_OTHER)."""
    try:
        policy = os.sched_getscheduler(0)
        names = {getattr(os, n, -1): n for n in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR")}
        return {
            "policy": names.get(policy, str(policy)),
            "nice": os.getpriority(os.PRIO_PROCESS, 0),
            "cpus": cpus(),
        }
    except (AttributeError, OSError):
        return {}


def minor_faults() -> int:
    """Page faults of this process so far (that needed no I/O)."""
    import resource

    return int(resource.getrusage(resource.RUSAGE_SELF).ru_minflt)


def _proc_status() -> dict[str, int]:
    out: dict[str, int] = {}
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            key, _, value = line.partition(":")
            if value.strip().endswith("kB"):
                out[key] = int(value.split()[0])
    except OSError:
        pass
    return out


def _read_int(path: str) -> int | None:
    try:
        return int(Path(path).read_text().strip())
    except (OSError, ValueError):
        return None
