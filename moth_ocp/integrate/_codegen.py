"""Translate a CasADi SX Function into C that evaluates it for a block of lanes at once.

CasADi's own code generator emits scalar code (one evaluation per call).  For millions of
trajectories we want every operation applied to ``LANES`` independent evaluations side by side,
in structure-of-arrays layout, so that the compiler turns each operation into SIMD instructions.
The translation walks the SX algorithm (``Function.instruction_*``) one instruction at a time;
nothing about the equations is written here.

Layout of the generated ``void NAME(const double *in0, ..., double *out0, ...)``: input ``i``
element ``k`` of lane ``j`` is ``in_i[k*LANES + j]``; outputs likewise (dense, column-major).
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import numpy as np

__all__ = ["sx_to_lane_c", "sx_to_vector_c", "VECTOR_C_PRELUDE", "sx_to_python", "python_function"]


def _binary(sym: str):
    return lambda a, b: f"{a} {sym} {b}"


# op code -> (number of inputs, C expression builder taking the lane expressions)
_OPS: dict[int, tuple[int, Callable[..., str]]] = {
    ca.OP_ASSIGN: (1, lambda a: a),
    ca.OP_ADD: (2, _binary("+")),
    ca.OP_SUB: (2, _binary("-")),
    ca.OP_MUL: (2, _binary("*")),
    ca.OP_DIV: (2, _binary("/")),
    ca.OP_NEG: (1, lambda a: f"-{a}"),
    ca.OP_TWICE: (1, lambda a: f"2.0 * {a}"),
    ca.OP_SQ: (1, lambda a: f"{a} * {a}"),
    ca.OP_INV: (1, lambda a: f"1.0 / {a}"),
    ca.OP_SQRT: (1, lambda a: f"sqrt({a})"),
    ca.OP_SIN: (1, lambda a: f"sin({a})"),
    ca.OP_COS: (1, lambda a: f"cos({a})"),
    ca.OP_TAN: (1, lambda a: f"tan({a})"),
    ca.OP_EXP: (1, lambda a: f"exp({a})"),
    ca.OP_LOG: (1, lambda a: f"log({a})"),
    ca.OP_ATAN: (1, lambda a: f"atan({a})"),
    ca.OP_TANH: (1, lambda a: f"tanh({a})"),
    ca.OP_ATAN2: (2, lambda a, b: f"atan2({a}, {b})"),
    ca.OP_POW: (2, lambda a, b: f"pow({a}, {b})"),
    ca.OP_CONSTPOW: (2, lambda a, b: f"pow({a}, {b})"),
    ca.OP_FABS: (1, lambda a: f"fabs({a})"),
    ca.OP_SIGN: (1, lambda a: f"(({a}) > 0.0 ? 1.0 : (({a}) < 0.0 ? -1.0 : 0.0))"),
    ca.OP_FMIN: (2, lambda a, b: f"fmin({a}, {b})"),
    ca.OP_FMAX: (2, lambda a, b: f"fmax({a}, {b})"),
    ca.OP_LT: (2, lambda a, b: f"(double)({a} < {b})"),
    ca.OP_LE: (2, lambda a, b: f"(double)({a} <= {b})"),
    ca.OP_EQ: (2, lambda a, b: f"(double)({a} == {b})"),
    ca.OP_NE: (2, lambda a, b: f"(double)({a} != {b})"),
    ca.OP_NOT: (1, lambda a: f"(double)(!({a}))"),
    ca.OP_AND: (2, lambda a, b: f"(double)(({a}) && ({b}))"),
    ca.OP_OR: (2, lambda a, b: f"(double)(({a}) || ({b}))"),
    ca.OP_IF_ELSE_ZERO: (2, lambda c, a: f"(({c}) != 0.0 ? {a} : 0.0)"),
}


def sx_to_lane_c(f: ca.Function, name: str, lanes_macro: str = "LANES") -> str:
    """C source of ``static void name(in..., out...)`` evaluating SX Function ``f`` on a lane block.

    Every input and output must be dense; each instruction becomes one loop over the lanes.
    """
    if not f.is_a("SXFunction"):
        raise TypeError(f"sx_to_lane_c: {f.name()} is not an SX function")
    for k in range(f.n_in()):
        if not f.sparsity_in(k).is_dense():
            raise ValueError(f"sx_to_lane_c: input {f.name_in(k)} of {f.name()} is not dense")
    for k in range(f.n_out()):
        if not f.sparsity_out(k).is_dense():
            raise ValueError(f"sx_to_lane_c: output {f.name_out(k)} of {f.name()} is not dense")
    L = lanes_macro
    args = [f"const double *restrict in{i}" for i in range(f.n_in())]
    args += [f"double *restrict out{i}" for i in range(f.n_out())]
    lines = [f"/* {f.name()}: {f.n_instructions()} SX instructions, generated from the CasADi graph */",
             f"static void {name}({', '.join(args)}) {{",
             f"  double w[{f.sz_w()}][{L}];",
             "  int j;"]
    loop = f"  for (j = 0; j < {L}; ++j) "
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        o = f.instruction_output(k)
        i = f.instruction_input(k)
        if op == ca.OP_INPUT:
            lines.append(f"{loop}w[{o[0]}][j] = in{i[0]}[{i[1]}*{L} + j];")
        elif op == ca.OP_OUTPUT:
            lines.append(f"{loop}out{o[0]}[{o[1]}*{L} + j] = w[{i[0]}][j];")
        elif op == ca.OP_CONST:
            lines.append(f"{loop}w[{o[0]}][j] = {float(f.instruction_constant(k))!r};")
        elif op in _OPS:
            nin, build = _OPS[op]
            operands = [f"w[{a}][j]" for a in i[:nin]]
            lines.append(f"{loop}w[{o[0]}][j] = {build(*operands)};")
        else:
            raise ValueError(f"sx_to_lane_c: unsupported CasADi operation code {op} in {f.name()}")
    lines.append("}")
    return "\n".join(lines).replace("= inf;", "= INFINITY;").replace("= nan;", "= NAN;")


# Helpers that ``sx_to_vector_c``'s output calls: ``vd`` is a GCC vector of LANES doubles (the
# Rodas4 kernel: one SIMD register, LANES = 8 on AVX-512 and 4 on AVX2), ``vl`` the matching
# integer mask type.
# Element-wise functions without a vector instruction go through a lane loop of libm calls (which
# the compiler vectorises into libmvec calls for functions a source declares SIMD); sin and cos are
# inline (``v_sincos``), libm only for the rare lanes beyond its range.
VECTOR_C_PRELUDE = r"""
typedef double vd __attribute__((vector_size(LANES * 8)));
typedef long vl __attribute__((vector_size(LANES * 8)));
#define VLANEFN(NAME, EXPR)                                                   \
  static inline vd NAME(vd a) {                                               \
    double x[LANES] __attribute__((aligned(64))), r[LANES] __attribute__((aligned(64))); \
    int j;                                                                    \
    __builtin_memcpy(x, &a, sizeof a);                                        \
    for (j = 0; j < LANES; ++j) r[j] = EXPR;                                  \
    __builtin_memcpy(&a, r, sizeof a);                                        \
    return a;                                                                 \
  }
