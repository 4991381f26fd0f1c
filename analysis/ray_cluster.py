"""Ray for the sweeps: connecting to a cluster or starting a local instance.

Shared by the evaluation sweep (``analysis.sweep``) and the training sweep
(``analysis.sweep_train``), which import it; it imports neither.
"""

from __future__ import annotations

import os

from envs.errors import UserError


def check_num_cpus(num_cpus: int | None) -> None:
    """Refuse a local Ray instance of no CPUs: Ray starts it, then waits forever for a
    CPU to run the first task on, with no output."""
    if num_cpus is not None and num_cpus < 1:
        raise UserError(
            f"--num-cpus must be at least 1 (CPUs of the local Ray instance), got {num_cpus}"
        )


def start_ray(address: str | None, num_cpus: int | None) -> bool:
    """Connect to Ray (a cluster at ``address``, or a local instance with ``num_cpus``);
    returns whether this call started it (and so should shut it down)."""
    import ray

    if ray.is_initialized():
        return False
    # Ray starts its workers at nice 15: on a machine doing anything else (a training run)
    # its tasks starve (measured: 18 s instead of 0.6 s per aif decision). Equal priority.
    os.environ.setdefault("RAY_worker_niceness", "0")
    ray.init(
        # "local": a new instance here, even where `ray start` left a cluster's address
        # (ray.init's default would join that one, or fail on the num_cpus cap); a
        # RAY_ADDRESS the user set (e.g. `ray job submit`) still names the cluster to join
        address=address or os.environ.get("RAY_ADDRESS") or "local",
        num_cpus=num_cpus,
        include_dashboard=False,
        configure_logging=False,
        log_to_driver=False,
    )
    return True
