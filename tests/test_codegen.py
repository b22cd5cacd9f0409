"""`jaxacc.apps.codegen`: C generated from a jaxpr computes what JAX computes. Each case is a
small program built from the operations the FMU's step uses (the linear solves of lineax and
`jnp.linalg`, equinox's loops with their buffers, gathers and scatters, broadcasting, loops,
branches), compiled with the C compiler and run on the same inputs as `jax.jit`; the results
agree to round-off. The whole step is checked in tests/test_fmu_native.py."""

import equinox.internal as eqxi
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest
from helpers import c_call, c_library

from jaxacc.apps import codegen

RNG = np.random.default_rng(0)
A = RNG.normal(size=(5, 5))
B = RNG.normal(size=5)
HALVES = np.array([0.5, 1.5, 2.5, -0.5, -2.5, 0.49])
SPECIALS = np.array([np.nan, 1e10, -1e10, -2.7, 2.7, np.inf])  # saturating casts
ZEROS = np.array([0.0, -0.0, 1.0])


@jax.jit
def _long(x):
    """A jitted function of more than `codegen.FUNCTION_MIN` equations: a C function."""
    for k in range(codegen.FUNCTION_MIN):
        x = jnp.sin(x) + k
    return x


@jax.custom_vjp
def _clip_gradient(x):
    return x


_clip_gradient.defvjp(lambda x: (x, None), lambda _, g: (jnp.clip(g, -1, 1),))


def _buffer_loop(b, kind):
    def body(c):
        i, buf = c
        return i + 1, buf.at[i].set(b * i)

    carry = (0, jnp.zeros((4, 5)))
    return eqxi.while_loop(lambda c: c[0] < 4, body, carry, kind=kind, max_steps=4)[1]


CASES = {
    "solve": (lambda a, b: jnp.linalg.solve(a, b), (A, B)),
    "lineax_lu": (lambda a, b: lx.linear_solve(lx.MatrixLinearOperator(a), b).value, (A, B)),
    "lu_factor": (lambda a: jax.scipy.linalg.lu_factor(a), (A,)),
    "triangular": (lambda a, b: jax.scipy.linalg.solve_triangular(a, b, lower=True), (A, B)),
    "triangular_t": (
        lambda a, b: jax.scipy.linalg.solve_triangular(a, b, lower=False, trans=1),
        (A, B),
    ),
    "argmax": (lambda b: jnp.argmax(b).astype(float), (B,)),
    "gather": (lambda b: b[jnp.array([3, 1, 4, 0, 2])], (B,)),
    "gather_fill": (lambda b: b.at[jnp.array([3, 7, -9])].get(mode="fill"), (B,)),
    "gather_clip": (lambda b: b.at[jnp.array([3, 7])].get(mode="clip"), (B,)),
    "dynamic_slice": (lambda b: jax.lax.dynamic_slice(b, (jnp.argmax(b),), (2,)), (B,)),
    "scatter_loop": (
        lambda b: jax.lax.fori_loop(0, 4, lambda i, buf: buf.at[i].set(b * i), jnp.zeros((4, 5))),
        (B,),
    ),
    "checkpointed_while": (lambda b: _buffer_loop(b, "checkpointed"), (B,)),
    "carry_swap": (
        lambda b: jax.lax.fori_loop(0, 3, lambda i, c: (c[1], c[0] + 1), (b, 2 * b)),
        (B,),
    ),
    "scan": (lambda b: jax.lax.scan(lambda c, x: (c + x, c * x), 0.0, b), (B,)),
    "cond": (lambda b: jax.lax.cond(b[0] > 0, lambda x: 2 * x, lambda x: x - 1, b), (B,)),
    "where_nan": (lambda b: jnp.where(b > 0, jnp.sqrt(b), jnp.nan), (B,)),
    "broadcast": (lambda a, b: (a * b[None, :], a - b[:, None], jnp.outer(b, b)), (A, B)),
    "dot_reduce": (
        lambda a, b: (a @ a.T @ b, a.T @ a, a.sum(0), a.max(1), jnp.linalg.norm(a)),
        (A, B),
    ),
    "jacobian": (lambda b: jax.jacfwd(lambda x: jnp.exp(-x) * jnp.sin(x[::-1]) ** 3)(b), (B,)),
    "rem": (lambda b: (jnp.fmod(3 * b, 0.7), jax.lax.rem(jnp.arange(-3, 4), 2)), (B,)),
    "round": (lambda h: (jnp.round(h), jax.lax.round(h)), (HALVES,)),
    "integer_pow": (lambda b: (b**-3, b**5, b**0), (B,)),
    "float_to_int": (lambda x: x.astype(jnp.int32), (SPECIALS,)),
    "signed_zero": (lambda z: (jnp.maximum(z, -z), jnp.minimum(z, -z), jnp.sign(z)), (ZEROS,)),
    "reductions": (
        lambda a: (a.min(0), a.prod(1), (a > 0).all(0), (a > 1).any(1), jnp.argmin(a, 1)),
        (A,),
    ),
    "update_slice": (
        lambda a, b: jax.lax.dynamic_update_slice(a, b[None, :2], (jnp.argmax(b), 7)),
        (A, B),
    ),
    "pad_rev_split": (
        lambda b: (jnp.pad(b, (2, 1), constant_values=-1.0), b[::-1], *jnp.split(b, [2])),
        (B,),
    ),
    "select_n3": (lambda b: jax.lax.select_n(jnp.arange(5) % 3, b, -b, 2 * b), (B,)),
    "switch_clamp": (
        lambda b: jax.lax.switch(jnp.argmax(b) - 2, [lambda x: x, lambda x: -x, jnp.sin], b),
        (B,),
    ),
    "scatter_modes": (
        lambda a, b: (
            a.at[jnp.array([1, 9])].set(b, mode="clip"),
            a.at[jnp.array([9])].set(b, mode="promise_in_bounds"),
            a.at[jnp.array([1, 1, 3])].add(b),
        ),
        (A, B),
    ),
    "triangular_right": (
        lambda a, b: jax.lax.linalg.triangular_solve(a, b[None, :], left_side=False, lower=True),
        (A, B),
    ),
    "custom_vjp_remat": (lambda b: jax.checkpoint(lambda x: _clip_gradient(x) ** 2)(b), (B,)),
    "function_calls": (lambda b: (_long(b), _long(2 * b), _long(b[::-1])), (B,)),
    "nested_calls": (lambda b: jax.jit(lambda x: _long(x * x) + 1.0)(b[:3]), (B,)),
    "clamp": (
        lambda b: (
            jax.lax.clamp(1.0, b, 0.5),
            jax.lax.clamp(0.0, -0.0 * b, 1.0),
            jax.lax.clamp(jnp.nan, b, 1.0),
        ),
        (B,),
    ),
    "int_reductions": (
        lambda b: (jnp.arange(100).reshape(2, 50).max(1), (jnp.arange(6) - 3).min()),
        (B,),
    ),
    "empty": (lambda a: (jnp.zeros((3, 0)).sum(1), jnp.zeros((3, 0)).sum(0), a[:0].sum()), (A,)),
    "long_arrays": (
        lambda b: (
            jnp.tile(b, 40).reshape(8, 25).sum(1),
            jnp.argmax(jnp.sin(jnp.arange(300.0) * b[0])),
            jnp.repeat(b, 30)[::7],
        ),
        (B,),
    ),
}


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """All cases in one C library (one compiler run)."""
    sources, sizes = [codegen.PREAMBLE], {}
    for name, (fn, args) in CASES.items():
        src, n_in, n_out = codegen.c_function(f"case_{name}", fn, *args)
        sources.append(src)
        sizes[name] = n_out
    return c_library(tmp_path_factory.mktemp("codegen"), "\n".join(sources)), sizes


