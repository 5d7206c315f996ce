"""PyTorch backend: same outputs as JAX (<= 1e-5), same masks, training, export without pickle."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from nets import MLPConfig, apply_stacked, init_stacked, magnitude_masks, network_keys  # noqa: E402
from nets import torch_backend as tb  # noqa: E402

MLP = MLPConfig(sizes=(10, 16, 16, 7), activation="arctan")


def test_jax_torch_equivalence_with_masks(tmp_path):
    p = init_stacked(network_keys(0, np.arange(3)), MLP)
    m = magnitude_masks(p, None, 0.8, prune_biases=True)
    X = np.random.default_rng(0).uniform(-0.5, 0.5, (256, 10)).astype(np.float32)
    ref = np.asarray(apply_stacked(p, X, MLP.activation, m))
    for j in range(3):
        model = tb.from_jax(p, m, MLP, index=j)
        with torch.no_grad():
            out = model(torch.as_tensor(X)).numpy()
        assert np.max(np.abs(out - ref[j])) <= 1e-5
        # the masks are torch.nn.utils.prune masks
        assert all(hasattr(lin, "weight_mask") and hasattr(lin, "weight_orig") for lin in model.layers)
        got = tb.masks_of(model)
        for a, b in zip(got.weights + got.biases, m.weights + m.biases, strict=True):
            np.testing.assert_array_equal(a, np.asarray(b)[j])
    # export the pruned network and read it back (npz, no pickle), in torch and as JAX arrays
    path = tb.export_network(model, tmp_path / "pruned.npz")
    again = tb.load_network(path)
    with torch.no_grad():
        np.testing.assert_allclose(again(torch.as_tensor(X)).numpy(), out, atol=1e-6)
    with np.load(path, allow_pickle=False) as z:
        assert float((z["W1"] == 0).mean()) == pytest.approx(0.8, abs=1 / 256)


def test_torch_pruning_matches_jax_counts_and_training_keeps_zeros():
    model = tb.TorchMLP(MLP, seed=0)
    rng = np.random.default_rng(1)
    X = rng.uniform(-0.5, 0.5, (640, 10)).astype(np.float32)
    Y = (0.3 * np.tanh(X @ rng.normal(size=(10, 7)))).astype(np.float32)
    from nets import TrainConfig

    tc = TrainConfig(batch_size=32, window=20, min_batches=40, check_every=10)
    losses = tb.train_torch(model, X, Y, tc, max_epochs=3)
    assert len(losses) > 0 and losses[-20:].mean() < losses[:20].mean()
    # same absolute masks as the JAX pruning of the same weights
    params, _ = tb.to_jax(model)
    jm = magnitude_masks(params, None, 0.75)
    tb.magnitude_prune(model, 0.75)
    tm = tb.masks_of(model)
    for a, b in zip(tm.weights, jm.weights, strict=True):
        np.testing.assert_array_equal(a, np.asarray(b)[0])
    per_level = tb.prune_sequence_torch(model, X, Y, tc, (0.85, 0.9))
    assert len(per_level) == 2
    for lin, (a, b) in zip(model.layers, MLP.weight_shapes(), strict=True):
        w = lin.weight.detach().numpy()
        assert int((w == 0).sum()) == round(0.9 * a * b)  # masked entries exactly 0 after retraining
