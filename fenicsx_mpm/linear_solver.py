"""The linear solves of a Newton step, on the free DOFs only (PETSc KSP).

A load step assembles the tangent on all DOFs; only the free ones (nodes of children
holding particles, minus constrained components) are unknowns. :class:`FreeDofSolver`
extracts that sub-matrix once per (sub)step and refills it in place at every Newton
iteration, so a direct factorisation keeps its symbolic analysis (same pattern) within
the step. MUMPS LU is the default; with ``pc_type = gamg`` the operator is taken on every
component of the free nodes (block size 3, the constrained components as decoupled rows)
and the six rigid-body modes of these nodes are given as the near-nullspace.

With an LU (or Cholesky) preconditioner inside a Krylov method (the default: GMRES), the
factors of an earlier iterate of the step precondition the later Newton iterations. The
tangent changes within a step only where points switch between elastic and plastic, so
GMRES converges in a few iterations, each a pair of triangular solves: a small part of a
factorisation, which is most of a direct solve's time on a 3D problem. A solve with old
factors is given as many iterations as cost one factorisation (estimated from MUMPS's own
counts, :func:`break_even_iterations`), and is stopped early once its rate of convergence
so far could not reach the tolerance within them (:func:`reuse_convergence_test`); then the
tangent is factorised afresh and the solve repeated, and these factors serve the iterations
after.

Whether old factors pay depends on the problem and on how far into the step the solve is
(early iterates switch many points, late ones few), so the solver keeps, for each solve's
place in a step, the iterations reuse saved (or wasted, when it failed) and stops trying
where it lost; it tries again there after a few steps. The rule counts iterations, not
seconds, so a run is the same from one time to the next.
"""

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

__all__ = [
    "DEFAULT_PETSC_OPTIONS",
    "DIRECT_MAX_DOFS",
    "ITERATIVE_PETSC_OPTIONS",
    "NAMED_SOLVERS",
    "TRIANGULAR_SLOWDOWN",
    "FreeDofSolver",
    "LinearSolveError",
    "break_even_iterations",
    "default_petsc_options",
    "reuse_convergence_test",
]

DEFAULT_PETSC_OPTIONS: dict[str, object] = {
    "ksp_type": "gmres",
    "ksp_rtol": 1e-6,
    "ksp_max_it": 60,
    "ksp_gmres_restart": 60,
    "pc_type": "lu",
    "pc_factor_mat_solver_type": "mumps",
}
"""Options of the default solver up to :data:`DIRECT_MAX_DOFS`: MUMPS LU, inside GMRES.

A fresh factorisation solves in one GMRES iteration; the factors of an earlier iterate of
the step precondition the later ones. The Newton correction is solved to 1e-6 (Newton's own
tolerance is on the out-of-balance force, 1e-9 of its scale): the screw pile and the vane
take the same Newton solves and torques to round-off as with a factorisation per solve
(``bench/README.md``)."""

TRIANGULAR_SLOWDOWN = 6.0
"""How many times slower per flop a GMRES iteration with old factors runs than a factorisation.

Measured on this project's tangents with MUMPS (``bench/README.md``): a pair of triangular
solves alone is 4.0 times slower per flop on the screw pile (17.6 k DOFs, 8.5e9 flops,
1.3e7 factor entries), 3.2–3.8 on the paper-scale vane (48 k DOFs, 1.2e10 flops, 2 ranks)
and 1.2–2.4 on the small vane (6.7 k DOFs); GMRES adds its product and orthogonalisation.
At 4 the paper-scale vane's old factors converged in 12–25 iterations where 27 were
allowed, and saved nothing; 6 errs towards factorising afresh."""

REUSE_RETRY_STEPS = 8
"""Where reuse lost, it is tried again after about this many steps."""

FALLBACK_BREAK_EVEN = 10
"""Iterations allowed with old factors when the package reports no counts (not MUMPS)."""

RATE_SLACK = 10.0
"""A solve with old factors stops once its residual is this many times above the geometric
path from the first residual to the tolerance at the last allowed iteration (GMRES speeds up
after its first iterations, so the path is a pessimistic forecast)."""


def reuse_convergence_test(its: int, rnorm: float, r0: float, rtol: float, max_it: int) -> bool:
    """Whether a solve with old factors should stop: too slow to converge within ``max_it``.

    Judged from the third iteration on: the relative residual must stay within
    :data:`RATE_SLACK` of ``rtol ** (its / max_it)``.
    """
    if its < 3 or not r0 > 0.0:
        return False
    return rnorm > RATE_SLACK * r0 * rtol ** (its / max_it)


def break_even_iterations(factor: PETSc.Mat) -> float:
    """GMRES iterations with a factorisation's triangular solves that cost it once more.

    From MUMPS's counts: the factorisation's flops (RINFOG(3)) over those of a forward and
    a backward solve (4 flops per factor entry, INFOG(29)), divided by
    :data:`TRIANGULAR_SLOWDOWN`. :data:`FALLBACK_BREAK_EVEN` for other packages.
    """
    try:
        flops = factor.getMumpsRinfog(3)
        entries = factor.getMumpsInfog(29)
    except (PETSc.Error, AttributeError):
        return float(FALLBACK_BREAK_EVEN)
    entries = -1e6 * entries if entries < 0 else float(entries)  # < 0: in millions
    if not entries > 0:
        return float(FALLBACK_BREAK_EVEN)
    return flops / (4.0 * entries) / TRIANGULAR_SLOWDOWN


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

