"""How many CPU threads a process of the suite uses: the one owner of the thread counts of
torch, llvmpipe, numpy's BLAS and JAX's XLA (``aif-pymdp``).

Two torch threads on a 2-core machine stall whenever one core is busy with other work (an
``aif`` decision went from 0.05-0.09 s to 0.34-1.65 s beside one CPU-bound process, issue
#25), and a Ray worker with two threads oversubscribes the cores its neighbours were given.
So each command takes its thread count from the cores actually free when it starts, and a
Ray task (or anything run under an ``OMP_NUM_THREADS`` the scheduler set) takes what it was
given. No user needs an environment variable for this.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import math
import os
import resource
import sys
import threading
import time
from pathlib import Path

from envs.errors import UserError

__all__ = [
    "GLOBAL_RANDOM_STREAM",
    "configure_threads",
    "free_cores",
    "others_busy_cores",
    "retain_freed_memory",
    "usable_cores",
]

GLOBAL_RANDOM_STREAM = threading.RLock()
"""Held by whatever reseeds or draws from torch's global random stream while other threads
of the process may too (``analysis.compare``'s worker threads): ManiSkill's reset, which
forks and reseeds it around each episode's set-up, a model's construction (its initial
weights, before its checkpoint is loaded) and a sampling PPO agent, whose SB3 policy draws
from it. Without it one thread's draws came from another's seeded stream. Reentrant: an
outside agent's factory, run under it, may build and run a sampling PPO policy."""

SAMPLE_S = 0.2
"""How long ``others_busy_cores`` watches the machine (paid once per command)."""


def _busy_and_total_s() -> tuple[float, float] | None:
    """Seconds of CPU time all cores spent busy and in total since boot (/proc/stat)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return None
    ticks = [int(v) for v in fields[:8]]  # user nice system idle iowait irq softirq steal
    hz = os.sysconf("SC_CLK_TCK")
    idle = ticks[3] + ticks[4]
    return (sum(ticks) - idle) / hz, sum(ticks) / hz


def _own_cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def others_busy_cores(sample_s: float = SAMPLE_S) -> float:
    """How many cores other processes keep busy now: the machine's busy CPU time over
    ``sample_s`` minus this process's own, per second. The 1-minute load average lags a
    job that just started by a minute, so it is only the fallback (no /proc/stat)."""
    before, own_before = _busy_and_total_s(), _own_cpu_s()
    if before is None:
        return os.getloadavg()[0]
    start = time.perf_counter()
    time.sleep(sample_s)
    after, own_after = _busy_and_total_s(), _own_cpu_s()
    assert after is not None
    elapsed = time.perf_counter() - start
    return max(0.0, (after[0] - before[0]) - (own_after - own_before)) / elapsed


def usable_cores() -> int:
    """Cores this process may use: its affinity mask, capped by a cgroup CPU quota (a
    container's ``cpu.max``), else ``os.cpu_count()``."""
    affinity = getattr(os, "sched_getaffinity", None)
    cores = len(affinity(0)) if affinity else (os.cpu_count() or 1)
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            cores = min(cores, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return cores


def free_cores() -> int:
    """Cores this process may run on that other work does not keep busy, at least 1.

    ``OMP_NUM_THREADS``, when set (Ray sets it to a task's CPUs; the tests set it), is the
    answer. Otherwise: the cores of this process's affinity mask minus those other
    processes keep busy now (``others_busy_cores``), rounded to the nearest core.
    """
    given = os.environ.get("OMP_NUM_THREADS", "").strip()
    if given.isdigit() and int(given) > 0:
        return int(given)
    cores = usable_cores()
    busy = math.floor(others_busy_cores() + 0.5)
    return max(1, min(cores, cores - busy))


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD, _M_ARENA_MAX = -1, -3, -8  # mallopt's (malloc.h)
RETAINED_BYTES = 1 << 30
"""Freed memory glibc's malloc keeps for reuse, and the block size below which it serves
blocks from its heap (``retain_freed_memory``)."""


def retain_freed_memory(limit_bytes: int = RETAINED_BYTES) -> bool:
    """Make glibc's malloc serve blocks under ``limit_bytes`` from its heap and keep up to
    that much freed memory, instead of mapping every large block fresh from the kernel and
    unmapping it on free. Returns whether it applied (False without glibc).

    An ``aif`` decision allocates and frees tensors of 10-26 MB dozens of times; by default
    each is a fresh mapping whose every page faults when first written. Kept in the heap they
    are reused: a decision's decoding and re-encoding through the training graph took
    0.386 s against 0.292 s here, through the map model's evaluation forms 0.226 s
    against 0.199 s (``benchmarks/decision_forms.py``, ``docs/scale.md``). Numbers are
    unchanged; the process may hold ``limit_bytes`` more.

    Every thread allocates from the one heap these settings govern (one arena): a thread's
    own arena grew and shrank its heaps with each such block, so two ``analysis.compare``
    worker threads deciding side by side page-faulted 180,000 times in 20 decisions each
    against 46,000 in one arena, and in three paired runs of that a decision took 0.36-0.49 s
    in their own arenas against 0.33-0.44 s in one (``docs/scale.md``).
    """
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):  # not glibc (macOS, musl): its defaults stay
        return False
    trim = mallopt(_M_TRIM_THRESHOLD, ctypes.c_int(limit_bytes))
    mapped = trim and mallopt(_M_MMAP_THRESHOLD, ctypes.c_int(limit_bytes))
    return bool(mapped and mallopt(_M_ARENA_MAX, ctypes.c_int(1)))


XLA_ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
"""XLA's flags for one CPU thread (it reads ``XLA_FLAGS`` once, when JAX first runs)."""


def configure_threads(threads: int | None = None, render_threads: int | None = None) -> int:
    """Set the thread counts of torch (intra-op), llvmpipe (rendering), numpy's BLAS and,
    for one thread, JAX's XLA to ``threads`` (default :func:`free_cores`); returns the
    count. ``render_threads`` gives llvmpipe its own count: a process whose worker threads
    each run one torch thread (``analysis.compare``) renders with one llvmpipe thread per
    worker, since a worker waits for its frame while llvmpipe draws it.

    Call before the first render and before JAX is imported: llvmpipe reads
    ``LP_NUM_THREADS`` when its device is made, XLA ``XLA_FLAGS`` at its first use. BLAS
    is limited in place (``threadpoolctl``): numpy's OpenBLAS starts one thread per core,
    so two 1-thread workers would otherwise each run two in every matrix product. It also
    keeps freed memory for reuse (:func:`retain_freed_memory`): the commands that set their
    threads here are the ones whose speed is measured.
    """
    for name, given in (("threads", threads), ("render_threads", render_threads)):
        if given is not None and given < 1:
            raise UserError(f"{name} must be at least 1, got {given}")
    count = free_cores() if threads is None else threads
    retain_freed_memory()
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(count)
    os.environ["LP_NUM_THREADS"] = str(count if render_threads is None else render_threads)
    threadpool_limits(limits=count, user_api="blas")
    flags = os.environ.get("XLA_FLAGS", "")
    if count == 1 and "jax" not in sys.modules and "intra_op_parallelism" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {XLA_ONE_THREAD}".strip()
    return count
