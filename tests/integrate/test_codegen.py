"""The vector C translation of CasADi graphs (``sx_to_vector_c``) against CasADi itself, for
every operation it translates, including the reciprocal rewriting of divisions."""

import ctypes
import shutil
import subprocess

import casadi as ca
import numpy as np
import pytest

from moth_ocp.integrate import VECTOR_C_PRELUDE, sx_to_vector_c

LANES = 8


def _function() -> ca.Function:
    x = ca.SX.sym("x", 4)
    a, b, c, d = x[0], x[1], x[2], x[3]
    den = 1.5 + a * a
    outs = [a + b, a - b, a * b, a / 3.0, b / den, c / den, 1.0 / den, -a, 2 * a, a**2, ca.sqrt(den),
            ca.sin(a), ca.cos(b), ca.tan(0.3 * c), ca.exp(0.1 * d), ca.log(den), ca.atan(a),
            ca.tanh(b), ca.atan2(a, b), ca.power(den, 0.7), ca.fabs(b), ca.sign(a), ca.fmin(a, b),
            ca.fmax(a, b), a < b, a <= b, a == b, a != b, ca.logic_not(a < 0), ca.logic_and(a < b, c > 0),
            ca.logic_or(a < b, c > 0), ca.if_else(a < b, c / den, 0.0), -0.0 * a + ca.SX(-0.0)]
    return ca.Function("allops", [x], [ca.vertcat(*outs)])


def _compile(f: ca.Function, reciprocals: bool, tmp_path):
    src = "\n".join(["#include <math.h>", f"#define LANES {LANES}", VECTOR_C_PRELUDE,
                     sx_to_vector_c(f, "allops", reciprocals=reciprocals),
                     "void run(long n, const double *in, double *out) {",
                     f"  vd vin[{f.size1_in(0)}], vout[{f.size1_out(0)}];",
                     "  for (long b = 0; b < n; b += LANES) {",
                     f"    for (int k = 0; k < {f.size1_in(0)}; ++k)",
                     "      for (int j = 0; j < LANES; ++j) vin[k][j] = in[(b + j) * "
                     f"{f.size1_in(0)} + k];",
                     "    allops(vin, vout);",
                     f"    for (int k = 0; k < {f.size1_out(0)}; ++k)",
                     "      for (int j = 0; j < LANES; ++j) out[(b + j) * "
                     f"{f.size1_out(0)} + k] = vout[k][j];",
                     "  }", "}"])
    return _build(src, "allops", 2, tmp_path)


def _build(src: str, name: str, arrays: int, tmp_path, flags=("-O2", "-ffp-contract=off")):
    """Compile ``src`` (with ``void run(long n, double *...)`` of ``arrays`` arrays) and load it."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    (tmp_path / f"{name}.c").write_text(src)
    so = tmp_path / f"{name}.so"
    r = subprocess.run([cc, *flags, "-Wno-psabi", "-fno-math-errno", "-fPIC", "-shared",
                        str(tmp_path / f"{name}.c"), "-o", str(so), "-lm"], capture_output=True, text=True)
    if r.returncode != 0 and "-march=native" in flags:
        pytest.skip(f"{cc} cannot build for this CPU: {r.stderr[-200:]}")
    assert r.returncode == 0, r.stderr
    lib = ctypes.CDLL(str(so))
    dp = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    lib.run.argtypes = [ctypes.c_long] + [dp] * arrays
    lib.run.restype = None
    return lib


@pytest.mark.parametrize("reciprocals", [False, True])
def test_vector_code_matches_casadi(reciprocals, tmp_path):
    f = _function()
    rng = np.random.default_rng(3)
    x = rng.uniform(-2, 2, (64, 4))
    x[:8, 1] = x[:8, 0]  # ties for the comparisons, fmin/fmax and sign
    x[8:16, 0] = 0.0
    lib = _compile(f, reciprocals, tmp_path)
    out = np.empty((64, f.size1_out(0)))
    lib.run(64, np.ascontiguousarray(x), out)
    ref = np.array(f(x.T)).T
    # reciprocals: one extra rounding per rewritten division; else the same IEEE operations
    # (sin/cos/tan... from libm in both, up to its last-bit differences)
    assert np.allclose(out, ref, rtol=4e-16 if not reciprocals else 1e-15, atol=1e-300)
    assert np.array_equal(np.signbit(out[:, -1]), np.signbit(ref[:, -1]))  # -0.0 kept


def test_invariant_inputs_split_gives_the_same_values(tmp_path):
    """invariant_inputs: what depends on u alone (a sine/cosine pair, a divisor shared by both
    sides, an output of u alone, a constant used on both sides) runs in name_pre; the two halves
    together give CasADi's values."""
    x, u = ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    su, cu = ca.sin(u[0]), ca.cos(u[0])
    den = 2.0 + u[1] * u[1]
    outs = [x[0] * su + x[1] * cu, x[2] / den, (x[0] + su) / den, 3.0 * u[1] / den, ca.sin(x[1]) * cu,
            1.0 / den + x[2], 0.5 * u[0] + 0.5 * x[0]]
    f = ca.Function("split", [x, u], [ca.vertcat(*outs)])
    src = "\n".join(["#include <math.h>", f"#define LANES {LANES}", VECTOR_C_PRELUDE,
                     sx_to_vector_c(f, "split", invariant_inputs=(1,)),
                     "void run(long n, const double *xin, const double *uin, double *out) {",
                     "  vd vx[3], vu[2], pre[SPLIT_NPRE], vo[7];",
                     "  for (long b = 0; b < n; b += LANES) {",
                     "    for (int j = 0; j < LANES; ++j) {",
                     "      for (int k = 0; k < 3; ++k) vx[k][j] = xin[(b + j) * 3 + k];",
                     "      for (int k = 0; k < 2; ++k) vu[k][j] = uin[(b + j) * 2 + k];",
                     "    }",
                     "    split_pre(vu, pre);",
                     "    split(vx, pre, vo);",
                     "    for (int k = 0; k < 7; ++k)",
                     "      for (int j = 0; j < LANES; ++j) out[(b + j) * 7 + k] = vo[k][j];",
                     "  }", "}"])
    assert "split_pre" in src and "v_sincos" in src
    lib = _build(src, "split", 3, tmp_path)
    rng = np.random.default_rng(4)
    X, U = rng.uniform(-2, 2, (64, 3)), rng.uniform(-2, 2, (64, 2))
    out = np.empty((64, 7))
    lib.run(64, np.ascontiguousarray(X), np.ascontiguousarray(U), out)
    ref = np.array(f(X.T, U.T)).T
    # the inline sine and cosine and the shared reciprocal: within a few units in the last place
    assert np.allclose(out, ref, rtol=1e-15, atol=1e-15)
    with pytest.raises(ValueError, match="invariant input 2 of split does not exist"):
        sx_to_vector_c(f, "split", invariant_inputs=(2,))


