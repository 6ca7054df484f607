"""One small-strain MPM step against plain DOLFINx FE: the cantilever block and its cases.

A block [0, L] × [0, 1] × [0, 1] of linear elastic material, fixed at x = 0, loaded by
gravity and a prescribed u_y at x = L. :class:`Cantilever` solves it with DOLFINx FE in the
vector P1-iso-P2 space with the exact per-child rule, and as one MPM load step (grid reset,
formulation F) with any particles; :func:`compare` measures the MPM's departure from FE for
each case: particles at the child centroids (the FE rule itself: round-off), other rules,
and centroid particles moved by a smooth field (:func:`moved_particles`).
"""

import warnings

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import ufl

from fenicsx_mpm.boundary import fixed, prescribed_displacement
from fenicsx_mpm.forms import iso_element
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import LinearElastic
from fenicsx_mpm.migration import migrate_particles
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.problem import ConvergenceError, MPMProblem
from fenicsx_mpm.search import create_search
from fenicsx_mpm.subdivision import child_quadrature, locate_child


class Cantilever:
    """The block, its FE solution, and the same problem as one MPM step.

    Args:
        comm: The communicator of the mesh.
        length: L.
        cells: Parents per direction, three counts.
        material: The (small-strain) material.
        rho: Density.
        g: Gravity, ``shape=(3,)``.
        tip: Prescribed u_y at x = L.

    Attributes:
        msh: The box mesh.
        V: The iso space.
        u_fe: The FE solution (named ``u_fe``).
    """

    def __init__(self, comm, length, cells, material: LinearElastic, rho, g, tip):
        self.comm, self.length, self.cells = comm, length, list(cells)
        self.material, self.rho, self.g, self.tip = material, rho, np.asarray(g, float), tip
        self.msh = msh = dolfinx.mesh.create_box(
            comm, [[0.0, 0.0, 0.0], [length, 1.0, 1.0]], cells, dolfinx.mesh.CellType.tetrahedron
        )
        fdim = msh.topology.dim - 1
        self.left = dolfinx.mesh.locate_entities_boundary(
            msh, fdim, lambda x: np.isclose(x[0], 0.0)
        )
        self.right = dolfinx.mesh.locate_entities_boundary(
            msh, fdim, lambda x: np.isclose(x[0], length)
        )
        # The iso element with basix's exact rule for it (one point per child centroid,
        # weight 1/48): without it FFCx would take one point per parent, wrong for a
        # piecewise-linear basis.
        pts, wts = child_quadrature()
        md = {"quadrature_rule": "custom", "quadrature_points": pts, "quadrature_weights": wts}
        dx = ufl.dx(metadata=md)
        self.V = V = dolfinx.fem.functionspace(msh, iso_element())
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)

        def eps(w):
            return ufl.sym(ufl.grad(w))

        def sigma(w):
            return material.lmbda * ufl.tr(eps(w)) * ufl.Identity(3) + 2.0 * material.mu * eps(w)

        a = ufl.inner(sigma(u), eps(v)) * dx
        L = ufl.inner(dolfinx.fem.Constant(msh, rho * self.g), v) * dx
        Vy = V.sub(1)
        bcs = [
            dolfinx.fem.dirichletbc(
                np.zeros(3), dolfinx.fem.locate_dofs_topological(V, fdim, self.left), V
            ),
            dolfinx.fem.dirichletbc(
                tip, dolfinx.fem.locate_dofs_topological(Vy, fdim, self.right), Vy
            ),
        ]
        options = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
        problem = dolfinx.fem.petsc.LinearProblem(
            a, L, bcs=bcs, petsc_options_prefix="fe_", petsc_options=options
        )
        self.u_fe = problem.solve()
        self.u_fe.name = "u_fe"
        self.owned = V.dofmap.index_map.size_local * 3

    def mpm_step(self, particles: ParticleSet) -> tuple[np.ndarray | None, int]:
        """Δu of one MPM step (local DOFs, ``None`` if it failed) and the particles lost.

        ``LinearElastic`` makes the solver use linearised kinematics; with the grid reset
        one step from the unstressed state is the linear problem, solved by Newton.
        Particles that leave the mesh when the positions are updated are dropped (after
        the solve) and counted.
        """
        prob = MPMProblem(
            self.msh,
            particles,
            self.material,
            formulation="F",
            mesh_motion="reset",
            gravity=self.g,
            petsc_options_prefix="mpm_fe_",
            on_lost="drop",
        )
        prob.set_bcs(
            [
                fixed(prob.V, self.left, name="left"),
                prescribed_displacement(
                    prob.V, self.right, [0.0, self.tip, 0.0], components=[1], name="tip"
                ),
            ]
        )
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # lost particles are counted below
                prob.solve_step()
        except (ConvergenceError, RuntimeError) as err:
            if self.comm.rank == 0:
                print(f"MPM step failed: {err}")
            return None, 0
        lost = self.comm.allreduce(sum(len(g) for g in prob.lost_gids))
        return prob.last_increment.copy(), lost

    def rel_difference(self, du: np.ndarray | None) -> float | None:
        """‖Δu − u_FE‖ / ‖u_FE‖ over the owned DOFs of all ranks (``None`` for ``None``)."""
        if du is None:
            return None
        ufe = self.u_fe.x.array[: self.owned]
        d = du[: self.owned] - ufe
        sq = self.comm.allreduce(np.array([d @ d, ufe @ ufe]))
        return float(np.sqrt(sq[0] / sq[1]))

    def max_displacement(self, du: np.ndarray | None) -> float | None:
        """Largest nodal displacement magnitude over all ranks (``None`` for ``None``)."""
        if du is None:
            return None
        m = np.linalg.norm(du[: self.owned].reshape(-1, 3), axis=1).max(initial=0.0)
        return float(self.comm.allreduce(m, op=MPI.MAX))


