"""Free parameters by dotted key and the unconstrained space the optimiser works in.

Each free key gets a transform `x = forward(u)` from an unconstrained, O(1)-scaled variable u
to the natural value x, chosen from the config schema's bounds (`jaxacc.io.schema.SCHEMA`):

- both bounds known (e.g. `geometry.inclination` in [-pi/2, pi/2], `initial.position` in
  [0, stroke]): logistic, x = lo + (hi - lo) sigmoid(u);
- positive (every physical constant with a lower bound 0): log, x = x0 exp(u), so u is the
  relative change and the optimiser cannot cross zero;
- otherwise (or a non-negative one that starts at 0): affine, x = x0 + s u with s = |x0| or 1.

`FIT_BOUNDS` narrows the schema's range for a fit where the schema's range contains a
degenerate limit: the Stribeck velocity v_S of LuGre (paper eq. 10) turns the Stribeck curve into
the constant F_S as v_S -> infinity, a minimum the optimiser can run off to (seen: v_S = 2170 m/s
for a truth of 3 mm/s). It is fitted in (0, 0.1] m/s, the range of Stribeck velocities reported
for lubricated seals (1e-5 ... 1e-1 m/s, Armstrong-Helouvry et al. 1994), by the logistic
transform, which is log-like near 0 (x ~ hi e^u) and saturates at the cap; an estimate at the cap
is reported as sitting at a bound.
"""

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxacc.errors import ConfigError
from jaxacc.io.config import require_active
from jaxacc.io.schema import key_spec
from jaxacc.physics import parameters as P

FIT_BOUNDS = {"friction.stribeck_velocity": (0.0, 0.1)}  # [m/s]; see the module docstring


@dataclass(frozen=True)
class Transform:
    """x = forward(u) for one parameter: kind 'log', 'logit' or 'affine'."""

    kind: str
    ref: float  # x0 for 'log', offset for 'affine', lower bound for 'logit'
    scale: float  # 1 for 'log', the step for 'affine', hi - lo for 'logit'

    def forward(self, u):
        if self.kind == "log":
            return self.ref * jnp.exp(u)
        if self.kind == "logit":
            return self.ref + self.scale * jax.nn.sigmoid(u)
        return self.ref + self.scale * u

    def inverse(self, x):
        x = float(x)
        if self.kind == "log":
            return math.log(x / self.ref)
        if self.kind == "logit":
            f = (x - self.ref) / self.scale
            return math.log(f / (1.0 - f))
        return (x - self.ref) / self.scale


def transform_for(params, key) -> Transform:
    """The transform of the free parameter `key`, starting from its value in `params`."""
    x0 = float(P.get(params, key))
    spec = key_spec(key)
    lo = hi = None
    if spec is not None:
        lo = spec.low if spec.low is not None else spec.low_inclusive
        hi = spec.high_inclusive
    if key == "initial.position":
        hi = float(params.geometry.stroke)
    lo, hi = FIT_BOUNDS.get(key, (lo, hi))
    if lo is not None and hi is not None:
        if not lo < x0 < hi:
            raise ConfigError(
                f"{key}: initial value {x0:g} must lie inside ({lo:g}, {hi:g}) to be fitted"
            )
        return Transform("logit", lo, hi - lo)
    if lo == 0.0 and x0 > 0.0:
        return Transform("log", x0, 1.0)
    return Transform("affine", x0, abs(x0) or 1.0)


def natural(keys, transforms, u):
    """`{key: x}` (traceable) from the unconstrained vector u, entry i by `transforms[i]`."""
    return {k: tr.forward(u[i]) for i, (k, tr) in enumerate(zip(keys, transforms, strict=True))}


class FreeParameters:
    """The free keys of a fit, their transforms and the map u -> natural values."""

    def __init__(self, params, keys, model=None):
        keys = list(keys)
        if not keys:
            raise ConfigError("--free: give at least one dotted key")
        for k in keys:
            if model is None:
                P.get(params, k)  # names the key if it is not a parameter
            else:
                require_active(model, params, k, "--free")
        if len(set(keys)) != len(keys):
            raise ConfigError("--free: a key appears twice")
        self.keys = keys
        self.initial = {k: float(P.get(params, k)) for k in keys}
        self.transforms = [transform_for(params, k) for k in keys]

    def __len__(self):
        return len(self.keys)

    def natural(self, u):
        """`{key: x}` (traceable) from the unconstrained vector u."""
        return natural(self.keys, self.transforms, u)

    def natural_array(self, u):
        return np.array([float(v) for v in self.natural(jnp.asarray(u)).values()])

    def unconstrained(self, values):
        """u from `{key: x}` (defaults: the initial values)."""
        values = {**self.initial, **(values or {})}
        pairs = zip(self.keys, self.transforms, strict=True)
        return np.array([tr.inverse(values[k]) for k, tr in pairs])

    def jacobian_diag(self, u):
        """dx/du for each parameter at u (for mapping covariances to natural units)."""
        u = jnp.asarray(u, float)
        return np.array([float(jax.grad(tr.forward)(u[i])) for i, tr in enumerate(self.transforms)])
