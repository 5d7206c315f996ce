"""The sparse inference paths agree with the dense network (<= 1e-5), and compaction is exact."""

import numpy as np
import pytest

from moth_ocp.data import MinMaxScaler
from moth_ocp.inference import (
    LaneKernel,
    SparseConfig,
    SparseNetwork,
    compact_layers,
    dense_forward,
    network_function,
)


def _pruned(sizes=(10, 24, 24, 16, 7), sparsity=0.8, seed=0):
    rng = np.random.default_rng(seed)
    ws, bs = [], []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        w = rng.normal(size=(a, b)) * 0.5
        n = int(np.floor(sparsity * w.size + 0.5))
        w.ravel()[np.argsort(np.abs(w).ravel())[:n]] = 0.0
        ws.append(w)
        bs.append(rng.normal(size=b) * 0.1)
    ws[0][5, :] = 0.0  # one input (thetadot_i) pruned away completely
    return ws, bs


@pytest.mark.parametrize("activation", ["tanh", "arctan"])
def test_compaction_is_exact_and_shrinks(activation):
    ws, bs = _pruned()
    ws[1][:, 3] = 0.0  # a neuron without incoming weights (constant)
    ws[2][7, :] = 0.0  # a neuron without outgoing weights
    cw, cb, info = compact_layers(ws, bs, activation)
    assert info["nnz_after"] <= info["nnz_before"]
    assert info["hidden_widths"][1] < 24
    X = np.random.default_rng(1).uniform(-0.5, 0.5, (50, 10))
    np.testing.assert_allclose(dense_forward(cw, cb, X, activation), dense_forward(ws, bs, X, activation),
                               atol=1e-12)


@pytest.mark.parametrize("dtype,lanes", [("float64", 16), ("float64", 3), ("float32", 64)])
def test_csr_kernel_matches_dense(dtype, lanes):
    ws, bs = _pruned()
    X = np.random.default_rng(2).uniform(-0.5, 0.5, (1001, 10))  # not a multiple of the lanes
    ref = dense_forward(ws, bs, X)
    net = SparseNetwork(ws, bs, config=SparseConfig(dtype=dtype, lanes=lanes, min_rows_per_thread=100))
    tol = 1e-12 if dtype == "float64" else 1e-5
    np.testing.assert_allclose(net.predict(X), ref, atol=tol)
    np.testing.assert_allclose(net.predict(X, threads=2), ref, atol=tol)
    np.testing.assert_allclose(net.predict_serial(X[:20], path="csr"), ref[:20], atol=tol)
    assert net.nnz < net.n_dense


def test_sx_paths_and_scalers():
    ws, bs = _pruned(sizes=(10, 12, 8, 7), sparsity=0.7)
    rng = np.random.default_rng(3)
    xs = MinMaxScaler(rng.uniform(-2, -1, 10), rng.uniform(1, 2, 10))
    ys = MinMaxScaler(rng.uniform(-5, -1, 7), rng.uniform(1, 5, 7))
    Xp = rng.uniform(-1, 1, (37, 10))
    ref = ys.inverse_transform(dense_forward(ws, bs, xs.transform(Xp)))
    f = network_function(ws, bs, x_scaler=xs, y_scaler=ys)
    np.testing.assert_allclose(np.array(f(Xp.T)).T, ref, rtol=1e-12, atol=1e-10)
    net = SparseNetwork(ws, bs, x_scaler=xs, y_scaler=ys)
    np.testing.assert_allclose(net.predict(Xp), ref, rtol=1e-12, atol=1e-10)
    np.testing.assert_allclose(net.predict_one(Xp[0]), ref[0], rtol=1e-12, atol=1e-10)  # CasADi codegen
    np.testing.assert_allclose(net.predict_serial(Xp, path="sx"), ref, rtol=1e-12, atol=1e-10)
    lane = LaneKernel(net.sx_function(), lanes=8)  # moth_ocp.integrate.sx_to_lane_c
    np.testing.assert_allclose(lane(Xp), ref, rtol=1e-12, atol=1e-10)


def test_pruned_weights_vanish_from_the_graph():
    ws, bs = _pruned(sizes=(10, 20, 7), sparsity=0.0)
    dense = network_function(ws, bs).n_instructions()
    ws2 = [w.copy() for w in ws]
    for w in ws2:
        w[np.abs(w) < np.quantile(np.abs(w), 0.9)] = 0.0
    assert network_function(ws2, bs).n_instructions() < 0.4 * dense


def test_agrees_with_jax_network():
    jnp = pytest.importorskip("jax.numpy")
    import jax

    from nets import MLPConfig, apply, init_params, magnitude_masks

    cfg = MLPConfig(sizes=(10, 32, 32, 16, 7))
    p = init_params(jax.random.PRNGKey(0), cfg)
    stacked = jax.tree_util.tree_map(lambda a: a[None], p)
    m = magnitude_masks(stacked, None, 0.9)
    m1 = jax.tree_util.tree_map(lambda a: a[0], m)
    X = np.random.default_rng(4).uniform(-0.5, 0.5, (300, 10)).astype(np.float32)
    ref = np.asarray(apply(p, jnp.asarray(X), "tanh", m1))
    net = SparseNetwork.from_params(stacked, m, cfg, index=0)
    assert np.abs(net.predict(X) - ref).max() <= 1e-5


def test_bad_input():
    ws, bs = _pruned()
    with pytest.raises(ValueError, match="lanes"):
        SparseConfig(lanes=0)
    with pytest.raises(ValueError, match="layer 1"):
        SparseNetwork([ws[0], ws[3]], [bs[0], bs[3]])
    net = SparseNetwork(ws, bs)
    with pytest.raises(ValueError, match="shape"):
        net.predict(np.zeros((3, 4)))
