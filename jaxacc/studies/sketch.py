"""Quantiles over many trajectories without keeping them: fixed-grid histograms per time sample.

The Monte Carlo bands (`montecarlo`) add each chunk's successful trajectories to a
`QuantileSketch`; sums of integer counts, minima and maxima do not depend on the order or the
grouping of the chunks, so the bands are the same bits whatever the chunk size, the number of
workers or the order in which their chunks come back.
"""

import numpy as np

from ..physics.gas_spring import is_gas_spring

TRACKED = ("p_gas", "p_hyd", "x", "T_gas")  # trajectories the Monte Carlo bands follow
GAS_SPRING_TRACKED = ("p_gas", "x", "T_gas")  # a gas spring has no p_hyd


def tracked(model):
    """The trajectories the Monte Carlo bands of `model` follow."""
    return GAS_SPRING_TRACKED if is_gas_spring(model) else TRACKED


QUANTILES = (0.05, 0.50, 0.95)
PILOT = 64  # samples whose range fixes the sketch grid
BINS = 256  # bins per time sample inside the grid


class QuantileSketch:
    """Quantiles over samples at each time, from fixed-grid histograms (no samples kept).

    Per tracked variable and time sample, the grid spans the range of the pilot samples (the
    successful ones among the first `PILOT` indices) widened by half that range on each side, in
    `BINS` equal bins, plus one bin below and one above bounded by the exact running minimum and
    maximum. The estimate follows numpy's default (linear) quantile: with n samples,
    h = (n - 1) q, it interpolates between the order statistics of rank floor(h) and
    floor(h) + 1, each taken as the midpoint of the bin that holds it (the extreme ranks as the
    exact min/max). Accepted error: at most half a bin width, (2 x pilot range) / (2 BINS) =
    pilot range / 256, where both order statistics fall inside the grid; up to half the outer
    bin's width otherwise. `tests/test_montecarlo.py` checks this bound against `np.quantile`.
    """

    def __init__(self, lo, hi, n_t, names=TRACKED):
        self.names = tuple(names)
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)  # [V, n_t]
        self.counts = np.zeros((len(self.names), n_t, BINS + 2), np.int32)
        self.mins = np.full((len(self.names), n_t), np.inf)
        self.maxs = np.full((len(self.names), n_t), -np.inf)
        self.n = 0

    @classmethod
    def from_pilot(cls, traj, names=TRACKED):
        """Grid from pilot trajectories `{name: [m, n_t]}` (m >= 1)."""
        stack = np.stack([traj[k] for k in names])  # [V, m, n_t]
        a, b = stack.min(axis=1), stack.max(axis=1)
        span = np.maximum(b - a, 1e-9 * np.maximum(np.abs(b), 1.0))
        return cls(a - 0.5 * span, b + 0.5 * span, stack.shape[2], names)

    @property
    def width(self):
        return (self.hi - self.lo) / BINS

    def binned(self, traj):
        """What `add` counts, for trajectories `{name: [m, n_t]}`: `(bins, mins, maxs)`, the bin
        of every value (`uint16 [V, m, n_t]`, 0 and BINS + 1 the outer bins) and the minimum and
        maximum over the m samples (`[V, n_t]`). Adding these is exact in any order or
        grouping, which is what a checkpoint stores per chunk."""
        stack = np.stack([traj[k] for k in self.names])  # [V, m, n_t]
        idx = np.floor((stack - self.lo[:, None]) / self.width[:, None]).astype(np.int64) + 1
        idx = np.clip(idx, 0, BINS + 1).astype(np.uint16)
        if stack.shape[1] == 0:
            return idx, np.full(self.lo.shape, np.inf), np.full(self.lo.shape, -np.inf)
        return idx, stack.min(axis=1), stack.max(axis=1)

    def add_binned(self, bins, mins, maxs):
        """Count the output of `binned`."""
        m = bins.shape[1]
        if m == 0:
            return
        V, n_t = self.lo.shape
        flat = (np.arange(V)[:, None, None] * n_t + np.arange(n_t)[None, None, :]) * (BINS + 2)
        self.counts += (
            np.bincount((flat + bins).ravel(), minlength=self.counts.size)
            .reshape(self.counts.shape)
            .astype(np.int32)
        )
        self.mins = np.minimum(self.mins, mins)
        self.maxs = np.maximum(self.maxs, maxs)
        self.n += m

    def add(self, traj):
        """Count trajectories `{name: [m, n_t]}` (successful samples only)."""
        self.add_binned(*self.binned(traj))

    def _rank_value(self, r):
        """Estimate of the order statistic of rank r (0-based), [V, n_t]."""
        cum = np.cumsum(self.counts, axis=2)
        b = (cum <= r).sum(axis=2)  # bin holding rank r
        w = self.width
        mid = self.lo + (b - 0.5) * w
        below = 0.5 * (self.mins + self.lo)
        above = 0.5 * (self.hi + self.maxs)
        v = np.where(b == 0, below, np.where(b == BINS + 1, above, mid))
        v = np.clip(v, self.mins, self.maxs)
        if r == 0:
            v = self.mins
        if r == self.n - 1:
            v = self.maxs
        return v

    def quantiles(self, qs=QUANTILES):
        """`[len(qs), V, n_t]`; needs n >= 1."""
        out = []
        for q in qs:
            h = (self.n - 1) * q
            k = int(np.floor(h))
            frac = h - k
            lo = self._rank_value(k)
            hi = self._rank_value(min(k + 1, self.n - 1))
            out.append(lo + frac * (hi - lo))
        return np.stack(out)
