"""Training: a few PL-loss steps lower the loss; a killed run resumes to the same weights."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from inference.stixels.data import data_from_arrays
from inference.stixels.loss import pl_loss
from inference.stixels.model import StixelConfig, StixelError, StixelNet
from inference.stixels.train import TrainSettings, load_checkpoint, train_stixelnet
from tests.test_stixels_data import synthetic_frames

SMALL = StixelConfig(conv=((8, 3), (16, 3)), fc=(64, 32))


@pytest.fixture(scope="module")
def data():
    torch.set_num_threads(1)
    frames, labels = synthetic_frames(6, seed=3)
    return data_from_arrays(frames, labels, SMALL)


def test_few_steps_lower_the_loss(data) -> None:
    torch.manual_seed(0)
    model = StixelNet(SMALL)
    centres = torch.tensor(SMALL.bin_rows(), dtype=torch.float32)
    rng = np.random.default_rng(0)
    ii, ss, tops = data.sample_shifted(256, rng)
    x, y = data.batch(ii, ss, tops), data.targets(ii, ss, tops)

    def held_out() -> float:
        model.eval()
        with torch.no_grad():
            v = float(pl_loss(model(x), y, centres))
        model.train()
        return v

    before = held_out()
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    for _ in range(60):
        a, b, t = data.sample_shifted(32, rng)
        loss = pl_loss(model(data.batch(a, b, t)), data.targets(a, b, t), centres)
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = held_out()
    assert after < before - 0.3, (before, after)


def test_killed_run_resumes_to_identical_weights(data, tmp_path) -> None:
    s = TrainSettings(iterations=20, batch_size=16, eval_every=10, checkpoint_every=5, seed=1)
    straight = train_stixelnet(data, data, tmp_path / "a", s, SMALL)

    class Killed(Exception):
        pass

    def kill_at_10(frac: float, msg: str) -> None:
        if frac >= 0.5:
            raise Killed(msg)

    with pytest.raises(Killed):
        train_stixelnet(data, data, tmp_path / "b", s, SMALL, progress=kill_at_10)
    resumed = train_stixelnet(data, data, tmp_path / "b", s, SMALL)
    assert resumed.resumed_from == 10
    a = torch.load(straight.last_path, weights_only=True)["state_dict"]
    b = torch.load(resumed.last_path, weights_only=True)["state_dict"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=0, atol=0)
    model, ck = load_checkpoint(resumed.best_path)
    assert ck["arch"] == "stixelnet" and ck["config"]["conv"] == ((8, 3), (16, 3))
    # the val-chosen checkpoint is the same whether or not the run was killed on the way
    assert ck["iteration"] == load_checkpoint(straight.best_path)[1]["iteration"]
    assert "within" in resumed.metrics and len(resumed.history) == 2


def test_free_term_teaches_free_bands(data, tmp_path) -> None:
    """With the optional floor-only term, bands without an obstacle foot get a flatter softmax
    (lower best-bin probability) than with the PL-loss alone."""
    from inference.stixels.data import sample_free

    rng = np.random.default_rng(5)
    fi, fs, ft = sample_free(data, 300, rng)
    peak = []
    for w in (0.0, 1.0):
        s = TrainSettings(iterations=150, batch_size=32, lr=4e-3, eval_every=1000, checkpoint_every=1000,
                          seed=2, free_weight=w)
        res = train_stixelnet(data, None, tmp_path / f"w{w}", s, SMALL)
        model, _ = load_checkpoint(res.last_path)
        with torch.no_grad():
            peak.append(float(torch.softmax(model(data.batch(fi, fs, ft)), 1).max(1).values.mean()))
    assert peak[1] < 0.7 * peak[0], peak


def test_pick_near_best_takes_lowest_mse_within_margin_of_best_within() -> None:
    from inference.stixels.train import pick_near_best

    hist = [{"iteration": 100, "within": 0.80, "mse_px2": 5.0},
            {"iteration": 200, "within": 0.895, "mse_px2": 90.0},
            {"iteration": 300, "within": 0.90, "mse_px2": 120.0},
            {"iteration": 400, "within": 0.892, "mse_px2": 60.0},
            {"iteration": 500, "within": 0.85, "mse_px2": 1.0},
            {"iteration": 600, "within": 0.899, "mse_px2": None}]  # all free: no MSE
    top, pick = pick_near_best(hist, 0.01)
    assert top == 0.90 and pick["iteration"] == 400
    assert pick_near_best(hist, 0.0)[1]["iteration"] == 300  # margin 0: the best within alone
    hist.append({"iteration": 700, "within": 0.892, "mse_px2": 60.0})
    assert pick_near_best(hist, 0.01)[1]["iteration"] == 700  # ties go to the later


def test_selection_rule_picks_best_pt_and_cleans_candidates(data, tmp_path) -> None:
    from inference.stixels.train import pick_near_best

    s = TrainSettings(iterations=24, batch_size=16, eval_every=4, checkpoint_every=4, seed=3)
    assert s.select == "mse_near_best"
    res = train_stixelnet(data, data, tmp_path / "m", s, SMALL)
    _, ck = load_checkpoint(res.best_path)
    _, pick = pick_near_best(res.history, s.select_margin)
    assert ck["iteration"] == pick["iteration"] and ck["best"]["select"] == "mse_near_best"
    assert not list((tmp_path / "m").glob("cand_*.pt"))
    old = train_stixelnet(data, data, tmp_path / "w", TrainSettings(**{**s.__dict__, "select": "within"}), SMALL)
    _, ck_old = load_checkpoint(old.best_path)
    best_within = max(h["within"] for h in old.history)
    assert ck_old["iteration"] == max(h["iteration"] for h in old.history if h["within"] == best_within)
    with pytest.raises(StixelError, match="select"):
        TrainSettings(select="loss")
