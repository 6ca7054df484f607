"""The free-DOF solver's reuse of old factors, against a fresh factorisation of each matrix.

A Newton step refills the same sparsity pattern with a changed tangent. The default
solver (GMRES with MUMPS LU) preconditions later iterates with the factors of an earlier
one; the answers must be those of a factorisation of each matrix (to the Krylov
tolerance), whether the old factors held, failed and were replaced, or were skipped where
they had lost before.
"""

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest

import dolfinx
import dolfinx.fem.petsc
import ufl

import fenicsx_mpm.linear_solver as ls
from fenicsx_mpm.linear_solver import DEFAULT_PETSC_OPTIONS, FreeDofSolver

COMM = MPI.COMM_WORLD


class Elasticity:
    """Linear elasticity on a cube, clamped at x = 0, with a stiffness field to change."""

    def __init__(self, n: int = 6):
        msh = dolfinx.mesh.create_unit_cube(COMM, n, n, n)
        self.V = dolfinx.fem.functionspace(msh, ("Lagrange", 1, (3,)))
        self.k = dolfinx.fem.Function(dolfinx.fem.functionspace(msh, ("DG", 0)))
        self.k.x.array[:] = 1.0
        u, v = ufl.TrialFunction(self.V), ufl.TestFunction(self.V)
        eps = lambda w: ufl.sym(ufl.grad(w))  # noqa: E731
        a = self.k * (2.0 * ufl.inner(eps(u), eps(v)) + ufl.div(u) * ufl.div(v)) * ufl.dx
        self.form = dolfinx.fem.form(a)
        self.K = dolfinx.fem.petsc.create_matrix(self.form)
        # The free DOFs: every component of the nodes off the clamped face.
        msh.topology.create_connectivity(2, 3)
        facets = dolfinx.mesh.locate_entities_boundary(msh, 2, lambda x: np.isclose(x[0], 0.0))
        clamped = dolfinx.fem.locate_dofs_topological(self.V, 2, facets)
        owned = self.V.dofmap.index_map.size_local
        free_nodes = np.setdiff1d(np.arange(owned), clamped)
        self.free_local = (3 * free_nodes[:, None] + np.arange(3)).ravel().astype(np.int32)
        first = self.V.dofmap.index_map.local_range[0]
        self.is_free = PETSc.IS().createGeneral(
            (3 * first + self.free_local).astype(PETSc.IntType), comm=COMM
        )
        self.nodes = self.V.tabulate_dof_coordinates()
        self.cells = msh.topology.index_map(3).size_local

    def assemble(self, softened: float, fraction: float) -> PETSc.Mat:
        """The matrix with the stiffness of the first ``fraction`` of cells scaled."""
        self.k.x.array[:] = 1.0
        self.k.x.array[: int(fraction * self.cells)] = softened
        self.K.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(self.K, self.form)
        self.K.assemble()
        return self.K

    def exact(self, rhs: np.ndarray) -> np.ndarray:
        """A fresh MUMPS factorisation of the free block of the current matrix."""
        Kff = self.K.createSubMatrix(self.is_free, self.is_free)
        ksp = PETSc.KSP().create(COMM)
        ksp.setOperators(Kff)
        ksp.setType("preonly")
        ksp.getPC().setType("lu")
        ksp.getPC().setFactorSolverType("mumps")
        b, x = Kff.createVecs()
        b.array[:] = rhs
        ksp.solve(b, x)
        out = x.array.copy()
        for obj in (ksp, Kff, b, x):
            obj.destroy()
        return out


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    num = COMM.allreduce(float(np.sum((a - b) ** 2)))
    return np.sqrt(num / COMM.allreduce(float(np.sum(b**2))))


@pytest.fixture
def reuse_always(monkeypatch):
    """Old factors allowed up to GMRES's limit, whatever MUMPS's counts say of this size."""
    monkeypatch.setattr(ls, "break_even_iterations", lambda factor: 40.0)


