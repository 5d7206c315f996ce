"""The two protocols' options on tiny data: each does what its docstring says; Monte Carlo resume."""

from __future__ import annotations

import dataclasses
import sys

import jax
import numpy as np
import pytest

import nets
from nets import (
    MLPConfig,
    MLPParams,
    MonteCarloConfig,
    Protocol,
    PruneConfig,
    Splits,
    TrainConfig,
    evaluate,
    init_stacked,
    init_state,
    magnitude_masks,
    mask_counts,
    network_keys,
    ones_masks,
    prune_count,
    read_run,
    run_montecarlo,
    run_sequence,
    train_phase,
)

MLP = MLPConfig(sizes=(10, 16, 16, 7))
SMALL = dict(batch_size=32, window=20, min_batches=40, check_every=10, block=25)
TC = TrainConfig(**SMALL, max_epochs=3)


def data(n=1600, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.5, 0.5, (n, 10)).astype(np.float32)
    Y = (0.4 * np.tanh(X @ rng.normal(size=(10, 7))) + 0.05 * X[:, :7] ** 2).astype(np.float32)
    return X, Y


def splits(n=1600):
    X, Y = data(n)
    a, b = int(0.7 * n), int(0.85 * n)
    return Splits(X[:a], Y[:a], X[a:b], Y[a:b], X[b:], Y[b:])


def nets_(ids, seed=0):
    return init_stacked(network_keys(seed, ids), MLP)


def small(protocol: Protocol, schedule=(0.5, 0.8, 0.9), **train) -> Protocol:
    """The protocol with tiny-data windows and a short schedule (all its options kept)."""
    budget = {"dense_batches": 60} if protocol.train.dense_batches else {}
    tc = dataclasses.replace(protocol.train, **SMALL, **{**budget, **train})
    pc = dataclasses.replace(
        protocol.prune, schedule=schedule, **({"level_batches": 50} if protocol.prune.level_batches else {})
    )
    return dataclasses.replace(
        protocol, mlp=dataclasses.replace(protocol.mlp, sizes=MLP.sizes), train=tc, prune=pc
    )


def test_protocol_defaults_say_which_is_which():
    p, i = Protocol.paper(), Protocol.improved()
    assert (p.name, i.name) == ("paper", "improved")
    assert p.train.stop_rule == "joint" and p.train.joint_grad_scale and p.train.max_epochs == 1
    assert not p.prune.reset_optimizer and p.prune.count_rule == "paper" and p.prune.mask_rule == "rebuild"
    assert p.split == "train" and p.eval_train_rows == 1_000_000 and p.threshold == 1e-3
    assert i.train.stop_rule == "network" and not i.train.joint_grad_scale and i.train.early_stopping
    assert i.prune.mask_rule == "monotone" and i.prune.count_rule == "round" and i.split == "val"
    assert i.prune.min_output_inputs == 1 and p.prune.min_output_inputs == 0
    assert i.prune.scope == p.prune.scope == "layer" and not i.prune.reset_optimizer
    assert i.mlp == p.mlp and p.mlp.init == "normal" and p.mlp.init_scale == 0.2  # the paper's init
    assert nets.PROTOCOLS["paper"]() == p and nets.get_protocol("improved") == i
    assert Protocol.paper(train={"max_epochs": 2}).train.max_epochs == 2
    with pytest.raises(ValueError, match="protocol: one of"):
        nets.get_protocol("nope")
    with pytest.raises(ValueError, match="Protocol.split"):
        Protocol("x", split="everything")
    with pytest.raises(ValueError, match="TrainConfig.stop_rule"):
        TrainConfig(stop_rule="sometimes")
    with pytest.raises(ValueError, match="PruneConfig.mask_rule"):
        PruneConfig(mask_rule="sticky")


