"""ResponseRNN: the vectorised graph equals a plain per-edge computation, it learns to respond to the robot's path,
its weights round-trip through save/load, and training lowers its loss."""

from __future__ import annotations

import math

import pytest
import torch

from trajkit.models import registry
from trajkit.models.gaussian import params_from_raw
from trajkit.models.kernels import grouped
from trajkit.models.response_rnn import RRNNPos, RRNNVel
from trajkit.models.response_rnn import graph as rrnn_graph
from trajkit.models.response_rnn import model as rrnn_model
from trajkit.models.response_rnn.graph import batch_graph, node_index
from trajkit.sim.scenes import crowd_batch
from trajkit.table.batch import TYPE_INDEX, Batch, repeat_batch, window_chunks

TYPES = ["pedestrian", "biker", "car"]


# --- a plain per-edge reference: Python loops over windows, steps, nodes and edges, one vector at a time ----------


def _lstm(x, h, c, w_ih, w_hh, b):
    """One LSTM cell on vectors, gate order (i, f, o, g) like trajkit.models.kernels.grouped."""
    hdim = h.shape[0]
    z = x @ w_ih + h @ w_hh + b
    i, f, o = torch.sigmoid(z[:hdim]), torch.sigmoid(z[hdim : 2 * hdim]), torch.sigmoid(z[2 * hdim : 3 * hdim])
    g = torch.tanh(z[3 * hdim :])
    c = f * c + i * g
    return o * torch.tanh(c), c


