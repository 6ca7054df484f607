"""fenicsx_mpm: implicit, quasi-static, finite-strain material point method on DOLFINx.

The DOLFINx mesh the user gives is the mesh of P2 parents; each parent is one
F̄ patch split into 8 linear children. Material points (particles) carry the
state; a walking search locates them each load step; internal force and the
consistent tangent are UFL forms assembled by DOLFINx into PETSc.

Data flows one way: mesh → particles (:mod:`generation`) → search → constitutive
update (:mod:`materials`) → assembly (:mod:`forms`) → Newton (:mod:`problem`, linear
solves in :mod:`linear_solver`) → particle update → output (:mod:`projection`, :mod:`io`).
"""

import importlib
import warnings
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
    prescribed_motion,
    prescribed_rotation,
)
from fenicsx_mpm.checkpoint import CheckpointError
from fenicsx_mpm.forms import displacement_space
from fenicsx_mpm.generation import create_particles, particle_rule
from fenicsx_mpm.io import MeshWriter, ParticleWriter
from fenicsx_mpm.loads import pressure, traction
from fenicsx_mpm.materials import HenckyElastic, HenckyVonMises, LinearElastic, Material
from fenicsx_mpm.migration import LostParticlesError
from fenicsx_mpm.motion import GridMotion, RigidBodyMotion, RigidGrid, RigidRotation, ZonedGrid
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.problem import ConvergenceError, MPMProblem, NewtonHistory, StepResult
from fenicsx_mpm.projection import project_dg0, project_p1
from fenicsx_mpm.step_control import AdaptiveSteps, FixedSteps, solve_to

try:
    __version__ = version("fenicsx_mpm")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0"

__all__ = [
    "AdaptiveSteps",
    "CheckpointError",
    "ConvergenceError",
    "DisplacementBC",
    "FixedSteps",
    "GridMotion",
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
    "RigidBodyMotion",
    "RigidGrid",
    "RigidRotation",
    "StepResult",
    "ZonedGrid",
    "__version__",
    "checkpoint",
    "create_particles",
    "displacement_space",
    "fixed",
    "meshes",
    "particle_rule",
    "pile_mesh",
    "prescribed",
    "prescribed_displacement",
    "prescribed_motion",
    "prescribed_rotation",
    "pressure",
    "project_dg0",
    "project_p1",
    "solve_to",
    "traction",
]

# Internals that were once exported here: still importable, from their modules preferably.
_MOVED = {
    "ConstitutiveUpdate": "fenicsx_mpm.materials",
    "RigidMotion": "fenicsx_mpm.search",
    "SearchResult": "fenicsx_mpm.search",
    "WalkingSearch": "fenicsx_mpm.search",
    "build_neighbour_table": "fenicsx_mpm.search",
    "create_search": "fenicsx_mpm.search",
    "migrate_particles": "fenicsx_mpm.migration",
    "rotation_matrix": "fenicsx_mpm.boundary",
}


def __getattr__(name: str):
    if name in _MOVED:
        warnings.warn(
            f"fenicsx_mpm.{name} is deprecated: import it from {_MOVED[name]}",
            DeprecationWarning,
            stacklevel=2,
        )
        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module 'fenicsx_mpm' has no attribute {name!r}")
