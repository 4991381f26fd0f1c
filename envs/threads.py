"""How many CPU threads a process of the suite uses: the one owner of torch's and llvmpipe's
thread counts.

Two torch threads on a 2-core machine stall whenever one core is busy with other work (an
``aif`` decision went from 0.05-0.09 s to 0.34-1.65 s beside one CPU-bound process, issue
#25), and a Ray worker with two threads oversubscribes the cores its neighbours were given.
So each command takes its thread count from the cores actually free when it starts, and a
Ray task (or anything run under an ``OMP_NUM_THREADS`` the scheduler set) takes what it was
given. No user needs an environment variable for this.
"""

from __future__ import annotations

import math
import os

__all__ = ["configure_threads", "free_cores"]


def free_cores() -> int:
    """Cores this process may run on that other work does not keep busy, at least 1.

    ``OMP_NUM_THREADS``, when set (Ray sets it to a task's CPUs; the tests set it), is the
    answer. Otherwise: the cores of this process's affinity mask minus the 1-minute load
    average, rounded to the nearest core (read once at start, before this process adds to it).
    """
    given = os.environ.get("OMP_NUM_THREADS", "").strip()
    if given.isdigit() and int(given) > 0:
        return int(given)
    cores = len(os.sched_getaffinity(0))
    busy = math.floor(os.getloadavg()[0] + 0.5)
    return max(1, min(cores, cores - busy))


def configure_threads(threads: int | None = None) -> int:
    """Set torch's intra-op threads and llvmpipe's render threads to ``threads`` (default
    :func:`free_cores`); returns the count. Call before the first render: llvmpipe reads
    ``LP_NUM_THREADS`` when its device is made."""
    if threads is not None and threads < 1:
        raise ValueError(f"threads must be at least 1, got {threads}")
    count = free_cores() if threads is None else threads
    import torch

    torch.set_num_threads(count)
    os.environ["LP_NUM_THREADS"] = str(count)
    return count
