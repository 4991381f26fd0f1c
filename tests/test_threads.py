"""Thread counts from the free cores (envs.threads): a busy neighbour is seen at once."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
import torch

from envs.threads import configure_threads, free_cores, others_busy_cores


def test_a_scheduler_given_count_wins(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert free_cores() == 1


@pytest.mark.skipif(not os.path.exists("/proc/stat"), reason="needs /proc/stat")
def test_a_busy_neighbour_takes_a_core(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    cores = len(os.sched_getaffinity(0))
    quiet = others_busy_cores(0.3)
    if quiet > cores - 1.4:
        pytest.skip(f"no core is free to watch a neighbour take ({quiet:.1f} of {cores} busy)")
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)  # let it start spinning
        busy = others_busy_cores(0.3)
        assert busy - quiet > 0.6  # one core's worth, seen within the sample (not a minute later)
        assert free_cores() <= max(1, cores - 1)
    finally:
        spinner.kill()
        spinner.wait()


def test_configure_sets_torch_and_llvmpipe(monkeypatch: pytest.MonkeyPatch) -> None:
    before = torch.get_num_threads()
    monkeypatch.delenv("LP_NUM_THREADS", raising=False)
    try:
        assert configure_threads(1) == 1
        assert torch.get_num_threads() == 1 and os.environ["LP_NUM_THREADS"] == "1"
        with pytest.raises(ValueError, match="at least 1"):
            configure_threads(0)
    finally:
        torch.set_num_threads(before)


def test_one_thread_limits_blas_and_xla_too() -> None:
    """A 1-thread worker must not run numpy's OpenBLAS (one thread per core by default) or
    JAX's XLA (aif-pymdp) on every core: a fresh interpreter, as a worker process is."""
    probe = (
        "import os, numpy\n"
        "from threadpoolctl import threadpool_info\n"
        "before = max(i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas')\n"
        "from envs.threads import configure_threads\n"
        "configure_threads(1)\n"
        "after = max(i['num_threads'] for i in threadpool_info() if i['user_api'] == 'blas')\n"
        "print(before, after, os.environ.get('XLA_FLAGS', ''))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "XLA_FLAGS")}
    env.pop("OPENBLAS_NUM_THREADS", None)
    done = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, env=env, timeout=120
    )
    assert done.returncode == 0, done.stderr
    before, after, *flags = done.stdout.split()
    assert int(after) == 1, done.stdout
    assert "intra_op_parallelism_threads=1" in flags and (
        "--xla_cpu_multi_thread_eigen=false" in flags
    )
    if len(os.sched_getaffinity(0)) > 1:
        assert int(before) > 1  # the default it corrects


_REALLOCATE = """
import resource, sys
import numpy as np
from envs.threads import retain_freed_memory
if sys.argv[1] == "retain":
    assert retain_freed_memory()
block = np.ones(4 << 20, dtype=np.float32)  # 16 MB, every page written
del block
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
block = np.ones(4 << 20, dtype=np.float32)
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_retained_memory_is_reused_without_faulting_its_pages_again() -> None:
    """A freed 16 MB block comes back without page faults once freed memory is retained
    (by default glibc unmaps it, and writing its replacement faults page by page)."""

    def faults(mode: str) -> int:
        run = subprocess.run(
            [sys.executable, "-c", _REALLOCATE, mode], capture_output=True, text=True, check=True
        )
        return int(run.stdout)

    assert faults("default") > 100
    assert faults("retain") < 10


_DECIDE_IN_TWO_THREADS = """
import ctypes, resource, sys, threading
import torch
from envs.threads import retain_freed_memory
if sys.argv[1] == "retain":
    assert retain_freed_memory()
else:  # its two thresholds alone: each thread allocates from an arena of its own
    mallopt = ctypes.CDLL("libc.so.6").mallopt
    assert mallopt(-1, ctypes.c_int(1 << 30)) and mallopt(-3, ctypes.c_int(1 << 30))
torch.set_num_threads(1)
from aif.checkpoint import GQN_MODEL, load_model
from envs.config import SearchConfig
from envs.scene import camera_poses
model, _ = load_model(GQN_MODEL)
model.eval()
viewpoints = torch.from_numpy(camera_poses(SearchConfig())).repeat_interleave(8, 0)
latents = torch.zeros(len(viewpoints), model.config.latent_dim)
def decide():
    with torch.inference_mode():
        for _ in range(4):
            model.encoder(model.decoder(latents, viewpoints), viewpoints)
decide()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
threads = [threading.Thread(target=decide) for _ in range(2)]
for thread in threads:
    thread.start()
for thread in threads:
    thread.join()
print(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's malloc")
def test_worker_threads_share_the_retained_heap() -> None:
    """Two threads deciding side by side (``analysis.compare``'s workers) reuse the one
    retained heap; each in its own arena, they page-fault about twice as often or more
    (measured 55,000 against 10,000-19,000 for four decisions each, quiet)."""

    def faults(mode: str) -> int:
        run = subprocess.run(
            [sys.executable, "-c", _DECIDE_IN_TWO_THREADS, mode],
            capture_output=True,
            text=True,
            check=True,
            timeout=300,
        )
        return int(run.stdout.split()[-1])

    assert 4 * faults("retain") < 3 * faults("arenas")  # 23,000 against 43,000 beside tests
