"""The linear solves of a Newton step, on the free DOFs only (PETSc KSP).

A load step assembles the tangent on all DOFs; only the free ones (nodes of children
holding particles, minus constrained components) are unknowns. :class:`FreeDofSolver`
extracts that sub-matrix once per (sub)step and refills it in place at every Newton
iteration, so a direct factorisation keeps its symbolic analysis (same pattern) within
the step. MUMPS LU is the default; with ``pc_type = gamg`` the operator is taken on every
component of the free nodes (block size 3, the constrained components as decoupled rows)
and the six rigid-body modes of these nodes are given as the near-nullspace.
"""

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

__all__ = [
    "DEFAULT_PETSC_OPTIONS",
    "DIRECT_MAX_DOFS",
    "ITERATIVE_PETSC_OPTIONS",
    "FreeDofSolver",
    "LinearSolveError",
    "default_petsc_options",
]

DEFAULT_PETSC_OPTIONS: dict[str, str] = {
    "ksp_type": "preonly",
    "pc_type": "lu",
    "pc_factor_mat_solver_type": "mumps",
}
"""Options of the default solver up to :data:`DIRECT_MAX_DOFS`: MUMPS LU."""

ITERATIVE_PETSC_OPTIONS: dict[str, object] = {
    "ksp_type": "gmres",
    "ksp_rtol": 1e-4,
    "ksp_max_it": 2000,
    "ksp_gmres_restart": 200,
    "pc_type": "gamg",
    "pc_gamg_threshold": 0.01,
    "pc_gamg_agg_nsmooths": 0,
    "pc_gamg_reuse_interpolation": True,
    "mg_levels_ksp_type": "chebyshev",
    "mg_levels_pc_type": "sor",
}
"""GMRES + GAMG with the rigid-body near-nullspace, the default above :data:`DIRECT_MAX_DOFS`.

Unsmoothed aggregation with Chebyshev/SOR smoothing holds on a perfectly plastic band,
where smoothed aggregation with Jacobi smoothing needed 3× its elastic iterations; the
Newton correction is solved to 1e-4 (the Newton tolerance is on the out-of-balance force:
the paper-scale vane takes the same Newton solves and torques as with MUMPS). Measured in
``bench/README.md``."""

DIRECT_MAX_DOFS = 400_000
"""Above this many DOFs the default is the iterative solver.

Measured on a 24 GB machine (``bench/README.md``): MUMPS needed 14.9 GB at 350 k DOFs and its
time per solve grows with slope 1.4, GAMG's with 1.1; on a plastic band (the vane, 58 k DOFs)
GAMG takes 1.4 (1 rank) and 1.0 (2 ranks) of MUMPS's time per solve. So MUMPS stays the default
while its factors fit in memory, and GAMG takes over where they would not."""


def default_petsc_options(num_dofs: int) -> dict:
    """The default solver's options for a problem of ``num_dofs`` (global) DOFs."""
    return dict(DEFAULT_PETSC_OPTIONS if num_dofs <= DIRECT_MAX_DOFS else ITERATIVE_PETSC_OPTIONS)


class LinearSolveError(RuntimeError):
    """The KSP did not converge (a negative PETSc converged reason)."""