#define VLANEFN2(NAME, EXPR)                                                  \
  static inline vd NAME(vd a, vd b) {                                         \
    int j;                                                                    \
    vd r;                                                                     \
    for (j = 0; j < LANES; ++j) r[j] = EXPR;                                  \
    return r;                                                                 \
  }
VLANEFN(v_sqrt, sqrt(x[j]))
VLANEFN(v_tan, tan(x[j]))
VLANEFN(v_exp, exp(x[j]))
VLANEFN(v_log, log(x[j]))
VLANEFN(v_atan, atan(x[j]))
VLANEFN(v_tanh, tanh(x[j]))
VLANEFN2(v_atan2, atan2(a[j], b[j]))
VLANEFN2(v_pow, pow(a[j], b[j]))
VLANEFN2(v_fmin, fmin(a[j], b[j]))
VLANEFN2(v_fmax, fmax(a[j], b[j]))
static inline vd vb(double c) { vd r; int j; for (j = 0; j < LANES; ++j) r[j] = c; return r; }
static inline vd v_fabs(vd a) { return (vd)((vl)a & ((vl){} + 0x7fffffffffffffffL)); }
static inline vd v_bool(vl m) { return (vd)(m & (vl)vb(1.0)); } /* mask -> 1.0 / 0.0 */
static inline vd v_sel0(vd c, vd a) { return (vd)((vl)a & (c != 0.0)); } /* c != 0 ? a : 0 */
/* sin and cos of every lane at once, inline (a libmvec call costs as much and spills every vector
   register around it): x = n pi/2 + r, n = round(2x/pi), r by a three-part Cody-Waite constant
   (each product n * part exact for |n| < 2^20); Cephes' minimax polynomials for sin and cos on
   |r| <= pi/4; the quadrant n mod 4 swaps and signs them.  Within 2 units in the last place of
   libm, or 1e-24 absolute next to a multiple of pi/2 (tests/integrate/test_codegen.py).  A vector
   with a lane of |x| > 1e5, or not finite, is done by libm lane by lane.  Compiled with FMA
   contraction (the fast integrator's flags), each polynomial step is one FMA. */