def test_old_factors_give_the_answer_of_fresh_ones_and_save_factorisations(reuse_always):
    prob = Elasticity()
    rng = np.random.default_rng(3 + COMM.rank)
    rhs = rng.standard_normal(prob.free_local.size)
    solver = FreeDofSolver(COMM, DEFAULT_PETSC_OPTIONS, prefix="test_reuse_")
    # A step's iterates: the tangent softens in a growing part of the soil.
    for softened, fraction in [(1.0, 0.0), (0.7, 0.1), (0.6, 0.15), (0.6, 0.16)]:
        K = prob.assemble(softened, fraction)
        solver.set_operator(K, prob.is_free, prob.free_local, prob.nodes)
        x = solver.solve(rhs)
        assert _rel(x, prob.exact(rhs)) < 1e-5
    assert solver.solves == 4
    assert solver.factorisations == 1  # the first iterate's factors served all four
    assert solver.ksp_iterations > 4  # the later solves iterated on the new matrices
    solver.release()


def test_factors_that_no_longer_precondition_are_replaced(reuse_always, monkeypatch):
    prob = Elasticity()
    rhs = np.ones(prob.free_local.size)
    solver = FreeDofSolver(COMM, DEFAULT_PETSC_OPTIONS, prefix="test_refactor_")
    monkeypatch.setattr(ls, "break_even_iterations", lambda factor: 3.0)
    # The second matrix is a thousand times softer in half the cube: three iterations with
    # the first one's factors cannot solve it, so it is factorised and solved afresh.
    for softened, fraction in [(1.0, 0.0), (1e-3, 0.5), (1e-3, 0.5)]:
        solver.set_operator(prob.assemble(softened, fraction), prob.is_free, prob.free_local,
                            prob.nodes)  # fmt: skip
        assert _rel(solver.solve(rhs), prob.exact(rhs)) < 1e-5
    assert solver.factorisations == 2  # the first, and the second's (then reused by the third)
    assert solver._credit[1] < 0  # reuse lost at the second solve of a step ...
    solver.release()
    for _step in range(3):  # ... so the next steps factorise there without trying
        for softened, fraction in [(1.0, 0.0), (1e-3, 0.5)]:
            solver.set_operator(prob.assemble(softened, fraction), prob.is_free,
                                prob.free_local, prob.nodes)  # fmt: skip
            assert _rel(solver.solve(rhs), prob.exact(rhs)) < 1e-5
        solver.release()
    assert solver.factorisations == 2 + 2 * 3
    assert solver.ksp_iterations < 3 * 3 + 3 + 2 * 3 + 3  # no failed attempt among them


def test_a_factorisation_per_solve_when_asked(reuse_always):
    prob = Elasticity(n=4)
    rhs = np.ones(prob.free_local.size)
    solver = FreeDofSolver(COMM, ls.NAMED_SOLVERS["direct_each"], prefix="test_each_")
    for fraction in (0.0, 0.2, 0.4):
        solver.set_operator(prob.assemble(0.5, fraction), prob.is_free, prob.free_local,
                            prob.nodes)  # fmt: skip
        assert _rel(solver.solve(rhs), prob.exact(rhs)) < 1e-10
    assert solver.factorisations == 3
    solver.release()


def test_mumps_counts_give_a_break_even_of_factorisation_over_solve():
    prob = Elasticity(n=8)
    solver = FreeDofSolver(COMM, DEFAULT_PETSC_OPTIONS, prefix="test_counts_")
    solver.set_operator(prob.assemble(1.0, 0.0), prob.is_free, prob.free_local, prob.nodes)
    solver.solve(np.ones(prob.free_local.size))
    factor = solver.ksp.getPC().getFactorMatrix()
    flops, entries = factor.getMumpsRinfog(3), factor.getMumpsInfog(29)
    entries = -1e6 * entries if entries < 0 else entries
    worth = ls.break_even_iterations(factor)
    assert flops > 0 and entries > 0
    assert worth == pytest.approx(flops / (4 * entries) / ls.TRIANGULAR_SLOWDOWN)
    # The factorisation of a 3D problem costs more than a solve with its factors.
    assert flops > 4 * entries
    solver.release()


def test_a_solve_with_old_factors_stops_once_too_slow_to_converge_in_time():
    rtol, max_it = 1e-6, 20
    # On the geometric path to rtol at the last allowed iteration: go on.
    assert not ls.reuse_convergence_test(10, 1e-3, 1.0, rtol, max_it)
    # Judged only from the third iteration on.
    assert not ls.reuse_convergence_test(2, 0.99, 1.0, rtol, max_it)
    # Barely moving by the fifth: stop (the path is at 0.03 there, with slack 0.3).
    assert ls.reuse_convergence_test(5, 0.9, 1.0, rtol, max_it)
    assert not ls.reuse_convergence_test(5, 0.2, 1.0, rtol, max_it)
