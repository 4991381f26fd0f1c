"""The Panda's joint positions for every grid pose, solved once per task instance."""

from __future__ import annotations

from typing import Any

import numpy as np
import sapien
from mani_skill.agents.robots import PandaWristCam

ROBOT_BASE_XYZ = (-0.615, 0.0, 0.0)
"""Where the robot base stands in world coordinates, metres."""


def solve_grid_ik(robot: Any, camera_link_name: str, poses: np.ndarray) -> np.ndarray:
    """Joint positions that put the camera link at every grid pose, (N, dof)."""
    articulation = robot._objs[0]
    model = articulation.create_pinocchio_model()
    names = [link.name for link in articulation.links]
    link_index = next(
        i for i, n in enumerate(names) if n.split("_", 1)[-1].endswith(camera_link_name)
    )
    dof = articulation.dof
    home = np.asarray(PandaWristCam.keyframes["rest"].qpos, dtype=np.float64)
    base = sapien.Pose(p=list(ROBOT_BASE_XYZ))
    mask = np.ones(dof, dtype=np.int32)
    mask[-2:] = 0  # fingers stay closed: they do not move the camera
    solutions = []
    q0 = home.copy()
    for pose in poses:
        target = base.inv() * sapien.Pose(p=pose[:3].tolist(), q=pose[3:].tolist())
        best = None
        for start in (q0, home):
            qpos, ok, err = model.compute_inverse_kinematics(
                link_index, target, initial_qpos=start, active_qmask=mask, max_iterations=500
            )
            if ok:
                best = np.asarray(qpos)
                break
        if best is None:
            raise RuntimeError(
                f"inverse kinematics failed for camera pose {pose[:3].round(3).tolist()}: "
                "the grid is out of the Panda's reach; move workspace_center_xy or change height_m"
            )
        best[-2:] = 0.0
        solutions.append(best)
        q0 = best
    return np.stack(solutions).astype(np.float32)
