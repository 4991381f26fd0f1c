"""The suite's agents, declared once: one ``AgentSpec`` each, in the tables' order.

Adding an agent to the suite is one ``register_agent`` call in ``SPECS`` (the call an
outside package makes too: docs/agents.md); ``analysis.agents`` indexes them
(``AGENTS``) and the command-line choices, the tables, the golden set, the figures and the
provenance of a comparison derive from it. ``reads`` is checked against what each agent
reads (``tests/test_task_reads.py``).
"""

from __future__ import annotations

from aif.agent import AgentConfig
from aif.checkpoint import DEFAULT_MODEL, GQN_MODEL
from analysis.agent_builders import (
    aif_files,
    build_aif,
    build_bayes,
    build_grid,
    build_heuristic,
    build_oracle,
    build_ppo,
    build_pymdp,
    build_random,
    build_template,
    build_zoo,
    ppo_files,
    zoo_files,
)
from analysis.agent_spec import AgentSpec, Kind, Structure, TaskFact, Told, register_agent
from baselines.ppo.policy import DEFAULT_CHECKPOINT as PPO_CHECKPOINT

__all__ = ["SPECS"]


_MAP_MODEL = Structure(
    Kind.LEARNED,
    "map model (a view reads and writes its pose's 3 x 3 cells; zoom's high views 5 x 5) "
    "trained on the level's 3,000 train-large scenes",
)
_GQN_MODEL = Structure(
    Kind.LEARNED,
    "GQN-like model (one 32-D latent, no map) trained on the 250 train scenes, then "
    "fine-tuned on 3,000 train-large",
)
_AIF_RULES = Structure(
    Kind.RULES, "a visited pose is not the goal; the scene is static (view memory)"
)
_MAP_DEV = "the map model (3.16 dev steps against 3.79-4.23 for the others)"
_GQN_DEV = "the model's training recipe (dev SSE and steps)"
_MAP_READS = (
    TaskFact.POSE_COUNT,
    TaskFact.GRID,
    TaskFact.HIGH_POSES,
    TaskFact.VIEWPOINTS,
    TaskFact.FOOTPRINTS,
)
"""What the map-model agents read (the map's check that it fits the task reads the grid,
the high poses and the footprints)."""
_GQN_READS = (TaskFact.POSE_COUNT, TaskFact.VIEWPOINTS)
"""What the GQN-model agents read."""
_PPO_READS = (
    TaskFact.GRID,
    TaskFact.POSE_COUNT,
    TaskFact.HIGH_POSES,
    TaskFact.FOOTPRINTS,
    TaskFact.POSE_HEIGHTS,
    TaskFact.FOV,
)
_PPO_POLICY = Structure(
    Kind.LEARNED,
    "policy trained for 1 M steps on the level's train scenes (250; zoom: the 3,000 of "
    "train-large; aif's 3,000 are untried for PPO on the other levels), over a hand-built "
    "canvas: each view pasted at its pose's cell (high views projected)",
)

