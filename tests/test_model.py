"""Generative model: shapes, Gaussian fusion, GECO, a short training, checkpoints."""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from aif.belief import Belief, fuse, fuse_many, kl_divergence, kl_to_standard_normal, prior
from aif.checkpoint import DEFAULT_MODEL, GQN_MODEL, CheckpointError, load_model, save_model, seal
from aif.geco import GecoState, geco_update
from aif.layers import (
    add_coordinate_response,
    coordinate_channels,
    sub_pixel_image,
    upsample2x,
    upsampled_conv,
)
from aif.model import GenerativeModel, check_map_fits_task, neighbourhood_cells
from aif.model_config import FAST_LAYOUT, OUT_OF_VIEW_VAR, ModelConfig, viewpoint_normalisation
from aif.train_data import batch_loss, sample_batch
from envs.config import SearchConfig
from envs.scene import camera_poses


def test_shapes() -> None:
    model = GenerativeModel(ModelConfig())
    images = torch.rand(5, 3, 64, 64)
    viewpoints = torch.randn(5, 7)
    mu, var = model.encoder(images, viewpoints)
    assert mu.shape == var.shape == (5, 32) and bool((var > 0).all())
    out = model.decoder(torch.randn(5, 32), viewpoints)
    assert out.shape == (5, 3, 64, 64) and float(out.min()) >= 0 and float(out.max()) <= 1


@pytest.mark.parametrize("half_width", [0.0, 0.75])
@pytest.mark.parametrize(("kernel", "stride"), [(3, 1), (4, 2)])  # decoder's, encoder's
def test_closed_form_coordinate_response_equals_convolving_the_coordinates(
    half_width: float, kernel: int, stride: int
) -> None:
    generator = torch.Generator().manual_seed(0)
    conv = torch.nn.Conv2d(6 + 2, 5, kernel, stride=stride, padding=1)
    x = torch.randn(7, 6, 16, 16, generator=generator)
    viewpoint = torch.randn(7, 7, generator=generator)
    exact = conv(torch.cat([x, coordinate_channels(x, viewpoint, half_width)], dim=1))
    out = torch.nn.functional.conv2d(x, conv.weight[:, :6], conv.bias, stride, 1)
    closed = add_coordinate_response(out, conv, x.shape[-2:], viewpoint, half_width)
    assert closed.shape == exact.shape
    torch.testing.assert_close(closed, exact, rtol=0, atol=1e-5)


@pytest.mark.parametrize("half_width", [0.0, 0.75])
def test_coordinate_response_adds_in_place_to_a_channels_last_map(half_width: float) -> None:
    """The decoder's evaluation form keeps its maps channels-last (``FAST_LAYOUT``): there the
    response is added in place, in that layout, with the same numbers."""
    generator = torch.Generator().manual_seed(1)
    conv = torch.nn.Conv2d(6 + 2, 5, 3, padding=1)
    x = torch.randn(7, 6, 16, 16, generator=generator)
    viewpoint = torch.randn(7, 7, generator=generator)
    out = torch.nn.functional.conv2d(x, conv.weight[:, :6], conv.bias, 1, 1)
    expected = add_coordinate_response(out.clone(), conv, x.shape[-2:], viewpoint, half_width)
    last = out.contiguous(memory_format=FAST_LAYOUT)
    closed = add_coordinate_response(last, conv, x.shape[-2:], viewpoint, half_width)
    assert closed.data_ptr() == last.data_ptr() and closed.is_contiguous(memory_format=FAST_LAYOUT)
    torch.testing.assert_close(closed, expected, rtol=0, atol=1e-5)


@pytest.mark.parametrize("layout", [torch.contiguous_format, torch.channels_last])
def test_sub_pixel_image_is_the_sigmoid_of_the_shuffled_convolution(layout) -> None:
    generator = torch.Generator().manual_seed(2)
    conv = torch.nn.Conv2d(16, 12, 3, padding=1)
    x = torch.randn(5, 16, 8, 8, generator=generator).contiguous(memory_format=layout)
    expected = torch.sigmoid(torch.nn.functional.pixel_shuffle(conv(x), 2))
    with torch.inference_mode():
        image = sub_pixel_image(x, conv)
    assert image.shape == (5, 3, 16, 16) and image.is_contiguous()
    torch.testing.assert_close(image, expected, rtol=0, atol=1e-6)


def test_upsampled_conv_equals_convolving_the_upsampled_map() -> None:
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(3, 4, 5, 6, generator=generator)
    weight = torch.randn(7, 4, 3, 3, generator=generator)
    bias = torch.randn(7, generator=generator)
    exact = torch.nn.functional.conv2d(upsample2x(x), weight, bias, padding=1)
    torch.testing.assert_close(upsampled_conv(x, weight, bias), exact, rtol=0, atol=1e-5)


