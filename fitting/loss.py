"""The fit's objective: noise-scaled residuals of every measured channel of every experiment.

    r_k = (y_sim(t_i) - y_meas(t_i)) / sigma_c          for each experiment, channel c, sample i
    loss = sum_k r_k^2                                   (chi-square)

With Gaussian white sensor noise of standard deviation sigma_c, the loss is -2 log-likelihood
up to a constant, so its Gauss-Newton curvature J^T J is the Fisher information and
(J^T J)^-1 the covariance of the estimate (`fitting.uncertainty`).

Experiments of the same model (same model flags, solver options, channels and parameter layout)
are stacked and solved one after the other in one program (`jax.lax.map`, on every device, as
`jaxacc.studies.batch` maps a Monte Carlo block on a CPU: each solver loop stays one XLA:CPU
kernel, and the trace is one member's), each member with its own `Parameters` (its own input
table, initial position and, when they come from different configs, its own accumulator) and
its own length: on the sample grid of the longest member (same sample rate, each run a whole
number of sample intervals long), a shorter one runs to its own end (`simulate`'s `horizon`)
and stands still after it, its measured times and input table padded to the longest's length
(`AbstractInput.padded`), its padded samples left out of the residuals. The free values are
shared by all members. One program per model instead of one per run length: measured on the 125
mm rig case (two flow sines of 50 and 12 s and a valve opening: two groups instead of three;
scratch, one process, no cache, 2-core machine) the Jacobian's trace and lowering 6.5 -> 5.1 s
and its XLA compile 9.6 -> 7.3 s, the simulations' 3.0 -> 2.6 s and 4.8 -> 4.3 s, the
Jacobian's run 298 -> 285 ms. The padded member costs steps after its end (growing, on a field
that is zero; they count towards `max_steps`), and its steps before it may differ from its own
run's by round-off (measured at rtol 1e-10: residuals equal to 1e-6 of the largest,
tests/test_fitting.py). Runs on different sample grids, or one that does not end on its grid
(`Settings.ends_on_grid`), stay groups of their own. Under `jax.vmap` instead, the reverse-mode
gradient of a group of two was NaN (tests/test_fitting.py's group test) and the loops ran
kernel by kernel.

Each experiment is solved without the energy bookkeeping (no channel needs it) and, where it is
measured to stay well inside the noise, with the solver's own dense output (`fit_settings`).

Compiled programs serve a fit: the simulated channels of every group (`Problem.simulated`; the
residuals, the loss and the design's candidates are computed from them in numpy, one candidate
at a time) and the residual Jacobian, one program per group (`Problem.jacobian` joins them), so
that in `fitting.multistart.fit_global` (which prepares them) a group's Jacobian compiles
while the next is traced, and two compile at once on a machine of three or more cores
(`jaxacc.solve.compiled.compile_threads`). Measured on the 125 mm rig
case's two groups (scratch, one process, no cache, 2-core AMD EPYC, nothing else running): both
compiled in two threads 12.8 and 13.7 s after the start, against 17.1 and 18.3 s for one
program of both, and they run as fast (355-501 against 336-827 ms). In the cold fit on 2 cores,
where the main thread traces and solves meanwhile, that gain is not there (`docs/performance.md`,
session 15). Each experiment's solve is one traced function shared by all of them
(`jaxacc.solve.shared_simulate`): its Python is traced once per process, and the Jacobians
transform that trace.

Gradients: `loss_and_grad(..., mode="reverse")` differentiates through diffrax with
`RecursiveCheckpointAdjoint`, a checkpoint per step (the default of `jaxacc.simulate`,
`jaxacc.solve.default_adjoint`, which says why); `mode="forward"` uses
`diffrax.ForwardMode()` and `jax.jacfwd`, one tangent per free parameter, which is cheaper for a
handful of parameters (see `experiments/bench_fit.py`). The residual Jacobian used by the
Levenberg-Marquardt step and the covariance is always forward mode, group by group, with one
tangent per entry of u that moves the group (`_Structure.group_jacobian`: the free parameters
and the group's own initial-position offsets; another experiment's offset column is zero there).
Measured on the 125 mm rig case (three experiments, 9 unknowns; scratch, one process each, no
cache, two runs per version): 323 and 334 ms per Jacobian against 370 and 348 ms for
`jax.jacfwd` of all 9 (median of 5), the same Jacobian to 3e-11 of a column's largest entry,
the same compile time (31-36 s with the trace).
"""

