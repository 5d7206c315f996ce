"""Training P networks at once: masks, parallel == one by one, early stop, block independence, bad input."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from nets import (
    MLPConfig,
    TrainConfig,
    apply_masks,
    check_xy,
    evaluate,
    init_stacked,
    init_state,
    magnitude_masks,
    network_keys,
    ones_masks,
    train_phase,
)

MLP = MLPConfig(sizes=(10, 16, 16, 7))
# short early-stop windows so the rule acts within a few hundred batches
TC = TrainConfig(batch_size=32, window=20, min_batches=40, check_every=10, block=25, max_epochs=3)


def data(n=1600, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.5, 0.5, (n, 10)).astype(np.float32)
    A = rng.normal(size=(10, 7))
    Y = (0.4 * np.tanh(X @ A) + 0.05 * X[:, :7] ** 2).astype(np.float32)
    return X, Y


def nets(ids, cfg=MLP, seed=0):
    return init_stacked(network_keys(seed, ids), cfg)


def test_masks_keep_pruned_weights_exactly_zero():
    X, Y = data()
    p = nets(np.arange(3))
    m = magnitude_masks(p, None, 0.7, prune_biases=True)
    st = init_state(apply_masks(p, m), m, TC)
    st, log = train_phase(st, X, Y, MLP, TC, max_epochs=2)
    assert np.all(log.n_steps > 0)
    for w, mk in zip(st.params.weights + st.params.biases, m.weights + m.biases, strict=True):
        w, mk = np.asarray(w), np.asarray(mk)
        assert np.all(w[mk == 0] == 0.0)  # exactly zero, not just small
        # survivors still train (a few may keep zero gradient when all their connections are pruned)
        assert np.count_nonzero(w[mk == 1]) >= 0.8 * np.count_nonzero(mk)
    # the optimiser moments of pruned entries never move the weights either
    assert np.isfinite(log.losses[~np.isnan(log.losses)]).all()


def test_parallel_equals_one_by_one():
    X, Y = data()
    ids = np.array([0, 1, 2, 3])
    st, log = train_phase(init_state(nets(ids), ones_masks(nets(ids)), TC), X, Y, MLP, TC, max_epochs=3)
    for j, i in enumerate(ids):
        p1 = nets([i])
        s1, l1 = train_phase(init_state(p1, ones_masks(p1), TC), X, Y, MLP, TC, max_epochs=3)
        assert l1.n_steps[0] == log.n_steps[j]
        np.testing.assert_allclose(l1.losses[:, 0], log.losses[: len(l1.losses), j], rtol=2e-5, atol=1e-7)
        for a, b in zip(
            jax.tree_util.tree_leaves(s1.params), jax.tree_util.tree_leaves(st.params), strict=True
        ):
            np.testing.assert_allclose(np.asarray(a)[0], np.asarray(b)[j], rtol=1e-5, atol=1e-6)


def test_block_size_does_not_change_result():
    X, Y = data()
    p = nets(np.arange(2))
    a, la = train_phase(init_state(p, ones_masks(p), TC), X, Y, MLP, TC, max_epochs=1)
    tc7 = TrainConfig(**{**TC.__dict__, "block": 7})
    b, lb = train_phase(init_state(p, ones_masks(p), tc7), X, Y, MLP, tc7, max_epochs=1)
    np.testing.assert_array_equal(la.losses, lb.losses)
    for x, y in zip(jax.tree_util.tree_leaves(a.params), jax.tree_util.tree_leaves(b.params), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_early_stop_is_per_network_and_freezes():
    X, Y = data()
    # min_ratio huge: every network stops at the first check, batch 50 (> 40 and a multiple of 10)
    tc = TrainConfig(**{**TC.__dict__, "min_ratio": 1e9})
    p = nets(np.arange(2))
    st, log = train_phase(init_state(p, ones_masks(p), tc), X, Y, MLP, tc, max_epochs=3)
    assert log.n_steps.tolist() == [50, 50] and log.stopped.all()
    assert len(log.losses) == 50  # the phase ends once all networks stopped
    # min_ratio tiny: never stops; runs max_epochs full epochs
    tc = TrainConfig(**{**TC.__dict__, "min_ratio": 1e-9})
    st, log = train_phase(init_state(p, ones_masks(p), tc), X, Y, MLP, tc, max_epochs=2)
    assert log.n_steps.tolist() == [100, 100] and not log.stopped.any()


def test_early_stop_rule_matches_the_paper_formula():
    X, Y = data()
    p = nets(np.arange(3))
    st, log = train_phase(init_state(p, ones_masks(p), TC), X, Y, MLP, TC, max_epochs=20)
    W = TC.window
    for j in range(3):
        n = int(log.n_steps[j])
        losses = log.losses[:n, j]
        assert not np.isnan(losses).any() and np.isnan(log.losses[n:, j]).all()
        checks = [c for c in range(TC.min_batches + 1, n + 1) if c % TC.check_every == 0]
        ratios = [losses[c - 2 * W : c - W].mean() / losses[c - W : c].mean() for c in checks]
        if log.stopped[j]:
            assert ratios[-1] < TC.min_ratio and all(r >= TC.min_ratio for r in ratios[:-1])
        else:
            assert all(r >= TC.min_ratio for r in ratios)


def test_evaluate_uses_every_row():
    X, Y = data(n=1000)
    p = nets(np.arange(2))
    full = evaluate(p, None, X, Y, MLP, max_rows=64)  # 1000 rows in chunks of 64 with a padded tail
    pred = np.asarray(jax.vmap(lambda q: __import__("nets").apply(q, X, "tanh"))(p))
    np.testing.assert_allclose(full, ((pred - Y) ** 2).mean(axis=(1, 2)), rtol=1e-5)


def test_bad_input_is_reported():
    X, Y = data(n=200)
    with pytest.raises(ValueError, match=r"shape \(n, 10\)"):
        check_xy(X[:, :9], Y, MLP)
    with pytest.raises(ValueError, match=r"shape \(n, 7\)"):
        check_xy(X, Y[:, :6], MLP)
    Xn = X.copy()
    Xn[[5, 9], 3] = np.nan
    with pytest.raises(ValueError, match=r"non-finite inputs in 2 row\(s\), first at row 5, column 3"):
        check_xy(Xn, Y, MLP)
    with pytest.raises(ValueError, match="fewer than one batch"):
        p = nets([0])
        train_phase(init_state(p, ones_masks(p), TC), X[:10], Y[:10], MLP, TC, max_epochs=1)


@pytest.mark.parametrize(
    "field,value",
    [("learning_rate", 0.0), ("batch_size", 0), ("min_batches", 10), ("min_ratio", float("nan"))],
)
def test_config_validation_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"TrainConfig.{field}"):
        TrainConfig(**{field: value})
    with pytest.raises(ValueError, match="MLPConfig.activation"):
        MLPConfig(activation="relu")
