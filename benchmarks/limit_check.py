"""Does a level's limit hold? Ideal-observer rules on the real images against ``bayes``.

    .venv/bin/python benchmarks/limit_check.py                     # every level, 300 test scenes
    .venv/bin/python benchmarks/limit_check.py --levels zoom --split validation

``bayes`` is credited with a perception (``baselines.bayes``); the rules of
``baselines.ideal_observer`` read only the rendered views. On the level's ``--split``
bank (rendered first if missing) each scene runs with its fixed target colour:

* ``bayes``: the limit (privileged perception, Bayes-optimal plan);
* ``bayes-colour-only`` (levels with high poses): the earlier limit, a high view showing
  colour only, which the rules beat (so the check can fail);
* ``sighted-bayes``: ``bayes``'s plan on perception read from the pixels, calibrated on
  the ``--calibration`` split's renders (other scenes);
* ``size-rule`` (levels with high poses): the one-line rule from above, no calibration.

Prints each one's mean steps, its paired difference from ``bayes`` (mean and a 95%
percentile-bootstrap interval, 10,000 resamples, seed 0) and how many scenes it took
fewer or more steps on. A rule beats the limit when the interval lies below 0. Then the
expected steps of ``bayes`` over the prior per target colour, and what the blue tile's
leak into low views two cells away could be worth at most: the expected steps if the
tile's cell were known from the start (more than any leak shows).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from baselines.bayes import BayesPlanner, BayesSearch, privileged_scene
from baselines.ideal_observer import SightedBayes, SizeRule, calibrate, lookalike_shapes
from envs.levels import LEVELS, bank_path, get_level
from envs.policy import Policy, run_episode
from envs.scene import sample_scene
from envs.splits import parse_seeds
from envs.view_bank import ViewBank, ViewBankSearchEnv, render_bank

BOOTSTRAP_RESAMPLES = 10_000


def load_bank(level: str, split: str) -> ViewBank:
    """The level's bank of ``split``, rendered into its default path first if missing."""
    path = bank_path(level, split)
    config = get_level(level).config
    if not path.exists():
        return render_bank(parse_seeds(split), config, path)
    return ViewBank.load(path, expect=config)


def paired_interval(diff: np.ndarray, seed: int = 0) -> tuple[float, float]:
    """95% percentile-bootstrap interval of the mean of per-scene differences."""
    rng = np.random.default_rng(seed)
    means = diff[rng.integers(0, len(diff), (BOOTSTRAP_RESAMPLES, len(diff)))].mean(axis=1)
    low, high = np.percentile(means, [2.5, 97.5])
    return float(low), float(high)


def steps_on_bank(env: ViewBankSearchEnv, policy: Policy) -> np.ndarray:
    """(S,) steps-to-goal of ``policy`` on every scene of the bank, its fixed target each."""
    return np.array([run_episode(env, policy, int(s)).steps for s in env.bank.seeds])


def tile_known_steps(planner: BayesPlanner) -> float:
    """Expected steps over the prior if one same-colour look-alike's cell were known from
    the start: the most that any partial sight of it (the tile's corner) can be worth."""
    n = planner.num_cells
    everything = (1 << n) - 1
    return float(np.mean([planner.value(everything & ~(1 << c), 0, 1) for c in range(n)]))


def check_level(level: str, split: str, calibration_split: str) -> None:
    spec = get_level(level)
    config = spec.config
    bank = load_bank(level, split)
    env = ViewBankSearchEnv(bank)
    t0 = time.perf_counter()
    reference = load_bank(level, calibration_split)
    scenes = [sample_scene(int(s), config) for s in reference.seeds]
    fitted = calibrate(config, scenes, reference.images, reference.preferred)
    bayes = BayesSearch(config, privileged_scene(env), spec.bayes_horizon)
    agents: dict[str, Policy] = {"bayes": bayes}
    if config.high_grid:
        agents["bayes-colour-only"] = BayesSearch(
            config, privileged_scene(env), spec.bayes_horizon, high_shows_shape=False
        )
    agents["sighted-bayes"] = SightedBayes(config, fitted, planners=bayes.planners)
    if config.high_grid:
        agents["size-rule"] = SizeRule(config)
    steps = {name: steps_on_bank(env, agent) for name, agent in agents.items()}
    seconds = time.perf_counter() - t0
    print(f"\n## {level}: {len(bank.seeds)} scenes of {split} ({seconds:.0f} s)")
    print(
        f"{'agent':>18} {'mean steps':>10} {'minus bayes':>11} {'95% CI':>17} {'fewer':>5} {'more':>5}"
    )
    for name, s in steps.items():
        diff = s - steps["bayes"]
        low, high = paired_interval(diff)
        print(
            f"{name:>18} {s.mean():>10.3f} {diff.mean():>+11.3f} [{low:+7.3f}, {high:+7.3f}] "
            f"{int((diff < 0).sum()):>5} {int((diff > 0).sum()):>5}"
        )
    for target in range(3):
        planner = bayes.planners[target]
        line = f"expected over the prior, target {target}: {planner.expected_steps():.4f}"
        if "tile" in lookalike_shapes(config, target):
            line += f"; with the tile's cell known from the start {tile_known_steps(planner):.4f}"
        print(line)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--levels", nargs="+", default=list(LEVELS), help="levels to check")
    parser.add_argument("--split", default="test", help="scenes to run (default: the 300 test)")
    parser.add_argument(
        "--calibration", default="dev", help="scenes whose renders calibrate sighted-bayes"
    )
    args = parser.parse_args(argv)
    for level in args.levels:
        check_level(level, args.split, args.calibration)


if __name__ == "__main__":
    main()
