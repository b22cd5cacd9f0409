"""Solving the accumulator: the solution types and status (`solver`), the implicit solver set-up
and `simulate`, dense output at the samples (`dense`), small dense linear algebra without LAPACK
calls (`linalg`), design metrics (`metrics`), exported programs (`compiled`) and the
accumulator as a component of a circuit (`component`). Imports only `jaxacc.physics`."""

from .solver import STATUS as STATUS
from .solver import Settings as Settings
from .solver import Solution as Solution
from .solver import Status as Status
from .solver import default_adjoint as default_adjoint
from .solver import energy_balance as energy_balance
from .solver import implicit_solver as implicit_solver
from .solver import simulate as simulate