def reference_rollout(model, batch: Batch, teacher: bool = False) -> dict[tuple[int, int], torch.Tensor]:
    """Raw outputs per (window, agent): [steps, 5], computed edge by edge with the model's weights.

    teacher=True: every step t = 0..T-2 uses the true positions (the training pass); else the observed steps, then
    the predicted means fed back with the robot's plan (the prediction pass), outputs from step obs_len - 1 on.
    """
    net = model.net
    k = net.n_types
    slot = model._lookup
    mean, std = model.mean_t, model.std_t
    vscale = model._args()["vscale"]
    radius = model._radius
    zero_robot = bool(model.config["zero_robot"])
    obs, t_len = batch.obs_len, batch.pos.shape[2]
    he, hn, d_e = net.edge_hidden, net.node_hidden, net.att_dim
    p_edge = net.edge_cell
    out: dict[tuple[int, int], list[torch.Tensor]] = {}
    for b in range(batch.size):
        n = batch.pos.shape[1]
        typ = [int(slot[batch.types[b, i]]) for i in range(n)]
        x = {}  # (agent, t) -> standardised position
        xm = {}  # metres, for the radius

        def present(i, t, b=b):
            if teacher or t < obs:
                return bool(batch.mask[b, i, t])
            return bool(batch.mask[b, i, obs - 1])

        def robot_present(t, b=b):
            return bool(batch.robot_mask[b, (t if teacher else min(t, obs - 1)) + 1])

        def robot_x(t, b=b):
            return (batch.robot_pos[b, t + 1] - mean) / std, batch.robot_pos[b, t + 1]

        def close(i, j, t, b=b):
            if radius is None:
                return True
            tt = t if (teacher or t < obs) else obs - 1
            pi = batch.pos[b, i, tt]
            pj = batch.robot_pos[b, tt + 1] if j == "robot" else batch.pos[b, j, tt]
            return float(torch.linalg.vector_norm(pj - pi)) <= radius

        for i in range(n):
            for t in range(obs if not teacher else t_len):
                x[i, t] = (batch.pos[b, i, t] - mean) / std
                xm[i, t] = batch.pos[b, i, t]
        h_e: dict = {}
        c_e: dict = {}
        h_n: dict = {}
        c_n: dict = {}
        zero_e, zero_n = torch.zeros(he), torch.zeros(hn)
        steps = t_len - 1
        for t in range(steps):
            r_x, _ = robot_x(t)
            ever = t_len - 1 if teacher else obs
            active = [i for i in range(n) if present(i, t) and batch.mask[b, i, :ever].any()]
            new_e = {}
            for i in active:
                ki = typ[i]
                # temporal edge: displacement since t - 1 (zero when absent then)
                ok_prev = t > 0 and (present(i, t - 1) or (not teacher and t >= obs))
                disp = (x[i, t] - x[i, t - 1]) / vscale if ok_prev else torch.zeros(2)
                g = k * (k + 1) + ki
                emb = torch.relu(disp @ net.edge_embed.weight[g] + net.edge_embed.bias[g])
                new_e[i, "t"] = _lstm(emb, h_e.get((i, "t"), zero_e), c_e.get((i, "t"), zero_e),
                                      p_edge.w_ih[g], p_edge.w_hh[g], p_edge.bias[g])
                targets = [j for j in active if j != i]
                if robot_present(t) and not zero_robot:  # the ablation has no edge to the robot
                    targets.append("robot")
                for j in targets:
                    if not close(i, j, t):
                        continue
                    if j == "robot":
                        off = r_x - x[i, t]
                        g = ki * (k + 1) + k
                    else:
                        off = x[j, t] - x[i, t]
                        g = ki * (k + 1) + typ[j]
                    emb = torch.relu(off @ net.edge_embed.weight[g] + net.edge_embed.bias[g])
                    new_e[i, j] = _lstm(emb, h_e.get((i, j), zero_e), c_e.get((i, j), zero_e),
                                        p_edge.w_ih[g], p_edge.w_hh[g], p_edge.bias[g])
            for key, (h, c) in new_e.items():
                h_e[key], c_e[key] = h, c
            for i in active:
                ki = typ[i]
                ht = h_e[i, "t"]
                nbrs = [key for key in new_e if key[0] == i and key[1] != "t"]
                if nbrs:
                    q = ht @ net.att_temporal
                    m = len(nbrs)
                    scores = torch.stack([(h_e[key] @ net.att_spatial) @ q for key in nbrs]) * m / math.sqrt(d_e)
                    w = torch.softmax(scores, dim=0)
                    att = sum(w[a] * h_e[key] for a, key in enumerate(nbrs))
                else:
                    att = torch.zeros(he)
                e1 = torch.relu(x[i, t] @ net.node_embed_x.weight[ki] + net.node_embed_x.bias[ki])
                e2 = torch.relu(torch.cat([ht, att]) @ net.node_embed_h.weight[ki] + net.node_embed_h.bias[ki])
                h_n[i], c_n[i] = _lstm(torch.cat([e1, e2]), h_n.get(i, zero_n), c_n.get(i, zero_n),
                                       net.node_cell.w_ih[ki], net.node_cell.w_hh[ki], net.node_cell.bias[ki])
                raw = h_n[i] @ net.head.weight[ki] + net.head.bias[ki]
                if teacher or t >= obs - 1:
                    out.setdefault((b, i), []).append(raw)
                if not teacher and t >= obs - 1:
                    incremental = net.velocity or net.residual
                    x[i, t + 1] = (x[i, t] + raw[:2] * vscale) if incremental else raw[:2]
    return {key: torch.stack(v) for key, v in out.items()}


def _mixed_batch() -> Batch:
    """Two windows, four agent slots: mixed and unseen types, gaps, a padding slot, one window without robot."""
    b = crowd_batch(2, 4, 5, 3, types=("pedestrian", "biker", "cow", "car"), gaps=True, extent=6.0, seed=3)
    b.mask[1, 3] = False  # a padding slot
    b.pos[1, 3] = 0
    b.mask[0, 2, 4] = False  # leaves right at the last observed step
    b.mask[0, 1, :3] = False  # appears mid-window
    b.robot_mask[1] = False  # window 1 has no robot
    b.robot_pos[1] = 0
    b.types[1, 3] = TYPE_INDEX["pedestrian"]
    return b


def _model(cls, **config):
    torch.manual_seed(0)
    small = {"embed": 16, "edge_hidden": 24, "node_hidden": 12, "att_dim": 8}
    small = {k: v for k, v in small.items() if k not in cls.fixed_config}  # a variant that fixes a size keeps it
    m = cls({"types": TYPES, "fallback_type": "pedestrian", **small, **config})
    m.stats = {"mean": [0.5, -0.3], "std": [2.0, 1.5]}
    m.extra["motion_std"] = [0.1, 0.3]
    m.extra["edge_std"], m.extra["robot_edge_std"] = [1.2, 1.2], [0.8, 0.8]  # read by rrnn_vel_es only
    return m


