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
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    (tmp_path / "allops.c").write_text(src)
    so = tmp_path / "allops.so"
    r = subprocess.run([cc, "-O2", "-ffp-contract=off", "-fPIC", "-shared", str(tmp_path / "allops.c"),
                        "-o", str(so), "-lm"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lib = ctypes.CDLL(str(so))
    dp = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
    lib.run.argtypes = [ctypes.c_long, dp, dp]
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


def test_unsupported_operation_is_named():
    x = ca.SX.sym("x")
    f = ca.Function("f", [x], [ca.erf(x)])
    with pytest.raises(ValueError, match="unsupported CasADi operation code .* in f"):
        sx_to_vector_c(f, "f")