def test_unsupported_operation_is_named():
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [ca.erf(x)])
    with pytest.raises(ValueError, match="unsupported CasADi operation code .* in f"):
        sx_to_vector_c(f, "f")


@pytest.mark.parametrize("flags", [("-O2", "-ffp-contract=off"),
                                   ("-O3", "-march=native", "-ffp-contract=fast")])
def test_inline_sincos_against_libm(flags, tmp_path):
    """The prelude's inline v_sincos: within 2 units in the last place of libm where the value is
    not tiny, 1e-24 absolute next to multiples of pi/2, libm's own answer beyond 1e5 rad and for
    infinities and NaN, sin(-0) = -0; with and without FMA contraction."""
    src = "\n".join(["#include <math.h>", "#define LANES 4", VECTOR_C_PRELUDE,
                     "void run(long n, const double *x, double *s, double *c) {",
                     "  for (long b = 0; b < n; b += LANES) {",
                     "    vd v, sv, cv;",
                     "    for (int j = 0; j < LANES; ++j) v[j] = x[b + j];",
                     "    v_sincos(v, &sv, &cv);",
                     "    for (int j = 0; j < LANES; ++j) { s[b + j] = sv[j]; c[b + j] = cv[j]; }",
                     "  }", "}"])
    lib = _build(src, "sc", 3, tmp_path, flags)
    rng = np.random.default_rng(11)
    k = rng.integers(-60_000, 60_000, 4000)
    x = np.concatenate([rng.uniform(-4, 4, 20_000), rng.uniform(-1e5, 1e5, 20_000), k * (np.pi / 2),
                        k * (np.pi / 2) + rng.normal(0, 1e-9, k.size),
                        [0.0, -0.0, 1e-300, -5e-324, 1e5, -1e5, 1e5 + 1, -3e7, 1e300,
                         np.inf, -np.inf, np.nan]])
    x = np.resize(x, -(-x.size // 4) * 4)
    s, c = np.empty_like(x), np.empty_like(x)
    lib.run(x.size, x, s, c)
    with np.errstate(invalid="ignore"):
        rs, rc = np.sin(x), np.cos(x)
    for got, ref in ((s, rs), (c, rc)):
        finite = np.isfinite(ref)
        err = np.abs(got - ref)[finite]
        assert np.all(err <= np.maximum(2 * np.spacing(np.abs(ref[finite])), 1e-24))
        assert np.array_equal(np.isnan(got), np.isnan(ref))
    far = ~(np.abs(x) <= 1e5)
    assert np.array_equal(s[far & np.isfinite(x)], rs[far & np.isfinite(x)])
    assert np.array_equal(np.signbit(s[x == 0]), np.signbit(x[x == 0]))