def test_joint_stop_stops_all_networks_at_the_same_batch():
    X, Y = data()
    p = nets_(np.arange(4))
    per = TrainConfig(**SMALL, max_epochs=12)
    _, lp = train_phase(init_state(p, ones_masks(p), per), X, Y, MLP, per, max_epochs=12)
    joint = dataclasses.replace(per, stop_rule="joint")
    _, lj = train_phase(init_state(p, ones_masks(p), joint), X, Y, MLP, joint, max_epochs=12)
    assert len(set(lp.n_steps.tolist())) > 1  # per network: they stop at different batches
    assert len(set(lj.n_steps.tolist())) == 1 and lj.stopped.all()  # joint: all at once
    n = int(lj.n_steps[0])
    assert not np.isnan(lj.losses[:n]).any() and np.isnan(lj.losses[n:]).all()
    # the rule on the mean-over-networks loss: n is the first check where it fires
    m, W = lj.losses[:n].mean(axis=1), per.window
    checks = [c for c in range(per.min_batches + 1, n + 1) if c % per.check_every == 0]
    ratios = [m[c - 2 * W : c - W].mean() / m[c - W : c].mean() for c in checks]
    assert checks[-1] == n and ratios[-1] < per.min_ratio and all(r >= per.min_ratio for r in ratios[:-1])


def test_joint_gradient_scale_is_one_over_p():
    X, Y = data()
    base = TrainConfig(**SMALL, early_stopping=False)
    sc = dataclasses.replace(base, joint_grad_scale=True)
    p1 = nets_([0])
    a, _ = train_phase(init_state(p1, ones_masks(p1), base), X, Y, MLP, base, max_epochs=1)
    b, _ = train_phase(init_state(p1, ones_masks(p1), sc), X, Y, MLP, sc, max_epochs=1)
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))  # P = 1: no change
    p4 = nets_(np.arange(4))
    c, _ = train_phase(init_state(p4, ones_masks(p4), base), X, Y, MLP, base, max_epochs=1)
    d, _ = train_phase(init_state(p4, ones_masks(p4), sc), X, Y, MLP, sc, max_epochs=1)
    # Adam is scale invariant but for epsilon: the moments are those of g / 4
    np.testing.assert_allclose(
        np.asarray(d.opt_state[0].mu.weights[1]),
        np.asarray(c.opt_state[0].mu.weights[1]) / 4,
        rtol=1e-3,
        atol=1e-9,
    )
    dw = np.abs(np.asarray(c.params.weights[1]) - np.asarray(d.params.weights[1])).max()
    assert 0 < dw < 1e-2  # epsilon matters a little


def test_paper_count_is_int_cn_plus_one():
    assert prune_count(0.93, 160000, "paper") == 148801  # 11199 remain (paper Table 1)
    assert prune_count(0.93, 6400, "paper") == 5953  # 447 remain
    assert prune_count(0.93, 160000) == 148800 and prune_count(0.5, 16, "paper") == 9
    assert prune_count(0.0, 100, "paper") == 0
    p = nets_(np.arange(2))
    m = magnitude_masks(p, None, 0.5, count_rule="paper")
    assert mask_counts(m)["weights"].tolist() == [[160 - 81, 256 - 129, 112 - 57]] * 2


def test_rebuilt_masks_let_a_pruned_weight_return():
    w = np.array([[[0.1, 0.2, 0.3, 0.4]]], np.float32)  # (P=1, 1, 4)
    p = MLPParams((w,), (np.zeros((1, 4), np.float32),))
    m1 = magnitude_masks(p, None, 0.5)
    assert np.asarray(m1.weights[0]).tolist() == [[[0, 0, 1, 1]]]
    # training moved a kept weight below the raw value of a pruned one (raw weights are not zeroed)
    p2 = MLPParams((np.array([[[0.1, 0.2, 0.05, 0.4]]], np.float32),), p.biases)
    rebuilt = magnitude_masks(p2, None, 0.5, keep_pruned=False)
    kept = magnitude_masks(p2, m1, 0.5, keep_pruned=True)
    assert np.asarray(rebuilt.weights[0]).tolist() == [[[0, 1, 0, 1]]]  # the 0.2 weight came back
    assert np.asarray(kept.weights[0]).tolist() == [[[0, 0, 0, 1]]] or np.asarray(kept.weights[0]).sum() == 2