class FreeDofSolver:
    """Solves ``K_ff δ = b`` on the free DOFs of the current (sub)step.

    Args:
        comm: Communicator of the problem.
        petsc_options: PETSc options (default: :func:`default_petsc_options` of
            ``num_dofs``).
        prefix: Options prefix of the KSP.
        num_dofs: Global DOFs of the problem, for the default solver.
    """

    def __init__(
        self,
        comm: MPI.Comm,
        petsc_options: dict | None = None,
        prefix: str = "mpm_",
        num_dofs: int = 0,
    ):
        self.comm = comm
        opts = default_petsc_options(num_dofs) if petsc_options is None else dict(petsc_options)
        self.ksp = PETSc.KSP().create(comm)
        self.ksp.setOptionsPrefix(prefix)
        # Like DOLFINx's problems: the options are this solver's, not the next one's. They
        # are put back for each set-up (GAMG reads its levels' options only then).
        self._prefix, self._opts = prefix, opts
        self._insert_options()
        self.ksp.setFromOptions()
        self._remove_options()
        # The rigid-body modes go to the preconditioner actually in use (options given
        # under the prefix on the command line count too); GAMG also gets whole nodes.
        self._near_nullspace = self.ksp.getPC().getType() == PETSc.PC.Type.GAMG
        self._operator_size = None
        self._Kff: PETSc.Mat | None = None
        self._b = self._x = None
        self._is_nodes = self._fixed_rows = None
        self._pos = None  # positions of the free DOFs in the operator's local rows
        self.solves = 0  # solves so far, and their Krylov iterations
        self.ksp_iterations = 0

    def set_operator(
        self, K: PETSc.Mat, is_free: PETSc.IS, free_local: np.ndarray, nodes: np.ndarray
    ) -> None:
        """Take the free-DOF block of ``K`` as the operator.

        The first call after :meth:`release` extracts the sub-matrix; later calls refill it
        in place (``K``'s pattern and ``is_free`` must be the same).

        Args:
            K: Tangent on all DOFs.
            is_free: Global indices of the owned free DOFs.
            free_local: Their local indices (DOF = 3 node + component).
            nodes: Current coordinates of the local nodes, ``shape=(num_nodes, 3)`` (for the
                rigid-body modes).
        """
        if self._Kff is None:
            if self._near_nullspace:
                self._extract_nodes(K, free_local)
            else:
                self._Kff = K.createSubMatrix(is_free, is_free)
                self._pos = slice(None)
            self._x, self._b = self._Kff.createVecs()
            if self._near_nullspace:
                self._Kff.setNearNullSpace(self._rigid_body_modes(free_local, nodes))
            if self._operator_size not in (None, self._Kff.getSizes()):
                self.ksp.reset()  # the active DOFs changed: PETSc cannot resize a used KSP
            self._operator_size = self._Kff.getSizes()
        elif self._is_nodes is not None:
            K.createSubMatrix(self._is_nodes, self._is_nodes, submat=self._Kff)
            self._Kff.zeroRowsColumns(self._fixed_rows, diag=self._fixed_diag)
        else:
            K.createSubMatrix(is_free, is_free, submat=self._Kff)
        self.ksp.setOperators(self._Kff)

    def _extract_nodes(self, K: PETSc.Mat, free_local: np.ndarray) -> None:
        """The operator on every component of the nodes with a free DOF (block size 3).

        Smoothed aggregation needs the nodes' 3 × 3 blocks: on the free DOFs alone (a
        roller leaves two components of a node) the aggregates mix components and the
        coarse operators can lose their diagonal. The constrained components of these
        nodes are decoupled rows with a diagonal of the free rows' scale.
        """
        nodes, inverse = np.unique(free_local // 3, return_inverse=True)
        self._pos = 3 * inverse + free_local % 3
        first = K.getOwnershipRange()[0] // 3
        self._is_nodes = PETSc.IS().createBlock(
            3, (first + nodes).astype(PETSc.IntType), comm=self.comm
        )
        self._Kff = K.createSubMatrix(self._is_nodes, self._is_nodes)
        start = self._Kff.getOwnershipRange()[0]
        fixed = np.setdiff1d(np.arange(3 * nodes.size), self._pos)
        self._fixed_rows = (start + fixed).astype(PETSc.IntType)
        diag = self._Kff.getDiagonal()
        total = self.comm.allreduce(float(np.abs(diag.array_r[self._pos]).sum()))
        count = self.comm.allreduce(int(free_local.size))
        diag.destroy()
        self._fixed_diag = total / max(count, 1)
        self._Kff.zeroRowsColumns(self._fixed_rows, diag=self._fixed_diag)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """Solve with the current operator; ``rhs`` on the owned free DOFs.

        Raises:
            LinearSolveError: If the KSP diverged.
        """
        if self._is_nodes is not None:
            self._b.zeroEntries()
        self._b.array[self._pos] = rhs
        self._insert_options()
        try:
            self.ksp.setUp()
        finally:
            self._remove_options()
        self.ksp.solve(self._b, self._x)
        reason = self.ksp.getConvergedReason()
        self.solves += 1
        self.ksp_iterations += self.ksp.getIterationNumber()
        out = self._x.array[self._pos].copy()
        if reason < 0:
            raise LinearSolveError(f"linear solver failed (PETSc reason {reason})")
        return out

    def release(self) -> None:
        """Free the operator at the end of a (sub)step attempt."""
        if self._Kff is not None:
            for obj in (self._Kff, self._b, self._x, self._is_nodes):
                if obj is not None:
                    obj.destroy()
            self._Kff = self._b = self._x = self._is_nodes = self._fixed_rows = None

    def _insert_options(self) -> None:
        db = PETSc.Options()
        db.prefixPush(self._prefix)
        for k, v in self._opts.items():
            db[k] = v
        db.prefixPop()

    def _remove_options(self) -> None:
        db = PETSc.Options()
        db.prefixPush(self._prefix)
        for k in self._opts:
            del db[k]
        db.prefixPop()

    def _rigid_body_modes(self, free_local: np.ndarray, nodes: np.ndarray) -> PETSc.NullSpace:
        x = nodes[free_local // 3]
        comp = free_local % 3
        basis = np.zeros((6, free_local.size))
        for k in range(3):
            basis[k, comp == k] = 1.0
        for k, (i, j) in enumerate([(1, 2), (2, 0), (0, 1)]):  # rotations ω × x
            basis[3 + k, comp == i] = -x[comp == i, j]
            basis[3 + k, comp == j] = x[comp == j, i]
        for k in range(6):  # modified Gram–Schmidt across ranks
            for m in range(k):
                basis[k] -= self.comm.allreduce(float(basis[k] @ basis[m])) * basis[m]
            basis[k] /= np.sqrt(self.comm.allreduce(float(basis[k] @ basis[k])))
        modes = []
        for a in basis:
            v = self._Kff.createVecLeft()
            v.zeroEntries()
            v.array[self._pos] = a
            modes.append(v)
        return PETSc.NullSpace().create(vectors=modes, comm=self.comm)
