"""The batched kernel (batch as the inner dimension) and the one-call single query agree with the
JAX forward pass: random and trained networks, all-dead layers, one surviving neuron, batch sizes
1, 7 and 10001, float32 and float64, sparse and dense layer kernels."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from moth_ocp.data import MinMaxScaler
from moth_ocp.inference import SparseConfig, SparseNetwork, dense_forward
from nets import MLPConfig, MLPParams, apply, mse

MLP = MLPConfig(sizes=(10, 40, 40, 16, 7))


_APPLY = jax.jit(apply, static_argnums=2)


def _jax(ws, bs, X, activation="tanh"):
    """The JAX forward pass of nets (float32), one jitted program."""
    p = MLPParams(
        tuple(jnp.asarray(w, jnp.float32) for w in ws), tuple(jnp.asarray(b, jnp.float32) for b in bs)
    )
    return np.asarray(_APPLY(p, jnp.asarray(X, jnp.float32), activation), np.float64)


def _random(sparsity=0.8, seed=0, sizes=MLP.sizes, scale=0.5):
    rng = np.random.default_rng(seed)
    ws, bs = [], []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        w = (rng.normal(size=(a, b)) * scale).astype(np.float32).astype(np.float64)
        w.ravel()[np.argsort(np.abs(w).ravel())[: int(sparsity * w.size)]] = 0.0
        ws.append(w)
        bs.append((rng.normal(size=b) * 0.1).astype(np.float32).astype(np.float64))
    return ws, bs


@functools.lru_cache(maxsize=1)
def _trained():
    """A small network trained a few gradient steps on the nets loss (nets.apply, nets.mse), then
    magnitude pruned layer-wise (computed once)."""
    rng = np.random.default_rng(1)
    X = jnp.asarray(rng.uniform(-0.5, 0.5, (512, 10)), jnp.float32)
    Y = jnp.asarray(0.4 * np.tanh(np.asarray(X) @ rng.normal(size=(10, 7))), jnp.float32)
    # the "normal" initialisation of nets (N(0, 1) * 0.2, zero biases), drawn with numpy (no JAX compiles)
    p = MLPParams(
        tuple(jnp.asarray(rng.normal(size=s) * MLP.init_scale, jnp.float32) for s in MLP.weight_shapes()),
        tuple(jnp.zeros(s[1], jnp.float32) for s in MLP.weight_shapes()),
    )
    step = jax.jit(
        lambda p: jax.tree_util.tree_map(
            lambda a, g: a - 0.5 * g, p, jax.grad(lambda q: mse(apply(q, X, "tanh"), Y))(p)
        )
    )
    loss0 = float(mse(apply(p, X, "tanh"), Y))
    for _ in range(30):
        p = step(p)
    assert float(mse(apply(p, X, "tanh"), Y)) < loss0  # it learnt something
    ws, bs = [], []
    for w, b in zip(p.weights, p.biases, strict=True):  # layer-wise magnitude pruning to 85 %
        w = np.asarray(w, np.float64)
        w.ravel()[np.argsort(np.abs(w).ravel(), kind="stable")[: int(0.85 * w.size)]] = 0.0
        ws.append(w)
        bs.append(np.asarray(b, np.float64))
    return tuple(ws), tuple(bs)


X_ALL = np.random.default_rng(5).uniform(-0.5, 0.5, (10001, 10))


@pytest.mark.parametrize("dtype", ["float64", "float32"])
@pytest.mark.parametrize("modes", ["auto", "sparse", "dense"])
@pytest.mark.parametrize("which", ["random", "trained"])
def test_batched_matches_jax(dtype, modes, which):
    ws, bs = _random() if which == "random" else [list(a) for a in _trained()]
    net = SparseNetwork(
        ws, bs, config=SparseConfig(dtype=dtype, layer_modes=modes, vectors=2, min_rows_per_thread=1000)
    )
    assert net.layer_modes and all(m in ("sparse", "dense") for m in net.layer_modes)
    ref = _jax(ws, bs, X_ALL)
    exact = dense_forward(ws, bs, X_ALL)
    for n in (1, 7, 10001):
        Y = net.predict(X_ALL[:n])
        assert Y.shape == (n, 7) and Y.dtype == np.dtype(dtype)
        assert np.abs(Y - ref[:n]).max() <= 1e-5
        if dtype == "float64":
            assert np.abs(Y - exact[:n]).max() <= 1e-12
    np.testing.assert_array_equal(net.predict(X_ALL, threads=1), net.predict(X_ALL, threads=2))


def _lib_has_window() -> bool:
    """Whether this build has the windowed kernel (AVX-512): asking for it raises otherwise."""
    try:
        return SparseNetwork(*_random(sparsity=0.9),
                             config=SparseConfig(single_kernel="window")).single_query_kernel == "window"
    except ValueError as e:
        assert "AVX-512" in str(e)
        return False


SINGLE_KERNELS = ["sell", pytest.param("window", marks=pytest.mark.skipif(
    not _lib_has_window(), reason="the windowed-permute kernel needs an AVX-512 build")), "code", "auto"]


@pytest.mark.parametrize("kernel", SINGLE_KERNELS)
@pytest.mark.parametrize("which", ["random", "trained"])
def test_single_query_and_serial_match(kernel, which):
    ws, bs = _random(sparsity=0.9) if which == "random" else [list(a) for a in _trained()]
    rng = np.random.default_rng(3)
    xs = MinMaxScaler(rng.uniform(-2, -1, 10), rng.uniform(1, 2, 10))
    ys = MinMaxScaler(rng.uniform(-5, -1, 7), rng.uniform(1, 5, 7))
    for dtype in ("float64", "float32"):
        net = SparseNetwork(ws, bs, x_scaler=xs, y_scaler=ys,
                            config=SparseConfig(dtype=dtype, single_kernel=kernel))
        assert net.single_query_kernel in (("window", "sell", "code") if kernel == "auto" else (kernel,))
        Xp = xs.inverse_transform(X_ALL[:7])
        ref_s = dense_forward(ws, bs, X_ALL[:7])
        tol = 1e-12 if dtype == "float64" else 1e-5  # scaled outputs

        def close(y, r, tol=tol):
            assert np.abs(ys.transform(np.atleast_2d(y)) - np.atleast_2d(r)).max() <= tol

        close(net.predict_one(Xp[0]), ref_s[0])
        close(net.predict_one(list(Xp[1])), ref_s[1])  # not an array: converted
        close(net.predict_serial(Xp, path="c"), ref_s)
        close(net.predict_fast_one()(Xp[3]), ref_s[3])
        close(net.predict(Xp), ref_s)


def test_single_query_threads():
    from concurrent.futures import ThreadPoolExecutor

    ws, bs = _random(sparsity=0.9)
    net = SparseNetwork(ws, bs)
    ref = dense_forward(ws, bs, X_ALL[:400])
    with ThreadPoolExecutor(4) as ex:
        Y = np.array(list(ex.map(net.predict_one, X_ALL[:400])))
    assert np.abs(Y - ref).max() <= 1e-12


@pytest.mark.parametrize("path", ["c", "sx", "into"])
def test_first_queries_from_many_threads_at_once(path, request):
    """The single-query kernel is built on first use; threads that all make their first query at the
    same moment must share one kernel (a kernel packed twice once freed the arrays in use)."""
    import sys
    import threading

    ws, bs = _random(sparsity=0.9)
    ref = dense_forward(ws, bs, X_ALL[:8])
    switch = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # threads swap the GIL often: the first-use window is hit
    request.addfinalizer(lambda: sys.setswitchinterval(switch))
    for _ in range(3 if path == "sx" else 12):  # fresh networks: the race is at the first query
        cfg = SparseConfig(single_query="sx") if path == "sx" else SparseConfig()
        net = SparseNetwork(ws, bs, config=cfg)
        start, out, errors = threading.Barrier(8), np.full((8, ref.shape[1]), np.nan), []

        def first(i, net=net, start=start, out=out, errors=errors):
            try:
                start.wait()
                if path == "into":
                    net.predict_one_into(X_ALL[i], out[i])
                else:
                    out[i] = net.predict_one(X_ALL[i])
            except Exception as e:  # noqa: BLE001 - reported below
                errors.append(e)

        threads = [threading.Thread(target=first, args=(i,)) for i in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        assert np.abs(out - ref).max() <= 1e-12


@pytest.mark.parametrize("kernel", SINGLE_KERNELS)
@pytest.mark.parametrize("sparsity", [0.0, 0.5, 0.97])
def test_single_query_dense_to_very_sparse(kernel, sparsity):
    """Widths off the vector and window sizes (50, 33), dense rows (more steps per window than an
    index vector holds) down to almost empty layers: the single query equals the exact forward pass."""
    ws, bs = _random(sparsity=sparsity, sizes=(10, 50, 33, 7), scale=0.2)
    ref = dense_forward(ws, bs, X_ALL[:50])
    for dtype, tol in (("float64", 1e-12), ("float32", 1e-5)):
        net = SparseNetwork(ws, bs, config=SparseConfig(dtype=dtype, single_kernel=kernel))
        assert np.abs(net.predict_serial(X_ALL[:50], path="c") - ref).max() <= tol
        assert np.abs(net.predict_one(X_ALL[3]) - ref[3]).max() <= tol


@pytest.mark.parametrize("kernel", SINGLE_KERNELS)
def test_all_dead_layer_and_single_survivor(kernel):
    ws, bs = _random(sparsity=0.7)
    dead = [w.copy() for w in ws]
    dead[1][:] = 0.0  # no weight into the second hidden layer: constant tanh(b)
    one = [w.copy() for w in ws]
    keep = one[2][:, 5].copy()
    one[2][:] = 0.0
    one[2][:, 5] = keep  # one surviving neuron in the third hidden layer
    for w in (dead, one):
        for dtype in ("float64", "float32"):
            net = SparseNetwork(w, bs, config=SparseConfig(dtype=dtype, single_kernel=kernel))
            ref = _jax(w, bs, X_ALL)[:1000]
            for n in (1, 7, 1000):
                assert np.abs(net.predict(X_ALL[:n]) - ref[:n]).max() <= 1e-5
            assert np.abs(net.predict_serial(X_ALL[:7], path="c") - ref[:7]).max() <= 1e-5
            assert np.abs(net.predict_one(X_ALL[8]) - ref[8]).max() <= 1e-5
    assert SparseNetwork(one, bs).info["hidden_widths"][2] == 1


def test_bad_input_is_named():
    ws, bs = _random()
    net = SparseNetwork(ws, bs)
    X = X_ALL[:5].copy()
    X[3, 4] = np.nan
    with pytest.raises(ValueError, match="row 3, column 4"):
        net.predict(X)
    with pytest.raises(ValueError, match="input 4 is not finite"):
        net.predict_one(X[3])
    with pytest.raises(ValueError, match="10 values"):
        net.predict_one(X[3, :9])
    with pytest.raises(ValueError, match="layer_modes"):
        SparseConfig(layer_modes="fast")
    with pytest.raises(ValueError, match="single_kernel"):
        SparseConfig(single_kernel="fast")


def test_single_query_into_preallocated_output():
    """predict_fast_one()(x, out) and predict_one_into write into the caller's array (one vectorcall,
    nothing allocated), agree with predict_one, name bad buffers, and keep the kernel alive."""
    import gc

    ws, bs = _random(sparsity=0.9)
    exact = dense_forward(ws, bs, X_ALL[:7])
    for dtype, tol in (("float64", 1e-12), ("float32", 1e-5)):
        net = SparseNetwork(ws, bs, config=SparseConfig(dtype=dtype))
        q = net.predict_fast_one()
        out = np.empty(7)
        for i in range(7):
            x = np.ascontiguousarray(X_ALL[i])
            assert q(x, out) is out
            assert np.abs(out - exact[i]).max() <= tol
            np.testing.assert_array_equal(q(x), out)
            np.testing.assert_array_equal(net.predict_one(x), out)
            out2 = np.full(7, np.nan)
            assert net.predict_one_into(x, out2) is out2
            np.testing.assert_array_equal(out2, out)
        with pytest.raises(TypeError, match="10 float64 values"):
            q(X_ALL[0, :9].copy(), out)
        with pytest.raises(TypeError, match="10 float64 values"):
            q(X_ALL[0].astype(np.float32), out)
        with pytest.raises(TypeError, match="7 float64 values"):
            q(X_ALL[0].copy(), np.empty(6))
        with pytest.raises((TypeError, ValueError, BufferError)):
            ro = np.empty(7)
            ro.flags.writeable = False
            q(X_ALL[0].copy(), ro)
        with pytest.raises(TypeError):
            q()
        bad = X_ALL[0].copy()
        bad[2] = np.inf
        with pytest.raises(ValueError, match="input 2 is not finite"):
            q(bad, out)
        del net
        gc.collect()
        np.testing.assert_array_equal(q(np.ascontiguousarray(X_ALL[1])), q(np.ascontiguousarray(X_ALL[1])))
        assert np.abs(q(np.ascontiguousarray(X_ALL[1])) - exact[1]).max() <= tol  # the kernel lives on


@pytest.mark.parametrize("dtype,tol", [("float64", 1e-15), ("float32", 5e-7)])
def test_vectorised_tanh_accuracy(dtype, tol):
    """The kernels' tanh against numpy's over [-26, 26] (pre-activations x + b_j, identity output
    layer), batched (both layer kernels) and single query."""
    n = 256
    w1 = np.ones((1, n))
    b1 = np.linspace(-25.0, 25.0, n)
    ws, bs = [w1, np.eye(n)], [b1, np.zeros(n)]
    x = np.linspace(-1.0, 1.0, 1001)[:, None]
    ref = np.tanh(x + b1)
    for modes in ("sparse", "dense"):
        net = SparseNetwork(ws, bs, config=SparseConfig(dtype=dtype, layer_modes=modes))
        assert np.abs(net.predict(x) - ref).max() <= tol
    assert np.abs(net.predict_serial(x[::10], path="c") - ref[::10]).max() <= tol
    assert np.array_equal(net.predict(np.array([[0.0]]))[0, n // 2 - 1 : n // 2 + 1] > 0, [False, True])


def test_auto_single_query_goes_on_when_the_code_kernel_fails_to_build():
    """"auto" makes the network's straight-line code beside the other kernels; when that code does
    not compile it keeps the others and says why; asked for alone, the failure is raised."""
    from moth_ocp.inference import BlockedKernel

    ws, bs = _random(sparsity=0.9)
    ident_x = np.concatenate([np.ones(10), np.zeros(10)])
    ident_y = np.concatenate([np.ones(7), np.zeros(7)])

    def broken(*args, **kwargs):
        return "this is not C;\n"

    k = BlockedKernel(ws, bs, "tanh", ident_x, ident_y, single="auto", code_source=broken)
    y = k.one(X_ALL[0])
    assert np.abs(y - dense_forward(ws, bs, X_ALL[:1])[0]).max() <= 1e-12
    assert k.single_kernel != "code" and "code" in k.single_skipped
    with pytest.raises(RuntimeError):
        BlockedKernel(ws, bs, "tanh", ident_x, ident_y, single="code", code_source=broken).one(X_ALL[0])