SPECS: tuple[AgentSpec, ...] = (
    register_agent(
        AgentSpec(
            "aif",
            "active inference, Eq. 2 with a centre-weighted pixel likelihood and view memory "
            "(the suite's default)",
            (Told.PREFERRED,),
            build_aif,
            DEFAULT_MODEL,
            # the paper's clamp 0.25 (dev, GQN model: 4.88 steps; 0.05: 5.08; 0.01: 4.93);
            # reuse_unchanged, dev 40 scenes, off / on: paper 2.98 / 2.98, lookalike 3.52 / 3.40,
            # large 5.10 / 4.97, decisions 3.9x faster on large (docs/levels.md)
            AgentConfig(
                mode="centre", remember_views=True, visited_not_goal=True, reuse_unchanged=True
            ),
            paper_steps=3.7,
            golden=True,
            stochastic=True,
            loads=aif_files,
            reads=_MAP_READS,
            written_in=(_MAP_MODEL, _AIF_RULES),
            dev_tuned=f"{_MAP_DEV}; the variance clamp (the paper's kept) and reuse_unchanged; "
            "which training runs ship (expected regret on the select scenes: a stuck run is "
            "replaced, analysis.selection)",
            options=("model", "num_samples"),
        )
    ),
    register_agent(
        AgentSpec(
            "aif-gqn",
            "aif's scoring on the paper's GQN-like model (separates model from scoring)",
            (Told.PREFERRED,),
            build_aif,
            GQN_MODEL,
            AgentConfig(mode="centre", remember_views=True, visited_not_goal=True),
            paper_steps=3.7,
            only_levels=("paper",),
            stochastic=True,
            loads=aif_files,
            reads=_GQN_READS,
            written_in=(_GQN_MODEL, _AIF_RULES),
            dev_tuned=f"{_GQN_DEV}; the variance clamp (the paper's kept)",
            options=("model", "num_samples"),
        )
    ),
    register_agent(
        AgentSpec(
            "aif-no-memory",
            "aif without view memory: every pose predicted from the belief alone, as the paper",
            (Told.PREFERRED,),
            build_aif,
            DEFAULT_MODEL,
            AgentConfig(mode="centre", remember_views=False),
            only_levels=("paper",),  # an ablation of the paper level
            stochastic=True,
            loads=aif_files,
            reads=_MAP_READS,
            written_in=(_MAP_MODEL,),
            dev_tuned=_MAP_DEV,
            options=("model", "num_samples"),
        )
    ),
    register_agent(
        AgentSpec(
            "aif-paper",
            "faithful to the paper: Eq. 2 with its uniform pixel likelihood (Appendix A)",
            (Told.PREFERRED,),
            build_aif,
            GQN_MODEL,
            AgentConfig(mode="paper", remember_views=False),
            paper_steps=3.7,
            only_levels=("paper",),
            stochastic=True,
            loads=aif_files,
            reads=_GQN_READS,
            written_in=(_GQN_MODEL,),
            dev_tuned=_GQN_DEV,
            options=("model", "num_samples"),
        )
    ),
    register_agent(
        AgentSpec(
            "aif-explore",
            "epistemic term only (the paper's Section 4.1)",
            (),
            build_aif,
            GQN_MODEL,
            AgentConfig(mode="explore", remember_views=False),
            only_levels=("paper",),
            stochastic=True,
            loads=aif_files,
            reads=_GQN_READS,
            written_in=(_GQN_MODEL,),
            dev_tuned=_GQN_DEV,
            options=("model", "num_samples"),
        )
    ),
    register_agent(
        AgentSpec(
            "aif-pymdp",
            "pymdp active inference on a hand-specified discrete model (target cell, pose) "
            "with a colour/shape detector; 1-step expected free energy",
            (Told.TARGET, Told.PREFERRED_OFF_PAPER),
            build_pymdp,
            golden=True,
            reads=(
                TaskFact.POSE_COUNT,
                TaskFact.GRID,
                TaskFact.HIGH_POSES,
                TaskFact.POSE_POSITIONS,
                TaskFact.POSE_HEIGHTS,
                TaskFact.FOV,
                TaskFact.FOOTPRINTS,
                TaskFact.CUBE_SIZE,
                TaskFact.LOOKALIKES,
                TaskFact.LOOKALIKE_SHAPES,
            ),
            written_in=(
                Structure(
                    Kind.GIVEN,
                    "a POMDP written from the footprints and the look-alike count (uniform "
                    "prior over the target's cell, joint with the look-alike's where that fits: "
                    "600 states on lookalike and zoom); detector error 0.02",
                ),
                Structure(
                    Kind.RULES,
                    "the goal is the cell under a low pose; a high pose is never the goal; "
                    "a visited pose is not the goal; from above, the look-alikes' shapes say "
                    "whether the cube is the larger blob or the smaller",
                ),
            ),
            dev_tuned="the template detector's area_ratio and max_compactness (lookalike dev "
            "views); the view reader's SIDE_GAIN (zoom dev and validation views), MIN_MASS and "
            "SPLIT_MASS (views); planning horizon 1 (2 no better on dev)",
        )
    ),
    register_agent(
        AgentSpec(
            "ppo",
            "Stable-Baselines3 PPO on a memory canvas of everything seen",
            (Told.TARGET,),
            build_ppo,
            PPO_CHECKPOINT,
            golden=True,
            loads=ppo_files,
            reads=_PPO_READS,
            written_in=(_PPO_POLICY,),
            dev_tuned="",
            options=("ppo",),
        )
    ),
    register_agent(
        AgentSpec(
            "ppo-mask",
            "sb3-contrib MaskablePPO on ppo's memory canvas, visited poses masked (action_masks())",
            (Told.TARGET,),
            build_ppo,
            PPO_CHECKPOINT.with_name("ppo_mask_default.zip"),
            golden=True,
            loads=ppo_files,
            reads=_PPO_READS,
            written_in=(
                _PPO_POLICY,
                Structure(Kind.RULES, "a visited pose is not the goal (masked)"),
            ),
            dev_tuned="",
        )
    ),
    register_agent(
        AgentSpec(
            "ppo-lstm",
            "sb3-contrib RecurrentPPO on the latest view (8 x 8 px), pose and colour: no canvas, "
            "its own memory; actions sampled from its policy, seeded",
            (Told.TARGET,),
            build_ppo,
            PPO_CHECKPOINT.with_name("ppo_lstm_default.zip"),
            golden=True,
            stochastic=True,  # greedy, its LSTM policy repeats poses (docs/experiments.md)
            loads=ppo_files,
            reads=(TaskFact.POSE_COUNT,),
            written_in=(
                Structure(
                    Kind.LEARNED,
                    "policy trained for 1 M steps on the level's train scenes (250; zoom: the 3,000 "
                    "of train-large), a budget at which it is still learning "
                    "(docs/results/checkpoints.md); its LSTM is its only memory",
                ),
                Structure(
                    Kind.RULES,
                    "action head: each pose also scored by its offset from the latest view's cell, "
                    "the footprints and a square grid written in by hand (the 3 x 3 cells around a "
                    "low pose, 5 x 5 around a high one's; the grid's side from the pose count)",
                ),
            ),
            dev_tuned="sampled, not greedy, actions (lookalike dev: 11.7 steps against 29.4)",
            failures=(
                (
                    "large",
                    "measured on 40 dev scenes, two training seeds each: ppo's own per-cell head "
                    "on the LSTM, its grid given a per-cell projection of the LSTM's state, "
                    "collapses as ppo-lstm's head does (32.3 and 34.0 steps, 55-57% success), "
                    "and learns large when ppo's visited mask is handed to it instead (14.1 and "
                    "18.0 steps, 100%): in ppo's 1 M-step budget the LSTM does not learn the "
                    "memory of where it looked (benchmarks/lstm_head_check.py, "
                    "docs/experiments.md)",
                ),
            ),
        )
    ),
    register_agent(
        AgentSpec(
            "zoo",
            "a PPO or RecurrentPPO model trained by rl-baselines3-zoo with baselines/zoo/ppo.yml "
            "or ppo_lstm.yml (--zoo-model)",
            (Told.TARGET,),
            build_zoo,
            on_request=True,
            loads=zoo_files,
            reads=(TaskFact.GRID, TaskFact.POSE_COUNT),
            written_in=(
                Structure(
                    Kind.LEARNED, "the user's policy, over ppo's canvas or ppo-lstm's latest view"
                ),
            ),
            dev_tuned="",
            options=("zoo_model",),
        )
    ),
    register_agent(
        AgentSpec(
            "random",
            "uniform over unvisited poses, seeded",
            (),
            build_random,
            golden=True,
            stochastic=True,
            reads=(TaskFact.POSE_COUNT,),
            written_in=(Structure(Kind.RULES, "uniform over the poses not yet visited"),),
            dev_tuned="",
        )
    ),
    register_agent(
        AgentSpec(
            "grid",
            "the paper's systematic grid search, serpentine order",
            (),
            build_grid,
            paper_steps=12.5,
            golden=True,
            reads=(TaskFact.GRID,),
            written_in=(Structure(Kind.RULES, "one serpentine sweep of the low poses"),),
            dev_tuned="",
        )
    ),
    register_agent(
        AgentSpec(
            "heuristic",
            "sweeps the poses that reveal most unseen cells; goes to the target once its colour shows",
            (Told.TARGET,),
            build_heuristic,
            golden=True,
            reads=(
                TaskFact.GRID,
                TaskFact.POSE_HEIGHTS,
                TaskFact.FOV,
                TaskFact.FOOTPRINTS,
                TaskFact.CUBE_SIZE,
            ),
            written_in=(
                Structure(
                    Kind.RULES,
                    "the target is where its colour channel dominates, on the cell under the "
                    "nearest low pose; sweep the low pose showing most unseen cells; never a "
                    "high pose",
                ),
            ),
            dev_tuned="",
        )
    ),
    register_agent(
        AgentSpec(
            "heuristic-template",
            "colour and shape templates from the preferred image; looks from above first where it can",
            (Told.TARGET, Told.PREFERRED),
            build_template,
            golden=True,
            reads=(
                TaskFact.POSE_COUNT,
                TaskFact.GRID,
                TaskFact.HIGH_POSES,
                TaskFact.POSE_POSITIONS,
                TaskFact.POSE_HEIGHTS,
                TaskFact.FOV,
                TaskFact.FOOTPRINTS,
                TaskFact.CUBE_SIZE,
            ),
            written_in=(
                Structure(
                    Kind.RULES,
                    "the goal is the cell under a low pose, judged from a low view only (its rule "
                    "reads colour, not size, from a high view); widest high view first; nearest "
                    "candidate next",
                ),
            ),
            dev_tuned="shape thresholds area_ratio and max_compactness (lookalike dev views)",
        )
    ),
    register_agent(
        AgentSpec(
            "bayes",
            "the level's limit: perfect perception of each footprint, Bayes-optimal plan",
            (Told.TARGET, Told.SCENE),
            build_bayes,
            golden=True,
            reads=(TaskFact.POSE_COUNT, TaskFact.GRID, TaskFact.FOOTPRINTS, TaskFact.LOOKALIKES),
            written_in=(
                Structure(
                    Kind.GIVEN,
                    "the exact prior (objects on distinct uniform cells) and perception (a view "
                    "shows which object stands on each cell of its footprint); its Bayes-optimal "
                    "plan (on large depth 2, whose decisions score 0 against the exact plan)",
                ),
            ),
            dev_tuned="",
        )
    ),
    register_agent(
        AgentSpec(
            "oracle",
            "knows the goal pose: 1 step",
            (Told.GOAL,),
            build_oracle,
            golden=True,
            reads=(),
            written_in=(),
            dev_tuned="",
        )
    ),
)
"""The suite's agents, in the tables' order (``analysis.agents.AGENTS`` indexes them)."""