import dataclasses
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from jaxacc.io.measurements import estimate_noise
from jaxacc.physics import parameters as P
from jaxacc.solve import Status, shared_simulate
from jaxacc.solve.compiled import filter_cached, prepare
from jaxacc.solve.rosenbrock import ROSENBROCK

from .transforms import FreeParameters, natural

POSITION_SCALE = 1e-5  # [m] per unit of a nuisance initial-position offset
# Where the fit samples the solver's own dense output instead of the projected one of
# `jaxacc.simulate` (`jaxacc.solve.dense`): with a Rosenbrock solver (its own extension is of
# the method's order) or at rtol <= FIT_OWN_DENSE_MAX_RTOL. Measured at rtol 1e-6 (Kvaerno5):
# the two differ at the samples by at most 0.68 % of a channel's noise sigma on the rig cases
# 125mm_6 and 80mm_4 (scratch) and 1.2 % on the tests' 100 mm runs, and they move the fitted
# values by under 0.01 std (`tests/test_fitting.py`); without the projection's Newton loops the
# program that the Jacobian transforms and XLA compiles is smaller: the cold 125 mm fit 50.2 ->
# 32.0 s and 52.6 -> 29.5 s in two pairs (docs/performance.md, session 13). At rtol 1e-5 and
# above Kvaerno5's cubic is 10-100x less accurate (5.4e-5 / 5.7e-4 of p_hyd): there the config's
# dense output is kept, as it is wherever the config sets `dense_output` itself.
FIT_DENSE_OUTPUT = "hermite"
FIT_OWN_DENSE_MAX_RTOL = 1e-6

# What a solve raises at run time instead of returning a status: XLA's runtime error and
# equinox's (`eqx.error_if` checks inside diffrax, optimistix and lineax, e.g. a non-finite
# linear solve, when `EQX_ON_ERROR` is not "nan"). Anything else is a bug and propagates.
SOLVER_ERRORS = (jax.errors.JaxRuntimeError, eqx.EquinoxRuntimeError)


def _scaled(sims, weights, concatenate):
    """The residual vector: each group's simulated channels `sims` (members, channels, n) minus
    its data, times its 1 / sigma per channel (`weights`: per group `(data, inv_sigma,
    lengths)`), each member's first `lengths[m]` samples (the rest pads it to the group's
    length), flattened member by member and joined by `concatenate` (`jnp`'s in the traced
    programs, `np`'s for the host-side residuals of `Problem`): one order for the Jacobian's
    rows and the trials' (`fitting.diagnostics.split_residuals` reads it)."""
    return concatenate(
        [
            ((y[m, :, :n] - data[m, :, :n]) * inv_sigma[m, :, None]).ravel()
            for y, (data, inv_sigma, lengths) in zip(sims, weights, strict=True)
            for m, n in enumerate(lengths)
        ]
    )


def fit_settings(settings, dense_output=None):
    """The solver settings a fit solves an experiment with: `settings` with `dense_output` when
    given (a config that sets it), else the solver's own dense output (`FIT_DENSE_OUTPUT`) with
    a Rosenbrock solver or at rtol <= `FIT_OWN_DENSE_MAX_RTOL`, where it is measured to stay
    well inside the noise, else `settings` as they are."""
    if dense_output is None:
        own = settings.solver in ROSENBROCK or settings.rtol <= FIT_OWN_DENSE_MAX_RTOL
        dense_output = FIT_DENSE_OUTPUT if own else settings.dense_output
    return dataclasses.replace(settings, dense_output=dense_output)


