"""Does `aif` read the cube out of a high view? Its imagined low views after one high view,
against the real ones, at the cube's pose and at its same-colour look-alikes'.

    .venv/bin/python benchmarks/high_view_reading.py                 # zoom dev, every seed
    .venv/bin/python benchmarks/high_view_reading.py --split test --training-seeds 0 1

On each scene of the split's bank (its fixed target colour) every shipped training seed
of `aif` first sees the widest high view (the pose `bayes` opens with; perfect perception
then knows which object is the cube). Scenes where that view does not show the cube and a
look-alike are skipped. Then, per seed:

* ``imagined``: the share of scenes where the agent's instrumental value (log P(o) of its
  imagined view, mean over its belief samples) of some look-alike's pose is at least the
  cube's pose's: its belief after the high view rates a look-alike as the likelier goal;
* ``real``: the same with the real low views of those poses from the bank, scored by the
  same preference: whether the preference itself can tell them apart (a real view only
  ever belongs to a visited pose, which `aif` never chooses again, so this one decides
  nothing: docs/experiments.md, the marginalised preference);
* ``G``: the share where its expected free energy of some look-alike's pose is at most the
  cube's pose's, and the mean difference of each term between the best-rated look-alike
  and the cube (look-alike minus cube, nats; the agent minimises G = -epistemic -
  instrumental, so a positive difference draws it to the look-alike);
* ``next``: where its next look goes: the cube's pose, a look-alike's, anywhere else.

Imagined far above real says the failure is the model's reading of the high view, not the
preference. Deterministic: the episode seeds are the evaluation's (``episode_seed``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from aif.agent import ActiveInferenceAgent
from aif.model import images_to_tensor
from analysis.agents import AGENTS, BuildOptions, build_policy
from analysis.regret import Limit
from baselines.bayes import observe, prior_belief, scene_facts
from envs.levels import bank_path, get_level
from envs.policy import episode_seed
from envs.scene import footprints, sample_scene
from envs.splits import target_for
from envs.threads import configure_threads
from envs.view_bank import ViewBank, ViewBankSearchEnv


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--level", default="zoom", help="a level with high poses")
    parser.add_argument("--split", default="dev", help="bank split (dev, validation, test)")
    parser.add_argument("--training-seeds", type=int, nargs="+", help="default: every shipped")
    args = parser.parse_args()
    config = get_level(args.level).config
    if not config.high_grid:
        parser.error(f"level {args.level!r} has no high poses")
    shipped = AGENTS["aif"].training_seeds(args.level)
    seeds = shipped if args.training_seeds is None else args.training_seeds
    if missing := sorted(set(seeds) - set(shipped)):
        parser.error(f"aif has no training seed {missing} on {args.level!r} (shipped: {shipped})")
    configure_threads()
    bank = ViewBank.load(bank_path(args.level, args.split), expect=config)
    env = ViewBankSearchEnv(bank)
    high = int(np.argmax(footprints(config).sum(axis=1)))  # the widest view
    print(f"{args.level} {args.split}: {len(bank.seeds)} scenes, first view from pose {high}")
    print(
        "seed  scenes  imagined  real     G  epistemic  instrumental"
        "   next: cube / look-alike / other   (s)"
    )
    for training_seed in seeds:
        start = time.perf_counter()
        options = BuildOptions(level=args.level, training_seed=training_seed)
        agent = build_policy("aif", env, config, options)
        assert isinstance(agent, ActiveInferenceAgent)
        imagined = real = by_g = 0
        epistemic_diff, instrumental_diff = [], []
        nexts = {"cube": 0, "look-alike": 0, "other": 0}
        for index, scene_seed in enumerate(bank.seeds.tolist()):
            target = target_for(scene_seed)
            facts = scene_facts(sample_scene(scene_seed, config), config, target)
            planner = Limit.of_level(args.level).planner(target)
            mask = planner.masks[high]
            shown = [c for c in facts.same_colour if mask >> c & 1]
            if not observe(planner, prior_belief(config), high, facts).located or not shown:
                continue
            obs, _ = env.reset(seed=scene_seed, options={"target": target})
            agent.reset(int(obs["target"]), obs["preferred"], seed=episode_seed(scene_seed))
            agent.act(obs)  # its own opening decision on the home view, then the forced one
            obs, *_ = env.step(high)
            agent.act(obs)  # fuses the high view and scores every pose
            terms = agent.last
            assert terms is not None
            views = torch.stack(
                [images_to_tensor(torch.from_numpy(bank.images[index, p])) for p in shown]
            )
            real_values = agent._instrumental(views).numpy()
            goal_view = images_to_tensor(torch.from_numpy(bank.images[index, facts.goal]))
            real_goal = float(agent._instrumental(goal_view[None])[0])
            imagined += bool(terms.instrumental[shown].max() >= terms.instrumental[facts.goal])
            real += bool(real_values.max() >= real_goal)
            best = shown[int(np.argmin(terms.free_energy[shown]))]
            by_g += bool(terms.free_energy[best] <= terms.free_energy[facts.goal])
            epistemic_diff.append(terms.epistemic[best] - terms.epistemic[facts.goal])
            instrumental_diff.append(terms.instrumental[best] - terms.instrumental[facts.goal])
            step = terms.action
            kind = "cube" if step == facts.goal else "look-alike" if step in shown else "other"
            nexts[kind] += 1
        n = sum(nexts.values())
        print(
            f"{training_seed:>4}  {n:>6}  {imagined / n:>8.0%}  {real / n:>4.0%}  "
            f"{by_g / n:>4.0%}  {np.mean(epistemic_diff):>+9.2f}  {np.mean(instrumental_diff):>+12.2f}   "
            f"{nexts['cube']:>4} / {nexts['look-alike']:>4} / {nexts['other']:>4}"
            f"   ({time.perf_counter() - start:.0f} s)",
            flush=True,
        )


if __name__ == "__main__":
    main()