def moved_particles(scene: Cantilever, shift: float) -> ParticleSet:
    """Centroid particles moved by s(x) = a h sin(πx/L) sin(πy) sin(πz) (1, 0.7, −0.5).

    ``a = shift``, h the cell size along x; s vanishes on the boundary, so no particle leaves
    the block. The walking search finds their cells, the particles go to the ranks owning
    them and their children are recomputed; volumes and masses are kept.
    """
    msh, L = scene.msh, scene.length
    p = create_particles(msh, "child-centroid", density=scene.rho)
    h = L / scene.cells[0]
    x = p.x
    bump = np.sin(np.pi * x[:, 0] / L) * np.sin(np.pi * x[:, 1]) * np.sin(np.pi * x[:, 2])
    p.x = x + shift * h * bump[:, None] * np.array([1.0, 0.7, -0.5])
    result = create_search(msh).locate(p.x, p.cell)
    p = migrate_particles(msh, p, result)
    p.child = locate_child(p.xi).astype(np.int32)
    return p


def compare(scene: Cantilever, rules: list[str], shifts: list[float]) -> dict:
    """One MPM step for each case against the FE solution (collective).

    The cases are ``"child-centroid"``, ``"rule:<name>"`` per rule and ``"moved:<shift>"``
    per shift (:func:`moved_particles`).

    Returns:
        ``{"increments", "differences", "max_displacement", "num_particles", "num_lost"}``,
        each ``{case: value}``: Δu (local DOFs, ``None`` if the step failed), the relative
        difference from FE, the largest nodal |Δu|, the particles, the particles lost.
    """
    cases = {"child-centroid": create_particles(scene.msh, "child-centroid", density=scene.rho)}
    for rule in rules:
        cases[f"rule:{rule}"] = create_particles(scene.msh, rule, density=scene.rho)
    for s in shifts:
        cases[f"moved:{s:g}"] = moved_particles(scene, s)
    out = {k: {} for k in ("increments", "differences", "max_displacement", "num_particles")}
    out["num_lost"] = {}
    for name, particles in cases.items():
        out["num_particles"][name] = scene.comm.allreduce(len(particles))
        du, out["num_lost"][name] = scene.mpm_step(particles)
        out["increments"][name] = du
        out["differences"][name] = scene.rel_difference(du)
        out["max_displacement"][name] = scene.max_displacement(du)
    return out