def _masks_per_level(protocol, P=3):
    seen = {}

    def on_level(level, params, masks):
        seen[level] = [np.asarray(m).copy() for m in masks.weights]
        for w, m in zip(params.weights, masks.weights, strict=True):  # stored weights are w * mask
            assert np.all(np.asarray(w)[np.asarray(m) == 0] == 0)

    r = run_sequence(
        nets_(np.arange(P)), splits(), protocol.mlp, protocol.train, protocol.prune, on_level=on_level
    )
    return r, seen


def test_ghost_weights_return_under_paper_never_under_improved():
    # small steps: a kept weight that shrinks below the raw value of a pruned one lets it return
    sched = (0.5, 0.52, 0.54, 0.56, 0.58, 0.6)
    for name, expect in (("paper", True), ("improved", False)):
        pr = small(nets.get_protocol(name), schedule=sched)
        r, seen = _masks_per_level(pr, P=2)
        returned = sum(
            int(((a == 0) & (b == 1)).sum())
            for lv in range(1, len(sched))
            for a, b in zip(seen[lv], seen[lv + 1], strict=True)
        )
        assert (returned > 0) == expect, (name, returned)
        for lv, s in enumerate((0.0,) + sched):  # counts exact at every level under both rules
            want = [a * b - prune_count(s, a * b, pr.prune.count_rule) for a, b in MLP.weight_shapes()]
            assert [[int(m[j].sum()) for m in seen[lv]] for j in range(2)] == [want] * 2


def test_adam_state_carried_or_reset(monkeypatch):
    seq = sys.modules[run_sequence.__module__]  # white box: spy on the training call inside run_sequence

    starts = []
    real = seq.train_phase

    def spy(state, *a, **k):
        starts.append(int(np.asarray(state.opt_state[0].count)[0]))
        return real(state, *a, **k)

    monkeypatch.setattr(seq, "train_phase", spy)
    reset = Protocol.paper(prune={"reset_optimizer": True})  # the project's PruneConfig default
    for pr in (Protocol.paper(), Protocol.improved(), reset):
        starts.clear()
        pr = small(pr)
        r = run_sequence(nets_(np.arange(2)), splits(), pr.mlp, pr.train, pr.prune)
        done = np.cumsum(r.n_batches.max(axis=0))  # batches run so far, before each later level
        if not pr.prune.reset_optimizer:
            assert starts[1:] == done[:-1].tolist() and starts[-1] > 0  # one Adam state throughout
        else:
            assert starts == [0] * 4  # fresh Adam at every level


def test_optimality_split_and_train_subset():
    sp = splits()
    pr = small(Protocol.paper())
    r = run_sequence(nets_(np.arange(2)), sp, pr.mlp, pr.train, pr.prune, eval_train_rows=300)
    rows = nets.train_eval_rows(len(sp.X_train), 300, pr.train.data_seed)
    assert len(rows) == 300 and np.all(np.diff(rows) > 0)
    np.testing.assert_array_equal(rows, nets.train_eval_rows(len(sp.X_train), 300, 0))  # fixed
    np.testing.assert_allclose(
        r.train_loss[:, -1], evaluate(r.params, r.masks, sp.X_train[rows], sp.Y_train[rows], MLP), rtol=1e-6
    )
    assert not np.allclose(r.train_loss, r.val_loss)
    # the protocol's split decides optimality: paper -> train loss, improved -> val loss
    lv_train = nets.optimal_levels(r.train_loss, 1.0)
    assert pr.split == "train" and lv_train.tolist() == [3, 3]
    assert small(Protocol.improved()).split == "val"


def test_cosine_schedule_and_batch_budget():
    cfg = TrainConfig(lr_schedule="cosine", lr_final=0.1)
    f = [float(nets.lr_factor(cfg, jax.numpy.asarray(t), jax.numpy.asarray(100))) for t in (0, 50, 100, 150)]
    np.testing.assert_allclose(f, [1.0, 0.55, 0.1, 0.1], rtol=1e-6)
    X, Y = data()
    p = nets_(np.arange(2))
    tc = TrainConfig(**SMALL, early_stopping=False, lr_schedule="cosine")
    st, log = train_phase(init_state(p, ones_masks(p), tc), X, Y, MLP, tc, max_epochs=5, max_batches=73)
    assert log.n_steps.tolist() == [73, 73] and len(log.losses) == 73


