"""`moth-ocp export-c`: the C99 source compiles with gcc -std=c99 -Wall -Wextra -Werror -pedantic
(vectorised and portable) and agrees with the JAX forward pass to 1e-6 in scaled outputs; bad
input gives a clear error."""

import shutil
import subprocess

import jax.numpy as jnp
import numpy as np
import pytest

from moth_ocp.cli import main as cli_main
from moth_ocp.data import MinMaxScaler, save_scalers
from moth_ocp.inference import export_network_c
from nets import MLPConfig, MLPParams, apply, save_networks

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")

MLP = MLPConfig(sizes=(10, 48, 48, 16, 7))
HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include "predict.h"
int main(int argc, char **argv) {
  long n = atol(argv[1]);
  FILE *fi = fopen(argv[2], "rb"), *fo = fopen(argv[3], "wb");
  double in[10], out[7];
  if (argc < 4 || !fi || !fo) return 2;
  for (long r = 0; r < n; ++r) {
    double rc;
    if (fread(in, sizeof in, 1, fi) != 1) return 3;
    rc = predict(in, out);
    fwrite(out, sizeof out, 1, fo);
    fwrite(&rc, sizeof rc, 1, fo);
  }
  fclose(fi); fclose(fo);
  return 0;
}
"""


def _meta(mlp, scalers=True):
    m = {
        "mlp": {
            "sizes": list(mlp.sizes),
            "activation": mlp.activation,
            "init": mlp.init,
            "init_scale": mlp.init_scale,
            "bias_init": mlp.bias_init,
        }
    }
    if scalers:
        rng = np.random.default_rng(0)
        m["data"] = {
            "x_scaler": {"lo": rng.uniform(-3, -1, 10).tolist(), "hi": rng.uniform(1, 3, 10).tolist()},
            "y_scaler": {"lo": rng.uniform(-9, -1, 7).tolist(), "hi": rng.uniform(1, 9, 7).tolist()},
        }
    return m


@pytest.fixture(scope="module")
def netfile(tmp_path_factory):
    d = tmp_path_factory.mktemp("exp")
    p, m = _numpy_nets(MLP, 2, 0.8)
    path = save_networks(d / "nets.h5", p, m, _meta(MLP))
    return path, p, m


def _numpy_nets(mlp, P, sparsity, seed=0):
    """P networks with layer-wise magnitude pruning (numpy: no JAX compilation in the fixture)."""
    rng = np.random.default_rng(seed)
    ws, bs, mw, mb = [], [], [], []
    for a, b in mlp.weight_shapes():
        w = rng.normal(size=(P, a, b)).astype(np.float32) * 0.2
        k = int(sparsity * a * b)
        mask = np.ones_like(w)
        for i in range(P):
            mask[i].ravel()[np.argsort(np.abs(w[i]).ravel())[:k]] = 0
        ws.append(w * mask)
        mw.append(mask)
        bs.append(rng.normal(size=(P, b)).astype(np.float32) * 0.1)
        mb.append(np.ones((P, b), np.float32))
    return MLPParams(tuple(ws), tuple(bs)), MLPParams(tuple(mw), tuple(mb))


def _compile(src_dir, flags):
    (src_dir / "main.c").write_text(HARNESS)
    exe = src_dir / ("run" + str(abs(hash(tuple(flags)))))
    r = subprocess.run(
        [
            "gcc",
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-pedantic",
            *flags,
            str(src_dir / "predict.c"),
            str(src_dir / "main.c"),
            "-o",
            str(exe),
            "-lm",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return exe


def _run(exe, X, tmp):
    fi, fo = tmp / "in.bin", tmp / "out.bin"
    np.ascontiguousarray(X, np.float64).tofile(fi)
    subprocess.run([str(exe), str(len(X)), str(fi), str(fo)], check=True)
    z = np.fromfile(fo, np.float64).reshape(len(X), 8)
    return z[:, :7], z[:, 7]


def _has_avx512f() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return " avx512f" in f.read()
    except OSError:
        return False


@pytest.mark.parametrize(
    "flags",
    [
        ["-O2", "-march=native"],
        ["-O3", "-march=native"],
        ["-O2", "-mavx512f", "-mfma"],  # AVX-512 without DQ/VL: the intrinsics used are AVX512F ones
        ["-O2", "-mavx2", "-mfma"],
        ["-O2", "-DMOTH_PORTABLE"],
        ["-O0"],
    ],
)
def test_export_compiles_and_matches_jax(netfile, tmp_path, flags):
    if "-mavx512f" in flags and not _has_avx512f():
        pytest.skip("this CPU has no AVX-512F")
    path, p, m = netfile
    out = tmp_path / "c"
    assert cli_main(["export-c", str(path), "--out", str(out), "--index", "1"]) == 0
    text = (out / "predict.c").read_text()
    for s in (
        "10-48-48-16-7",
        "sha256",
        "xdot_i [cm/s]",
        "thetadot_f [rad/s]",
        "sparsity 0.",
        "weights nonzero",
    ):
        assert s in text
    exe = _compile(out, flags)
    meta = _meta(MLP)["data"]
    xs = MinMaxScaler(np.array(meta["x_scaler"]["lo"]), np.array(meta["x_scaler"]["hi"]))
    ys = MinMaxScaler(np.array(meta["y_scaler"]["lo"]), np.array(meta["y_scaler"]["hi"]))
    Xs = np.random.default_rng(2).uniform(-0.5, 0.5, (300, 10))
    Y, rc = _run(exe, xs.inverse_transform(Xs), tmp_path)
    assert (rc == 0).all()
    p1 = type(p)(tuple(w[1] for w in p.weights), tuple(b[1] for b in p.biases))
    m1 = type(m)(tuple(w[1] for w in m.weights), tuple(b[1] for b in m.biases))
    ref = np.asarray(apply(p1, jnp.asarray(Xs, jnp.float32), MLP.activation, m1), np.float64)
    assert np.abs(ys.transform(Y) - ref).max() <= 1e-6
    # NaN input: the index is returned and the outputs are NaN
    Xb = xs.inverse_transform(Xs[:3])
    Xb[1, 6] = np.nan
    Y, rc = _run(exe, Xb, tmp_path)
    assert rc.tolist() == [0, 7, 0] and np.isnan(Y[1]).all() and np.isfinite(Y[[0, 2]]).all()


def _random_compact_net(seed, widths, zero_fraction, scale):
    """A random pruned 10-...-7 network, compacted, its identity scalers, 50 inputs and the exact
    forward pass on them."""
    from moth_ocp.inference import compact_layers, dense_forward

    rng = np.random.default_rng(seed)
    ws, bs = [], []
    for a, b in zip(widths[:-1], widths[1:], strict=True):
        w = rng.normal(size=(a, b)) * scale
        w[rng.random((a, b)) < zero_fraction] = 0.0
        ws.append(w)
        bs.append(rng.normal(size=b) * 0.1)
    cw, cb, _ = compact_layers(ws, bs)
    ident_x, ident_y = np.r_[np.ones(10), np.zeros(10)], np.r_[np.ones(7), np.zeros(7)]
    X = rng.uniform(-0.5, 0.5, (50, 10))
    return cw, cb, ident_x, ident_y, X, dense_forward(cw, cb, X)


@pytest.mark.parametrize("real", ["double", "float"])
def test_long_straight_line_layers_move_their_pointers(real, tmp_path):
    """A straight-line layer longer than the loads' short displacements reach moves its weight and
    index pointers on the way (``w += ``, ``iv += ``) and still gives the exact forward pass."""
    if not _has_avx512f():
        pytest.skip("this CPU has no AVX-512F")
    from moth_ocp.inference import network_c_source

    cw, cb, ident_x, ident_y, X, ref = _random_compact_net(5, (10, 192, 192, 7), 0.5, 0.15)
    src = network_c_source(cw, cb, "tanh", ident_x, ident_y, real=real, header="predict.h",
                           straight_line_max_steps=10**6, order_swaps=0)
    assert "w += " in src and "iv += " in src and "for (b = 0;" not in src
    (tmp_path / "predict.c").write_text(src)
    (tmp_path / "predict.h").write_text("int predict(const double in[10], double out[7]);\n")
    Y, rc = _run(_compile(tmp_path, ["-O2", "-march=native"]), X, tmp_path)
    tol = 1e-12 if real == "double" else 1e-5
    assert (rc == 0).all() and np.abs(Y - ref).max() <= tol, np.abs(Y - ref).max()


@pytest.mark.parametrize("real", ["double", "float"])
def test_windowed_layers_as_loops_and_straight_line_agree(real, tmp_path):
    """The AVX-512 path writes small layers as straight-line code and large ones as loops over
    their (block, window) pairs: both compile and give the exact forward pass."""
    if not _has_avx512f():
        pytest.skip("this CPU has no AVX-512F")
    from moth_ocp.inference import network_c_source

    cw, cb, ident_x, ident_y, X, ref = _random_compact_net(4, (10, 70, 45, 7), 0.8, 0.3)
    tol = 1e-12 if real == "double" else 1e-5
    sources = {n: network_c_source(cw, cb, "tanh", ident_x, ident_y, real=real, header="predict.h",
                                   straight_line_max_steps=n) for n in (0, 10**6)}
    assert "for (b = 0;" in sources[0] and "for (b = 0;" not in sources[10**6]
    for n, src in sources.items():
        out = tmp_path / f"{real}{n}"
        out.mkdir()
        (out / "predict.c").write_text(src)
        (out / "predict.h").write_text("int predict(const double in[10], double out[7]);\n")
        Y, rc = _run(_compile(out, ["-O2", "-march=native"]), X, tmp_path)
        assert (rc == 0).all() and np.abs(Y - ref).max() <= tol, (n, np.abs(Y - ref).max())


@pytest.mark.parametrize("real", ["double", "float"])
def test_avx2_sell_straight_line_and_csr_loops_agree(real, tmp_path):
    """AVX2 builds use straight-line SELL-C code when every layer is short enough, CSR loops
    otherwise: both compile and give the exact forward pass."""
    from moth_ocp.inference import network_c_source

    cw, cb, ident_x, ident_y, X, ref = _random_compact_net(5, (10, 70, 45, 7), 0.8, 0.3)
    tol = 1e-12 if real == "double" else 1e-5
    sources = {n: network_c_source(cw, cb, "tanh", ident_x, ident_y, real=real, header="predict.h",
                                   straight_line_max_steps=n, order_swaps=0) for n in (0, 10**6)}
    assert "MOTH_VB == 32" not in sources[0] and "MOTH_VB == 32" in sources[10**6]
    for n, src in sources.items():
        out = tmp_path / f"{real}{n}"
        out.mkdir()
        (out / "predict.c").write_text(src)
        (out / "predict.h").write_text("int predict(const double in[10], double out[7]);\n")
        Y, rc = _run(_compile(out, ["-O2", "-mavx2", "-mfma"]), X, tmp_path)
        assert (rc == 0).all() and np.abs(Y - ref).max() <= tol, (n, np.abs(Y - ref).max())


def test_export_float_arithmetic(netfile, tmp_path):
    path, p, m = netfile
    out = tmp_path / "f"
    assert cli_main(["export-c", str(path), "--out", str(out), "--arithmetic", "float"]) == 0
    assert "Arithmetic inside the network: float." in (out / "predict.c").read_text()
    exe = _compile(out, ["-O2", "-march=native"])
    d = _meta(MLP)["data"]
    xs = MinMaxScaler(np.array(d["x_scaler"]["lo"]), np.array(d["x_scaler"]["hi"]))
    ys = MinMaxScaler(np.array(d["y_scaler"]["lo"]), np.array(d["y_scaler"]["hi"]))
    Xs = np.random.default_rng(4).uniform(-0.5, 0.5, (200, 10))
    Y, rc = _run(exe, xs.inverse_transform(Xs), tmp_path)
    p0 = type(p)(tuple(w[0] for w in p.weights), tuple(b[0] for b in p.biases))
    m0 = type(m)(tuple(w[0] for w in m.weights), tuple(b[0] for b in m.biases))
    ref = np.asarray(apply(p0, jnp.asarray(Xs, jnp.float32), MLP.activation, m0), np.float64)
    assert (rc == 0).all() and np.abs(ys.transform(Y) - ref).max() <= 1e-5


def test_export_bad_input(tmp_path, netfile, capsys):
    other = MLPConfig(sizes=(10, 16, 5))
    bad = save_networks(tmp_path / "other.h5", _numpy_nets(other, 1, 0.5)[0], None, _meta(other))
    with pytest.raises(ValueError, match="architecture 10-16-5.*7 outputs"):
        export_network_c(bad, tmp_path / "o")
    assert cli_main(["export-c", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "architecture 10-16-5" in capsys.readouterr().err
    noscal = save_networks(
        tmp_path / "noscal.npz", _numpy_nets(MLP, 1, 0.5)[0], None, _meta(MLP, scalers=False)
    )
    with pytest.raises(ValueError, match="no scalers.*--scalers"):
        export_network_c(noscal, tmp_path / "o")
    d = _meta(MLP)["data"]
    sf = tmp_path / "scalers.json"
    save_scalers(
        sf,
        MinMaxScaler(np.array(d["x_scaler"]["lo"]), np.array(d["x_scaler"]["hi"])),
        MinMaxScaler(np.array(d["y_scaler"]["lo"]), np.array(d["y_scaler"]["hi"])),
    )
    r = export_network_c(noscal, tmp_path / "o2", scalers_file=sf)
    assert r["sizes"] == list(MLP.sizes)
    with pytest.raises(ValueError, match="--index 5 is out of range"):
        export_network_c(netfile[0], tmp_path / "o", index=5)
    with pytest.raises(ValueError, match="C identifier"):
        export_network_c(netfile[0], tmp_path / "o", name="1bad")


@pytest.mark.parametrize(
    "flags,real,tol",
    [
        (["-O2", "-march=native"], "double", 1e-15),
        (["-O2", "-mavx2", "-mfma"], "double", 1e-15),
        (["-O2", "-DMOTH_PORTABLE"], "double", 1e-15),
        (["-O2", "-march=native"], "float", 5e-7),
    ],
)
def test_export_tanh_accuracy(tmp_path, flags, real, tol):
    """The exported source's tanh (vectorised or libm) against numpy over [-26, 26]: one input,
    pre-activations x + b_j, an identity output layer (network_c_source for any sizes)."""
    from moth_ocp.inference import network_c_source

    if "-march=native" in flags and real == "double" and not _has_avx512f():
        pytest.skip("the AVX-512 double tanh needs an AVX-512 CPU")
    n = 64
    b1 = np.linspace(-25.0, 25.0, n)
    src = network_c_source([np.ones((1, n)), np.eye(n)], [b1, np.zeros(n)], "tanh",
                           np.array([1.0, 0.0]), np.concatenate([np.ones(n), np.zeros(n)]), real=real)
    (tmp_path / "predict.c").write_text(src)
    main_c = r"""#include <stdio.h>
int predict(const double in[1], double out[N]);
int main(void) {
  double x, out[N];
  int j;
  while (scanf("%lf", &x) == 1) {
    predict(&x, out);
    for (j = 0; j < N; ++j) printf("%.17g\n", out[j]);
  }
  return 0;
}
"""
    (tmp_path / "main.c").write_text(main_c.replace("N", str(n)))
    exe = tmp_path / "run"
    r = subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", *flags, str(tmp_path / "predict.c"),
                        str(tmp_path / "main.c"), "-o", str(exe), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    x = np.linspace(-1.0, 1.0, 401)
    out = subprocess.run([str(exe)], input="\n".join(repr(float(v)) for v in x) + "\n", capture_output=True,
                         text=True, check=True).stdout
    Y = np.array(out.split(), np.float64).reshape(len(x), n)
    assert np.abs(Y - np.tanh(x[:, None] + b1)).max() <= tol
