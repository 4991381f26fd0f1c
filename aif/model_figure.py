"""What the generative model learned: predicted vs real views of held-out dev scenes.

    python -m aif.model_figure --out aif/checkpoints/gqn_default_predictions.png

For a few dev scenes: the real views of every grid pose (top), and the model's
prediction of each pose from the belief mean after 3 and after 10 random context
views (the context poses framed in green; every other pose is unseen).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from aif.checkpoint import GQN_MODEL, load_model  # noqa: E402
from aif.model import encode_context  # noqa: E402
from envs.io import atomic_write  # noqa: E402
from envs.runs import parse_args, run_cli
from envs.view_bank import ViewBank  # noqa: E402


@dataclass
class ModelFigureArgs:
    """Predicted vs real views of held-out dev scenes."""

    out: Path = Path("aif/checkpoints/gqn_default_predictions.png")
    """Output PNG."""
    model: Path = GQN_MODEL
    """Model checkpoint stem."""
    bank: Path = Path("data/banks/dev.npz")
    """Held-out dev view bank."""
    scenes: int = 3
    """Number of dev scenes shown."""
    seed: int = 0
    """Seed of the context draw."""


def mosaic(images: np.ndarray, rows: int, cols: int, pad: int = 2) -> np.ndarray:
    """(N, H, W, 3) -> one image with the views laid out as the grid."""
    h, w = images.shape[1:3]
    out = np.full((rows * (h + pad) + pad, cols * (w + pad) + pad, 3), 255, np.uint8)
    for i, img in enumerate(images):
        r, c = divmod(i, cols)
        out[
            pad + r * (h + pad) : pad + r * (h + pad) + h,
            pad + c * (w + pad) : pad + c * (w + pad) + w,
        ] = img
    return out


def main(argv: list[str] | None = None) -> None:
    args = parse_args(ModelFigureArgs, argv, "aif.model_figure")
    bank = ViewBank.load(args.bank)
    model, meta = load_model(args.model, expect=bank.config)
    rng = np.random.default_rng(args.seed)
    poses = torch.from_numpy(bank.poses)
    cfg = bank.config
    fig, axes = plt.subplots(args.scenes, 3, figsize=(11, 3.8 * args.scenes))
    axes = np.atleast_2d(axes)
    for row in range(args.scenes):
        axes[row, 0].imshow(mosaic(bank.images[row], cfg.grid_rows, cfg.grid_cols))
        axes[row, 0].set_title(f"dev scene {bank.seeds[row]}: real views")
        for col, k in ((1, 3), (2, 10)):
            context = rng.permutation(cfg.num_poses)[:k]
            images = torch.from_numpy(bank.images[row][context][None])
            with torch.no_grad():
                belief = encode_context(model, images, poses[context][None])
                pred = model.decoder(belief.mu.expand(cfg.num_poses, -1), poses)
            pred_u8 = (pred.movedim(1, -1).numpy() * 255).round().astype(np.uint8)
            sse = ((pred.movedim(1, -1).numpy() - bank.images[row] / 255.0) ** 2).sum(
                axis=(1, 2, 3)
            )
            unseen = np.setdiff1d(np.arange(cfg.num_poses), context)
            ax = axes[row, col]
            ax.imshow(mosaic(pred_u8, cfg.grid_rows, cfg.grid_cols))
            side = cfg.image_size + 2
            for c in context:
                r, q = divmod(int(c), cfg.grid_cols)
                ax.add_patch(
                    Rectangle(
                        (q * side + 1, r * side + 1), side, side, fill=False, edgecolor="lime", lw=2
                    )
                )
            ax.set_title(
                f"predicted from {k} views (green); unseen-pose SSE {sse[unseen].mean():.0f}",
                fontsize=9,
            )
        for ax in axes[row]:
            ax.axis("off")
    tol = meta.get("metrics", {}).get("tolerance_sse")
    dev = meta.get("metrics", {}).get("dev_sse")
    fig.suptitle(
        f"{args.model.name}: held-out dev SSE {dev:.1f} vs tolerance {tol:g} (sum over 64x64x3, pixels in [0,1])"
    )
    fig.tight_layout()
    atomic_write(args.out, lambda p: fig.savefig(p, format="png", dpi=80))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    run_cli(main)