@pytest.mark.parametrize("stem", [GQN_MODEL, DEFAULT_MODEL], ids=lambda s: s.name)
def test_shipped_models_evaluate_as_they_were_trained(stem: Path) -> None:
    """Evaluation mode (the closed form) gives the training graph's views and beliefs."""
    model, _ = load_model(stem)
    generator = torch.Generator().manual_seed(0)
    viewpoints = torch.from_numpy(camera_poses(SearchConfig())).repeat(2, 1)
    latents = torch.randn(len(viewpoints), model.config.latent_dim, generator=generator)
    with torch.inference_mode():
        views = model.eval().decoder(latents, viewpoints)
        mu, var = model.encoder(views, viewpoints)
        views_trained = model.train().decoder(latents, viewpoints)
        mu_trained, var_trained = model.encoder(views, viewpoints)
    model.eval()
    torch.testing.assert_close(views, views_trained, rtol=0, atol=3e-4)
    torch.testing.assert_close(mu, mu_trained, rtol=0, atol=1e-5)
    torch.testing.assert_close(var, var_trained, rtol=1e-5, atol=0)


def test_product_of_gaussians_matches_closed_form() -> None:
    torch.manual_seed(0)
    mu = torch.randn(1, 3, 4)
    var = torch.rand(1, 3, 4) + 0.1
    fused = fuse_many(mu, var)
    prec = 1 + (1 / var).sum(1)
    torch.testing.assert_close(fused.var, 1 / prec)
    torch.testing.assert_close(fused.mu, (mu / var).sum(1) / prec)
    # sequential Kalman updates from the prior give the same belief, in any order
    for order in itertools.permutations(range(3)):
        belief = prior(4, (1,))
        for i in order:
            belief = fuse(belief, mu[:, i], var[:, i])
        torch.testing.assert_close(belief.mu, fused.mu)
        torch.testing.assert_close(belief.var, fused.var)


def test_extra_observation_never_increases_variance() -> None:
    torch.manual_seed(1)
    belief = prior(8)
    for _ in range(20):
        new = fuse(belief, torch.randn(8) * 3, torch.rand(8) * 5 + 1e-3)
        assert bool((new.var <= belief.var).all())
        belief = new


def test_no_observation_is_the_prior() -> None:
    belief = fuse_many(torch.zeros(2, 3, 4), torch.ones(2, 3, 4), mask=torch.zeros(2, 3))
    torch.testing.assert_close(belief.mu, torch.zeros(2, 4))
    torch.testing.assert_close(belief.var, torch.ones(2, 4))


def test_kl_closed_form_matches_monte_carlo() -> None:
    torch.manual_seed(2)
    q = Belief(torch.randn(3), torch.rand(3) + 0.2)
    p = Belief(torch.randn(3), torch.rand(3) + 0.5)
    x = q.mu + q.var.sqrt() * torch.randn(400_000, 3)

    def log_pdf(b: Belief) -> torch.Tensor:
        return (-0.5 * ((x - b.mu) ** 2 / b.var + torch.log(2 * torch.pi * b.var))).sum(-1)

    mc = float((log_pdf(q) - log_pdf(p)).mean())
    assert abs(float(kl_divergence(q, p)) - mc) < 0.02
    torch.testing.assert_close(kl_to_standard_normal(q), kl_divergence(q, prior(3)))


def test_geco_multiplier_rises_when_violated_falls_when_met_and_stays_bounded() -> None:
    def run(state: GecoState, constraint: float, steps: int, step_size: float) -> GecoState:
        for _ in range(steps):
            state = geco_update(
                state,
                constraint=constraint,
                tolerance=75.0,
                step_size=step_size,
                lagrange_min=0.01,
                lagrange_max=100,
            )
        return state

    state = run(GecoState(20.0), constraint=30.0, steps=50, step_size=0.01)
    assert state.lagrange > 20.0
    high = state.lagrange
    state = run(state, constraint=-40.0, steps=2000, step_size=0.01)
    assert state.lagrange < high
    assert state.lagrange == pytest.approx(0.01)
    state = run(state, constraint=500.0, steps=5000, step_size=0.05)
    assert state.lagrange == pytest.approx(100.0)


def test_short_training_lowers_the_loss(small_bank) -> None:
    bank, _ = small_bank
    torch.manual_seed(0)
    model = GenerativeModel(ModelConfig())
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    rng = np.random.default_rng(0)
    poses = torch.from_numpy(bank.poses)
    fixed = sample_batch(bank, np.random.default_rng(99), 4, 5, 5)

    def held_loss() -> float:
        with torch.no_grad():
            kl, sse = batch_loss(model, bank, poses, *fixed, torch.Generator().manual_seed(0))
        return float(sse.mean())

    before = held_loss()
    for _ in range(60):
        kl, sse = batch_loss(model, bank, poses, *sample_batch(bank, rng, 4, 3, 10))
        loss = kl.mean() + 20 * sse.mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert held_loss() < 0.5 * before


