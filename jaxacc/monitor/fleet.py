"""Many accumulators of one design monitored together (docs/monitor.md#fleet).

`Fleet` runs the filter of `Monitor` (`jaxacc.monitor.filter`) for N streams at once: each
stream has its own filter state and covariance, its own sensor noise, alarm state and failure,
and one compiled call (`jax.vmap` of `Monitor`'s predict + update over the streams) takes one
sample of every stream. The streams share the design (config), the measured channels, the input
quantity and whether they carry an ambient temperature; `jaxacc.monitor.files.run_fleet` groups
streams that differ in those into separate fleets.

A stream whose update comes out non-finite (`FilterDivergence` in a single run) stops there: its
state stays at its last good sample, `failed[i]` holds the time and `errors[i]` the message, and
the other streams go on. A missing (NaN) channel at a sample is skipped, as in `Monitor`.
"""

import jax
import numpy as np

from ..errors import DataError
from .filter import (
    IDENTIFIED_RATIO,
    Monitor,
    Tuning,
    alarm_record,
    alarm_transition,
    divergence_message,
    not_estimable,
)


class Fleet:
    """Incremental monitor of N streams of one design: `update(t, u, z, T_amb=None, active=None)`
    per sample of every stream.

    `cfg`, `channels`, `quantity`, `tuning`, `alarm` as `Monitor`'s (one design); `noise` an
    (N, len(channels)) array of each stream's 1-sigma sensor noise, columns in `MEASURABLE`
    order (`Monitor.channels`). `ambient`: whether the streams carry an ambient temperature.
    """

    def __init__(
        self, cfg, channels, noise, quantity="flow", tuning=None, alarm=0.95, ambient=False
    ):
        tuning = Tuning() if tuning is None else tuning
        noise = np.atleast_2d(np.asarray(noise, float))
        first = dict(zip(channels, noise[0], strict=True))
        self.design = mon = Monitor(cfg, channels, first, quantity, tuning, alarm)
        # values, stds, nis: the columns of `update`'s rows
        self.n_reported = 2 * len(mon.reported) + 1
        self.channels, self.ambient = mon.channels, bool(ambient)
        order = [tuple(channels).index(c) for c in mon.channels]
        self.noise = noise[:, order]
        self.n = n = len(noise)
        ns = len(mon.names)
        self.state = np.zeros((n, ns)), np.zeros((n, ns, ns))
        self.started = np.zeros(n, bool)
        self.failed = np.full(n, np.nan)  # time [s] of the update that diverged
        self.errors: list[str | None] = [None] * n
        self.last = np.zeros((n, 3))  # t, u, T_amb of each stream's previous sample
        self.std = np.full((n, ns), np.nan)
        self.prior_std = np.full((n, ns), np.nan)
        self.alarm_on = np.zeros(n, bool)
        self.alarms = [[] for _ in range(n)]
        self.alarm_threshold = mon.alarm_threshold
        axes = (0, 0, 0, 0, 0, 0 if self.ambient else None, 0, 0)
        self._step = jax.jit(jax.vmap(mon.packed_step, in_axes=axes))
        self._i_gas = mon.i(mon.estimates["precharge_equivalent"])
        self._i_p = mon.reported.index("precharge_equivalent")

    def update(self, t, u, z, T_amb=None, active=None):
        """Take one sample of every stream: times `t` [s], inputs `u`, measurements `z`
        (N, channels; NaN: missing), ambient temperatures `T_amb` (N,) when the fleet has them;
        `active` (N,) bool, default all: inactive streams (ended, or not started) are left as
        they are. Returns `(rows, new_alarms)`: rows (N, `n_reported`) = the `reported`
        values, their stds and the NIS of each stream (NaN where inactive or stopped), and
        `{stream: [alarm, ...]}` for the alarms raised by this sample."""
        t, u = np.asarray(t, float), np.asarray(u, float)
        z = np.asarray(z, float).reshape(self.n, len(self.channels))
        ta = np.asarray(T_amb, float) if self.ambient else np.full(self.n, np.nan)
        active = np.ones(self.n, bool) if active is None else np.asarray(active, bool)
        active = active & np.isnan(self.failed)
        out = np.full((self.n, self.n_reported + self.state[0].shape[1]), np.nan)
        fresh = active & ~self.started
        for i in np.nonzero(fresh)[0]:  # first samples: as `Monitor`
            mon = self.design
            s0, P0 = mon._initial(t[i], u[i], z[i], ta[i] if self.ambient else None, self.noise[i])
            s, P, o = mon._first(s0, P0, u[i])
            self._accept(i, t[i], u[i], ta[i], np.asarray(s), np.asarray(P), np.asarray(o), out)
            self.started[i] = True
        going = active & ~fresh
        if going.any():
            self._advance(going, t, u, z, ta, out)
        return out[:, : self.n_reported], self._check_alarms(out)

    def _advance(self, going, t, u, z, ta, out):
        """The compiled update of the streams in `going`. Every stream goes through the one
        compiled call (a fixed batch: one compile); the others get a copy of the first going
        stream's sample (a valid interval and state, so no Newton iteration is spent on
        garbage) and their results are dropped."""
        t0, u0, ta0 = self.last.T
        late = going & ~(t > t0)
        if late.any():
            i = int(np.nonzero(late)[0][0])
            raise DataError(f"monitor: stream {i}: time {t[i]:g} s does not follow {t0[i]:g} s")
        pick = np.where(going, np.arange(self.n), int(np.nonzero(going)[0][0]))
        S, P = self.state[0][pick], self.state[1][pick]
        uu = np.stack([u0, u], 1)[pick]
        tt = np.stack([ta0, ta], 1)[pick] if self.ambient else None
        zz = z[pick]
        s, P, o = self._step(S, P, t0[pick], t[pick], uu, tt, zz, self.noise[pick])
        s, P, o = np.asarray(s), np.asarray(P), np.asarray(o)
        ok = going & np.all(np.isfinite(o), axis=1)
        self.state[0][ok], self.state[1][ok] = s[ok], P[ok]
        self.std[ok] = o[ok, self.n_reported :]
        self.last[ok] = np.stack([t, u, ta], 1)[ok]
        out[ok] = o[ok]
        for i in np.nonzero(going & ~ok)[0]:
            self.failed[i] = t[i]
            self.errors[i] = divergence_message(t[i])

    def _accept(self, i, t, u, ta, s, P, o, out):
        self.state[0][i], self.state[1][i] = s, P
        self.std[i] = o[self.n_reported :]
        if not self.started[i]:
            self.prior_std[i] = self.std[i]
        self.last[i] = t, u, ta
        out[i] = o

    def _check_alarms(self, out):
        """`Monitor._check_alarms` for every stream updated by this sample."""
        done = np.isfinite(out[:, 0])
        p, s = out[:, self._i_p], out[:, len(self.design.reported) + self._i_p]
        ratio = self.std[:, self._i_gas] / self.prior_std[:, self._i_gas]
        known = ratio <= IDENTIFIED_RATIO
        on, raised = alarm_transition(self.alarm_on, p, s, known, self.alarm_threshold)
        self.alarm_on = np.where(done, on, self.alarm_on)
        new = {}
        for i in np.nonzero(done & raised)[0]:
            a = alarm_record(self.last[i, 0], p[i], s[i], self.alarm_threshold)
            self.alarms[i].append(a)
            new[int(i)] = [a]
        return new

    def not_estimable(self, i):
        """`Monitor.not_estimable` of stream i."""
        if not self.started[i]:
            return {}
        return not_estimable(self.design, self.std[i], self.prior_std[i])