def _group_key(e):
    """What experiments must share to be stacked: all but their duration (when a whole number
    of sample intervals: the shorter one's samples begin the longer one's) and the length of a
    tabulated input (the last axis of each of its arrays)."""
    _, treedef = jax.tree.flatten(e.params)
    others = jax.tree.leaves(eqx.tree_at(lambda p: p.input, e.params, 0.0))
    cut = 1 if e.params.input.length is not None else 0
    shapes = (
        tuple(jnp.shape(x) for x in others),
        tuple(jnp.shape(x)[: jnp.ndim(x) - cut] for x in jax.tree.leaves(e.params.input)),
    )
    settings = e.settings
    if settings.ends_on_grid:  # sample rates equal to 12 digits (1 / mean interval of a log)
        rate = float(f"{settings.sample_rate:.12g}")
        settings = dataclasses.replace(settings, duration=0.0, sample_rate=rate)
    return (e.model, settings, e.channels, e.uniform, treedef, shapes)


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *trees)


def _padded(rows, n):
    """`rows` (arrays, or lists of equal-length arrays, whose last axis is time) stacked, each
    padded to `n` samples by repeating its last one."""
    rows = [np.asarray(r, float) for r in rows]
    return jnp.stack(
        [np.concatenate([r, np.repeat(r[..., -1:], n - r.shape[-1], -1)], -1) for r in rows]
    )


def _with_table(params, length):
    """`params` with its tabulated input padded to `length` samples (`AbstractInput.padded`;
    a formula input as it is)."""
    return eqx.tree_at(lambda p: p.input, params, params.input.padded(length))


class _Group(NamedTuple):
    """The static part of one group of stacked experiments (`_Structure.groups`)."""

    model: object
    settings: object  # the longest member's
    channels: tuple
    uniform: bool
    durations: tuple  # [s] each member's
    lengths: tuple  # each member's number of samples


def _weights(b, group):
    """`_scaled`'s weights of one group: its data, 1 / sigma and its members' lengths."""
    return b["data"], b["inv_sigma"], group.lengths


