"""C source generated from a jaxpr: the FMU's step as a plain C function (`jaxacc export-fmu
--native`, docs/system.md "4. The native FMU").

`c_function(name, fn, *args)` traces `fn` at the arguments' shapes (float64 arrays) and writes a
C function `int name(const double *in, double *out)` that computes the same values: the
arguments flattened one after the other into `in` (row-major), the results likewise into
`out`. Every array of the program is a C array of fixed size (the shapes are static), each
equation a few lines of C:

- elementwise operations are written element by element up to `UNROLL` elements (so that the
  C compiler keeps small arrays in registers), as loops beyond; size-1 axes broadcast;
- structural operations (broadcast, slice, reshape, concatenate, ...) become copies whose
  indices are worked out here, at generation time, by applying the same JAX primitive to an
  array of indices (a loop over a run, or a static table, for long ones);
- reductions, argmax/argmin and dot_general are sums and comparisons over index groups worked
  out the same way; gathers, scatters and dynamic slices clamp, fill or drop as XLA does;
- `while`, `scan` and `cond` become C loops and switches; a call of a jaxpr of `FUNCTION_MIN`
  equations or more (`jit`, custom derivatives) is a static C function, written once per jaxpr
  and called wherever the program calls it, smaller ones are inlined;
- `lu` and `triangular_solve` call small C routines of `PREAMBLE` (partial pivoting as LAPACK's
  `getrf`);
- primitives that are not JAX's own (equinox's, lineax's linear solve) are traced through their
  implementation and translated.

Anything else (a primitive, float32, an array too large for the stack) raises `CodegenError`
naming it, so an unsupported program fails at generation, never at run time. The same values as
XLA's to round-off, not bit for bit: the C compiler may contract `a * b + c` into one rounding
(fused multiply-add) and sums are taken in the order written (tests/test_codegen.py).
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jcore

from ..errors import JaxaccError

UNROLL = 32  # elementwise loops up to this length are written out element by element
LARGE = 4096  # arrays of more elements than this are static, not on the stack
FUNCTION_MIN = 60  # a call of a jaxpr of this many equations or more is a C function


class CodegenError(JaxaccError):
    """The program uses an operation that the C generator does not translate."""


PREAMBLE = r"""
#include <math.h>
#include <stdint.h>
#include <string.h>

/* max and min as XLA's: NaN when either is NaN, max(0, -0) = 0 and min(0, -0) = -0 */
static inline double jx_max(double a, double b) {
    if (a != a || b != b) return NAN;
    return a > b ? a : (b > a ? b : (signbit(a) ? b : a));
}
static inline double jx_min(double a, double b) {
    if (a != a || b != b) return NAN;
    return a < b ? a : (b < a ? b : (signbit(a) ? a : b));
}
static inline int64_t jx_imax(int64_t a, int64_t b) { return a > b ? a : b; }
static inline int64_t jx_imin(int64_t a, int64_t b) { return a < b ? a : b; }
static inline double jx_sign(double a) { return (a != a || a == 0.0) ? a : (a > 0 ? 1.0 : -1.0); }
static inline double jx_ipow(double x, int n) {
    double r = 1.0, b = n < 0 ? 1.0 / x : x;
    unsigned m = n < 0 ? -n : n;
    while (m) { if (m & 1u) r *= b; b *= b; m >>= 1; }
    return r;
}

/* LU with partial pivoting of the n x n row-major `a` in place (LAPACK getrf's choice of pivot:
   the first entry of largest magnitude); `piv` the row swapped with each row, `perm` the
   permutation of the rows, as jax.lax.linalg.lu returns them. */
static void jx_lu(double *a, int n, int32_t *piv, int32_t *perm) {
    for (int i = 0; i < n; i++) perm[i] = i;
    for (int k = 0; k < n; k++) {
        int p = k;
        double big = fabs(a[k * n + k]);
        for (int i = k + 1; i < n; i++)
            if (fabs(a[i * n + k]) > big) { big = fabs(a[i * n + k]); p = i; }
        piv[k] = p;
        if (p != k) {
            for (int j = 0; j < n; j++) {
                double t = a[k * n + j];
                a[k * n + j] = a[p * n + j], a[p * n + j] = t;
            }
            int32_t t = perm[k]; perm[k] = perm[p]; perm[p] = t;
        }
        double d = a[k * n + k];
        if (d != 0.0)
            for (int i = k + 1; i < n; i++) a[i * n + k] /= d;
        for (int i = k + 1; i < n; i++)
            for (int j = k + 1; j < n; j++) a[i * n + j] -= a[i * n + k] * a[k * n + j];
    }
}

/* op(A) X = B (left) or X op(A) = B (right) for the m x m triangular A; B is m x r (left) or
   r x m (right), row-major, overwritten by X. As jax.lax.linalg.triangular_solve. The right
   solve is the left solve op(A)^T X^T = B^T: M below is the matrix of the left solve, B(i, c)
   element (i, c) of its right-hand side. */