NAMED_SOLVERS: dict[str, dict | None] = {
    "direct": None,  # the problem's default: MUMPS in GMRES up to DIRECT_MAX_DOFS
    # A MUMPS factorisation at every Newton solve (no reuse of a step's factors).
    "direct_each": {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"},
    # SuperLU_dist LU: on several ranks, unlike MUMPS, bit-reproducible from run to run, so
    # a parallel restart can be compared with an uninterrupted run to round-off.
    "superlu_dist": {
        "ksp_type": "preonly",
        "pc_type": "lu",
        "pc_factor_mat_solver_type": "superlu_dist",
    },
    # GMRES + GAMG, the interpolation not reused between set-ups.
    "iterative": {
        k: v for k, v in ITERATIVE_PETSC_OPTIONS.items() if k != "pc_gamg_reuse_interpolation"
    },
}
"""PETSc options of the demos' ``--solver`` choices (``None``: the problem's default)."""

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
        # Factors precondition later iterates only where a Krylov method corrects them.
        self._reuse_factors = self.ksp.getType() != PETSc.KSP.Type.PREONLY and (
            self.ksp.getPC().getType() in (PETSc.PC.Type.LU, PETSc.PC.Type.CHOLESKY)
        )
        self._factored = False  # factors of an iterate of this (sub)step exist
        self._max_it = self.ksp.getTolerances()[3]
        self._reuse_max_it = 0  # iterations worth a factorisation (0: do not reuse)
        self._place = 0  # solves so far in this (sub)step
        self._watching = False  # a solve with old factors, stopped early when too slow
        self._r0 = 0.0
        if self._reuse_factors:
            self.ksp.addConvergenceTest(self._too_slow, prepend=True)
        self._credit: dict[int, float] = {}  # iterations reuse saved, by place in a step
        self.factorisations = 0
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
        reuse = self._try_reuse()
        reason, iterations = self._set_up_and_solve(reuse)
        if reuse:  # the iterations it saved, or wasted when it failed
            saved = self._reuse_max_it - iterations if reason >= 0 else -iterations
            self._credit[self._place] = 0.5 * self._credit.get(self._place, 0.0) + saved
        if reason < 0 and reuse:  # the old factors no longer precondition this tangent
            reason, more = self._set_up_and_solve(False)
            iterations += more
            reuse = False
        self._place += 1
        if not reuse:
            self.factorisations += 1
            if self._reuse_factors:
                worth = break_even_iterations(self.ksp.getPC().getFactorMatrix())
                self._reuse_max_it = int(min(worth, self._max_it)) if worth >= 2 else 0
        self.solves += 1
        self.ksp_iterations += iterations
        self._factored = True
        out = self._x.array[self._pos].copy()
        if reason < 0:
            raise LinearSolveError(f"linear solver failed (PETSc reason {reason})")
        return out

    def _try_reuse(self) -> bool:
        """Whether to solve with the factors of an earlier iterate of this (sub)step."""
        if not (self._reuse_factors and self._factored and self._reuse_max_it > 0):
            return False
        credit = self._credit.get(self._place, 0.0)
        if credit < 0.0:  # reuse lost here: skip it, and come back to it in a few steps
            self._credit[self._place] = min(credit + self._reuse_max_it / REUSE_RETRY_STEPS, 0.0)
            return False
        return True

    def _set_up_and_solve(self, reuse: bool) -> tuple[int, int]:
        """Set up (factorise unless ``reuse``) and solve: PETSc's reason and iterations."""
        if self._reuse_factors:
            self.ksp.getPC().setReusePreconditioner(reuse)
            self.ksp.setTolerances(max_it=self._reuse_max_it if reuse else self._max_it)
        self._insert_options()
        try:
            self.ksp.setUp()
        finally:
            self._remove_options()
        self._watching = reuse
        try:
            self.ksp.solve(self._b, self._x)
        finally:
            self._watching = False
        return self.ksp.getConvergedReason(), self.ksp.getIterationNumber()

    def _too_slow(self, ksp: PETSc.KSP, its: int, rnorm: float) -> int:
        """Convergence test run before PETSc's own: stops a solve with old factors early."""
        if its == 0:
            self._r0 = rnorm
        if self._watching and reuse_convergence_test(
            its, rnorm, self._r0, ksp.getTolerances()[0], self._reuse_max_it
        ):
            return PETSc.KSP.ConvergedReason.DIVERGED_MAX_IT
        return PETSc.KSP.ConvergedReason.ITERATING

    def state(self) -> dict:
        """What a restart needs to choose as an uninterrupted run would (JSON-serialisable)."""
        return {"reuse_credit": {str(k): float(v) for k, v in sorted(self._credit.items())}}

    def set_state(self, state: dict) -> None:
        """Continue from :meth:`state` (an empty dict: from nothing learnt)."""
        self._credit = {int(k): float(v) for k, v in state.get("reuse_credit", {}).items()}

    def release(self) -> None:
        """Free the operator at the end of a (sub)step attempt."""
        if self._Kff is not None:
            for obj in (self._Kff, self._b, self._x, self._is_nodes):
                if obj is not None:
                    obj.destroy()
            self._Kff = self._b = self._x = self._is_nodes = self._fixed_rows = None
        if self._factored:
            self.ksp.reset()  # the factors and GMRES's work vectors: bounded by one step
        self._factored = False
        self._place = 0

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