def test_checkpoint_round_trip(tmp_path) -> None:
    model = GenerativeModel(ModelConfig())
    save_model(tmp_path / "m", model, SearchConfig())
    loaded, meta = load_model(tmp_path / "m", expect=SearchConfig())
    for (k, x), (_, y) in zip(model.state_dict().items(), loaded.state_dict().items(), strict=True):
        torch.testing.assert_close(x, y, msg=k)
    assert meta["search_fingerprint"] == SearchConfig().fingerprint()


def test_damaged_and_mismatched_checkpoints_are_refused(tmp_path) -> None:
    model = GenerativeModel(ModelConfig())
    save_model(tmp_path / "m", model, SearchConfig())
    with pytest.raises(CheckpointError, match="another task configuration.*fov_rad"):
        load_model(tmp_path / "m", expect=dataclasses.replace(SearchConfig(), fov_rad=1.4))
    weights = tmp_path / "m.safetensors"
    data = bytearray(weights.read_bytes())
    weights.write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(CheckpointError, match="weights .*m.safetensors do not match"):
        load_model(tmp_path / "m")
    with pytest.raises(CheckpointError, match="no model config"):
        load_model(tmp_path / "missing")


def _saved(tmp_path: Path) -> Path:
    save_model(tmp_path / "m", GenerativeModel(ModelConfig()), SearchConfig())
    return tmp_path / "m"


def test_flipped_bytes_in_the_weights_are_refused(tmp_path) -> None:
    stem = _saved(tmp_path)
    weights = stem.with_suffix(".safetensors")
    data = bytearray(weights.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(b ^ 0xFF for b in data[middle : middle + 64])
    weights.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="weights_sha256"):
        load_model(stem)


@pytest.mark.parametrize(
    "edit",
    [
        lambda m: m["model_config"]["viewpoint_scale"].__setitem__(0, 0.5),
        lambda m: m["model_config"].__setitem__("min_var", 0.01),
        lambda m: m["search_config"].__setitem__("height_m", 0.3),
    ],
    ids=["viewpoint_scale", "min_var", "search_config"],
)
def test_edited_config_numbers_are_refused(tmp_path, edit) -> None:
    stem = _saved(tmp_path)
    meta = json.loads(stem.with_suffix(".json").read_text())
    edit(meta)
    stem.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="config_sha256"):
        load_model(stem)


def test_checkpoint_without_checksums_is_refused_until_sealed(tmp_path) -> None:
    stem = _saved(tmp_path)
    weights = stem.with_suffix(".safetensors").read_bytes()
    meta = json.loads(stem.with_suffix(".json").read_text())
    del meta["checksums"]
    stem.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="python -m aif.checkpoint --seal"):
        load_model(stem)
    assert seal(stem) and not seal(stem)  # sealing twice is a no-op
    load_model(stem)
    assert stem.with_suffix(".safetensors").read_bytes() == weights  # weights untouched
    stem.with_suffix(".safetensors").write_bytes(weights[:-8] + b"12345678")
    with pytest.raises(CheckpointError, match="weights_sha256"):
        seal(stem)  # a damaged sealed checkpoint is not sealed again


@pytest.mark.parametrize("stem", [DEFAULT_MODEL, GQN_MODEL, GQN_MODEL.with_name("gqn_paper")])
def test_shipped_checkpoints_are_sealed(stem: Path) -> None:
    meta = json.loads(stem.with_suffix(".json").read_text())
    assert set(meta["checksums"]) == {"weights_sha256", "config_sha256"}
    load_model(stem, expect=SearchConfig())


def test_default_model_is_the_default_agents() -> None:
    from analysis.agents import AGENTS

    assert AGENTS["aif"].checkpoint == DEFAULT_MODEL
    assert DEFAULT_MODEL.name == "spatial_default" and GQN_MODEL.name == "gqn_default"


def _spatial_config(cell_dim: int = 2) -> ModelConfig:
    task = SearchConfig()
    norm = viewpoint_normalisation(
        camera_poses(task), task.height_m * float(np.tan(task.fov_rad / 2))
    )
    return ModelConfig(
        architecture="spatial",
        map_rows=task.grid_rows,
        map_cols=task.grid_cols,
        cell_dim=cell_dim,
        latent_dim=task.num_poses * cell_dim,
        encoder_channels=(8, 8, 8, 8),
        decoder_channels=(8, 8, 8, 8),
        **norm,
    )