static void jx_trsolve(const double *a, double *b, int m, int r,
                       int left, int lower, int trans, int unit) {
#define OPA(i, j) (trans ? a[(j) * m + (i)] : a[(i) * m + (j)])
#define M(i, k) (left ? OPA(i, k) : OPA(k, i))
#define B(i, c) b[left ? (i) * r + (c) : (c) * m + (i)]
    int low = (trans ? !lower : lower) == (left != 0); /* M is lower triangular */
    for (int c = 0; c < r; c++)
        for (int n = 0; n < m; n++) {
            int i = low ? n : m - 1 - n;
            double s = B(i, c);
            for (int q = 0; q < n; q++) {
                int k = low ? q : m - 1 - q;
                s -= M(i, k) * B(k, c);
            }
            B(i, c) = unit ? s : s / M(i, i);
        }
#undef B
#undef M
#undef OPA
}
"""

_CTYPES = {
    np.dtype("float64"): "double",
    np.dtype("int32"): "int32_t",
    np.dtype("int64"): "int64_t",
    np.dtype("uint32"): "uint32_t",
    np.dtype("uint8"): "uint8_t",
    np.dtype("bool"): "uint8_t",
}

# the C limits of the integer types, for saturating conversions
_LIMITS = {
    "int32_t": ("INT32_MIN", "INT32_MAX"),
    "int64_t": ("INT64_MIN", "INT64_MAX"),
    "uint32_t": ("0", "UINT32_MAX"),
    "uint8_t": ("0", "UINT8_MAX"),
}
_UNARY = {
    "neg": "-({})",
    "abs": "fabs({})",
    "exp": "exp({})",
    "exp2": "exp2({})",
    "log": "log({})",
    "log1p": "log1p({})",
    "expm1": "expm1({})",
    "sqrt": "sqrt({})",
    "rsqrt": "1.0 / sqrt({})",
    "cbrt": "cbrt({})",
    "sin": "sin({})",
    "cos": "cos({})",
    "tan": "tan({})",
    "asin": "asin({})",
    "acos": "acos({})",
    "atan": "atan({})",
    "sinh": "sinh({})",
    "cosh": "cosh({})",
    "tanh": "tanh({})",
    "asinh": "asinh({})",
    "acosh": "acosh({})",
    "atanh": "atanh({})",
    "logistic": "1.0 / (1.0 + exp(-({})))",
    "floor": "floor({})",
    "ceil": "ceil({})",
    "sign": "jx_sign({})",
    "is_finite": "isfinite({})",
    "square": "(({0}) * ({0}))",
    "erf": "erf({})",
    "erfc": "erfc({})",
}
_BINARY = {
    "add": "({}) + ({})",
    "add_any": "({}) + ({})",
    "sub": "({}) - ({})",
    "mul": "({}) * ({})",
    "div": "({}) / ({})",
    "pow": "pow({}, {})",
    "atan2": "atan2({}, {})",
    "nextafter": "nextafter({}, {})",
    "eq": "({}) == ({})",
    "ne": "({}) != ({})",
    "lt": "({}) < ({})",
    "le": "({}) <= ({})",
    "gt": "({}) > ({})",
    "ge": "({}) >= ({})",
}
_LOGIC = {"and": ("&&", "&"), "or": ("||", "|"), "xor": ("!=", "^")}
# identity in value: gradients, barriers, equinox's markers
_IDENTITY = {"copy", "copy_p", "stop_gradient", "optimization_barrier"}
# calls of a jaxpr (inlined, or a C function: `_Translator.call`), custom derivatives included
_CALLS = {"jit", "pjit", "closed_call", "remat2", "custom_jvp_call", "custom_vjp_call"}
# rearrangements of elements, translated by applying them to arrays of indices
_STRUCTURAL = {
    "broadcast_in_dim",
    "reshape",
    "squeeze",
    "slice",
    "transpose",
    "rev",
    "concatenate",
    "pad",
    "stack",
    "tile",
    "split",
}
_REDUCE = {
    "reduce_sum": ("{} + {}", "0.0"),
    "reduce_prod": ("{} * {}", "1.0"),
    "reduce_max": ("jx_max({}, {})", "-INFINITY"),
    "reduce_min": ("jx_min({}, {})", "INFINITY"),
    "reduce_and": ("{} && {}", "1"),
    "reduce_or": ("{} || {}", "0"),
}


def _size(aval):
    return math.prod(aval.shape)


def _float_literal(x):
    x = float(x)
    if math.isnan(x):
        return "NAN"
    if math.isinf(x):
        return "INFINITY" if x > 0 else "(-INFINITY)"
    return repr(x)


def _literal(x, dtype):
    dtype = np.dtype(dtype)
    if dtype.kind == "f":
        return _float_literal(x)
    if dtype.kind == "b":
        return "1" if bool(x) else "0"
    return str(int(x))


class _Writer:
    """The C body under construction: lines, fresh names, the constants' static arrays."""

    def __init__(self, prefix, statics=None, large_static=False):
        self.prefix = prefix
        self.lines = []
        self.statics = [] if statics is None else statics  # shared by a program's functions
        self.large_static = large_static
        self.count = 0
        self.depth = 1

    def name(self):
        self.count += 1
        return f"v{self.count}"

    def emit(self, line):
        self.lines.append("    " * self.depth + line)

    def array(self, aval, init=None):
        """Declare a fresh local array for `aval` (optionally initialised), return its name."""
        name = self.name()
        ctype = _CTYPES.get(np.dtype(aval.dtype))
        if ctype is None:
            raise CodegenError(f"the C generator does not translate arrays of {aval.dtype}")
        size = max(1, _size(aval))
        # large arrays in static storage, not on the stack, where asked for (the program is then
        # not reentrant: one call at a time per process)
        if size > LARGE and not self.large_static:
            raise CodegenError(
                f"an array of {size} elements (over {LARGE}) would not fit the C stack: "
                "c_function(..., large_static=True) puts such arrays in static storage"
            )
        storage = "static " if size > LARGE else ""
        self.emit(f"{storage}{ctype} {name}[{size}]{'' if init is None else ' = {' + init + '}'};")
        return name

    def static(self, value):
        """A constant array as a static C array; returns its name."""
        value = np.asarray(value)
        ctype = _CTYPES.get(value.dtype)
        if ctype is None:
            raise CodegenError(f"the C generator does not translate constants of {value.dtype}")
        name = f"{self.prefix}_c{len(self.statics)}"
        flat = value.reshape(-1) if value.size else np.zeros(1, value.dtype)
        body = ", ".join(_literal(x, value.dtype) for x in flat)
        self.statics.append(f"static const {ctype} {name}[{flat.size}] = {{{body}}};")
        return name


