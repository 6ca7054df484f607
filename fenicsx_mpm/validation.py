"""Checks of the problem's arguments, made before any work is done.

Each returns or raises with a message that names the argument and the problem, so a bad
input is refused before forms are compiled or a load step starts.
"""

from collections.abc import Mapping

from petsc4py import PETSc

import numpy as np

from fenicsx_mpm.materials import Material
from fenicsx_mpm.particles import ParticleSet

__all__ = ["check_petsc_options", "checked_materials", "is_number", "particle_errors"]


def is_number(value) -> bool:
    """Whether ``value`` is a real number (a bool is not)."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


# Preconditioners with which a single application (ksp_type "preonly") solves the system.
_DIRECT_PCS = ("lu", "cholesky", "qr", "redundant", "telescope", "mg", "gamg", "fieldsplit")


def check_petsc_options(options) -> None:
    """Refuse PETSc options that name no solver, preconditioner or factor package.

    Types are checked by setting them on throwaway objects, so what counts is what this
    PETSc build has (the PyPI wheel has no hypre); a misspelt type would otherwise surface
    only inside the first linear solve, as a PETSc error code.
    """
    if options is None:
        return
    if not isinstance(options, Mapping):
        raise ValueError(
            f"MPMProblem: petsc_options must be a dict of option names and values, got "
            f"{type(options).__name__}"
        )
    for key, value in options.items():
        if not isinstance(key, str) or not key or key.startswith("-"):
            raise ValueError(
                f"MPMProblem: petsc_options keys are option names without the leading '-', "
                f"got {key!r}"
            )
        if is_number(value) and not np.isfinite(value):
            raise ValueError(f"MPMProblem: petsc_options[{key!r}] is not finite: {value!r}")
    for key, make, what in (
        ("ksp_type", PETSc.KSP, "Krylov solver (KSP)"),
        ("pc_type", PETSc.PC, "preconditioner (PC)"),
    ):
        if key not in options:
            continue
        obj = make().create(PETSc.COMM_SELF)
        try:
            obj.setType(str(options[key]))
        except PETSc.Error:
            raise ValueError(
                f"MPMProblem: petsc_options[{key!r}] = {options[key]!r} names no {what} of this "
                "PETSc build"
            ) from None
        finally:
            obj.destroy()
    package = options.get("pc_factor_mat_solver_type")
    if package is not None and str(package) != "petsc":
        if not PETSc.Sys.hasExternalPackage(str(package)):
            raise ValueError(
                f"MPMProblem: petsc_options['pc_factor_mat_solver_type'] = {package!r} names no "
                "factorisation package of this PETSc build (e.g. 'mumps', 'petsc')"
            )
    if str(options.get("ksp_type")) == "preonly":
        pc = options.get("pc_type")
        if pc is None or str(pc) not in _DIRECT_PCS:
            raise ValueError(
                f"MPMProblem: petsc_options: ksp_type 'preonly' with pc_type {pc!r} applies "
                "the preconditioner once and solves nothing: use pc_type 'lu' (or a Krylov "
                "ksp_type such as 'gmres')"
            )


def checked_materials(material) -> dict:
    """The materials by id, each refused unless a :class:`Material`."""
    materials = material if isinstance(material, dict) else {0: material}
    if not materials:
        raise ValueError("MPMProblem: material: no material given")
    for key, m in materials.items():
        if isinstance(key, bool) or not isinstance(key, (int, np.integer)):
            raise ValueError(f"MPMProblem: material ids must be integers, got {key!r}")
        if not isinstance(m, Material):
            raise ValueError(
                f"MPMProblem: material {key} must be a Material (e.g. HenckyVonMises), got {m!r}"
            )
    return {int(k): m for k, m in materials.items()}


def particle_errors(p: ParticleSet) -> list[str]:
    """What is wrong with the values of this rank's particles (empty if nothing).

    Every float field must be finite, the volumes and ``det F`` positive, the masses
    non-negative and the children in 0..7.
    """
    errors = []
    for name, a in p.arrays().items():
        if np.issubdtype(a.dtype, np.floating) and not np.all(np.isfinite(a)):
            bad = int(np.count_nonzero(~np.isfinite(a).reshape(len(p), -1).all(axis=1)))
            errors.append(f"{name} has non-finite values (NaN or inf) at {bad} particles")
    if errors:
        return errors
    for name in ("volume0", "volume"):
        if np.any(getattr(p, name) <= 0.0):
            errors.append(f"{name} must be > 0 (found {np.min(getattr(p, name)):g})")
    if np.any(p.strength <= 0.0):
        errors.append(f"strength must be > 0 (found {np.min(p.strength):g})")
    if np.any(p.mass < 0.0):
        errors.append(f"mass must be ≥ 0 (found {np.min(p.mass):g})")
    if len(p) and np.any(np.linalg.det(p.F) <= 0.0):
        errors.append("det F must be > 0 (an inverted deformation gradient)")
    if np.any((p.child < 0) | (p.child > 7)):
        errors.append("child must be in 0..7")
    return errors
