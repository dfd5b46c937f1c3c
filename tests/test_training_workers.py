"""Data-parallel training (TrainConfig.workers, trajkit.models.distributed): two processes give the curve and the
weights of one, up to float summation order; resume crosses worker counts; a user's mistake or a diverged loss is one
TrajkitError, with no process left behind."""

from __future__ import annotations

import math
import multiprocessing

import pytest
import torch
from helpers_tables import synthetic_table

from trajkit.core.errors import TrajkitError
from trajkit.models import registry
from trajkit.models.distributed import shares
from trajkit.models.training import TrainConfig, read_log, train_model
from trajkit.table.windows import build_windows, spec_for_horizon, split_windows

SMALL = {"embed": 16, "edge_hidden": 16, "node_hidden": 16, "att_dim": 8}
"""A small RRNN-Vel: the same code as the full-size one, seconds to train."""

# max_edges = 150 splits most batches into passes, so the ranks' passes are covered too
BASE = dict(max_train_windows=96, max_val_windows=32, batch_size=32, max_edges=150)


@pytest.fixture(scope="module")
def splits():
    table = synthetic_table(n_scenes=2, n_agents=5, duration_s=40, seed=7, robot=True)
    return split_windows(build_windows([table], spec_for_horizon(8)))


def _fit(splits, **kw):
    model = registry.get("rrnn_vel")(SMALL)
    history = model.fit(splits.train, splits.val, TrainConfig(**{**BASE, **kw}))
    return model, history


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-5)


def test_two_workers_train_like_one_and_resume_across_counts(splits, tmp_path):
    threads = torch.get_num_threads()
    one, h1 = _fit(splits, epochs=3)
    # 2 epochs on 2 workers, written to a folder by rank 0 alone ...
    _, h2 = _fit(splits, epochs=2, workers=2, out_dir=str(tmp_path))
    assert [h["epoch"] for h in read_log(tmp_path)] == [1, 2]
    # ... and resumed for a third on 2 workers: the curve and weights of 3 epochs in one process
    two, h3 = _fit(splits, epochs=3, workers=2, out_dir=str(tmp_path), resume=True)
    assert h3[:2] == h2
    for a, b in zip(h1, h3, strict=True):
        assert _close(a["train_loss"], b["train_loss"]) and _close(a["val_loss"], b["val_loss"]), (a, b)
        # the roll-out validation is rank 0's on the shared weights: that of one process, the same epoch kept
        assert all(math.isclose(a[f], b[f], rel_tol=1e-4) for f in ("rollout_ade", "rollout_fde", "rollout_nll"))
        assert (a["best"], a["train_windows"], a["val_windows"]) == (b["best"], b["train_windows"], b["val_windows"])
        assert (a["select"], a["rollout_agents"]) == (b["select"], b["rollout_agents"])
        assert b["windows_per_s"] > 0
    ref = one.net.state_dict()
    for k, v in two.net.state_dict().items():
        torch.testing.assert_close(v, ref[k], rtol=1e-4, atol=1e-5, msg=k)
    assert torch.get_num_threads() == threads  # the caller's thread count is restored
    assert not multiprocessing.active_children()
    assert not torch.distributed.is_initialized()


def test_workers_do_not_change_the_cache_identity():
    assert TrainConfig(workers=2).identity() == TrainConfig().identity()
    assert TrainConfig(workers=2).resume_identity() == TrainConfig().resume_identity()


def test_a_wrong_worker_count_is_a_user_error(splits):
    with pytest.raises(TrajkitError, match="workers must be at least 1"):
        _fit(splits, epochs=1, workers=0)
    with pytest.raises(TrajkitError, match="trains on the CPU"):  # checked before anything starts
        train_model(registry.get("rrnn_vel")(SMALL), splits.train, splits.val,
                    TrainConfig(epochs=1, workers=2, device="cuda"))


def test_a_diverged_loss_stops_every_worker(splits):
    threads = torch.get_num_threads()
    with pytest.raises(TrajkitError, match="diverged"):
        _fit(splits, epochs=2, workers=2, lr=1e12, clip_norm=1e30)
    assert torch.get_num_threads() == threads
    assert not multiprocessing.active_children()
    assert not torch.distributed.is_initialized()


def test_shares_are_contiguous_and_balanced(splits):
    batch = next(splits.train.batches(32))
    for parts in (1, 2, 3, 40):
        sl = shares(batch, parts)
        assert len(sl) == parts and sl[0].start == 0 and sl[-1].stop == batch.size
        assert all(a.stop == b.start for a, b in zip(sl, sl[1:], strict=False))
    n = batch.mask.any(-1).sum(1) + batch.robot_mask.any(1).long()
    cost = (n * (n + 1)).tolist()
    halves = [sum(cost[s]) for s in shares(batch, 2)]
    assert abs(halves[0] - halves[1]) <= max(cost)


def test_a_failing_rollout_validation_stops_every_worker(splits, monkeypatch):
    """Rank 0 alone rolls out; its failure reaches the other ranks through the broadcast, so none waits on."""
    from trajkit.models import rollout_val

    def broken(*a, **k):
        raise TrajkitError("roll-out broke")

    monkeypatch.setattr(rollout_val, "rollout_validation", broken)
    with pytest.raises(TrajkitError, match="roll-out broke"):
        _fit(splits, epochs=2, workers=2)
    assert not multiprocessing.active_children()
    assert not torch.distributed.is_initialized()
