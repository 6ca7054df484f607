"""fenicsx_mpm: implicit, quasi-static, finite-strain material point method on DOLFINx.

The DOLFINx mesh the user gives is the mesh of P2 parents; each parent is one
F̄ patch split into 8 linear children. Material points (particles) carry the
state; a walking search locates them each load step; internal force and the
consistent tangent are UFL forms assembled by DOLFINx into PETSc.
"""

# mpi4py must be imported before dolfinx: with the PyPI DOLFINx wheel the
# other order fails to load libmpi.
from importlib.metadata import PackageNotFoundError, version

from mpi4py import MPI  # noqa: F401  (import order matters)

try:
    __version__ = version("fenicsx_mpm")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"

__all__ = ["__version__"]