@pytest.mark.parametrize("cls", [RRNNPos, RRNNVel])
@pytest.mark.parametrize("config", [{}, {"radius": 2.5}, {"zero_robot": True}, {"impl": "loop"}, "padded", "index",
                                    {"residual": True}, {"fused": False}, {"fused": False, "radius": 2.5},
                                    {"fused": False, "impl": "loop"}])
def test_vectorised_equals_per_edge_reference(cls, config, monkeypatch):
    if config == "padded":  # force the padded layout (one bmm per step) rather than the sorted one
        monkeypatch.setattr(grouped, "PAD_SLACK", 100.0)
        config = {}
    if config == "index":  # force the roll-out's edge inputs by index lookups rather than the dense matrix
        monkeypatch.setattr(rrnn_graph, "INCIDENCE_DENSE_LIMIT", 0)
        config = {"fused": False}  # (the fused kernel always looks edge inputs up by index)
    model = _model(cls, **config)
    batch = _mixed_batch()
    with torch.no_grad():
        ref = reference_rollout(model, batch)
        pred = model.predict(batch).params
        std, mean = model.std_t, model.mean_t
        for (b, i), raw in ref.items():
            if not batch.mask[b, i, batch.obs_len - 1]:
                continue
            p = params_from_raw(raw)
            if cls.velocity:
                unit = torch.tensor(model.extra["motion_std"])
                last = batch.pos[b, i, batch.obs_len - 1]
                mu = last + torch.cumsum(p[:, :2] * unit, dim=0)
                sx = torch.sqrt(torch.cumsum((p[:, 2] * unit[0]) ** 2, 0))
                sy = torch.sqrt(torch.cumsum((p[:, 3] * unit[1]) ** 2, 0))
                cxy = torch.cumsum(p[:, 4] * p[:, 2] * p[:, 3] * unit[0] * unit[1], 0)
                expect = torch.stack([mu[:, 0], mu[:, 1], sx, sy, cxy / (sx * sy)], dim=1)
            elif model.net.residual:  # mean = the previous (fed-back) position + output x the motion scale
                unit = torch.tensor(model.extra["motion_std"])
                before = torch.cat([batch.pos[b, i, batch.obs_len - 1][None], (p[:-1, :2] * unit).cumsum(0)
                                    + batch.pos[b, i, batch.obs_len - 1]])
                expect = torch.cat([before + p[:, :2] * unit, p[:, 2:4] * unit, p[:, 4:]], dim=1)
            else:
                expect = torch.cat([p[:, :2] * std + mean, p[:, 2:4] * std, p[:, 4:]], dim=1)
            torch.testing.assert_close(pred[b, i], expect, atol=1e-5, rtol=1e-5)
        # the training pass (teacher forcing over the whole window) too
        ref_t = reference_rollout(model, batch, teacher=True)
        gi = batch_graph(batch, model._lookup, model.net.n_types, model.mean_t, model.std_t, batch.pos.shape[2] - 1,
                         model._radius, bool(model.config["zero_robot"]), model.net.impl, model._args()["vscale"])
        raw, _ = gi.run(model.net)
        rows, wb, wi = node_index(gi.plan)
        for r, b, i in zip(rows.tolist(), wb.tolist(), wi.tolist(), strict=True):
            got = raw[:, r]
            want = ref_t[b, i]
            present = batch.mask[b, i, :-1]
            torch.testing.assert_close(got[present], want, atol=1e-5, rtol=1e-5)


# --- training on simulated robot passes: response to the robot's path, ablation, save/load ----------------------

OBS, PRED = 6, 6
SMALL = {"embed": 32, "edge_hidden": 48, "node_hidden": 32, "att_dim": 16}