static inline void v_sincos(vd x, vd *so, vd *co) {
  const vd magic = vb(6755399441055744.0); /* 2^52 + 2^51: adding it rounds to an integer */
  vd t = x * 0.63661977236758134308 + magic;
  vl q = (vl)t;                             /* its low bits: n (two's complement) */
  vd n = t - magic;
  vd r = ((x - n * 1.57079632673412561417e+00) - n * 6.07710050630396597660e-11)
         - n * 2.02226624871116645580e-21;
  vd z = r * r;
  vd s = r + r * z * (((((1.58962301576546568060e-10 * z - 2.50507477628578072866e-8) * z
                         + 2.75573136213857245213e-6) * z - 1.98412698295895385996e-4) * z
                       + 8.33333333332211858878e-3) * z - 1.66666666666666307295e-1);
  vd c = (1.0 - 0.5 * z) + z * z * (((((-1.13585365213876817300e-11 * z + 2.08757008419747316778e-9) * z
                                      - 2.75573141792967388112e-7) * z + 2.48015872888517045348e-5) * z
                                    - 1.38888888888730564116e-3) * z + 4.16666666666665929218e-2);
  vl odd = -(q & 1);                 /* all ones where n is odd: sin and cos swap */
  vl sgn_s = (q & 2) << 62;          /* the sign bit where n mod 4 is 2 or 3 */
  vl sgn_c = ((q + 1) & 2) << 62;    /* where n mod 4 is 1 or 2 */
  vd sv = (vd)((((vl)s & ~odd) | ((vl)c & odd)) ^ sgn_s);
  vd cv = (vd)((((vl)c & ~odd) | ((vl)s & odd)) ^ sgn_c);
  vl zero = x == 0.0;                /* sin(-0) = -0 */
  sv = (vd)(((vl)sv & ~zero) | ((vl)x & zero));
  vl far = ~(v_fabs(x) <= 1e5);      /* also NaN */
  long any = 0;
  int j;
  for (j = 0; j < LANES; ++j) any |= far[j];
  if (__builtin_expect(any != 0, 0)) {
    for (j = 0; j < LANES; ++j) {
      sv[j] = sin(x[j]);
      cv[j] = cos(x[j]);
    }
  }
  *so = sv;
  *co = cv;
}
static inline vd v_sin(vd x) { vd s, c; v_sincos(x, &s, &c); return s; }
static inline vd v_cos(vd x) { vd s, c; v_sincos(x, &s, &c); return c; }
"""

_VOPS: dict[int, tuple[int, Callable[..., str]]] = {
    ca.OP_ASSIGN: (1, lambda a: a),
    ca.OP_ADD: (2, _binary("+")),
    ca.OP_SUB: (2, _binary("-")),
    ca.OP_MUL: (2, _binary("*")),
    ca.OP_DIV: (2, _binary("/")),
    ca.OP_NEG: (1, lambda a: f"-{a}"),
    ca.OP_TWICE: (1, lambda a: f"2.0 * {a}"),
    ca.OP_SQ: (1, lambda a: f"{a} * {a}"),
    ca.OP_INV: (1, lambda a: f"1.0 / {a}"),
    ca.OP_SQRT: (1, lambda a: f"v_sqrt({a})"),
    ca.OP_SIN: (1, lambda a: f"v_sin({a})"),
    ca.OP_COS: (1, lambda a: f"v_cos({a})"),
    ca.OP_TAN: (1, lambda a: f"v_tan({a})"),
    ca.OP_EXP: (1, lambda a: f"v_exp({a})"),
    ca.OP_LOG: (1, lambda a: f"v_log({a})"),
    ca.OP_ATAN: (1, lambda a: f"v_atan({a})"),
    ca.OP_TANH: (1, lambda a: f"v_tanh({a})"),
    ca.OP_ATAN2: (2, lambda a, b: f"v_atan2({a}, {b})"),
    ca.OP_POW: (2, lambda a, b: f"v_pow({a}, {b})"),
    ca.OP_CONSTPOW: (2, lambda a, b: f"v_pow({a}, {b})"),
    ca.OP_FABS: (1, lambda a: f"v_fabs({a})"),
    ca.OP_SIGN: (1, lambda a: f"(v_bool({a} > 0.0) - v_bool({a} < 0.0))"),
    ca.OP_FMIN: (2, lambda a, b: f"v_fmin({a}, {b})"),
    ca.OP_FMAX: (2, lambda a, b: f"v_fmax({a}, {b})"),
    ca.OP_LT: (2, lambda a, b: f"v_bool({a} < {b})"),
    ca.OP_LE: (2, lambda a, b: f"v_bool({a} <= {b})"),
    ca.OP_EQ: (2, lambda a, b: f"v_bool({a} == {b})"),
    ca.OP_NE: (2, lambda a, b: f"v_bool({a} != {b})"),
    ca.OP_NOT: (1, lambda a: f"v_bool({a} == 0.0)"),
    ca.OP_AND: (2, lambda a, b: f"v_bool(({a} != 0.0) & ({b} != 0.0))"),
    ca.OP_OR: (2, lambda a, b: f"v_bool(({a} != 0.0) | ({b} != 0.0))"),
    ca.OP_IF_ELSE_ZERO: (2, lambda c, a: f"v_sel0({c}, {a})"),
}


def _sources(f: ca.Function) -> list[tuple[int, ...]]:
    """Per instruction of ``f``, the instructions that defined its operands: values are identified
    by their defining instruction, since CasADi reuses work slots."""
    last: dict[int, int] = {}
    out: list[tuple[int, ...]] = []
    for k in range(f.n_instructions()):
        op, o, i = f.instruction_id(k), f.instruction_output(k), f.instruction_input(k)
        if op == ca.OP_OUTPUT:
            out.append((last[i[0]],))
        elif op in _VOPS:
            out.append(tuple(last[a] for a in i[: _VOPS[op][0]]))
        else:  # an input, a constant (no operands) or an operation the translators reject
            out.append(())
        if op != ca.OP_OUTPUT:
            last[o[0]] = k
    return out


def _divisor_plan(f: ca.Function, src: list[tuple[int, ...]]) -> tuple[dict[int, float], dict[int, int]]:
    """Which divisions of ``f`` (operands ``src``, :func:`_sources`) can become multiplications.

    Returns (const_div, shared): ``const_div[k]`` = 1/c for a division instruction ``k`` by a
    finite non-zero constant c; ``shared[d]`` = reciprocal slot for the instruction ``d`` whose
    value is the divisor of two or more divisions (or an inversion), so that 1/value is computed
    once.
    """
    consts: dict[int, float] = {}
    uses: dict[int, int] = {}
    const_div: dict[int, float] = {}
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        if op == ca.OP_DIV:
            d = src[k][1]
            c = consts.get(d)
            if c is not None and np.isfinite(c) and c != 0.0 and np.isfinite(1.0 / c):
                const_div[k] = 1.0 / c
            else:
                uses[d] = uses.get(d, 0) + 1
        elif op == ca.OP_INV:
            d = src[k][0]
            uses[d] = uses.get(d, 0) + 1
        elif op == ca.OP_CONST:
            consts[k] = float(f.instruction_constant(k))
    shared = {d: m for m, d in enumerate(sorted(d for d, n in uses.items() if n >= 2))}
    return const_div, shared


def _sincos_plan(f: ca.Function, src: list[tuple[int, ...]]) -> dict[int, int]:
    """The values of ``f`` whose sine and cosine are both taken: ``{defining instruction: pair
    slot}``, so that one ``v_sincos`` gives both."""
    kinds: dict[int, set[int]] = {}
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        if op in (ca.OP_SIN, ca.OP_COS):
            kinds.setdefault(src[k][0], set()).add(op)
    return {d: m for m, d in enumerate(sorted(d for d, ops in kinds.items() if len(ops) == 2))}


def _invariant_plan(f: ca.Function, src: list[tuple[int, ...]], invariant: tuple[int, ...],
                    const_div: dict[int, float], shared: dict[int, int]
                    ) -> tuple[set[int], dict[int, int], dict[int, int]]:
    """The instructions of ``f`` whose values depend on the inputs ``invariant`` (and constants)
    alone, and of those the ones the other instructions read: ``(inv, frontier, rfront)`` with
    frontier[k] / rfront[k] = the slot of ``pre`` that carries instruction k's value / reciprocal
    (a shared divisor that divides on the other side)."""
    if not invariant:
        return set(), {}, {}
    inv: set[int] = set()
    consts: set[int] = set()
    frontier: dict[int, int] = {}
    rfront: dict[int, int] = {}
    for k in range(f.n_instructions()):
        op, i, deps = f.instruction_id(k), f.instruction_input(k), src[k]
        if op == ca.OP_INPUT:
            if i[0] in invariant:
                inv.add(k)
        elif op == ca.OP_CONST:
            consts.add(k)
        elif op != ca.OP_OUTPUT and deps and all(d in inv or d in consts for d in deps) \
                and any(d in inv for d in deps):
            inv.add(k)
        else:  # read here: what it reads of the invariant part crosses over
            for n, d in enumerate(deps):
                if d not in inv:
                    continue
                divisor = (op == ca.OP_DIV and n == 1 and k not in const_div) or op == ca.OP_INV
                if divisor and d in shared:
                    rfront.setdefault(d, -1)
                else:
                    frontier.setdefault(d, -1)
    slots = iter(range(len(frontier) + len(rfront)))
    frontier = {d: next(slots) for d in sorted(frontier)}
    rfront = {d: next(slots) for d in sorted(rfront)}
    return inv, frontier, rfront


def sx_to_vector_c(f: ca.Function, name: str, *, reciprocals: bool = True,
                   invariant_inputs: tuple[int, ...] = ()) -> str:
    """C source of ``static inline void name(const vd *in..., vd *out...)`` for SX Function ``f``.

    The same translation as :func:`sx_to_lane_c` (each instruction applied to LANES lanes, no
    arithmetic across lanes), written with GCC vector types: every work value is one ``vd``
    local that the compiler keeps in registers, instead of a loop over a memory array per
    instruction.  Input ``i`` element ``k`` is ``in_i[k]`` (a vector of LANES lanes); outputs
    likewise (dense, column-major).  Needs :data:`VECTOR_C_PRELUDE` and ``LANES`` before it.

    reciprocals: divisions are the slowest vector instruction (a zmm division costs about as
    much as 16 multiplications), so a division by a constant becomes a multiplication by its
    reciprocal, and a value that divides two or more times is inverted once.  Each such division
    then differs from the exact quotient by up to one more unit in the last place.

    The sine and cosine of one value come from one ``v_sincos`` (the prelude's inline sin/cos).

    invariant_inputs: inputs that stay the same over many calls (the controls of a stroke): what
    depends on them alone is computed once by ``name_pre(const vd *in_j..., vd *pre)`` (those
    inputs, in order) into ``NAME_NPRE`` vectors (a ``#define``, upper-case name), and
    ``name(<the other inputs>, const vd *pre, outputs)`` reads it: the same operations, split in
    two (FMA contraction, where the build allows it, may then fuse a different set of pairs).
    """
    if not f.is_a("SXFunction"):
        raise TypeError(f"sx_to_vector_c: {f.name()} is not an SX function")
    for k in range(f.n_in()):
        if not f.sparsity_in(k).is_dense():
            raise ValueError(f"sx_to_vector_c: input {f.name_in(k)} of {f.name()} is not dense")
    for k in range(f.n_out()):
        if not f.sparsity_out(k).is_dense():
            raise ValueError(f"sx_to_vector_c: output {f.name_out(k)} of {f.name()} is not dense")
    invariant = tuple(sorted(set(int(j) for j in invariant_inputs)))
    for j in invariant:
        if not 0 <= j < f.n_in():
            raise ValueError(f"sx_to_vector_c: invariant input {j} of {f.name()} does not exist "
                             f"({f.n_in()} inputs)")
    src = _sources(f)
    const_div, shared = _divisor_plan(f, src) if reciprocals else ({}, {})
    pairs = _sincos_plan(f, src)
    inv, frontier, rfront = _invariant_plan(f, src, invariant, const_div, shared)
    done_pairs: set[int] = set()
    nw = f.sz_w()
    summary = (f"/* {f.name()}: {f.n_instructions()} SX instructions, generated from the CasADi graph"
               + (f"; {len(const_div)} divisions by constants and {len(shared)} shared divisors as "
                  "multiplications by reciprocals" if reciprocals else "")
               + (f"; {len(inv)} depend on inputs {list(invariant)} alone ({name}_pre)" if invariant else "")
               + " */")

    def declarations() -> list[str]:
        out = []
        if nw:
            out.append("  vd " + ", ".join(f"w{k}" for k in range(nw)) + ";")
        if shared:
            out.append("  vd " + ", ".join(f"r{m}" for m in range(len(shared))) + ";")
        if pairs:
            out.append("  vd " + ", ".join(f"s{m}, c{m}" for m in range(len(pairs))) + ";")
        return out

    def emit(k: int) -> list[str]:
        """The statements of instruction k."""
        op = f.instruction_id(k)
        o = f.instruction_output(k)
        i = f.instruction_input(k)
        if op == ca.OP_INPUT:
            out = [f"  w{o[0]} = in{i[0]}[{i[1]}];"]
        elif op == ca.OP_OUTPUT:
            out = [f"  out{o[0]}[{o[1]}] = w{i[0]};"]
        elif op == ca.OP_CONST:
            c = float(f.instruction_constant(k))
            lit = (repr(c) if np.isfinite(c)
                   else "NAN" if np.isnan(c) else "INFINITY" if c > 0 else "-INFINITY")
            out = [f"  w{o[0]} = vb({lit});"]
        elif op == ca.OP_DIV and k in const_div:
            out = [f"  w{o[0]} = w{i[0]} * vb({const_div[k]!r});"]
        elif op == ca.OP_DIV and src[k][1] in shared:
            out = [f"  w{o[0]} = w{i[0]} * r{shared[src[k][1]]};"]
        elif op == ca.OP_INV and src[k][0] in shared:
            out = [f"  w{o[0]} = r{shared[src[k][0]]};"]
        elif op in (ca.OP_SIN, ca.OP_COS) and src[k][0] in pairs:
            m = pairs[src[k][0]]
            out = []
            if m not in done_pairs:
                out.append(f"  v_sincos(w{i[0]}, &s{m}, &c{m});")
                done_pairs.add(m)
            out.append(f"  w{o[0]} = {'s' if op == ca.OP_SIN else 'c'}{m};")
        elif op in _VOPS:
            nin, build = _VOPS[op]
            out = [f"  w{o[0]} = {build(*[f'w{a}' for a in i[:nin]])};"]
        else:
            raise ValueError(f"sx_to_vector_c: unsupported CasADi operation code {op} in {f.name()}")
        if k in shared:
            out.append(f"  r{shared[k]} = 1.0 / w{o[0]};")
        return out

    def body(pre_side: bool | None) -> list[str]:
        """All instructions (None), those on inputs ``invariant`` alone and the constants (True),
        or the rest (False)."""
        out: list[str] = []
        for k in range(f.n_instructions()):
            o = f.instruction_output(k)
            op = f.instruction_id(k)
            if pre_side is None or (k in inv) == pre_side or (pre_side and op == ca.OP_CONST):
                out += emit(k)
                if pre_side and k in frontier:
                    out.append(f"  pre[{frontier[k]}] = w{o[0]};")
                if pre_side and k in rfront:
                    out.append(f"  pre[{rfront[k]}] = r{shared[k]};")
            elif k in inv:  # the rest reads what it needs of the invariant part
                if k in frontier:
                    out.append(f"  w{o[0]} = pre[{frontier[k]}];")
                if k in rfront:
                    out.append(f"  r{shared[k]} = pre[{rfront[k]}];")
        return out

    outs = [f"vd *restrict out{i}" for i in range(f.n_out())]
    if not invariant:
        args = [f"const vd *restrict in{i}" for i in range(f.n_in())] + outs
        return "\n".join([summary, f"static inline void {name}({', '.join(args)}) {{", *declarations(),
                          *body(None), "}"])
    npre = len(frontier) + len(rfront)
    pre_args = [f"const vd *restrict in{i}" for i in invariant] + ["vd *restrict pre"]
    args = ([f"const vd *restrict in{i}" for i in range(f.n_in()) if i not in invariant]
            + ["const vd *restrict pre"] + outs)
    lines = [summary, f"#define {name.upper()}_NPRE {max(npre, 1)}",
             f"static inline void {name}_pre({', '.join(pre_args)}) {{", *declarations(), *body(True)]
    if not npre:
        lines.append("  pre[0] = vb(0.0);")
    lines += ["}", f"static inline void {name}({', '.join(args)}) {{", *declarations(), *body(False), "}"]
    return "\n".join(lines)


_PY_FUNCS = {ca.OP_SQRT: "math.sqrt", ca.OP_SIN: "math.sin", ca.OP_COS: "math.cos",
             ca.OP_TAN: "math.tan", ca.OP_EXP: "math.exp", ca.OP_LOG: "math.log",
             ca.OP_ATAN: "math.atan", ca.OP_TANH: "math.tanh", ca.OP_FABS: "abs"}


def sx_to_python(f: ca.Function, name: str) -> str:
    """Python source of ``def name(in0, ..., out0, ...)``: scalar code for SX Function ``f``.

    Inputs are 1-D sequences, outputs preallocated 1-D arrays (dense, column-major).  Meant for
    ``numba.njit`` (the seed pipeline's compiled right-hand side in the benchmark) and for
    checking the generated C against CasADi.
    """
    if not f.is_a("SXFunction"):
        raise TypeError(f"sx_to_python: {f.name()} is not an SX function")
    args = [f"in{i}" for i in range(f.n_in())] + [f"out{i}" for i in range(f.n_out())]
    lines = [f"def {name}({', '.join(args)}):"]
    bin_ops = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/", ca.OP_LT: "<",
               ca.OP_LE: "<=", ca.OP_EQ: "==", ca.OP_NE: "!="}
    for k in range(f.n_instructions()):
        op, o, i = f.instruction_id(k), f.instruction_output(k), f.instruction_input(k)
        w = [f"w{a}" for a in i]
        if op == ca.OP_INPUT:
            rhs = f"in{i[0]}[{i[1]}]"
        elif op == ca.OP_OUTPUT:
            lines.append(f"    out{o[0]}[{o[1]}] = w{i[0]}")
            continue
        elif op == ca.OP_CONST:
            c = float(f.instruction_constant(k))
            rhs = repr(c) if np.isfinite(c) else f"float('{c}')"
        elif op in bin_ops:
            rhs = f"(1.0 if {w[0]} {bin_ops[op]} {w[1]} else 0.0)" \
                if op in (ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE) else f"{w[0]} {bin_ops[op]} {w[1]}"
        elif op in _PY_FUNCS:
            rhs = f"{_PY_FUNCS[op]}({w[0]})"
        elif op == ca.OP_ASSIGN:
            rhs = w[0]
        elif op == ca.OP_NEG:
            rhs = f"-{w[0]}"
        elif op == ca.OP_TWICE:
            rhs = f"2.0 * {w[0]}"
        elif op == ca.OP_SQ:
            rhs = f"{w[0]} * {w[0]}"
        elif op == ca.OP_INV:
            rhs = f"1.0 / {w[0]}"
        elif op in (ca.OP_POW, ca.OP_CONSTPOW):
            rhs = f"{w[0]} ** {w[1]}"
        elif op == ca.OP_ATAN2:
            rhs = f"math.atan2({w[0]}, {w[1]})"
        elif op == ca.OP_FMIN:
            rhs = f"min({w[0]}, {w[1]})"
        elif op == ca.OP_FMAX:
            rhs = f"max({w[0]}, {w[1]})"
        elif op == ca.OP_SIGN:
            rhs = f"(1.0 if {w[0]} > 0 else (-1.0 if {w[0]} < 0 else 0.0))"
        elif op == ca.OP_NOT:
            rhs = f"(1.0 if {w[0]} == 0.0 else 0.0)"
        elif op == ca.OP_AND:
            rhs = f"(1.0 if ({w[0]} != 0.0 and {w[1]} != 0.0) else 0.0)"
        elif op == ca.OP_OR:
            rhs = f"(1.0 if ({w[0]} != 0.0 or {w[1]} != 0.0) else 0.0)"
        elif op == ca.OP_IF_ELSE_ZERO:
            rhs = f"({w[1]} if {w[0]} != 0.0 else 0.0)"
        else:
            raise ValueError(f"sx_to_python: unsupported CasADi operation code {op} in {f.name()}")
        lines.append(f"    w{o[0]} = {rhs}")
    lines.append("    return None")
    return "\n".join(lines)


def python_function(f: ca.Function, name: str) -> Callable[..., tuple]:
    """Compile :func:`sx_to_python`'s source with ``exec`` into a plain Python function."""
    import math

    namespace: dict = {"math": math}
    exec(compile(sx_to_python(f, name), f"<sx_to_python {f.name()}>", "exec"), namespace)
    return namespace[name]