class _Array:
    """A value of the program: the C name that holds it and its abstract value."""

    __slots__ = ("name", "aval")

    def __init__(self, name, aval):
        self.name, self.aval = name, aval


def _index_maps(prim, params, avals):
    """For a structural primitive: each output's list of each element's (input number, flat
    index)."""
    offsets = np.cumsum([0] + [_size(a) for a in avals])
    with jax.ensure_compile_time_eval():
        idx = [
            jnp.arange(offsets[k], offsets[k + 1], dtype=jnp.int32).reshape(a.shape)
            for k, a in enumerate(avals)
        ]
        outs = prim.bind(*idx, **params)
    maps = []
    for out in outs if prim.multiple_results else [outs]:
        out = np.asarray(out).reshape(-1)
        which = np.searchsorted(offsets, out, side="right") - 1
        maps.append([(int(w), int(o - offsets[w])) for w, o in zip(which, out, strict=True)])
    return maps


def _count(jaxpr):
    """Equations of a jaxpr, those of the jaxprs inside it included."""
    return len(jaxpr.eqns) + sum(_count(sub) for sub in jcore.subjaxprs(jaxpr))


class _Translator:
    def __init__(self, writer):
        self.w = writer
        self.functions = {}  # (jaxpr, input types) -> (C name, the jaxpr kept alive)
        self.function_sources = []  # their C definitions, each after those it calls
        self.n_functions = 0

    # -- values ---------------------------------------------------------------------------
    def read(self, env, atom):
        if isinstance(atom, jcore.Literal):
            aval = atom.aval
            value = np.asarray(atom.val, dtype=aval.dtype)
            if value.size <= 1:
                init = _literal(value.reshape(-1)[0] if value.size else 0, aval.dtype)
                return _Array(self.w.array(aval, init), aval)
            return _Array(self.w.static(value), aval)
        return env[atom]

    def const(self, value):
        value = np.asarray(value)
        return _Array(self.w.static(value), jax.core.ShapedArray(value.shape, value.dtype))

    def jaxpr(self, jaxpr, consts, args):
        """Translate `jaxpr` (open) with `consts` and `args` (lists of _Array); returns the
        outputs as _Arrays."""
        env = {}
        for v, a in zip(jaxpr.constvars, consts, strict=True):
            env[v] = a
        for v, a in zip(jaxpr.invars, args, strict=True):
            env[v] = a
        for eqn in jaxpr.eqns:
            ins = [self.read(env, x) for x in eqn.invars]
            outs = self.equation(eqn, ins)
            for v, a in zip(eqn.outvars, outs, strict=True):
                env[v] = a
        return [self.read(env, x) for x in jaxpr.outvars]

    def closed(self, closed, args):
        consts = [self.const(c) for c in closed.consts]
        return self.jaxpr(closed.jaxpr, consts, args)

    def called(self, inner, args):
        """The equations of a called jaxpr, closed (with its consts) or open, on `args`."""
        return self.closed(inner, args) if hasattr(inner, "consts") else self.jaxpr(inner, [], args)

    def copy_into(self, dst, src):
        """Copy the _Array `src` into the existing C array named `dst`."""
        n = _size(src.aval)
        if n:
            self.loop(n, f"{dst}[@] = {src.name}[@];")

    def loop(self, n, line):
        """`line` for each flat index (written `@` in it) below `n`: unrolled when short, so
        that every index is a constant and the C compiler keeps the small arrays in
        registers; a C loop otherwise."""
        if n <= UNROLL:
            for k in range(n):
                self.w.emit(line.replace("@", str(k)))
        elif n:
            self.w.emit(f"for (int i = 0; i < {n}; i++) " + line.replace("@", "i"))

    def _indexer(self, index):
        """C expression of `index[@]` for an array of indices: `@` times a stride plus an
        offset where they step evenly (a constant where the stride is 0), else a static
        table."""
        first = int(index[0])
        stride = int(index[1] - index[0]) if len(index) > 1 else 1
        if np.all(index == first + stride * np.arange(len(index))):  # an arithmetic run
            term = "@" if stride == 1 else f"@ * {stride}"
            return f"({term} + {first})" if first else term
        return f"{self.w.static(index.astype(np.int32))}[@]"

    def _update_carry(self, carry, new):
        """Copy a loop body's results `new` into the loop's `carry` arrays; through
        temporaries when a result is one of the carries (a carry passed on as another)."""
        if {x.name for x in new} & {c.name for c in carry}:
            new = [self._copied(x) for x in new]
        for c, x in zip(carry, new, strict=True):
            if c.name != x.name:
                self.copy_into(c.name, x)

    def _copied(self, x):
        out = self.fresh(x.aval)
        self.copy_into(out.name, x)
        return out

    def fresh(self, aval):
        return _Array(self.w.array(aval), aval)

    # -- equations ------------------------------------------------------------------------
    def equation(self, eqn, ins):
        name = eqn.primitive.name
        params = eqn.params
        out_avals = [v.aval for v in eqn.outvars]
        method = getattr(self, f"p_{name.replace('-', '_')}", None)
        if method is not None:
            return method(ins, out_avals, **params)
        if name in _UNARY or name in _BINARY or name in _LOGIC or name == "not":
            return [self.elementwise(name, ins, out_avals[0])]
        if name in _IDENTITY:
            return ins[: len(out_avals)]
        if name in _CALLS:
            key = next(k for k in ("jaxpr", "call_jaxpr", "fun_jaxpr") if k in params)
            return self.call(params[key], ins)
        if name in _STRUCTURAL:
            return self.structural(eqn.primitive, params, ins, out_avals)
        if name in _REDUCE:
            return [self.reduce(name, ins[0], out_avals[0], params["axes"])]
        impl = getattr(eqn.primitive, "impl", None)
        module = getattr(getattr(impl, "func", impl), "__module__", None) or "jax"
        if module == "jax" or module.startswith("jax."):  # JAX's own: no jaxpr inside
            raise CodegenError(f"the C generator does not translate the primitive '{name}'")
        return self.through_impl(eqn.primitive, params, ins)

    def call(self, inner, ins):
        """A call of a jaxpr: inlined when small, else a C function of its own, written once
        for each jaxpr and input types and called wherever the program calls it (diffrax's
        stages call the same traced vector field)."""
        jaxpr = getattr(inner, "jaxpr", inner)
        if _count(jaxpr) < FUNCTION_MIN:
            return self.called(inner, ins)
        key = (id(inner), tuple((a.aval.shape, np.dtype(a.aval.dtype)) for a in ins))
        if key not in self.functions:
            self.functions[key] = (self.function(inner, ins), inner)
        name = self.functions[key][0]
        outs = [self.fresh(v.aval) for v in jaxpr.outvars]
        self.w.emit(f"{name}({', '.join(a.name for a in ins + outs)});")
        return outs

    def function(self, inner, ins):
        """Write the C function of the call of `inner` on arrays like `ins`; its name."""
        outer = self.w
        self.n_functions += 1  # counted when begun: a function's callees are begun after it
        name = f"{outer.prefix}_f{self.n_functions}"
        self.w = body = _Writer(outer.prefix, outer.statics, outer.large_static)
        try:
            params = []
            args = []
            for k, a in enumerate(ins):
                params.append(f"const {_CTYPES[np.dtype(a.aval.dtype)]} *a{k}")
                args.append(_Array(f"a{k}", a.aval))
            results = self.called(inner, args)
            for k, r in enumerate(results):
                params.append(f"{_CTYPES[np.dtype(r.aval.dtype)]} *r{k}")
                self.copy_into(f"r{k}", r)
        finally:
            self.w = outer
        lines = "\n".join(body.lines)
        self.function_sources.append(f"static void {name}({', '.join(params)}) {{\n{lines}\n}}\n")
        return name

    def through_impl(self, prim, params, ins):
        """A primitive that is not JAX's own (equinox's, lineax's): trace its implementation
        at the inputs' shapes and translate that."""
        specs = [jax.ShapeDtypeStruct(a.aval.shape, a.aval.dtype) for a in ins]
        impl = functools.partial(prim.impl, **params)
        closed = jax.make_jaxpr(lambda *a: impl(*a))(*specs)
        if any(e.primitive is prim for e in closed.jaxpr.eqns):
            raise CodegenError(f"the C generator does not translate the primitive '{prim.name}'")
        return self.closed(closed, ins)

    def at(self, x, aval):
        """C expression of the element of `x` at the flat position `i` of the elementwise
        result `aval` (`x` of the same shape, a scalar, or broadcast along its size-1 axes)."""
        if x.aval.shape == aval.shape:
            return f"{x.name}[@]"
        if _size(x.aval) == 1:
            return f"{x.name}[0]"
        shape = (1,) * (len(aval.shape) - len(x.aval.shape)) + tuple(x.aval.shape)
        out_strides, in_strides = self._strides(aval.shape), self._strides(shape)
        terms = [  # the position along each axis that x does not broadcast, times its stride
            f"((@) / {o} % {n}) * {i}"
            for n, m, o, i in zip(aval.shape, shape, out_strides, in_strides, strict=True)
            if n > 1 and m == n
        ]
        return f"{x.name}[{' + '.join(terms) or '0'}]"

    def elementwise(self, name, ins, aval):
        out = self.fresh(aval)
        n = _size(aval)
        if not n:
            return out
        args = [self.at(a, aval) for a in ins]
        if name in _UNARY:
            expr = _UNARY[name].format(*args)
        elif name in _BINARY:
            expr = _BINARY[name].format(*args)
        elif name == "not":
            expr = f"!{args[0]}" if aval.dtype == np.bool_ else f"~{args[0]}"
        else:
            logical, bitwise = _LOGIC[name]
            expr = f"({args[0]}) {logical if aval.dtype == np.bool_ else bitwise} ({args[1]})"
        self.loop(n, f"{out.name}[@] = {expr};")
        return out

    def structural(self, prim, params, ins, out_avals):
        outs = [self.fresh(a) for a in out_avals]
        maps = _index_maps(prim, params, [a.aval for a in ins])
        for out, index in zip(outs, maps, strict=True):
            if len(index) <= UNROLL:
                for k, (w, j) in enumerate(index):
                    self.w.emit(f"{out.name}[{k}] = {ins[w].name}[{j}];")
                continue
            for w in sorted({w for w, _ in index}):  # a loop per input
                ks = np.array([k for k, (v, _) in enumerate(index) if v == w])
                js = np.array([index[k][1] for k in ks])
                dst = self._indexer(ks)
                self.loop(len(ks), f"{out.name}[{dst}] = {ins[w].name}[{self._indexer(js)}];")
        return outs

    def _groups(self, x, axes):
        """The flat indices of `x` reduced into each output element: (outputs, width)."""
        shape = x.aval.shape
        keep = [d for d in range(len(shape)) if d not in axes]
        idx = np.arange(_size(x.aval)).reshape(shape)
        width = math.prod(shape[d] for d in axes)
        outputs = math.prod(shape[d] for d in keep)
        return np.transpose(idx, keep + list(axes)).reshape(outputs, width)

    def _element(self, groups):
        """C expression of element `j` of group `k` of `groups` (loop indices k, j)."""
        steps = np.diff(groups, axis=1)
        if groups.shape[1] > 1 and np.all(steps == steps[0, 0]):
            base = self._indexer(groups[:, 0]).replace("@", "k")
            return f"{base} + j * {int(steps[0, 0])}"
        if groups.shape[1] == 1:
            return self._indexer(groups[:, 0]).replace("@", "k")
        table = self.w.static(groups.reshape(-1).astype(np.int32))
        return f"{table}[k * {groups.shape[1]} + j]"

    def reduce(self, name, x, aval, axes):
        op, init = _REDUCE[name]
        ctype = _CTYPES[np.dtype(aval.dtype)]
        if ctype in _LIMITS and name in ("reduce_max", "reduce_min"):  # integers compared as such
            low, high = _LIMITS[ctype]
            op, init = (
                ("jx_imax({}, {})", low) if name == "reduce_max" else ("jx_imin({}, {})", high)
            )
        out = self.fresh(aval)
        groups = self._groups(x, axes)
        if groups.size > 2 * UNROLL:  # loops over the outputs and the reduced elements
            at = self._element(groups)
            acc = f"acc = {op.format('acc', f'{x.name}[{at}]')}"
            self.w.emit(f"for (int k = 0; k < {len(groups)}; k++) {{")
            self.w.emit(f"    {ctype} acc = {init};")
            self.w.emit(f"    for (int j = 0; j < {groups.shape[1]}; j++) {acc};")
            self.w.emit(f"    {out.name}[k] = acc; }}")
            return out
        for k, group in enumerate(groups):
            expr = init
            for j in group:
                expr = op.format(expr, f"{x.name}[{j}]") if expr != init else f"{x.name}[{j}]"
            self.w.emit(f"{out.name}[{k}] = {expr};")
        return out

    # -- primitives with parameters -------------------------------------------------------
    def p_integer_pow(self, ins, out_avals, y):
        out = self.fresh(out_avals[0])
        n = _size(out_avals[0])
        x = ins[0].name
        expr = {1: "{x}[@]", 2: "{x}[@] * {x}[@]", 3: "{x}[@] * {x}[@] * {x}[@]"}.get(y)
        expr = (expr or "jx_ipow({x}[@], {y})").format(x=x, y=y)
        self.loop(n, f"{out.name}[@] = {expr};")
        return [out]

    def p_round(self, ins, out_avals, rounding_method):
        """Half away from zero (C's `round`) or half to even (`rint` in the default rounding
        mode), as `rounding_method` says."""
        even = "EVEN" in str(rounding_method).upper() or rounding_method == 1
        out = self.fresh(out_avals[0])
        fn = "rint" if even else "round"
        self.loop(_size(out_avals[0]), f"{out.name}[@] = {fn}({ins[0].name}[@]);")
        return [out]

    def p_clamp(self, ins, out_avals):
        """`lax.clamp(lo, x, hi)`, the bounds scalars or of x's shape."""
        lo, x, hi = ins
        aval = out_avals[0]
        a, b, c = (self.at(v, aval) for v in (lo, x, hi))
        out = self.fresh(aval)
        mx, mn = (
            ("jx_max", "jx_min") if np.dtype(aval.dtype).kind == "f" else ("jx_imax", "jx_imin")
        )
        self.loop(_size(aval), f"{out.name}[@] = {mn}({mx}({b}, {a}), {c});")  # as XLA's
        return [out]

    def p_max(self, ins, out_avals):
        return [self._minmax("jx_max", ins, out_avals[0])]

    def p_min(self, ins, out_avals):
        return [self._minmax("jx_min", ins, out_avals[0])]

    def _minmax(self, fn, ins, aval):
        out = self.fresh(aval)
        n = _size(aval)
        a, b = (self.at(x, aval) for x in ins)
        if np.dtype(aval.dtype).kind != "f":
            op = ">" if fn == "jx_max" else "<"
            expr = f"({a}) {op} ({b}) ? ({a}) : ({b})"
        else:
            expr = f"{fn}({a}, {b})"
        self.loop(n, f"{out.name}[@] = {expr};")
        return out

    def p_rem(self, ins, out_avals):
        out = self.fresh(out_avals[0])
        n = _size(out_avals[0])
        a, b = ins
        op = "fmod({}, {})" if np.dtype(out_avals[0].dtype).kind == "f" else "({}) % ({})"
        expr = op.format(self.at(a, out_avals[0]), self.at(b, out_avals[0]))
        self.loop(n, f"{out.name}[@] = {expr};")
        return [out]

    def p_convert_element_type(self, ins, out_avals, new_dtype, **_):
        """A cast; float to integer saturates and takes NaN to 0, as XLA does (a plain C
        cast is undefined there)."""
        out = self.fresh(out_avals[0])
        n = _size(out_avals[0])
        x = f"{ins[0].name}[@]"
        new, old = np.dtype(new_dtype), np.dtype(ins[0].aval.dtype)
        expr = x
        if new == np.bool_:
            expr = f"({x}) != 0"
        elif new.kind in "iu" and old.kind == "f":
            ctype = _CTYPES[new]
            lo, hi = _LIMITS[ctype]
            expr = (
                f"({x}) != ({x}) ? 0 : (({x}) >= (double){hi} ? {hi} : "
                f"(({x}) <= (double){lo} ? {lo} : ({ctype})({x})))"
            )
        if n:
            self.loop(n, f"{out.name}[@] = {expr};")
        return [out]

    def p_select_n(self, ins, out_avals):
        pred, *cases = ins
        out = self.fresh(out_avals[0])
        n = _size(out_avals[0])
        if not n:
            return [out]
        aval = out_avals[0]
        p = self.at(pred, aval)
        expr = self.at(cases[-1], aval)
        for k in range(len(cases) - 2, -1, -1):
            expr = f"({p}) == {k} ? {self.at(cases[k], aval)} : {expr}"
        self.loop(n, f"{out.name}[@] = {expr};")
        return [out]

    def p_iota(self, ins, out_avals, dtype, shape, dimension, **_):
        value = np.broadcast_to(
            np.arange(shape[dimension]).reshape(
                [-1 if d == dimension else 1 for d in range(len(shape))]
            ),
            shape,
        ).astype(dtype)
        return [_Array(self.w.static(value), out_avals[0])]

    def p_dot_general(self, ins, out_avals, dimension_numbers, **_):
        (ca, cb), (ba, bb) = dimension_numbers
        a, b = ins
        sa, sb = a.aval.shape, b.aval.shape
        ia = np.arange(_size(a.aval)).reshape(sa)
        ib = np.arange(_size(b.aval)).reshape(sb)
        fa = [d for d in range(len(sa)) if d not in ca and d not in ba]
        fb = [d for d in range(len(sb)) if d not in cb and d not in bb]
        ia = np.transpose(ia, list(ba) + fa + list(ca))
        ib = np.transpose(ib, list(bb) + fb + list(cb))
        nb = math.prod(sa[d] for d in ba)
        na, nf = math.prod(sa[d] for d in fa), math.prod(sb[d] for d in fb)
        nc = math.prod(sa[d] for d in ca)
        ia = ia.reshape(nb, na, nc)
        ib = ib.reshape(nb, nf, nc)
        out = self.fresh(out_avals[0])
        k = 0
        for bi in range(nb):
            for i in range(na):
                for j in range(nf):
                    terms = [
                        f"{a.name}[{ia[bi, i, c]}] * {b.name}[{ib[bi, j, c]}]" for c in range(nc)
                    ]
                    self.w.emit(f"{out.name}[{k}] = {' + '.join(terms) or '0.0'};")
                    k += 1
        return [out]

    def _argext(self, ins, out_avals, axes, op):
        """argmax / argmin: NaN counts as the extreme and the first one found wins, as XLA's."""
        x = ins[0]
        groups = self._groups(x, axes)
        out = self.fresh(out_avals[0])
        if not groups.size:
            return [out]
        at = self._element(groups)
        self.w.emit(f"for (int k = 0; k < {len(groups)}; k++) {{")
        self.w.emit(f"    int best = 0, j = 0; double bv = {x.name}[{at}];")
        self.w.emit(f"    for (j = 1; j < {groups.shape[1]}; j++) {{ double e = {x.name}[{at}];")
        self.w.emit(f"        if (bv == bv && (e != e || e {op} bv)) {{ best = j; bv = e; }} }}")
        self.w.emit(f"    {out.name}[k] = best; }}")
        return [out]

    def p_argmax(self, ins, out_avals, axes, index_dtype):
        return self._argext(ins, out_avals, axes, ">")

    def p_argmin(self, ins, out_avals, axes, index_dtype):
        return self._argext(ins, out_avals, axes, "<")

    def _starts(self, operand, starts, sizes):
        """C expressions of the clamped start index of each dimension (as XLA clamps)."""
        names = []
        for d, (s, size) in enumerate(zip(starts, sizes, strict=True)):
            hi = operand.aval.shape[d] - size
            nm = self.w.name()
            self.w.emit(f"int {nm} = (int){s.name}[0];")
            self._clamp(nm, hi)
            names.append(nm)
        return names

    def _clamp(self, name, hi):
        """Move the start index in the C int `name` into [0, hi], as XLA does."""
        self.w.emit(f"{name} = {name} < 0 ? 0 : ({name} > {hi} ? {hi} : {name});")

    def _strides(self, shape):
        return [math.prod(shape[d + 1 :]) for d in range(len(shape))]

    def _block_loop(self, shape, body):
        """Nested loops over `shape` (index names i0, i1, ...) around `body` (a line using
        them and `k`, the flat index of the block)."""
        self.w.emit("{ int k = 0;")
        for d, n in enumerate(shape):
            self.w.emit(f"for (int i{d} = 0; i{d} < {n}; i{d}++)")
        self.w.emit(f"{{ {body} k++; }} }}")

    def p_dynamic_slice(self, ins, out_avals, slice_sizes):
        operand, *starts = ins
        out = self.fresh(out_avals[0])
        if not _size(out_avals[0]):
            return [out]
        self.w.emit("{")
        s = self._starts(operand, starts, slice_sizes)
        st = self._strides(operand.aval.shape)
        src = " + ".join(f"({s[d]} + i{d}) * {st[d]}" for d in range(len(st))) or "0"
        self._block_loop(slice_sizes, f"{out.name}[k] = {operand.name}[{src}];")
        self.w.emit("}")
        return [out]

    def p_dynamic_update_slice(self, ins, out_avals):
        operand, update, *starts = ins
        out = self.fresh(out_avals[0])
        self.copy_into(out.name, operand)
        if not _size(update.aval):
            return [out]
        self.w.emit("{")
        s = self._starts(operand, starts, update.aval.shape)
        st = self._strides(operand.aval.shape)
        dst = " + ".join(f"({s[d]} + i{d}) * {st[d]}" for d in range(len(st))) or "0"
        self._block_loop(update.aval.shape, f"{out.name}[{dst}] = {update.name}[k];")
        self.w.emit("}")
        return [out]

    def p_while(self, ins, out_avals, cond_jaxpr, body_jaxpr, cond_nconsts, body_nconsts):
        cconsts = ins[:cond_nconsts]
        bconsts = ins[cond_nconsts : cond_nconsts + body_nconsts]
        init = ins[cond_nconsts + body_nconsts :]
        carry = [self.fresh(a) for a in out_avals]
        for c, x in zip(carry, init, strict=True):
            self.copy_into(c.name, x)
        self.w.emit("for (;;) {")
        self.w.depth += 1
        (pred,) = self.closed_with(cond_jaxpr, cconsts, carry)
        self.w.emit(f"if (!{pred.name}[0]) break;")
        new = self.closed_with(body_jaxpr, bconsts, carry)
        self._update_carry(carry, new)
        self.w.depth -= 1
        self.w.emit("}")
        return carry

    def p_scan(self, ins, out_avals, reverse, length, jaxpr, num_consts, num_carry, **_):
        consts = ins[:num_consts]
        init = ins[num_consts : num_consts + num_carry]
        xs = ins[num_consts + num_carry :]
        carry = [self.fresh(a) for a in out_avals[:num_carry]]
        ys = [self.fresh(a) for a in out_avals[num_carry:]]
        for c, x in zip(carry, init, strict=True):
            self.copy_into(c.name, x)
        it = self.w.name()
        order = f"{length - 1} - {it}" if reverse else it
        self.w.emit(f"for (int {it} = 0; {it} < {length}; {it}++) {{")
        self.w.depth += 1
        x_slices = []
        for x in xs:
            aval = jax.core.ShapedArray(x.aval.shape[1:], x.aval.dtype)
            sl = self.fresh(aval)
            n = _size(aval)
            if n:
                self.loop(n, f"{sl.name}[@] = {x.name}[({order}) * {n} + @];")
            x_slices.append(sl)
        res = self.closed_with(jaxpr, consts, carry + x_slices)
        new, y_slices = res[:num_carry], res[num_carry:]
        for y, sl in zip(ys, y_slices, strict=True):
            n = _size(sl.aval)
            if n:
                self.loop(n, f"{y.name}[({order}) * {n} + @] = {sl.name}[@];")
        self._update_carry(carry, new)
        self.w.depth -= 1
        self.w.emit("}")
        return carry + ys

    def closed_with(self, closed, consts, args):
        """A closed jaxpr whose own consts come first, then `consts`, then `args`."""
        own = [self.const(c) for c in closed.consts]
        jaxpr = closed.jaxpr
        return self.jaxpr(jaxpr, own, list(consts) + list(args))

    def p_cond(self, ins, out_avals, branches, **_):
        index, *ops = ins
        outs = [self.fresh(a) for a in out_avals]
        last = len(branches) - 1
        self.w.emit(f"{{ int b = (int){index.name}[0]; b = b < 0 ? 0 : (b > {last} ? {last} : b);")
        self.w.emit("switch (b) {")
        for k, br in enumerate(branches):
            self.w.emit(f"case {k}: {{")
            self.w.depth += 1
            res = self.closed(br, ops)
            for o, r in zip(outs, res, strict=True):
                self.copy_into(o.name, r)
            self.w.depth -= 1
            self.w.emit("} break;")
        self.w.emit("} }")
        return outs

    def p_custom_linear_solve(self, ins, out_avals, const_lengths, jaxprs):
        """The forward solve of `lax.custom_linear_solve`: its `solve` jaxpr on b."""
        lengths = list(const_lengths)
        start = sum(lengths[: const_lengths._fields.index("solve")])
        consts = ins[start : start + const_lengths.solve]
        b = ins[sum(lengths) :]
        return self.closed_with(jaxprs.solve, consts, b)

    def p_lu_pivots_to_permutation(self, ins, out_avals, permutation_size):
        (piv,) = ins
        out = self.fresh(out_avals[0])
        k = _size(piv.aval)
        self.loop(permutation_size, f"{out.name}[@] = @;")
        self.w.emit(
            f"for (int i = 0; i < {k}; i++) {{ int p = (int){piv.name}[i]; "
            f"int32_t t = {out.name}[i]; {out.name}[i] = {out.name}[p]; {out.name}[p] = t; }}"
        )
        return [out]

    def p_lu(self, ins, out_avals, **_):
        (a,) = ins
        if a.aval.ndim != 2 or a.aval.shape[0] != a.aval.shape[1]:
            raise CodegenError(f"the C generator's lu takes one square matrix, not {a.aval.shape}")
        n = a.aval.shape[0]
        lu, piv, perm = (self.fresh(x) for x in out_avals)
        self.copy_into(lu.name, a)
        self.w.emit(f"jx_lu({lu.name}, {n}, {piv.name}, {perm.name});")
        return [lu, piv, perm]

    def p_triangular_solve(
        self, ins, out_avals, left_side, lower, transpose_a, conjugate_a, unit_diagonal
    ):
        a, b = ins
        if a.aval.ndim != 2 or b.aval.ndim != 2:
            raise CodegenError("the C generator's triangular_solve takes 2-D arrays only")
        m = a.aval.shape[0]
        r = b.aval.shape[1] if left_side else b.aval.shape[0]
        out = self.fresh(out_avals[0])
        self.copy_into(out.name, b)
        flags = ", ".join(str(int(f)) for f in (left_side, lower, transpose_a, unit_diagonal))
        self.w.emit(f"jx_trsolve({a.name}, {out.name}, {m}, {r}, {flags});")
        return [out]

    def p_gather(self, ins, out_avals, dimension_numbers, slice_sizes, mode, fill_value, **_):
        """`x[idx]`: a start index out of bounds is moved inside (modes CLIP and
        PROMISE_IN_BOUNDS, as XLA does) or gives `fill_value` (FILL_OR_DROP; NaN by default)."""
        operand, indices = ins
        dn = dimension_numbers
        if getattr(dn, "operand_batching_dims", ()) or getattr(
            dn, "start_indices_batching_dims", ()
        ):
            raise CodegenError("the C generator does not translate batched gathers")
        out = self.fresh(out_avals[0])
        oshape = out_avals[0].shape
        ishape = indices.aval.shape
        offset_dims = list(dn.offset_dims)
        batch_out = [d for d in range(len(oshape)) if d not in offset_dims]
        kept = [d for d in range(operand.aval.ndim) if d not in dn.collapsed_slice_dims]
        st = self._strides(operand.aval.shape)
        ist = self._strides(ishape)
        self.w.emit("{ int k = 0;")
        for d, n in enumerate(oshape):
            self.w.emit(f"for (int i{d} = 0; i{d} < {n}; i{d}++)")
        self.w.emit("{ int ok = 1;")
        fill = "fill" in str(mode).lower()
        if fill and np.dtype(out_avals[0].dtype).kind != "f":
            raise CodegenError("the C generator translates filling gathers of floats only")
        fill_value = "NAN" if fill_value is None else _float_literal(fill_value)
        # the batch position in `indices` (its last dimension holds the start vector)
        bpos = [f"i{d}" for d in batch_out]
        terms = []
        for od in range(operand.aval.ndim):
            start = "0"
            if od in dn.start_index_map:
                j = list(dn.start_index_map).index(od)
                flat = " + ".join(f"{p} * {ist[q]}" for q, p in enumerate(bpos)) or "0"
                start = self.w.name()
                self.w.emit(f"int {start} = (int){indices.name}[{flat} + {j * ist[-1]}];")
                hi = operand.aval.shape[od] - slice_sizes[od]
                if fill:
                    self.w.emit(f"if ({start} < 0 || {start} > {hi}) ok = 0;")
                else:
                    self._clamp(start, hi)
            off = "0"
            if od in kept:
                off = f"i{offset_dims[kept.index(od)]}"
            terms.append(f"({start} + {off}) * {st[od]}")
        src = " + ".join(terms) or "0"
        self.w.emit(f"{out.name}[k] = ok ? {operand.name}[ok ? {src} : 0] : {fill_value}; k++;")
        self.w.emit("} }")
        return [out]

    def p_scatter(self, ins, out_avals, **params):
        """`x.at[idx].set(v)`: see `_scatter`."""
        return self._scatter("=", ins, out_avals, **params)

    def p_scatter_add(self, ins, out_avals, **params):
        """`x.at[idx].add(v)`: see `_scatter`."""
        return self._scatter("+=", ins, out_avals, **params)

    def _scatter(self, op, ins, out_avals, dimension_numbers, mode, **_):
        """A scatter that writes (`op` "=") or adds ("+=") the updates into a copy of the
        operand: an update window whose start is out of bounds is dropped (mode
        FILL_OR_DROP, PROMISE_IN_BOUNDS) or moved inside (CLIP), as XLA does."""
        operand, indices, updates = ins
        dn = dimension_numbers
        if dn.operand_batching_dims or dn.scatter_indices_batching_dims:
            raise CodegenError("the C generator does not translate batched scatters")
        out = self.fresh(out_avals[0])
        self.copy_into(out.name, operand)
        ushape = updates.aval.shape
        oshape = operand.aval.shape
        if not _size(updates.aval):
            return [out]
        window = list(dn.update_window_dims)
        scatter_dims = [d for d in range(len(ushape)) if d not in window]
        window_ops = [d for d in range(len(oshape)) if d not in dn.inserted_window_dims]
        sizes = [1] * len(oshape)
        for wd, od in zip(window, window_ops, strict=True):
            sizes[od] = ushape[wd]
        st = self._strides(oshape)
        ist = self._strides(indices.aval.shape)
        drop = "clip" not in str(mode).lower()  # XLA drops, but for mode CLIP
        self.w.emit("{ int k = 0;")
        for d, n in enumerate(ushape):
            self.w.emit(f"for (int i{d} = 0; i{d} < {n}; i{d}++)")
        self.w.emit("{ int ok = 1;")
        flat = " + ".join(f"i{d} * {ist[q]}" for q, d in enumerate(scatter_dims)) or "0"
        terms = []
        for od in range(len(oshape)):
            start = "0"
            if od in dn.scatter_dims_to_operand_dims:
                j = list(dn.scatter_dims_to_operand_dims).index(od)
                nm = self.w.name()
                hi = oshape[od] - sizes[od]
                self.w.emit(f"int {nm} = (int){indices.name}[{flat} + {j * ist[-1]}];")
                if drop:
                    self.w.emit(f"if ({nm} < 0 || {nm} > {hi}) ok = 0;")
                else:
                    self._clamp(nm, hi)
                start = nm
            off = f"i{window[window_ops.index(od)]}" if od in window_ops else "0"
            terms.append(f"({start} + {off}) * {st[od]}")
        self.w.emit(f"if (ok) {{ {out.name}[{' + '.join(terms)}] {op} {updates.name}[k]; }}")
        self.w.emit("k++; } }")
        return [out]