@pytest.fixture(scope="module")
def avoid_splits():
    from trajkit.sim.scenes import avoidance_tracks
    from trajkit.table.stages import StageSettings, build_table
    from trajkit.table.windows import WindowSpec, build_windows, split_windows

    table = build_table(avoidance_tracks(120, 3, seed=0), StageSettings(), {"source": "tests/test_response_rnn.py"})
    return split_windows(build_windows([table], WindowSpec(OBS, PRED, stride=3)))


def _fit(name: str, splits, epochs: int = 6, **config):
    from trajkit.models.training import TrainConfig

    model = registry.get(name)({**SMALL, **config})
    model.fit(splits.train, splits.val, TrainConfig(epochs=epochs, batch_size=32, patience=epochs, seed=0))
    return model


@pytest.fixture(scope="module")
def trained_vel(avoid_splits):
    return _fit("rrnn_vel", avoid_splits)


@pytest.fixture(scope="module")
def trained_ablation(avoid_splits):
    return _fit("rrnn_vel", avoid_splits, zero_robot=True)


def _two_futures(b: int = 48, seed: int = 5):
    """Windows where the robot heads for the group, then either turns left or right by 60 degrees; the true
    agent paths under each future (simulated), and both futures."""
    import numpy as np

    from trajkit.sim.scenes import make_batch, simulate_avoidance

    rng = np.random.default_rng(seed)
    agents = rng.uniform(-1.0, 1.0, (b, 3, 2))
    ang = rng.uniform(-np.pi, np.pi, b)
    u = np.stack([np.cos(ang), np.sin(ang)], -1)
    v = 1.5 / 15.0
    past = -u[:, None] * (1.8 + v * np.arange(OBS - 1, -1, -1)[None, :, None])  # ends 1.8 m before the centre
    futures = []
    for turn in (np.pi / 3, -np.pi / 3):
        c, s = np.cos(turn), np.sin(turn)
        w = np.stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1]], -1)
        futures.append(past[:, -1:] + w[:, None] * v * np.arange(1, PRED + 1)[None, :, None])
    truths = [simulate_avoidance(agents, np.concatenate([past, f], axis=1)) for f in futures]
    robot = np.concatenate([past, futures[0]], axis=1)
    types = np.full((b, 3), TYPE_INDEX["pedestrian"])
    batch = make_batch(truths[0], np.ones((b, 3, OBS + PRED), bool), types, robot, np.ones((b, OBS + PRED), bool), OBS,
                   PRED)
    return batch, [torch.tensor(f, dtype=torch.float32) for f in futures], [torch.tensor(t) for t in truths]


def test_response_follows_the_robot_path(trained_vel):
    batch, futures, truths = _two_futures()
    pred = [trained_vel.predict(batch, robot_future=f).mean[:, :, -1] for f in futures]
    d_pred = (pred[0] - pred[1]).reshape(-1, 2).double()
    d_true = (truths[0][:, :, -1] - truths[1][:, :, -1]).reshape(-1, 2)
    strong = torch.linalg.vector_norm(d_true, dim=1) > 0.05  # agents whose true response differs noticeably
    assert strong.sum() >= 20
    cos = torch.nn.functional.cosine_similarity(d_pred[strong], d_true[strong], dim=1)
    ratio = torch.linalg.vector_norm(d_pred[strong], dim=1) / torch.linalg.vector_norm(d_true[strong], dim=1)
    assert cos.mean() > 0.5, f"predicted responses point the wrong way (mean cosine {cos.mean():.2f})"
    assert ratio.median() > 0.3, f"predicted responses too weak (median ratio {ratio.median():.2f})"


def test_ablation_ignores_robot_path_and_is_worse(trained_vel, trained_ablation, avoid_splits):
    batch, futures, _ = _two_futures()
    a = trained_ablation.predict(batch, robot_future=futures[0]).params
    b = trained_ablation.predict(batch, robot_future=futures[1]).params
    torch.testing.assert_close(a, b)  # the robot's plan cannot reach the ablated model

    test = avoid_splits.test.batch(range(len(avoid_splits.test)))

    def ade(model):
        err = torch.linalg.vector_norm(model.predict(test).mean - test.pos[:, :, OBS:], dim=-1)
        sel = test.target[..., None] & test.mask[:, :, OBS:]
        return float(err[sel].mean())

    assert ade(trained_vel) < ade(trained_ablation)