def test_spatial_map_cells_are_the_cells_each_view_covers() -> None:
    from baselines.search import ColourHeuristic

    task = SearchConfig()
    cells = neighbourhood_cells(torch.from_numpy(camera_poses(task)), _spatial_config())
    assert cells[:, 4].tolist() == list(range(task.num_poses))  # cell p lies under pose p
    covers = ColourHeuristic(task).covers  # from the camera's geometry, not the model
    for p in range(task.num_poses):
        assert sorted(c for c in cells[p].tolist() if c >= 0) == np.flatnonzero(covers[p]).tolist()


@torch.no_grad()
def test_spatial_model_writes_and_reads_only_the_cells_in_view() -> None:
    torch.manual_seed(0)
    cfg = _spatial_config()
    model = GenerativeModel(cfg)
    poses = torch.from_numpy(camera_poses(SearchConfig()))
    cells = neighbourhood_cells(poses, cfg)
    mu, var = model.encoder(torch.rand(len(poses), 3, 64, 64), poses)
    assert mu.shape == var.shape == (len(poses), cfg.latent_dim)
    informed = (var.view(len(poses), -1, cfg.cell_dim) < OUT_OF_VIEW_VAR).all(-1)
    for p in range(len(poses)):
        assert np.flatnonzero(informed[p].numpy()).tolist() == sorted(
            c for c in cells[p].tolist() if c >= 0
        )
    # the decoder at pose 0 (a corner: cells 0, 1, 5, 6) ignores every other cell
    latent = torch.randn(1, cfg.latent_dim)
    elsewhere = latent.clone().view(1, -1, cfg.cell_dim)
    elsewhere[:, [2, 3, 4, 7, 12, 24]] += 5.0
    inside = latent.clone().view(1, -1, cfg.cell_dim)
    inside[:, 6] += 5.0
    view = model.decoder(latent, poses[:1])
    torch.testing.assert_close(model.decoder(elsewhere.view(1, -1), poses[:1]), view)
    assert float((model.decoder(inside.view(1, -1), poses[:1]) - view).abs().max()) > 1e-4


def test_spatial_config_needs_a_consistent_latent_size() -> None:
    with pytest.raises(ValueError, match="latent_dim = map_rows"):
        ModelConfig(architecture="spatial", map_rows=5, map_cols=5, cell_dim=4, latent_dim=32)
    with pytest.raises(ValueError, match="architecture"):
        ModelConfig(architecture="transformer")  # type: ignore[arg-type]


def test_spatial_map_must_fit_the_task() -> None:
    cfg = _spatial_config()
    check_map_fits_task(cfg, SearchConfig())  # the default task fits
    with pytest.raises(ValueError, match="grid is 4 x 5"):
        check_map_fits_task(cfg, dataclasses.replace(SearchConfig(), grid_rows=4))
    with pytest.raises(ValueError, match="3 x 3 cells"):
        check_map_fits_task(cfg, dataclasses.replace(SearchConfig(), fov_rad=2.0))


@torch.no_grad()
def test_high_branch_reads_and_writes_the_cells_a_high_view_shows() -> None:
    """On the zoom level a high view's cells (16 to 25, from the camera's geometry) are the
    ones its branch writes; low views keep their 3 x 3; a model without the branch, or whose
    high side disagrees with the camera, is refused."""
    from aif.train import normalised_model_config
    from envs.levels import LEVELS
    from envs.scene import footprints

    task = LEVELS["zoom"].config
    base = ModelConfig(
        architecture="spatial",
        map_rows=5,
        map_cols=5,
        cell_dim=2,
        latent_dim=50,
        encoder_channels=(8, 8, 8, 8),
        decoder_channels=(8, 8, 8, 8),
        high_side=5,
    )
    cfg = normalised_model_config(base, task, camera_poses(task))
    torch.manual_seed(0)
    model = GenerativeModel(cfg)
    poses = torch.from_numpy(camera_poses(task))
    _, var = model.encoder(torch.rand(len(poses), 3, 64, 64), poses)
    informed = (var.view(len(poses), -1, cfg.cell_dim) < OUT_OF_VIEW_VAR).all(-1).numpy()
    np.testing.assert_array_equal(informed, footprints(task))
    assert informed[25:].sum(1).tolist() == [16, 20, 16, 20, 25, 20, 16, 20, 16]
    # the corner high view (pose 25) decodes from its 16 cells only
    latent = torch.randn(1, cfg.latent_dim)
    moved = latent.clone().view(1, -1, cfg.cell_dim)
    moved[:, 4] += 5.0  # cell 4: row 0, column 4, outside pose 25's view
    torch.testing.assert_close(
        model.decoder(moved.view(1, -1), poses[25:26]), model.decoder(latent, poses[25:26])
    )
    with pytest.raises(ValueError, match="high-side"):
        check_map_fits_task(dataclasses.replace(cfg, high_side=0), task)
    with pytest.raises(ValueError, match="pose 25"):
        check_map_fits_task(dataclasses.replace(cfg, high_side=3), task)