class _Structure(eqx.Module):
    """What a compiled residual function depends on besides its arguments: per group of
    stacked experiments its `_Group` (model, the longest member's settings, channels,
    uniform, each member's duration [s] and number of samples), and the free keys with their
    transforms. Every field is static, so `eqx.filter_jit` keys its compile cache on them:
    every `Problem` of the same structure shares one compiled function (data, noise and the
    experiments' parameters are arguments, so a new noise draw or data set reuses it), and
    the cache holds no data of any problem."""

    groups: tuple = eqx.field(static=True)
    keys: tuple = eqx.field(static=True)
    transforms: tuple = eqx.field(static=True)

    def simulated(self, u, batches, reverse=False):
        """Per group: simulated channels at the measured times, shape (members, channels, n),
        and the worst status code."""
        out, status = [], jnp.zeros((), int)
        for g, b in enumerate(batches):
            ys, st = self.group(g, u, b, reverse)
            out.append(ys)
            status = jnp.maximum(status, st)
        return out, status

    def group(self, g, u, b, reverse=False):
        """Group `g`'s simulated channels (members, channels, n) and worst status code, for
        its stacked experiments `b` (n: the longest member's samples; a shorter member's
        last ones repeat its last sample)."""
        model, settings, channels, uniform, durations, _ = self.groups[g]
        values = natural(self.keys, self.transforms, u)
        u_ext = jnp.concatenate([u, jnp.zeros(1)])  # index -1: no nuisance offset

        mixed = len(set(durations)) > 1  # members of different lengths: each to its own end

        def one(params, horizon, t, k):
            params = P.set_many(params, values)
            if model.position_given:
                x0 = params.initial.position + POSITION_SCALE * u_ext[k]
                params = P.set(params, "initial.position", x0)
            sol = shared_simulate(model, settings, reverse)(params, horizon if mixed else None)
            ys = [sol.series(c) for c in channels]
            if not uniform:
                ys = [jnp.interp(t, sol.ts, y) for y in ys]
            return jnp.stack(ys), sol.status

        members = (b["params"], b["horizon"], b["t"], b["nuisance"])
        if len(b["t"]) == 1:  # one experiment: solved as it is, without a loop around it
            ys, st = jax.tree.map(lambda a: a[None], one(*jax.tree.map(lambda a: a[0], members)))
        else:
            ys, st = jax.lax.map(lambda m: one(*m), members)
        return ys, jnp.max(st)

    def group_jacobian(self, g, u, b):
        """((r, status), dr) of group `g` alone (its stacked experiments `b`), in forward mode:
        `dr` = (dr/du[:, columns]).T, (tangents, rows), one tangent per entry of u that moves the
        group (`b["columns"]`: the free parameters and its own members' initial-position
        offsets); another group's offset moves nothing here and is not computed (125 mm rig
        case: a group of the two flow sines with 8 tangents and the valve opening's with 7,
        instead of 9 each)."""

        def f(u):
            ys, st = self.group(g, u, b)
            return _scaled([ys], [_weights(b, self.groups[g])], jnp.concatenate), st

        basis = jax.nn.one_hot(b["columns"], u.shape[0], dtype=u.dtype)
        r, dr, st = jax.vmap(
            lambda e: jax.jvp(f, (u,), (e,), has_aux=True), out_axes=(None, 0, None)
        )(basis)
        return (r, st), dr

    def residuals(self, u, batches, reverse=False):
        sims, status = self.simulated(u, batches, reverse)
        weights = [_weights(b, g) for b, g in zip(batches, self.groups, strict=True)]
        return _scaled(sims, weights, jnp.concatenate), status

    def loss(self, u, batches, reverse=False):
        r, status = self.residuals(u, batches, reverse)
        return jnp.sum(r**2), status


# The compiled pieces. Reverse mode (`reverse=True`) uses simulate's default adjoint
# (`jaxacc.solve.default_adjoint`); plain solves and forward-mode derivatives
# `jaxacc.solve.PRIMAL` (`diffrax.ForwardMode()`: cheaper to compile, same values), through
# `jaxacc.solve.shared_simulate`.
@eqx.filter_jit
def _simulated(s, u, b):
    return s.simulated(u, b)


@eqx.filter_jit
def _grad_reverse(s, u, b):
    return jax.value_and_grad(lambda u: s.loss(u, b, reverse=True), has_aux=True)(u)


@eqx.filter_jit
def _grad_forward(s, u, b):
    return _value_and_jacfwd(lambda u: s.loss(u, b), u)


@eqx.filter_jit
def _jacobian(s, u, b):  # s: one group's structure (`Problem._group_args`)
    return s.group_jacobian(0, u, b)