@pytest.mark.parametrize("name", CASES)
def test_generated_c_computes_what_jax_computes(library, name):
    lib, sizes = library
    fn, args = CASES[name]
    got = c_call(
        getattr(lib, f"case_{name}"), np.concatenate([np.ravel(a) for a in args]), sizes[name]
    )
    want = np.concatenate(
        [np.ravel(np.asarray(x, float)) for x in jax.tree.leaves(jax.jit(fn)(*args))]
    )
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-13)
    np.testing.assert_array_equal(np.signbit(got[want == 0]), np.signbit(want[want == 0]))


@pytest.mark.parametrize(
    "fn, name",
    [
        (jnp.cumsum, "'cumsum'"),
        (lambda b: jax.lax.reduce_precision(b, 8, 7), "'reduce_precision'"),
        (lambda b: b.astype(jnp.float32), "float32"),
    ],
)
def test_an_operation_it_does_not_translate_is_named(fn, name):
    """Refused at generation time, by name, rather than translated into something else."""
    with pytest.raises(codegen.CodegenError, match=name):
        codegen.c_function("f", fn, B)


def test_calls_of_one_function_share_its_c_function():
    """`_long`, called three times, is written once and called three times."""
    source, _, _ = codegen.c_function("f", CASES["function_calls"][0], B)
    assert source.count("static void") == 1 and source.count("f_f1(") == 4


def test_an_array_too_large_for_the_stack_is_refused_unless_static():
    big = lambda b: jnp.tile(b, 1000).sum()  # noqa: E731
    with pytest.raises(codegen.CodegenError, match="5000 elements"):
        codegen.c_function("f", big, B)
    source, _, _ = codegen.c_function("f", big, B, large_static=True)
    assert "static double" in source
