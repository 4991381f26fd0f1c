"""Benchmark: one decision's decoding and re-encoding, training graph against evaluation forms.

    python benchmarks/decision_forms.py [--threads 1] [--repeats 10]

An ``aif`` decision decodes every candidate pose for each belief sample and re-encodes the
imagined views (25 poses x 8 samples on the paper level). For the shipped GQN and map
models this times that batch through the graph the models were trained with (train mode,
``aif.model``'s concatenated coordinates and upsampled maps) and through the evaluation
forms an agent runs (eval mode: ``add_coordinate_response``, ``upsampled_conv``, in-place
activations, channels-last decoder maps, ``sub_pixel_image``), each with glibc's default allocator and with freed memory retained
(``envs.threads.retain_freed_memory``, which every command sets). The allocator setting
holds for a whole process, so each allocator runs in its own child process; all four
rows come from one run, with their ratio to the first. It also prints the largest
difference between the two forms' views.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import time

import torch

from aif.checkpoint import DEFAULT_MODEL, GQN_MODEL, load_model
from aif.model import GenerativeModel
from envs.config import SearchConfig
from envs.scene import camera_poses
from envs.threads import retain_freed_memory


def batch(model: GenerativeModel, latents: torch.Tensor, viewpoints: torch.Tensor) -> None:
    """Decode every (pose, sample) and re-encode the imagined views, as a decision does."""
    model.encoder(model.decoder(latents, viewpoints), viewpoints)


def time_forms(threads: int, repeats: int, samples: int) -> dict[str, dict[str, float]]:
    """Per model: mean seconds of one batch in each form, and the views' largest difference."""
    torch.set_num_threads(threads)
    viewpoints = torch.from_numpy(camera_poses(SearchConfig())).repeat_interleave(samples, 0)
    out: dict[str, dict[str, float]] = {}
    for stem in (GQN_MODEL, DEFAULT_MODEL):
        model, _ = load_model(stem)
        generator = torch.Generator().manual_seed(0)
        latents = torch.randn(len(viewpoints), model.config.latent_dim, generator=generator)

        row: dict[str, float] = {}
        with torch.inference_mode():
            for form, train in (("training graph", True), ("evaluation forms", False)):
                model.train(train)
                batch(model, latents, viewpoints)  # warm-up
                start = time.perf_counter()
                for _ in range(repeats):
                    batch(model, latents, viewpoints)
                row[form] = (time.perf_counter() - start) / repeats
            model.train()
            exact = model.decoder(latents, viewpoints)
            model.eval()
            row["max_view_difference"] = float(
                (model.decoder(latents, viewpoints) - exact).abs().max()
            )
        out[stem.name] = row
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--samples", type=int, default=8, help="belief samples per pose")
    parser.add_argument("--child", choices=("default", "retained"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        if args.child == "retained" and not retain_freed_memory():
            raise SystemExit("retain_freed_memory did not apply (not glibc?)")
        print(json.dumps(time_forms(args.threads, args.repeats, args.samples)))
        return
    results = {}
    for allocator in ("default", "retained"):
        command = [sys.executable, __file__, "--child", allocator]
        command += ["--threads", str(args.threads), "--repeats", str(args.repeats)]
        command += ["--samples", str(args.samples)]
        run = subprocess.run(command, capture_output=True, text=True, check=True)
        results[allocator] = json.loads(run.stdout.strip().splitlines()[-1])
    poses = SearchConfig().num_poses
    print(
        f"{platform.machine()}, {args.threads} torch thread(s); one decision's batch: "
        f"{poses} poses x {args.samples} samples, decoded and re-encoded; mean of {args.repeats}"
    )
    print(f"{'model':>16} {'form':>17} {'allocator':>9} {'s':>7} {'ratio':>6}")
    for model in results["default"]:
        reference = results["default"][model]["training graph"]
        for form in ("training graph", "evaluation forms"):
            for allocator in ("default", "retained"):
                seconds = results[allocator][model][form]
                print(
                    f"{model:>16} {form:>17} {allocator:>9} {seconds:>7.3f} "
                    f"{seconds / reference:>6.2f}"
                )
        difference = results["default"][model]["max_view_difference"]
        print(f"{model:>16} largest view difference between the forms: {difference:.1e}")


if __name__ == "__main__":
    main()
