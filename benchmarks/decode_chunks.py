"""Benchmark: one decision's decoding in one batch against batches of a few poses.

    python benchmarks/decode_chunks.py [--repeats 12] [--processes 2]

An ``aif`` decision decodes every candidate pose for each of its 8 belief samples and
re-encodes the imagined views (``ActiveInferenceAgent._imagine``). This times that call,
from the prior, with ``aif.agent.DECODE_CHUNK_VIEWS`` set to each batch size in turn
(interleaved, one torch thread), for the paper level's GQN and map models and the large and
zoom levels' map models, and checks that every batch size gives the same bits as one batch.
``--processes 2`` runs two copies side by side, as ``make compare``'s two worker threads
decide side by side on this 2-core machine; each copy prints its own rows. Ratios are to one
batch of every view, measured in the same run.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import torch

import aif.agent
from aif.agent import ActiveInferenceAgent, AgentConfig
from aif.belief import prior, sample
from aif.checkpoint import GQN_MODEL, load_model
from analysis.agents import get_agent
from envs.levels import get_level

CASES = (("paper", "gqn"), ("paper", "map"), ("large", "map"), ("zoom", "map"))


def agent_for(level: str, model_kind: str) -> ActiveInferenceAgent:
    config = get_level(level).config
    stem = GQN_MODEL if model_kind == "gqn" else get_agent("aif").checkpoint_for(level)
    assert stem is not None
    model, _ = load_model(stem, expect=config)
    return ActiveInferenceAgent(model, config, AgentConfig(), f"{level}-{model_kind}")


def run(repeats: int, sizes: list[int], label: str) -> None:
    torch.set_num_threads(1)
    for level, model_kind in CASES:
        agent = agent_for(level, model_kind)
        belief = prior(agent.model.config.latent_dim)
        latents = sample(belief, agent.config.num_samples, torch.Generator().manual_seed(0))
        poses = torch.arange(agent.num_poses)
        views = len(poses) * len(latents)
        batches = [views, *sizes]
        times: dict[int, list[float]] = {b: [] for b in batches}
        results = {}
        with torch.inference_mode():
            for rep in range(repeats + 1):  # the first round warms up
                for b in batches:
                    aif.agent.DECODE_CHUNK_VIEWS = b
                    start = time.perf_counter()
                    results[b] = agent._imagine(belief, latents, poses)
                    if rep:
                        times[b].append(time.perf_counter() - start)
        reference = sorted(times[views])[repeats // 2]
        for b in batches:
            same = all(torch.equal(x, y) for x, y in zip(results[b], results[views], strict=True))
            median = sorted(times[b])[repeats // 2]
            print(
                f"{label}{level:<7} {model_kind:<4} {views:>4} views, batches of {b:>4}: "
                f"median {median * 1000:6.1f} ms, {median / reference:.2f} x one batch, "
                f"{'same bits' if same else 'DIFFERENT'}",
                flush=True,
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=12)
    parser.add_argument("--sizes", type=int, nargs="+", default=[192, 96, 48])
    parser.add_argument("--processes", type=int, default=1, help="copies run side by side")
    parser.add_argument("--label", default="", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.processes < 1:
        parser.error("--processes must be at least 1")
    if args.processes == 1:
        run(args.repeats, args.sizes, args.label)
        return
    argv = [sys.executable, __file__, "--repeats", str(args.repeats), "--sizes"]
    children = [
        subprocess.Popen([*argv, *map(str, args.sizes), "--label", f"[copy {i}] "])
        for i in range(args.processes)
    ]
    sys.exit(max(child.wait() for child in children))


if __name__ == "__main__":
    main()
