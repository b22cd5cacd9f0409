"""Solving the accumulator: what a simulation returns (`solution`: `Status`, `Settings`,
`Solution`), the implicit solver set-up (`implicit`), `simulate` (`solver`), dense output at the
samples (`dense`), small dense linear algebra without LAPACK calls (`linalg`), energy
bookkeeping (`energy`), design metrics (`metrics`), exported programs (`compiled`) and the
accumulator as a component of a circuit (`component`). Imports only `jaxacc.physics`."""

from .energy import energy_balance as energy_balance
from .implicit import ReverseSafe as ReverseSafe
from .implicit import implicit_solver as implicit_solver
from .solution import STATUS as STATUS
from .solution import Settings as Settings
from .solution import Solution as Solution
from .solution import Status as Status
from .solver import PRIMAL as PRIMAL
from .solver import default_adjoint as default_adjoint
from .solver import shared_simulate as shared_simulate
from .solver import simulate as simulate