def c_function(name, fn, *args, large_static=False):
    """C source of a function `int name(const double *in, double *out)` that computes
    `fn(*args)` (arrays of floats; see the module docstring). Returns (source, in_size,
    out_size); the source is the function only (`PREAMBLE` holds its helpers).

    Arrays of more than `LARGE` elements raise `CodegenError`, or with `large_static` are
    static arrays: the function is then not reentrant (one call at a time per process)."""
    specs = [jax.ShapeDtypeStruct(np.shape(a), jnp.float64) for a in args]
    closed = jax.make_jaxpr(fn)(*specs)
    w = _Writer(name, large_static=large_static)
    t = _Translator(w)
    ins, offset = [], 0
    for spec in specs:
        n = math.prod(spec.shape)
        arr = t.fresh(jax.core.ShapedArray(spec.shape, jnp.float64))
        t.loop(n, f"{arr.name}[@] = in[{offset} + @];")
        ins.append(arr)
        offset += n
    outs = t.closed(closed, ins)
    k = 0
    for o in outs:
        n = _size(o.aval)
        if n:
            t.loop(n, f"out[{k} + @] = (double){o.name}[@];")
        k += n
    w.emit("return 0;")
    body = "\n".join(w.lines)
    statics = "\n".join(w.statics)
    functions = "\n".join(t.function_sources)
    source = f"{statics}\n\n{functions}\nint {name}(const double *in, double *out) {{\n{body}\n}}\n"
    return source, offset, k