def test_training_lowers_the_loss(trained_vel):
    losses = [h["train_loss"] for h in trained_vel.history]
    assert losses[-1] < losses[0]
    assert trained_vel.extra["types"] == ["pedestrian"]


def test_save_load_round_trip_and_unseen_type(trained_vel, tmp_path):
    batch, futures, _ = _two_futures(8)
    trained_vel.save(tmp_path / "m")
    loaded = registry.load(tmp_path / "m")
    assert type(loaded) is RRNNVel and loaded.extra["fallback_type"] == "pedestrian"
    torch.testing.assert_close(loaded.predict(batch, futures[1]).params, trained_vel.predict(batch, futures[1]).params,
                               rtol=0, atol=0)
    with pytest.raises(Exception, match="rrnn_vel"):
        RRNNPos.load(tmp_path / "m")
    # a type never seen in training uses the fallback type's RNNs
    cows = Batch(**{**batch.__dict__, "types": torch.full_like(batch.types, TYPE_INDEX["cow"])})
    torch.testing.assert_close(loaded.predict(cows).params, loaded.predict(batch).params, rtol=0, atol=0)


def test_sampling_is_seeded_and_follows_the_mean(trained_vel):
    batch, _, _ = _two_futures(8)
    s1 = trained_vel.sample(batch, 20, seed=1)
    s2 = trained_vel.sample(batch, 20, seed=1)
    assert s1.shape == (20, 8, 3, PRED, 2)
    torch.testing.assert_close(s1, s2, rtol=0, atol=0)
    spread = torch.linalg.vector_norm(s1.mean(0) - trained_vel.predict(batch).mean, dim=-1).mean()
    assert spread < 0.3


def test_short_training_on_mixed_types_with_robot():
    from tests.helpers_tables import synthetic_table
    from trajkit.models.training import TrainConfig
    from trajkit.table.windows import WindowSpec, build_windows, split_windows

    splits = split_windows(build_windows([synthetic_table(n_agents=4, duration_s=30.0, robot=True)],
                                         WindowSpec(8, 4, stride=4)))
    model = registry.get("rrnn_pos")({**SMALL, "radius": 8.0})
    hist = model.fit(splits.train, splits.val, TrainConfig(epochs=3, batch_size=16, patience=3, seed=0))
    assert hist[-1]["train_loss"] < hist[0]["train_loss"]
    assert model.extra["types"] == ["pedestrian", "biker", "skater"]
    pred = model.predict(splits.test.batch(range(min(8, len(splits.test)))))
    assert torch.isfinite(pred.params).all()


def test_passes_split_by_edge_budget_give_the_same_predictions(monkeypatch):
    model = _model(RRNNVel)
    batch = crowd_batch(5, 4, 5, 3, types=("pedestrian", "biker"), gaps=True, seed=8)
    whole = model.predict(batch).params
    monkeypatch.setattr(rrnn_model, "MAX_EDGES_PER_PASS", 20)  # one or two windows per pass
    assert len(window_chunks(batch, 20)) > 2
    torch.testing.assert_close(model.predict(batch).params, whole, atol=1e-6, rtol=1e-6)
    assert model.sample(batch, 3, seed=1).shape == (3, 5, 4, 3, 2)


@pytest.mark.parametrize("config", [{}, {"radius": 2.5}, "padded"])
def test_samples_share_the_observed_steps_exactly(config, monkeypatch):
    if config == "padded":
        monkeypatch.setattr(grouped, "PAD_SLACK", 100.0)
        config = {}
    model = _model(RRNNVel, **config)
    batch = _mixed_batch()
    args = model._args()
    with torch.no_grad():
        rep = repeat_batch(batch, 4)
        a = rrnn_model.rollout(model.net, rep, **args, sample=True, generator=torch.Generator().manual_seed(3))
        b = rrnn_model.rollout(model.net, rep, **args, sample=True, generator=torch.Generator().manual_seed(3),
                                 shared=(batch, 4))
    torch.testing.assert_close(a[1], b[1], atol=1e-5, rtol=1e-5)