def test_gradual_pruning_reaches_the_target_in_substeps(monkeypatch):
    seq = sys.modules[run_sequence.__module__]  # white box: spy on the training call inside run_sequence

    fixed = Protocol.improved(train={"early_stopping": False, "max_epochs": 100, "dense_batches": 20_000},
                              prune={"substeps": 3, "level_batches": 3_000, "level_epochs": 100,
                                     "min_output_inputs": 0})  # exact counts below: no floor
    pr = small(fixed, schedule=(0.6, 0.9))  # fixed budgets: 60 dense batches, 50 per level
    assert pr.prune.substeps == 3
    seen_hooks = []
    real = seq.train_phase

    def spy(state, *a, hooks=None, **k):
        seen_hooks.append(sorted(hooks) if hooks else [])
        return real(state, *a, hooks=hooks, **k)

    monkeypatch.setattr(seq, "train_phase", spy)
    r, seen = _masks_per_level(pr, P=2)
    assert seen_hooks[1:] == [[25], [25]]  # 50-batch level, 3 steps at 0, 16 -> 25 (block), 33 -> 25
    for lv, s in ((1, 0.6), (2, 0.9)):
        assert [int(m[0].sum()) for m in seen[lv]] == [
            a * b - prune_count(s, a * b) for a, b in MLP.weight_shapes()
        ]


@pytest.mark.parametrize("name", ["paper", "improved"])
def test_montecarlo_resume_after_a_kill_is_identical(tmp_path, monkeypatch, name):
    pr = small(nets.get_protocol(name), schedule=(0.5, 0.8))
    sp = splits(1000)
    mc = MonteCarloConfig(n_networks=5, parallel=2, seed=3, eval_train_rows=200)
    full = run_montecarlo(sp, tmp_path / "full", pr.mlp, pr.train, pr.prune, mc, progress=False)

    real = nets.RunWriter.write_level
    calls = {"n": 0}

    def dying(self, level, params, masks):
        calls["n"] += 1
        if self.path.name == "batch_00001.h5" and level == 2:
            raise KeyboardInterrupt("killed")  # a kill in the middle of the second batch
        return real(self, level, params, masks)

    monkeypatch.setattr(nets.RunWriter, "write_level", dying)
    with pytest.raises(KeyboardInterrupt):
        run_montecarlo(sp, tmp_path / "cut", pr.mlp, pr.train, pr.prune, mc, progress=False)
    names = sorted(p.name for p in (tmp_path / "cut").iterdir())
    assert names == ["batch_00000.h5", "manifest.json"]  # only the batch in progress was lost
    monkeypatch.setattr(nets.RunWriter, "write_level", real)
    stamp = (tmp_path / "cut" / "batch_00000.h5").stat().st_mtime_ns
    resumed = run_montecarlo(sp, tmp_path / "cut", pr.mlp, pr.train, pr.prune, mc, progress=False)
    assert (tmp_path / "cut" / "batch_00000.h5").stat().st_mtime_ns == stamp  # not recomputed
    for a, b in zip(full, resumed, strict=True):
        ra, rb = read_run(a), read_run(b)
        for k in ("train_loss", "val_loss", "test_loss", "n_batches"):
            np.testing.assert_array_equal(getattr(ra, k), getattr(rb, k))
        pa, ma = nets.read_level(a, 2)
        pb, mb = nets.read_level(b, 2)
        for x, y in zip(
            jax.tree_util.tree_leaves((pa, ma)), jax.tree_util.tree_leaves((pb, mb)), strict=True
        ):
            np.testing.assert_array_equal(x, y)


def test_improved_never_cuts_an_output_off():
    # at 0.98 the 16 x 7 output matrix would keep round(0.02 * 112) = 2 weights for 7 outputs
    for name, floor in (("paper", False), ("improved", True)):
        pr = small(nets.get_protocol(name), schedule=(0.9, 0.98))
        _, seen = _masks_per_level(pr, P=2)
        per_output = seen[2][-1].sum(axis=1)  # (P, 7) incoming weights per output at 0.98
        assert (per_output.min() >= 1) == floor, (name, per_output)
