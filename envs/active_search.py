"""PandaActiveSearch-v1: find a coloured cube by choosing where the hand camera looks.

**Task description.** A Panda arm with a camera in its hand (``panda_wristcam``)
stands in front of a plain, matte grey table holding a red, a green and a blue
cube of one fixed size. Each step the agent picks one of ``grid_rows x
grid_cols`` candidate poses at a fixed height; the arm moves there (joint
positions from inverse kinematics solved once per pose) and the hand camera,
pointing straight down, renders an RGB image. The agent must reach the pose
above the target cube.

**Randomizations.** From the scene seed alone: the grid
cell of each cube (distinct cells, ``placement='cell'``) or its position anywhere
on the workspace (``placement='uniform'``), an offset of up to ``cell_jitter_m``
from the cell centre, and a yaw in [0, pi/2). The target colour comes from
``options['target']`` or, if absent, from the scene seed (``envs.splits.target_for``).

**Seeding** (gymnasium's contract). ``reset(seed=s)`` shows scene ``s`` and seeds the
env's RNG with ``s``; ``options={"scene_seed": k}`` shows scene ``k`` whatever the
seed. An unseeded ``reset()`` draws a new scene from the env's RNG, among the
``envs.splits.UNSEEDED_RESET_SPLIT`` scenes (the training scenes, never dev,
validation or test), so ``make_vec_env(..., seed=0)``, rl-zoo or ``Monitor`` pipelines
see a different scene in most episodes, deterministically from the first seed.
Evaluation always names its scenes.

**Success conditions.** The arm is at the goal pose, the grid pose whose view
centre is nearest (in xy) to the target cube: the episode terminates. Reward is
-1 per step; episodes truncate after ``max_steps`` choices.

**Observations** (batched over ``num_envs`` in this raw form): ``image`` uint8
(H, W, 3); ``pose`` the camera's 7-D viewpoint (x, y, z, qw, qx, qy, qz);
``pose_index`` in 0..N-1, or N meaning "no view yet" (after reset, with an
all-zero image and pose); ``target`` colour index; ``preferred`` the image seen
from above the target cube alone on the table, centred under the camera.

**State.** ``get_state_dict()`` holds ManiSkill's simulation state and, under
``"task"``, the task's own (scene seed, target, goal, pose index, visited poses,
cube positions, steps), so ``set_state_dict`` restores the episode, not only the arm.

``gymnasium.make("PandaActiveSearch-v1")`` wraps this in
``envs.wrappers.SingleEnvNumpy`` (NumPy, unbatched, ``Discrete`` actions); pass
``batched=True`` for this raw ManiSkill form (under ManiSkill's ``TimeLimitWrapper``, at
``max_steps`` or ``gym.make``'s ``max_episode_steps``; batched ``truncated``). Only
``robot_uids="panda_wristcam"`` and ``obs_mode="rgb"`` are supported; others are refused.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import sapien
import torch
from mani_skill.agents.robots import PandaWristCam
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import Camera
from mani_skill.utils.registration import register_env
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import SimConfig

from envs.config import COLOUR_RGBA, COLOURS, SearchConfig, colour_index
from envs.errors import UserError
from envs.robot import ROBOT_BASE_XYZ, solve_grid_ik
from envs.scene import (
    SceneSpec,
    camera_poses,
    object_colours,
    object_shapes,
    sample_scene,
    validate_actions,
    validate_scene_seeds,
)
from envs.splits import SPLITS, UNSEEDED_RESET_SPLIT, target_for
from envs.views import (
    HAND_CAMERA,
    add_shape_visual,
    coarsen,
    observation_space,
    refuse_other_camera,
)

ENV_ID = "PandaActiveSearch-v1"
SUPPORTED_OBS_MODES = ("rgb",)
"""The task's observation is its own dict (image, pose, target, preferred), rendered in RGB."""
PARKED_XYZ = (0.0, 0.0, -5.0)
"""Where cubes go when they must be out of every view (below the floor)."""