class Problem:
    """Experiments + free parameters -> residuals, loss, gradient and Jacobian in u-space."""

    def __init__(
        self, experiments, free_keys, sigma=None, fit_initial_position=True, dense_output=None
    ):
        if not experiments:
            raise ValueError("no experiments")
        self.experiments = list(experiments)
        e0 = self.experiments[0]
        self.free = FreeParameters(e0.params, free_keys, e0.model)
        for e in self.experiments[1:]:
            FreeParameters(e.params, free_keys, e.model)  # the keys must act everywhere
        for e in self.experiments:
            for c in e.channels:
                if c not in e.sigma:
                    e.sigma[c] = (sigma or {}).get(c) or estimate_noise(e.data[c])
        # Nuisance parameters: the initial position of each experiment that measures x. Taking
        # it from the first (noisy) sample alone offsets the whole trajectory by that sample's
        # noise, a bias the fit would absorb into the physical parameters (measured: F_v +31 %).
        self.nuisance = [
            i for i, e in enumerate(self.experiments) if fit_initial_position and "x" in e.channels
        ]
        groups = {}
        for i, e in enumerate(self.experiments):
            groups.setdefault(_group_key(e), []).append(i)
        self.groups = list(groups.values())
        static = []
        self._batches = []
        for idx in self.groups:
            es = [self.experiments[i] for i in idx]
            e0 = es[0]
            offsets = [  # each member's entry of u for its initial-position offset, or -1
                len(self.free) + self.nuisance.index(i) if i in self.nuisance else -1 for i in idx
            ]
            # no channel (CHANNELS: p_gas, p_hyd, x, T_gas) needs the energy bookkeeping: solving
            # without its 8 integrals cuts the traced program and the forward-mode tangents
            # (13 -> 5 states) at the same physics (they are quadratures, `Accumulator.energy`)
            model = e0.model
            if model.energy:  # a `GasSpring` has no bookkeeping to drop
                model = dataclasses.replace(model, energy=False)
            longest = max(es, key=lambda e: e.settings.duration)
            settings = fit_settings(longest.settings, dense_output)
            lengths = tuple(len(e.t) for e in es)
            durations = tuple(e.settings.duration for e in es)
            static.append(_Group(model, settings, e0.channels, e0.uniform, durations, lengths))
            # a shorter member padded to the longest's length (module docstring)
            table = max(e.params.input.length or 0 for e in es)
            self._batches.append(
                dict(
                    params=_stack([_with_table(e.params, table) for e in es]),
                    data=_padded([[e.data[c] for c in e0.channels] for e in es], max(lengths)),
                    inv_sigma=jnp.asarray([[1.0 / e.sigma[c] for c in e0.channels] for e in es]),
                    horizon=jnp.asarray(durations),
                    t=_padded([e.t for e in es], max(lengths)),
                    nuisance=jnp.asarray(offsets),
                    # the entries of u that move this group: its Jacobian's columns
                    columns=jnp.asarray([*range(len(self.free)), *(k for k in offsets if k >= 0)]),
                )
            )
        self._structure = _Structure(
            tuple(static), tuple(self.free.keys), tuple(self.free.transforms)
        )
        self._weights = [  # `_weights` on the host, for `residuals`' numpy arithmetic
            (np.asarray(b["data"]), np.asarray(b["inv_sigma"]), g.lengths)
            for b, g in zip(self._batches, static, strict=True)
        ]
        # each group's Jacobian program is named by that group alone (`_group_args`)
        self._alone = [
            _Structure((g,), self._structure.keys, self._structure.transforms) for g in static
        ]
        self.n_residuals = sum(e.n_residuals for e in self.experiments)

    def _call(self, fn, u):
        """`fn(structure, u, batches)`, its traced program kept on disk for a later process
        (`jaxacc.solve.compiled.filter_cached`)."""
        return filter_cached("fit", fn, *self._args(u))

    def _args(self, u):
        return self._structure, jnp.asarray(u, float), self._batches

    def _group_args(self, g, u):
        """The arguments of group g's Jacobian program, `_jacobian(structure, u, batch)`: one
        program per group (module docstring), whose static part is that group's alone, so that
        problems which share a group (and the length of u) share its program."""
        return self._alone[g], jnp.asarray(u, float), self._batches[g]

    def prepare(self, u, jacobian=True):
        """Trace the Jacobian's programs (`jacobian=False`: the simulated channels', what a
        trial point needs) for u's shape now and compile them in the background while the
        caller goes on (`jaxacc.solve.compiled.prepare`): a fit's first Jacobian compiles while
        its design points are solved, and one group's compiles while the next is traced. The
        solves' trace is shared (`shared_simulate`): the program prepared second reuses the
        first one's."""
        if not jacobian:
            prepare("fit", _simulated, *self._args(u))
            return
        for g in range(len(self._batches)):
            prepare("fit", _jacobian, *self._group_args(g, u))

    # --- public -----------------------------------------------------------------------------
    @property
    def n_params(self):
        """Length of u: the free parameters, then one initial-position offset per experiment
        that measures x (in units of POSITION_SCALE)."""
        return len(self.free) + len(self.nuisance)

    def u0(self, values=None):
        """The starting u (free parameters at `values` or their initial values)."""
        return np.concatenate([self.free.unconstrained(values), np.zeros(len(self.nuisance))])

    def values(self, u):
        """`{key: natural value}` of the free parameters at u."""
        n = len(self.free)
        return dict(zip(self.free.keys, self.free.natural_array(u[:n]), strict=True))

    def dx_du(self, u):
        """d(natural)/du for every entry of u (nuisance offsets: POSITION_SCALE)."""
        n = len(self.free)
        return np.concatenate(
            [self.free.jacobian_diag(u[:n]), np.full(len(self.nuisance), POSITION_SCALE)]
        )

    def residuals(self, u):
        """(r, status): the scaled residual vector at u and the worst solver status."""
        sims, status = self._call(_simulated, u)
        return _scaled([np.asarray(y) for y in sims], self._weights, np.concatenate), status

    def loss(self, u):
        """(loss, status) at u (forward solve only)."""
        r, status = self.residuals(u)
        return float(r @ r), status

    def loss_batch(self, U, progress=False):
        """(losses, statuses) at every row of U: one candidate after the other through the one
        compiled program of `simulated` (a multi-start design compiles nothing more, see
        `fitting.multistart`); a row whose solve raises (`SOLVER_ERRORS`) gets loss inf and
        status FAILURE, the others go on. `progress`: a progress bar over the rows."""
        from tqdm import tqdm

        out = []
        with tqdm(np.asarray(U, float), "design", unit="candidate", disable=not progress) as rows:
            for u in rows:
                try:
                    out.append(self.loss(u))
                except SOLVER_ERRORS:
                    out.append((np.inf, Status.FAILURE))
        return np.array([o[0] for o in out]), np.array([int(o[1]) for o in out])

    def loss_and_grad(self, u, mode="forward"):
        """((loss, status), dloss/du), `mode` "forward" (ForwardMode + jacfwd) or "reverse"
        (RecursiveCheckpointAdjoint + grad); the fit itself uses the forward-mode Jacobian."""
        fn = {"forward": _grad_forward, "reverse": _grad_reverse}[mode]
        return self._call(fn, u)

    def jacobian(self, u):
        """((r, status), dr/du) by forward-mode differentiation through the solver, group by
        group (`_Structure.group_jacobian`, one compiled program each), in numpy."""
        # every group's program started before any result is read (they run asynchronously)
        parts = [
            filter_cached("fit", _jacobian, *self._group_args(g, u))
            for g in range(len(self._batches))
        ]
        rows, jacs, status = [], [], 0
        for ((r, st), dr), b in zip(parts, self._batches, strict=True):
            J = np.zeros((r.shape[0], self.n_params))
            J[:, np.asarray(b["columns"])] = np.asarray(dr).T
            rows.append(np.asarray(r))
            jacs.append(J)
            status = max(status, int(st))
        return (np.concatenate(rows), status), np.concatenate(jacs)

    def simulated(self, u):
        """`[{channel: array at the measured times}]`, one dict per experiment (for plots)."""
        sims, _ = self._call(_simulated, u)
        out = [None] * len(self.experiments)
        groups = self._structure.groups
        for idx, ys, group in zip(self.groups, sims, groups, strict=True):
            for m, i in enumerate(idx):
                n = group.lengths[m]
                out[i] = {c: np.asarray(ys[m, j, :n]) for j, c in enumerate(group.channels)}
        return out


def _value_and_jacfwd(f, u):
    """((f(u), aux), df/du) in one forward-mode pass; f returns (value, aux)."""

    def g(u):
        value, aux = f(u)
        return value, (value, aux)

    jac, (value, aux) = jax.jacfwd(g, has_aux=True)(u)
    return (value, aux), jac
