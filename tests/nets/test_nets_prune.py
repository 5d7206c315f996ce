"""Magnitude pruning: exact counts per layer and level, ties, bias ranking, global scope, manual regrowth."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from nets import (
    DEFAULT_SCHEDULE,
    MLPConfig,
    MLPParams,
    PruneConfig,
    Splits,
    TrainConfig,
    apply_masks,
    init_stacked,
    init_state,
    magnitude_masks,
    mask_counts,
    network_keys,
    ones_masks,
    prune_count,
    run_sequence,
    train_phase,
)

MLP = MLPConfig(sizes=(10, 16, 16, 7))
TC = TrainConfig(batch_size=32, window=20, min_batches=40, check_every=10, block=25, max_epochs=2)


def data(n=1200, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-0.5, 0.5, (n, 10)).astype(np.float32)
    Y = (0.4 * np.tanh(X @ rng.normal(size=(10, 7)))).astype(np.float32)
    return X, Y


def splits():
    X, Y = data()
    return Splits(X[:800], Y[:800], X[800:1000], Y[800:1000], X[1000:], Y[1000:])


def test_default_schedule_is_the_papers():
    assert DEFAULT_SCHEDULE[:9] == (0.15, 0.25, 0.35, 0.45, 0.55, 0.65, 0.75, 0.85, 0.90)
    assert np.allclose(DEFAULT_SCHEDULE[9:], np.arange(91, 99) / 100) and len(DEFAULT_SCHEDULE) == 17
    assert prune_count(0.15, 4000) == 600 and prune_count(0.93, 112) == 104 and prune_count(0.5, 7) == 4


def test_exact_counts_every_level_with_ties_and_monotone_masks():
    p = init_stacked(network_keys(0, np.arange(3)), MLP)
    # heavy ties: round the weights to a coarse grid so many |w| are equal
    p = MLPParams(tuple(jnp.round(w * 10) / 10 for w in p.weights), p.biases)
    m = None
    for s in DEFAULT_SCHEDULE:
        new = magnitude_masks(p, m, s)
        c = mask_counts(new)["weights"]
        want = [n_in * n_out - prune_count(s, n_in * n_out) for n_in, n_out in MLP.weight_shapes()]
        assert (c == np.array(want)).all(), (s, c, want)
        if m is not None:  # masks only shrink
            for a, b in zip(new.weights, m.weights, strict=True):
                assert np.all(np.asarray(a) <= np.asarray(b))
        # the pruned entries are the smallest |w|: every kept |w| >= every pruned |w| (of unpruned ones)
        for w, mk in zip(p.weights, new.weights, strict=True):
            w, mk = np.abs(np.asarray(w)).reshape(3, -1), np.asarray(mk).reshape(3, -1)
            for r in range(3):
                assert w[r][mk[r] == 1].min() >= w[r][mk[r] == 0].max() or s > 0.9
        assert (mask_counts(new)["biases"] == np.array([16, 16, 7])).all()  # biases untouched by default
        m = new
    # deterministic tie-breaking
    again = magnitude_masks(p, None, 0.55)
    np.testing.assert_array_equal(
        np.asarray(again.weights[1]), np.asarray(magnitude_masks(p, None, 0.55).weights[1])
    )


def test_biases_use_their_own_ranking():
    p = init_stacked(network_keys(0, np.arange(2)), MLP)
    # weights large, biases small: with the weight threshold (authors' bug) every bias would be pruned
    rng = np.random.default_rng(1)
    biases = tuple(jnp.asarray(rng.normal(size=b.shape) * 1e-3, jnp.float32) for b in p.biases)
    p = MLPParams(tuple(w * 100 for w in p.weights), biases)
    m = magnitude_masks(p, None, 0.5, prune_biases=True)
    assert mask_counts(m)["biases"].tolist() == [[8, 8, 3]] * 2
    for b, mk in zip(p.biases, m.biases, strict=True):
        b, mk = np.abs(np.asarray(b)), np.asarray(mk)
        for r in range(2):
            assert b[r][mk[r] == 1].min() > b[r][mk[r] == 0].max()


def test_global_scope_counts_over_all_weights():
    p = init_stacked(network_keys(0, np.arange(2)), MLPConfig(sizes=(10, 16, 16, 7), init="lecun"))
    m = magnitude_masks(p, None, 0.6, scope="global")
    c = mask_counts(m)["weights"]
    total = sum(a * b for a, b in MLP.weight_shapes())
    assert (c.sum(axis=1) == total - prune_count(0.6, total)).all()
    assert len(set(np.round(c[0] / np.array([160, 256, 112]), 3))) > 1  # layers end at different sparsities


def test_manual_pruning_lets_weights_regrow_between_zeroings():
    X, Y = data()
    p = init_stacked(network_keys(0, np.arange(2)), MLP)
    m = magnitude_masks(p, None, 0.5, keep_pruned=False)
    p = apply_masks(p, m)  # zeroed, but trained without masks (manual paradigm)
    st, _ = train_phase(init_state(p, ones_masks(p), TC), X, Y, MLP, TC, max_epochs=1)
    w = np.asarray(st.params.weights[1])
    zeroed = np.asarray(m.weights[1]) == 0
    assert np.count_nonzero(w[zeroed]) > 0.9 * zeroed.sum()  # regrown
    # zeroing again (end of epoch) restores the exact count; the set is re-ranked on the current |w|
    m2 = magnitude_masks(st.params, None, 0.5, keep_pruned=False)
    assert (mask_counts(m2)["weights"][:, 1] == 128).all()
    w2 = np.abs(w).reshape(2, -1)
    k2 = np.asarray(m2.weights[1]).reshape(2, -1)
    for r in range(2):
        assert w2[r][k2[r] == 1].min() >= w2[r][k2[r] == 0].max()


@pytest.mark.parametrize("mode", ["masked", "manual"])
def test_sequence_records_every_level(mode):
    pc = PruneConfig(schedule=(0.5, 0.8, 0.9), mode=mode, prune_biases=(mode == "masked"))
    p = init_stacked(network_keys(0, np.arange(2)), MLP)
    seen = []

    def on_level(level, params, masks):
        c = mask_counts(masks)["weights"]
        s = (0.0,) + pc.schedule
        want = [a * b - prune_count(s[level], a * b) for a, b in MLP.weight_shapes()]
        assert (c == np.array(want)).all()
        for w, mk in zip(params.weights, masks.weights, strict=True):
            assert np.all(np.asarray(w)[np.asarray(mk) == 0] == 0)
        seen.append(level)

    r = run_sequence(p, splits(), MLP, TC, pc, on_level=on_level)
    assert seen == [0, 1, 2, 3]
    assert r.val_loss.shape == (2, 4) and np.isfinite(r.val_loss).all() and np.isfinite(r.test_loss).all()
    assert r.sparsity.tolist() == [0.0, 0.5, 0.8, 0.9]
    assert [len(b) for b in r.batch_losses] == [int(r.n_batches[:, i].max()) for i in range(4)]
    assert (r.n_batches[:, 1:] <= 800 // 32).all()  # one epoch per level


def test_prune_config_validation():
    with pytest.raises(ValueError, match="PruneConfig.schedule"):
        PruneConfig(schedule=(0.5, 0.4))
    with pytest.raises(ValueError, match="PruneConfig.schedule"):
        PruneConfig(schedule=(0.5, 1.0))
    with pytest.raises(ValueError, match="PruneConfig.mode"):
        PruneConfig(mode="lottery")


def test_output_floor_keeps_every_output_connected():
    # the paper's 16 x 7 output matrix at 0.95 with the authors' count keeps 5 weights for 7 outputs;
    # min_output_inputs=k adds back each output's k largest (allowed) weights and nothing else
    rng = np.random.default_rng(3)
    p = MLPParams((jnp.asarray(rng.normal(size=(2, 10, 16)), jnp.float32),
                   jnp.asarray(rng.normal(size=(2, 16, 7)), jnp.float32)),
                  (jnp.zeros((2, 16)), jnp.zeros((2, 7))))
    base = magnitude_masks(p, None, 0.95, count_rule="paper", keep_pruned=False)
    assert np.asarray(base.weights[1]).sum(axis=(1, 2)).tolist() == [5, 5]
    for k in (1, 2):
        m = magnitude_masks(p, None, 0.95, count_rule="paper", keep_pruned=False, min_output_inputs=k)
        last = np.asarray(m.weights[1])
        assert (last.sum(axis=1) >= k).all()
        assert np.array_equal(np.asarray(m.weights[0]), np.asarray(base.weights[0]))  # other layers as before
        assert ((last - np.asarray(base.weights[1])) >= 0).all()  # only additions
        w = np.abs(np.asarray(p.weights[1]))
        for j in range(2):
            for c in range(7):  # the added ones are the column's largest
                top = set(np.argsort(-w[j, :, c], kind="stable")[:k])
                assert top <= set(np.flatnonzero(last[j, :, c]))
    # with keep_pruned the floor only picks entries that are still unmasked
    prev = magnitude_masks(p, None, 0.9, count_rule="paper")
    m = magnitude_masks(p, prev, 0.95, count_rule="paper", min_output_inputs=3)
    assert (np.asarray(m.weights[1]) <= np.asarray(prev.weights[1])).all()
    with pytest.raises(ValueError, match="min_output_inputs"):
        PruneConfig(min_output_inputs=-1)
