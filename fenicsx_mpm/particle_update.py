"""The commit of a converged (sub)step: reactions, particle state, positions, new cells.

Nothing here changes the problem until every check has passed: particles that left the
mesh are found (and reported, or dropped) before any particle field is overwritten.
"""

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from mpi4py import MPI

import numpy as np

from fenicsx_mpm.boundary import DisplacementBC
from fenicsx_mpm.migration import LostParticlesError
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.subdivision import locate_child

__all__ = ["Resultants", "boundary_reactions", "patch_volumetric_state", "update_particles"]


@dataclass
class Resultants:
    """What each boundary condition carries, by name (the same on every rank).

    Attributes:
        forces: Resultant force (the reaction on the condition), ``shape=(3,)``.
        moments: Moment about the condition's reference point
            (:meth:`~fenicsx_mpm.boundary.DisplacementBC.reference_point`), ``shape=(3,)``.
        points: That reference point, ``shape=(3,)``.
        torques: For conditions with an axis, the moment's component along it.
        axial_forces: For conditions with an axis, the force's component along it.
    """

    forces: dict[str, np.ndarray] = field(default_factory=dict)
    moments: dict[str, np.ndarray] = field(default_factory=dict)
    points: dict[str, np.ndarray] = field(default_factory=dict)
    torques: dict[str, float] = field(default_factory=dict)
    axial_forces: dict[str, float] = field(default_factory=dict)


def boundary_reactions(
    bcs: Sequence[DisplacementBC],
    force: np.ndarray,
    x_nodes: np.ndarray,
    num_owned_nodes: int,
    comm: MPI.Comm,
) -> Resultants:
    """Resultant force and moment on every boundary condition, torque about every axis.

    Args:
        bcs: The boundary conditions.
        force: Out-of-balance force on the local DOFs (the reactions at constrained DOFs).
        x_nodes: Node positions at the end of the step, ``shape=(num_nodes, 3)``.
        num_owned_nodes: Owned nodes of this rank (ghosts are counted by their owners).
        comm: Communicator.

    Returns:
        The resultants by condition name.
    """
    rn = force.reshape(-1, 3)
    out = Resultants()
    for bc in bcs:
        nodes = bc.nodes[bc.nodes < num_owned_nodes]
        point = bc.reference_point()
        f = rn[nodes]
        local = np.concatenate([f.sum(axis=0), np.cross(x_nodes[nodes] - point, f).sum(axis=0)])
        total = comm.allreduce(local, op=MPI.SUM)
        out.forces[bc.name], out.moments[bc.name] = total[:3], total[3:]
        out.points[bc.name] = np.array(point, dtype=np.float64)
        if bc.axis is not None:
            out.torques[bc.name] = float(total[3:] @ bc.axis)
            out.axial_forces[bc.name] = float(total[:3] @ bc.axis)
    return out


def update_particles(
    p: ParticleSet,
    state: dict,
    displacement: np.ndarray,
    *,
    search,
    to_mesh: Callable[[np.ndarray], np.ndarray] | None,
    on_lost: str,
    comm: MPI.Comm,
    timings,
) -> tuple[ParticleSet, np.ndarray, object]:
    """Move the particles by the converged increment and take their new state.

    Args:
        p: Particles at the start of the step (updated in place, or a subset returned).
        state: Converged update in particle order: ``tau``, ``be``, ``eps_p``, ``dFp`` (ΔF̄).
        displacement: Increment at the particles, ``shape=(n, 3)``.
        search: Locator with ``locate(x, cells)`` walking in the initial mesh, or ``None``
            for a grid that follows the body (particles keep their cell and reference
            coordinates).
        to_mesh: Maps current positions at the end of the step to the initial mesh (the
            grid motion's inverse map); ``None`` with ``search=None``.
        on_lost: ``"raise"`` or ``"drop"`` for particles that left the mesh.
        comm: Communicator.
        timings: Where the search time is added.

    Returns:
        The particles, the global ids of those dropped on this rank (``None`` if no rank
        dropped any), and the search result (or ``None``).

    Raises:
        LostParticlesError: If particles left the mesh and ``on_lost == "raise"``; nothing
            has been changed then.
    """
    x_new = p.x + displacement
    F_new = state["dFp"] @ p.F
    lost = np.zeros(len(p), dtype=bool)
    result, dropped = None, None
    if search is not None:
        with timings.measure("search"):
            result = search.locate(to_mesh(x_new), p.cell)
        lost[result.lost] = True
        nlost = comm.allreduce(int(lost.sum()), op=MPI.SUM)
        if nlost and on_lost == "raise":  # before anything is committed
            gids = np.concatenate(comm.allgather(p.gid[lost]))
            raise LostParticlesError(np.sort(gids))
        if nlost:
            warnings.warn(f"dropping {nlost} particles that left the mesh", stacklevel=4)
            dropped = p.gid[lost].copy()

    p.x, p.F = x_new, F_new
    p.be, p.tau, p.eps_p = state["be"], state["tau"], state["eps_p"]
    # The volume follows the step's det ΔF̄, not det F: particles sheared at a rough wall
    # for a long time carry an F stretched by 1e5 and more, whose determinant has no
    # correct digit left (its singular values span 1e16), while ΔF̄ stays well conditioned.
    p.volume = np.linalg.det(state["dFp"]) * p.volume
    if result is not None:
        p.cell, p.xi = np.asarray(result.cells, dtype=np.int32), np.asarray(result.xi)
        inside = p.cell >= 0
        p.child = np.full(len(p), -1, dtype=np.int32)
        p.child[inside] = locate_child(p.xi[inside])
    if np.any(lost):
        p = p.take(~lost)
    return p, dropped, result


def patch_volumetric_state(p: ParticleSet, materials: dict, num_cells: int) -> None:
    """Give the particles of each parent (F̄ patch) the patch's elastic volumetric strain.

    In the F̄-patch method every particle of a patch shares the patch's volume change, so
    without cell crossing all of them carry the same elastic volumetric strain ln Jᵉ (the
    plastic flow is isochoric). A particle that crossed into the patch brings its own; the
    patch's one volumetric mode cannot relax the pressure jump, and Newton stalls. This
    sets ln Jᵉ of every particle to the volume-weighted mean of its patch (bᵉ scaled by
    ``exp(2/3 Δ ln Jᵉ)``, its deviatoric part and ε_p kept) and recomputes τ from bᵉ; the
    total volume is unchanged. Without crossing it changes nothing (to round-off).

    Args:
        p: The particles (every particle in an owned cell; updated in place).
        materials: Material by id (finite-strain, with ``update``).
        num_cells: Number of owned cells.
    """
    if len(p) == 0:
        return
    ln_je = 0.5 * np.log(np.linalg.det(p.be))
    held = np.bincount(p.cell, p.volume, num_cells)
    mean = np.bincount(p.cell, p.volume * ln_je, num_cells) / np.where(held > 0, held, 1.0)
    p.be = p.be * np.exp(2.0 / 3.0 * (mean[p.cell] - ln_je))[:, None, None]
    eye = np.broadcast_to(np.eye(3), p.be.shape)
    for mid, mat in materials.items():  # τ of the new bᵉ: the return map at ΔF = I
        sel = p.material == mid
        if np.any(sel):
            own = {"strength": p.strength[sel]} if mat.accepts_strength else {}
            p.tau[sel] = mat.update(eye[sel], p.be[sel], p.eps_p[sel], tangent=False, **own).tau
