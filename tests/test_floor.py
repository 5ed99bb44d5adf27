"""The physics floor (`benchmarks.floor`): the fit recovers known controls, and the floor runs on real data."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from benchmarks import floor
from benchmarks.dataset import DatasetConfig, load_dataset
from benchmarks.metrics import displacement_errors
from benchmarks.run.plan import split_indices
from f1race_env.vehicle import DEFAULT_PARAMS as P
from predictors import bicycle
from predictors import single_track as st

B, L = 4, 10


def straight_histories(rng: np.random.Generator) -> np.ndarray:
    """(B, L, 4) clean histories of cars driving straight at constant speed: the single-track initial state the
    floor estimates from them is exact (delta, yaw rate and slip 0)."""
    heading, speed, start = rng.uniform(-np.pi, np.pi, B), rng.uniform(3.0, 7.0, B), rng.uniform(-5, 5, (B, 2))
    t = (np.arange(L) - (L - 1)) * 0.01
    h = np.empty((B, L, 4))
    h[..., 0] = start[:, :1] + speed[:, None] * t * np.cos(heading)[:, None]
    h[..., 1] = start[:, 1:] + speed[:, None] * t * np.sin(heading)[:, None]
    h[..., 2], h[..., 3] = heading[:, None], speed[:, None]
    return h


@pytest.mark.parametrize("layer", floor.LAYERS)
def test_fit_recovers_known_controls(layer):
    """Futures simulated by the layer's own rollout from known bounded controls are fitted to < 1 mm ADE (a
    20-step horizon keeps the single-track fit fast)."""
    rng = np.random.default_rng(1)
    history, horizon = straight_histories(rng), 20
    limits = (P.sv_max, P.a_max) if layer == "single_track" else (P.s_max, P.a_max)
    k = np.arange(horizon)[None, :, None] * 0.01
    shape = (B, 1, 2)
    wave = rng.uniform(0.2, 0.7, shape) * np.sin(2 * np.pi * rng.uniform(1, 4, shape) * k + rng.uniform(0, 6, shape))
    controls = torch.from_numpy(wave * np.array(limits))
    if layer == "single_track":
        state0 = torch.zeros(B, 7, dtype=torch.float64)
        state0[:, :2], state0[:, 3], state0[:, 4] = (torch.from_numpy(history[:, -1, c]) for c in ([0, 1], 3, 2))
        future = st.rollout(state0, controls, P)[..., [0, 1, 4, 3]].numpy()
    else:
        p0 = torch.from_numpy(history[:, -1])
        future = bicycle.rollout(p0, controls, 0.01, P.wheelbase, P.lr, layer).numpy()
    start_error = displacement_errors(floor.fit_controls(layer, history, future, iterations=0).poses, future)
    assert start_error.mean() > 0.01  # the start (held controls) is far from the truth
    fit = floor.fit_controls(layer, history, future, iterations=100)
    assert fit.poses.shape == future.shape and fit.controls.shape == (B, horizon, 2)
    assert (np.abs(fit.controls) <= np.array(limits)).all()
    assert displacement_errors(fit.poses, future).mean(axis=1).max() < 1e-3


def test_fit_rejects_bad_arguments():
    history = np.zeros((2, L, 4))
    with pytest.raises(ValueError, match="layer"):
        floor.fit_controls("unicycle", history, np.zeros((2, 5, 4)))
    with pytest.raises(ValueError, match="history"):
        floor.fit_controls("cog", history, np.zeros((3, 5, 4)))


def test_floor_on_a_tiny_dataset(tmp_path):
    config = DatasetConfig(track="hairpin", laps=0.3, lines=("center",), drivers=("pure_pursuit",), speeds=(1.0,))
    ds = load_dataset(config, cache_dir=tmp_path / "cache")
    result = floor.physics_floor(ds, subset_size=6, seed=0, noise_seed=1, iterations=40)
    assert result["samples"] == len(result["sample_ids"]) == min(6, len(split_indices(ds, "id")["test"]))
    assert set(result["layers"]) == set(floor.LAYERS)
    for row in [*result["layers"].values(), result["cv"]]:
        for metric in ("ade", "fde", "iou", "heading"):
            cell = row[metric]
            assert all(np.isfinite(cell[k]) for k in ("mean", "low", "high"))
            assert cell["low"] <= cell["mean"] <= cell["high"]
        assert 0.0 <= row["iou"]["low"] and row["iou"]["high"] <= 1.0
    assert result["layers"]["cog"]["ade"]["mean"] < result["cv"]["ade"]["mean"]
    # The same seeds give the same subset.
    again = floor.floor_subset(ds, 6, seed=0)
    assert ds.subset(again).meta["sample_id"].tolist() == result["sample_ids"]
    table = floor.markdown_table(result)
    assert table.count("\n") == len(floor.LAYERS) + 2 and "constant velocity" in table
    json.dumps(result)  # JSON-able


def test_the_leaderboard_keeps_its_sections_in_one_order_whoever_writes_last():
    """The floor's and the RL benchmark's sections stand at the end of leaderboard.md, floor first, whether the
    floor, the RL benchmark or the harness published last (a re-publish of the harness keeps both)."""
    from benchmarks.run import publish

    floor_block = f"{publish.FLOOR_START}\nfloor table\n{publish.FLOOR_END}"
    rl_block = f"{publish.RL_START}\nrl table\n{publish.RL_END}"
    board = "# leaderboard\n\nharness tables\n"
    with_rl = publish.replace_block(board, publish.RL_START, publish.RL_END, rl_block, append=True)
    both = publish.set_section(with_rl, publish.FLOOR_START, publish.FLOOR_END, floor_block)
    assert both == f"# leaderboard\n\nharness tables\n\n{floor_block}\n\n{rl_block}\n"
    new_block = f"{publish.FLOOR_START}\nnew table\n{publish.FLOOR_END}"
    again = publish.set_section(both, publish.FLOOR_START, publish.FLOOR_END, new_block)
    assert again.index("new table") < again.index("rl table") and again.count(publish.FLOOR_START) == 1
    assert "floor table" not in again
    assert publish.replace_block(both, publish.RL_START, publish.RL_END, rl_block, append=True) == both