@register_env(ENV_ID, max_episode_steps=SearchConfig().max_steps)
class PandaActiveSearchEnv(BaseEnv):
    """ManiSkill task for the paper's active visual search (see module docstring)."""

    SUPPORTED_ROBOTS = ["panda_wristcam"]
    agent: PandaWristCam

    def __init__(
        self,
        *args: Any,
        robot_uids: str = "panda_wristcam",
        search_config: SearchConfig | dict | None = None,
        **kwargs: Any,
    ) -> None:
        if robot_uids not in self.SUPPORTED_ROBOTS:
            raise UserError(
                f"{ENV_ID} supports robot_uids {self.SUPPORTED_ROBOTS} only, got {robot_uids!r}"
            )
        obs_mode = kwargs.get("obs_mode", "rgb")
        if obs_mode not in SUPPORTED_OBS_MODES:
            raise UserError(
                f"{ENV_ID} supports obs_mode {list(SUPPORTED_OBS_MODES)} only (its observation is "
                f"the task's own dict of image, pose, target and preferred image), got {obs_mode!r}"
            )
        num_envs = kwargs.get("num_envs", 1)
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            # ManiSkill itself would fail later, with an IndexError deep in its setup
            raise UserError(
                f"num_envs must be a positive integer (parallel environments), got {num_envs!r}"
            )
        if isinstance(search_config, dict):
            search_config = SearchConfig.from_dict(search_config)
        elif search_config is not None and not isinstance(search_config, SearchConfig):
            raise TypeError(
                f"search_config must be a SearchConfig or a dict, got {type(search_config).__name__}"
            )
        self.search_config: SearchConfig = search_config or SearchConfig()
        cfg = self.search_config
        self.grid_poses = camera_poses(cfg)
        self.num_poses = cfg.num_poses
        size = cfg.image_size
        sensor_overrides = dict(width=size, height=size, fov=cfg.fov_rad, near=0.01, far=10.0)
        refuse_other_camera(kwargs.get("sensor_configs") or {}, sensor_overrides)
        kwargs.setdefault("sensor_configs", {})
        kwargs["sensor_configs"] = {HAND_CAMERA: {**sensor_overrides, **kwargs["sensor_configs"]}}
        kwargs.setdefault("obs_mode", "rgb")
        kwargs.setdefault("render_mode", "rgb_array")
        self._preferred_cache: torch.Tensor | None = None
        super().__init__(*args, robot_uids=robot_uids, **kwargs)
        self.single_action_space = gym.spaces.Discrete(self.num_poses)
        self._orig_single_action_space = self.single_action_space
        self.action_space = gym.spaces.MultiDiscrete([self.num_poses] * self.num_envs)

    # ------------------------------------------------------------------ config
    @property
    def _default_sim_config(self) -> SimConfig:
        return SimConfig(sim_freq=100, control_freq=20)

    @property
    def _default_sensor_configs(self) -> list:
        return []  # the robot's own hand camera is the only sensor

    @property
    def _default_human_render_camera_configs(self) -> list:
        from mani_skill.sensors.camera import CameraConfig
        from mani_skill.utils import sapien_utils

        pose = sapien_utils.look_at(eye=[0.45, 0.75, 0.65], target=[-0.15, 0.0, 0.05])
        return [CameraConfig("render_camera", pose, 384, 384, 1.0, 0.01, 100)]

    # ------------------------------------------------------------------ hooks
    def _load_agent(self, options: dict) -> None:
        super()._load_agent(options, sapien.Pose(p=list(ROBOT_BASE_XYZ)))

    def _load_scene(self, options: dict) -> None:
        cfg = self.search_config
        matte = dict(roughness=1.0, specular=0.0, metallic=0.0)
        table = self.scene.create_actor_builder()
        table_half = [0.6, 0.6, 0.025]
        table.add_box_collision(half_size=table_half)
        table.add_box_visual(
            half_size=table_half,
            material=sapien.render.RenderMaterial(base_color=[*cfg.table_rgb, 1.0], **matte),
        )
        table.initial_pose = sapien.Pose(p=[-0.1, 0.0, -table_half[2]])
        self.table = table.build_static(name="table")
        floor = self.scene.create_actor_builder()
        floor.add_box_visual(
            half_size=[3.0, 3.0, 0.01],
            material=sapien.render.RenderMaterial(base_color=[0.35, 0.35, 0.35, 1.0], **matte),
        )
        floor.initial_pose = sapien.Pose(p=[0.0, 0.0, -0.8])
        self.floor = floor.build_static(name="floor")
        self.objects: list[Any] = []
        """Every object: the three target cubes (``COLOURS`` order), then the distractors."""
        for k, (shape, colour) in enumerate(
            zip(object_shapes(cfg), object_colours(cfg), strict=True)
        ):
            builder = self.scene.create_actor_builder()
            material = sapien.render.RenderMaterial(base_color=list(COLOUR_RGBA[colour]), **matte)
            add_shape_visual(builder, shape, cfg.cube_half_size_m, material)
            builder.initial_pose = sapien.Pose(p=[0.0, 0.0, -1.0 - k])
            self.objects.append(builder.build_kinematic(name=f"{colour}_{shape}_{k}"))
        self.cubes = self.objects[: len(COLOURS)]

    def _after_reconfigure(self, options: dict) -> None:
        self.grid_qpos = torch.as_tensor(
            solve_grid_ik(self.agent.robot, "camera_link", self.grid_poses), device=self.device
        )
        self._camera: Camera = self.scene.sensors[HAND_CAMERA]
        self._robot_render_bodies = [
            body
            for link in self.agent.robot.get_links()
            for obj in link._objs
            if (body := obj.entity.find_component_by_type(sapien.render.RenderBodyComponent))
            is not None
        ]
        n = self.num_envs
        self.scene_specs: list[SceneSpec | None] = [None] * n
        self.pose_index = torch.full((n,), self.num_poses, dtype=torch.long, device=self.device)
        self.goal_index = torch.zeros(n, dtype=torch.long, device=self.device)
        self.target = torch.zeros(n, dtype=torch.long, device=self.device)
        self.cube_xyz = torch.zeros((n, len(COLOURS), 3), device=self.device)
        self.visited = torch.zeros((n, self.num_poses), dtype=torch.bool, device=self.device)
        self._preferred_cache = None

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        targets = options.get("target")
        for i in env_idx.tolist():
            seed = int(self._episode_seed[i])
            spec = sample_scene(seed, self.search_config)
            self.scene_specs[i] = spec
            if targets is None:
                target = target_for(seed)
            elif isinstance(targets, list | tuple | np.ndarray | torch.Tensor):
                chosen = targets[i] if len(targets) > 1 else targets[0]
                target = colour_index(int(chosen) if isinstance(chosen, torch.Tensor) else chosen)
            else:
                target = colour_index(targets)
            self.target[i] = target
            self.goal_index[i] = int(spec.goal_index[target])
            self.cube_xyz[i] = torch.as_tensor(spec.cube_xyz, dtype=torch.float32)
        self._place_objects(env_idx)
        home = torch.as_tensor(PandaWristCam.keyframes["rest"].qpos, dtype=torch.float32)
        home[-2:] = 0.0
        qpos = self.agent.robot.get_qpos().clone()
        qpos[env_idx] = home.to(qpos.device)
        self.agent.robot.set_qpos(qpos)
        self.pose_index[env_idx] = self.num_poses
        self.visited[env_idx] = False

    def _place_objects(self, env_idx: torch.Tensor) -> None:
        idx = env_idx.tolist()
        specs = [self.scene_specs[i] for i in idx]
        xyz = [np.concatenate([s.cube_xyz, s.distractor_xyz]) for s in specs if s is not None]
        yaws = [np.concatenate([s.cube_yaw_rad, s.distractor_yaw_rad]) for s in specs if s]
        for c, cube in enumerate(self.objects):
            p = torch.stack([torch.as_tensor(x[c]) for x in xyz])
            yaw = torch.tensor([y[c] for y in yaws])
            q = torch.stack(
                [
                    torch.cos(yaw / 2),
                    torch.zeros_like(yaw),
                    torch.zeros_like(yaw),
                    torch.sin(yaw / 2),
                ],
                dim=1,
            )
            full_p = cube.pose.p.clone()
            full_q = cube.pose.q.clone()
            full_p[env_idx] = p.float().to(full_p.device)
            full_q[env_idx] = q.float().to(full_q.device)
            cube.set_pose(Pose.create_from_pq(full_p, full_q))

    def reset(self, seed: int | list[int] | None = None, options: dict | None = None):  # type: ignore[override]
        """Reset (see the module doc, *Seeding*): ``seed`` is the scene seed and seeds the RNG;
        ``options["scene_seed"]`` picks scenes; with neither, scenes are drawn from the RNG."""
        options = dict(options or {})
        self._refuse_closed()
        if seed is not None:
            seed = validate_scene_seeds(seed, "seed")
            self._refuse_seed_count(seed, "seed")
            # gymnasium's checker (and users) expect env.np_random seeded by reset(seed=...)
            self._np_random, self._np_random_seed = gym.utils.seeding.np_random(seed[0])
        scene_seed = options.pop("scene_seed", None)
        if scene_seed is None and seed is None:
            scene_seed = self._draw_scene_seeds(options.get("env_idx"))
        if scene_seed is not None:
            # ManiSkill seeds each episode with its scene seed: keep its own seeding path
            seed = validate_scene_seeds(scene_seed)
            self._refuse_seed_count(seed, 'options["scene_seed"]')
        return super().reset(seed=seed, options=options)

    def _refuse_seed_count(self, seeds: list[int], what: str) -> None:
        """One seed, or one per environment: a second seed for one env was dropped."""
        if len(seeds) > 1 and len(seeds) != self.num_envs:
            raise UserError(
                f"{what} names {len(seeds)} scenes for {self.num_envs} environment(s); give "
                "one seed, or one per environment"
            )

    def _draw_scene_seeds(self, env_idx: Any) -> list[int]:
        """Scene seeds for an unseeded reset, from the env's RNG (one per environment)."""
        pool = SPLITS[UNSEEDED_RESET_SPLIT]
        current: Any = getattr(self, "_episode_seed", None)
        seeds = (
            np.asarray(current, dtype=np.int64).copy()
            if current is not None and len(current) == self.num_envs
            else np.zeros(self.num_envs, dtype=np.int64)
        )
        idx = np.arange(self.num_envs) if env_idx is None else np.asarray(env_idx.cpu())
        seeds[idx] = pool.start + self.np_random.integers(len(pool), size=len(idx))
        return seeds.tolist()

    # ------------------------------------------------------------------ state
    @property
    def episode_seeds(self) -> np.ndarray:
        """(num_envs,) the scene seed of each environment's current episode."""
        seeds: Any = self._episode_seed
        return np.asarray(seeds, dtype=np.int64)

    def get_state_dict(self) -> dict:
        """ManiSkill's simulation state plus the task's own under ``"task"`` (batched)."""
        state = super().get_state_dict()
        state["task"] = dict(
            scene_seed=torch.as_tensor(np.asarray(self.episode_seeds), dtype=torch.long),
            target=self.target.clone(),
            goal_index=self.goal_index.clone(),
            pose_index=self.pose_index.clone(),
            visited=self.visited.clone(),
            cube_xyz=self.cube_xyz.clone(),
            elapsed_steps=self._elapsed_steps.clone(),
        )
        return state

    def set_state_dict(self, state: dict, env_idx: torch.Tensor | None = None) -> None:
        """Restore a state from ``get_state_dict`` (the task's own part too, when present)."""
        state = dict(state)
        task = state.pop("task", None)
        super().set_state_dict(state, env_idx)
        if task is None:
            return
        idx = torch.arange(self.num_envs) if env_idx is None else torch.as_tensor(env_idx)
        rows = idx if len(task["pose_index"]) == self.num_envs else torch.arange(len(idx))
        seeds = self.episode_seeds.copy()
        seeds[idx.cpu().numpy()] = torch.as_tensor(task["scene_seed"])[rows].cpu().numpy()
        self._episode_seed = seeds
        for name in ("target", "goal_index", "pose_index", "visited", "cube_xyz"):
            getattr(self, name)[idx] = torch.as_tensor(task[name])[rows].to(self.device)
        self._elapsed_steps[idx] = torch.as_tensor(task["elapsed_steps"])[rows].to(
            self._elapsed_steps
        )
        for i in idx.tolist():  # the cubes' poses came back with the simulation state
            self.scene_specs[i] = sample_scene(int(seeds[i]), self.search_config)

    # ------------------------------------------------------------------ step
    def _step_action(self, action: Any) -> torch.Tensor:
        indices = self._validate_batched_action(action)
        qpos = self.agent.robot.get_qpos().clone()
        qpos[:] = self.grid_qpos[indices]
        self.agent.robot.set_qpos(qpos)
        self.pose_index[:] = indices
        self.visited[torch.arange(self.num_envs), indices] = True
        return indices

    def _validate_batched_action(self, action: Any) -> torch.Tensor:
        if isinstance(action, torch.Tensor):
            action = action.detach().cpu().numpy()
        idx = validate_actions(action, self.num_envs, self.num_poses)
        return torch.as_tensor(idx, dtype=torch.long, device=self.device)

    def evaluate(self) -> dict[str, torch.Tensor]:
        success = self.pose_index == self.goal_index
        return dict(
            success=success,
            goal_index=self.goal_index.clone(),
            pose_index=self.pose_index.clone(),
            target=self.target.clone(),
            cube_xyz=self.cube_xyz.clone(),
            steps=self._elapsed_steps.clone(),
        )

    def compute_dense_reward(self, obs: Any, action: Any, info: dict) -> torch.Tensor:
        return -torch.ones(self.num_envs, device=self.device)

    def compute_normalized_dense_reward(self, obs: Any, action: Any, info: dict) -> torch.Tensor:
        return self.compute_dense_reward(obs, action, info)

    def close(self) -> None:
        self._closed = True
        super().close()

    def _refuse_closed(self) -> None:
        if getattr(self, "_closed", False):  # ManiSkill's scene is gone: a bare AttributeError
            raise gym.error.ClosedEnvironmentError(
                f"{ENV_ID} was closed; make a new environment to go on"
            )

    def step(self, action: Any):  # type: ignore[override]
        self._refuse_closed()
        obs, reward, terminated, _, info = super().step(action)
        truncated = (self._elapsed_steps >= self.search_config.max_steps) & ~terminated
        return obs, reward, terminated, truncated, info

    def action_masks(self) -> torch.Tensor:
        """(num_envs, N) bool: poses not yet visited (all poses once every one has been).

        sb3-contrib's ``MaskablePPO`` convention (True = allowed); a policy that never
        revisits a pose can use it without reading private attributes.
        """
        mask = ~self.visited
        full = ~mask.any(dim=1)
        mask[full] = True
        return mask

    # ------------------------------------------------------------------ observations
    def render_hand_camera(self) -> torch.Tensor:
        """(num_envs, H, W, 3) uint8 image from the hand camera at the arm's current pose.

        The robot's own meshes are hidden while the hand camera renders: looking
        straight down it would only ever see a constant sliver of finger, yet its
        ~100k triangles cost lavapipe ~97% of the frame (34 ms of 35 ms measured on
        2 CPU cores; see ``benchmarks/render_speed.py``). Other cameras (videos)
        still see the robot.
        """
        self.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        for body in self._robot_render_bodies:
            body.visibility = 0.0
        try:
            self._camera.capture()
            obs = self._camera.get_obs(rgb=True, depth=False, position=False, segmentation=False)
        finally:
            for body in self._robot_render_bodies:
                body.visibility = 1.0
        return obs["rgb"]

    def camera_pose7(self) -> torch.Tensor:
        """(num_envs, 7) the grid viewpoint of the current pose (zeros before the first view)."""
        pose = torch.zeros((self.num_envs, 7), device=self.device)
        seen = self.pose_index < self.num_poses
        grid = torch.as_tensor(self.grid_poses, device=self.device)
        pose[seen] = grid[self.pose_index[seen]]
        return pose

    def preferred_images(self) -> torch.Tensor:
        """(3, H, W, 3) uint8: each cube alone on the table, centred under the camera.

        Rendered once per environment instance (deterministic: centre grid pose,
        yaw 0), then restored to the scene as it was.
        """
        if self._preferred_cache is not None:
            return self._preferred_cache
        cfg = self.search_config
        centre = cfg.num_cells // 2
        saved_qpos = self.agent.robot.get_qpos().clone()
        saved = [(c.pose.p.clone(), c.pose.q.clone()) for c in self.objects]
        parked = torch.tensor(PARKED_XYZ, dtype=torch.float32).expand(self.num_envs, 3)
        unit_q = torch.tensor([1.0, 0.0, 0.0, 0.0]).expand(self.num_envs, 4)
        for obj in self.objects:
            obj.set_pose(Pose.create_from_pq(parked, unit_q))
        qpos = saved_qpos.clone()
        qpos[:] = self.grid_qpos[centre]
        self.agent.robot.set_qpos(qpos)
        images = []
        xy = self.grid_poses[centre, :2]
        for cube in self.cubes:
            p = torch.tensor([xy[0], xy[1], cfg.cube_half_size_m], dtype=torch.float32)
            cube.set_pose(Pose.create_from_pq(p.expand(self.num_envs, 3), unit_q))
            images.append(self.render_hand_camera()[0].clone())
            cube.set_pose(Pose.create_from_pq(parked, unit_q))
        for cube, (p, q) in zip(self.objects, saved, strict=True):
            cube.set_pose(Pose.create_from_pq(p, q))
        self.agent.robot.set_qpos(saved_qpos)
        self._preferred_cache = torch.stack(images).cpu()
        return self._preferred_cache

    def get_obs(self, info: dict | None = None, unflattened: bool = False) -> dict:  # type: ignore[override]
        size = self.search_config.image_size
        seen = self.pose_index < self.num_poses
        if bool(seen.any()):
            image = self.render_hand_camera().to(torch.uint8)
            image[~seen] = 0
            high = self.pose_index >= self.search_config.num_cells
            if bool((high & seen).any()):
                image[high & seen] = coarsen(image[high & seen], self.search_config.high_view_px)
        else:
            image = torch.zeros(
                (self.num_envs, size, size, 3), dtype=torch.uint8, device=self.device
            )
        preferred = self.preferred_images().to(self.device)[self.target]
        return dict(
            image=image,
            pose=self.camera_pose7(),
            pose_index=self.pose_index.clone(),
            target=self.target.clone(),
            preferred=preferred,
        )

    @property
    def single_observation_space(self) -> gym.spaces.Dict:  # type: ignore[override]
        return observation_space(self.search_config)

    @property
    def observation_space(self) -> gym.spaces.Dict:  # type: ignore[override]
        space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        assert isinstance(space, gym.spaces.Dict)
        return space
