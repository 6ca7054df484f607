"""fenicsx_mpm: implicit, quasi-static, finite-strain material point method on DOLFINx.

The DOLFINx mesh the user gives is the mesh of P2 parents; each parent is one
F̄ patch split into 8 linear children. Material points (particles) carry the
state; a walking search locates them each load step; internal force and the
consistent tangent are UFL forms assembled by DOLFINx into PETSc.

Data flows one way: mesh → particles (:mod:`generation`) → search → constitutive
update (:mod:`materials`) → assembly (:mod:`forms`) → Newton (:mod:`problem`, linear
solves in :mod:`linear_solver`) → particle update → output (:mod:`projection`, :mod:`io`).
"""

from importlib.metadata import PackageNotFoundError, version

# mpi4py must be imported before dolfinx: with the PyPI DOLFINx wheel the
# other order fails to load libmpi.
from mpi4py import MPI  # noqa: F401  (import order matters)

from fenicsx_mpm import checkpoint, meshes, pile_mesh
from fenicsx_mpm.boundary import (
    DisplacementBC,
    fixed,
    prescribed,
    prescribed_displacement,
    prescribed_rotation,
    rotation_matrix,
)
from fenicsx_mpm.checkpoint import CheckpointError
from fenicsx_mpm.generation import create_particles, particle_rule
from fenicsx_mpm.io import MeshWriter, ParticleWriter
from fenicsx_mpm.materials import (
    ConstitutiveUpdate,
    HenckyElastic,
    HenckyVonMises,
    LinearElastic,
    Material,
)
from fenicsx_mpm.migration import LostParticlesError, migrate_particles
from fenicsx_mpm.motion import RigidRotation
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.problem import ConvergenceError, MPMProblem, NewtonHistory, StepResult
from fenicsx_mpm.projection import project_dg0, project_p1
from fenicsx_mpm.search import (
    RigidMotion,
    SearchResult,
    WalkingSearch,
    build_neighbour_table,
    create_search,
)

try:
    __version__ = version("fenicsx_mpm")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"

__all__ = [
    "CheckpointError",
    "ConstitutiveUpdate",
    "ConvergenceError",
    "DisplacementBC",
    "HenckyElastic",
    "HenckyVonMises",
    "LinearElastic",
    "LostParticlesError",
    "MPMProblem",
    "Material",
    "MeshWriter",
    "NewtonHistory",
    "ParticleSet",
    "ParticleWriter",
    "RigidMotion",
    "RigidRotation",
    "SearchResult",
    "StepResult",
    "WalkingSearch",
    "__version__",
    "build_neighbour_table",
    "checkpoint",
    "create_particles",
    "create_search",
    "fixed",
    "meshes",
    "migrate_particles",
    "particle_rule",
    "pile_mesh",
    "prescribed",
    "prescribed_displacement",
    "prescribed_rotation",
    "project_dg0",
    "project_p1",
    "rotation_matrix",
]
