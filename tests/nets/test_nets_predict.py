"""nets.load_predictors: physical in, physical out, the paper's scaled loss, sparsity, bad input."""

from __future__ import annotations

import numpy as np
import pytest

import nets
from nets import MLPConfig, init_stacked, load_predictors, magnitude_masks, network_keys, save_networks

MLP = MLPConfig(sizes=(10, 16, 16, 7))
META = {
    "mlp": {
        "sizes": list(MLP.sizes),
        "activation": "tanh",
        "init": "normal",
        "init_scale": 0.2,
        "bias_init": 0.0,
    }
}


def scalers(seed=0):
    rng = np.random.default_rng(seed)
    x_lo = rng.uniform(-10, 0, 10)
    y_lo = rng.uniform(-10, 0, 7)
    return {
        "x_lo": x_lo,
        "x_hi": x_lo + rng.uniform(1, 20, 10),
        "y_lo": y_lo,
        "y_hi": y_lo + rng.uniform(1, 20, 7),
    }


@pytest.mark.parametrize("suffix", [".npz", ".h5"])
def test_predict_loss_sparsity(tmp_path, suffix):
    p = init_stacked(network_keys(0, np.arange(3)), MLP)
    m = magnitude_masks(p, None, 0.75)
    p = nets.apply_masks(p, m)
    sc = scalers()
    path = save_networks(tmp_path / f"n{suffix}", p, m, META, scalers=sc)
    preds = load_predictors(path)
    assert len(preds) == 3
    rng = np.random.default_rng(1)
    Xs = rng.uniform(-0.5, 0.5, (50, 10))
    X = (Xs + 0.5) * (sc["x_hi"] - sc["x_lo"]) + sc["x_lo"]  # physical inputs
    ys = np.asarray(nets.apply_stacked(p, Xs.astype(np.float32), "tanh", m))  # (3, 50, 7) scaled
    for j, pr in enumerate(preds):
        Y = pr.predict(X)
        assert Y.shape == (50, 7) and Y.dtype == np.float64
        np.testing.assert_allclose((Y - sc["y_lo"]) / (sc["y_hi"] - sc["y_lo"]) - 0.5, ys[j], atol=2e-5)
        assert pr.sparsity == pytest.approx(1 - (40 + 64 + 28) / (160 + 256 + 112))
        assert pr.layer_remaining == [40, 64, 28]
        # the paper's loss: mean over outputs of the MSE in scaled units
        Yt = (rng.uniform(-0.5, 0.5, (50, 7)) + 0.5) * (sc["y_hi"] - sc["y_lo"]) + sc["y_lo"]
        yt = (Yt - sc["y_lo"]) / (sc["y_hi"] - sc["y_lo"]) - 0.5
        assert pr.loss(X, Yt) == pytest.approx(float(np.mean((ys[j] - yt) ** 2)), rel=1e-4)
        assert pr.loss(X, Y) < 1e-10
    assert preds[0].predict(X[0]).shape == (1, 7)  # one row as a vector
    assert preds[0].input_names == nets.PAPER_INPUT_NAMES
    # float64 arithmetic: the same network (float32 weights) without float32 rounding
    p64 = load_predictors(path, dtype="float64")
    for j, pr in enumerate(p64):
        Y64 = pr.predict(X)
        h = Xs  # the forward pass in float64 numpy on the stored (float32) weights
        for i, (w, b) in enumerate(zip(p.weights, p.biases, strict=True)):
            h = h @ np.asarray(w[j], np.float64) + np.asarray(b[j], np.float64)
            h = np.tanh(h) if i < len(p.weights) - 1 else h
        np.testing.assert_allclose(pr.scale_outputs(Y64), h, atol=1e-12)
        np.testing.assert_allclose(Y64, preds[j].predict(X), rtol=1e-5, atol=1e-5 * np.ptp(Y64))
    with pytest.raises(ValueError, match="dtype"):
        load_predictors(path, dtype="float16")


def test_bad_input_names_argument_row_and_column(tmp_path):
    p = init_stacked(network_keys(0, np.arange(1)), MLP)
    path = save_networks(tmp_path / "n.npz", p, None, META, scalers=scalers())
    (pr,) = load_predictors(path)
    X = np.zeros((5, 10))
    with pytest.raises(ValueError, match=r"X: expected shape \(N, 10\)"):
        pr.predict(X[:, :9])
    X[3, 5] = np.nan
    with pytest.raises(ValueError, match=r"X: non-finite value nan at row 3, column 5 \(thetadot_i\)"):
        pr.predict(X)
    with pytest.raises(ValueError, match=r"Y: non-finite value inf at row 1, column 2 \(tau\)"):
        Y = np.zeros((5, 7))
        Y[1, 2] = np.inf
        pr.loss(np.zeros((5, 10)), Y)
    with pytest.raises(ValueError, match="differ in rows"):
        pr.loss(np.zeros((5, 10)), np.zeros((4, 7)))
    with pytest.raises(ValueError, match="scaler 'x_lo' must be 10 finite values"):
        save_networks(tmp_path / "bad.npz", p, None, META, scalers={**scalers(), "x_lo": np.zeros(9)})


def test_scalers_from_meta_and_missing(tmp_path):
    p = init_stacked(network_keys(0, np.arange(2)), MLP)
    sc = scalers()
    # `moth-ocp train` files: scalers as MinMaxScaler JSON under meta["data"]
    meta = dict(
        META,
        data={
            "x_scaler": {"lo": sc["x_lo"].tolist(), "hi": sc["x_hi"].tolist()},
            "y_scaler": {"lo": sc["y_lo"].tolist(), "hi": sc["y_hi"].tolist()},
        },
    )
    a = load_predictors(save_networks(tmp_path / "a.h5", p, None, meta))
    b = load_predictors(save_networks(tmp_path / "b.h5", p, None, META, scalers=sc))
    X = np.random.default_rng(0).normal(size=(20, 10))
    np.testing.assert_array_equal(a[1].predict(X), b[1].predict(X))
    assert a[0].sparsity == 0.0
    with pytest.raises(ValueError, match="no scalers stored"):
        load_predictors(save_networks(tmp_path / "c.npz", p, None, META))
