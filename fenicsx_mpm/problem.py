"""The load-step driver: Newton with the consistent tangent, line search, step cutting.

One load step of implicit quasi-static MPM:

1. the particles sit in cells of the grid at the start of the step;
2. Newton on the displacement increment Δu (P1-iso-P2): ΔF per child from a
   compiled expression, F̄-patch modification, return mapping at every
   particle, particle sums per child into quadrature coefficients, internal
   force and tangent assembled by DOLFINx, a PETSc solve on the free DOFs
   (active DOFs, i.e. nodes of cells holding particles, minus constrained
   ones; :mod:`fenicsx_mpm.linear_solver`), each correction halved while it
   does not reduce the out-of-balance force;
3. on convergence the particle state, positions and the grid are updated at
   once; a step that fails is cut in halves (bounded), and a step that still
   fails raises :class:`ConvergenceError` with the last converged state intact.
"""

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

import basix
import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.la

from fenicsx_mpm.boundary import DisplacementBC
from fenicsx_mpm.forms import StepForms, create_step_forms
from fenicsx_mpm.linear_solver import FreeDofSolver, LinearSolveError
from fenicsx_mpm.migration import LostParticlesError, migrate_particles
from fenicsx_mpm.motion import MeshMotion, RigidRotation, as_mesh_motion
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.search import create_search
from fenicsx_mpm.subdivision import CHILD_NODES, check_parent_mesh, locate_child

__all__ = ["ConvergenceError", "MPMProblem", "NewtonHistory", "StepResult"]


class ConvergenceError(RuntimeError):
    """A load step did not converge even after the allowed step cuts.

    Attributes:
        step: Index (from 1) of the load step that failed.
        history: Newton histories of the attempts of that step.
    """

    def __init__(self, message: str, step: int, history: "list[NewtonHistory]"):
        super().__init__(message)
        self.step = step
        self.history = history


class _StepFailure(Exception):
    """An attempt at a (sub)step failed; the caller may cut the step."""


@dataclass
class NewtonHistory:
    """Newton iterations of one (sub)step.

    Attributes:
        fraction: Fraction of the load step this attempt covered.
        residuals: Normalised out-of-balance force after the predictor and each Newton solve.
        solves: Linear solves (the predictor included).
        backtracks: Halvings of Newton corrections by the line search.
        converged: Whether the attempt converged.
        reason: Why it failed, if it did.
    """

    fraction: float
    residuals: list[float] = field(default_factory=list)
    solves: int = 0
    backtracks: int = 0
    converged: bool = False
    reason: str = ""


@dataclass
class StepResult:
    """Outcome of one load step.

    Attributes:
        step: Index of the step (from 1).
        attempts: Newton history of every attempt, converged or not, in order.
        reactions: Reaction force (``shape=(3,)``) on each boundary condition, by name.
        torques: Torque about its axis on each rotation boundary condition, by name.
        cuts: How many times the step was halved.
    """

    step: int
    attempts: list[NewtonHistory]
    reactions: dict[str, np.ndarray]
    torques: dict[str, float]
    cuts: int

    @property
    def iterations(self) -> int:
        """Newton iterations (linear solves, predictor included) of the converged attempts."""
        return sum(a.solves for a in self.attempts if a.converged)

    @property
    def residuals(self) -> list[float]:
        """Residual history of the converged attempts, concatenated."""
        return [r for a in self.attempts if a.converged for r in a.residuals]


class MPMProblem:
    """Implicit quasi-static finite-strain MPM on a mesh of P2 parents.

    Args:
        msh: Mesh of affine tetrahedra; each cell is a P2 parent (an F̄ patch of 8 children).
        particles: Material points owned by this rank (in owned cells).
        material: A material, or a dict from material id to material.
        bcs: Displacement boundary conditions (see :mod:`fenicsx_mpm.boundary`).
        formulation: ``"F"`` (standard) or ``"Fbar"`` (F̄-patch).
        mesh_motion: ``"reset"``, ``"follow"`` or a :class:`~fenicsx_mpm.motion.RigidRotation`.
        gravity: Body force per unit mass, ``shape=(3,)``, or ``None``.
        petsc_options: PETSc options of the linear solver (default: MUMPS LU).
        petsc_options_prefix: Options prefix, as for DOLFINx problems.
        rtol: Tolerance on the normalised out-of-balance force.
        atol: Absolute tolerance on the out-of-balance force (for load-free steps).
        max_iterations: Newton iterations per attempt.
        max_cuts: How many times a failing step may be halved.
        max_backtracks: How many times the line search may halve a Newton correction
            (0: full Newton steps only).
        search: Particle locator with ``locate(x, cells)`` (default: the walking search).
        on_lost: ``"raise"`` or ``"drop"`` (with a warning) for particles leaving the mesh.
        form_compiler_options: Passed to FFCx.
        jit_options: Passed to the JIT compiler.
    """

    def __init__(
        self,
        msh: dolfinx.mesh.Mesh,
        particles: ParticleSet,
        material,
        *,
        bcs: Sequence[DisplacementBC] = (),
        formulation: str = "Fbar",
        mesh_motion: MeshMotion = "reset",
        gravity: Sequence[float] | None = None,
        petsc_options: dict | None = None,
        petsc_options_prefix: str = "mpm_",
        rtol: float = 1e-9,
        atol: float = 0.0,
        max_iterations: int = 25,
        max_cuts: int = 5,
        max_backtracks: int = 6,
        search=None,
        on_lost: str = "raise",
        form_compiler_options: dict | None = None,
        jit_options: dict | None = None,
    ):
        check_parent_mesh(msh, "MPMProblem")
        if formulation not in ("F", "Fbar"):
            raise ValueError(f"formulation must be 'F' or 'Fbar', got {formulation!r}")
        if on_lost not in ("raise", "drop"):
            raise ValueError(f"on_lost must be 'raise' or 'drop', got {on_lost!r}")
        self.msh = msh
        self.comm = msh.comm
        self.materials = material if isinstance(material, dict) else {0: material}
        small = {bool(getattr(m, "small_strain", False)) for m in self.materials.values()}
        if len(small) != 1:
            raise ValueError("materials mix small-strain and finite-strain kinematics")
        self.small_strain = small.pop()
        self.formulation = formulation
        self.motion = as_mesh_motion(mesh_motion)
        self.gravity = None if gravity is None else np.asarray(gravity, dtype=np.float64)
        self.rtol, self.atol = float(rtol), float(atol)
        self.max_iterations, self.max_cuts = int(max_iterations), int(max_cuts)
        self.max_backtracks = int(max_backtracks)
        if min(self.max_iterations, self.max_cuts, self.max_backtracks) < 0:
            raise ValueError("max_iterations, max_cuts and max_backtracks must be ≥ 0")
        self.on_lost = on_lost
        self.step_index = 0
        self.lost_gids: list[np.ndarray] = []
        self.search_statistics: list = []  # one SearchResult per (sub)step with a search
        # Δu and the out-of-balance force (reactions at constrained DOFs) of the last
        # converged (sub)step, on the local DOFs.
        self.last_increment: np.ndarray | None = None
        self.last_out_of_balance: np.ndarray | None = None

        self.forms: StepForms = create_step_forms(
            msh,
            fbar=formulation == "Fbar",
            small_strain=self.small_strain,
            form_compiler_options=form_compiler_options,
            jit_options=jit_options,
        )
        V = self.forms.V
        self.V = V
        imap = V.dofmap.index_map
        self._num_owned_nodes = imap.size_local
        self._global_dof0 = imap.local_range[0] * 3
        self._X_nodes = V.tabulate_dof_coordinates()[:, :3].copy()  # initial grid nodes
        self._iso = basix.create_element(basix.ElementFamily.iso, basix.CellType.tetrahedron, 1)
        ncells = msh.topology.index_map(3).size_local
        x = msh.geometry.x[msh.geometry.dofmaps[0][:ncells]]
        self._child_volume0 = np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 48.0  # |parent|/8
        self.set_bcs(bcs)

        self.linear_solver = FreeDofSolver(self.comm, petsc_options, petsc_options_prefix)

        if search is None and self.motion != "follow":
            search = create_search(msh)
        self.search = search
        self.particles = self._validated(particles)

    # ------------------------------------------------------------------ set-up helpers
    def _validated(self, particles: ParticleSet) -> ParticleSet:
        ncells = self.msh.topology.index_map(3).size_local
        bad = (particles.cell < 0) | (particles.cell >= ncells)
        nbad = self.comm.allreduce(int(bad.sum()), op=MPI.SUM)
        if nbad:
            raise ValueError(
                f"{nbad} particles are not in a cell owned by their rank (outside the mesh?)"
            )
        ids = np.unique(particles.material)
        missing = [int(i) for i in ids if int(i) not in self.materials]
        if missing:
            raise ValueError(f"particles have material ids {missing} with no material given")
        return particles

    def _synchronise_bc(self, bc: DisplacementBC) -> DisplacementBC:
        """Make every rank that holds a constrained node (owned or ghost) know it."""
        imap = self.V.dofmap.index_map
        marker = dolfinx.la.vector(imap, 1, dtype=np.int32)
        marker.array[:] = 0
        marker.array[bc.nodes] = 1
        marker.scatter_reverse(dolfinx.la.InsertMode.add)
        marker.scatter_forward()
        nodes = np.flatnonzero(marker.array > 0).astype(np.int32)
        return DisplacementBC(bc.name, nodes, bc.components, bc.increment, bc.axis, bc.centre)

    # ------------------------------------------------------------------ public API
    def set_bcs(self, bcs: Sequence[DisplacementBC]) -> None:
        """Replace the boundary conditions (e.g. between the stages of an analysis)."""
        self.bcs = [self._synchronise_bc(bc) for bc in bcs]
        owned = self._num_owned_nodes * 3
        self._constrained = np.zeros(owned, dtype=bool)
        for bc in self.bcs:
            d = bc.dofs
            self._constrained[d[d < owned]] = True

    @property
    def grid_nodes(self) -> np.ndarray:
        """Current positions of the grid nodes (owned and ghost), ``shape=(num_nodes, 3)``."""
        return self._X_nodes + self.forms.Ug.x.array.reshape(-1, 3)

    def solve_step(self) -> StepResult:
        """Advance one load step, cutting it in halves where Newton fails.

        Returns:
            The step's Newton histories, reactions and torques.

        Raises:
            ConvergenceError: If the step fails after ``max_cuts`` halvings; the problem is
                left in its last converged state.
        """
        self.step_index += 1
        attempts: list[NewtonHistory] = []
        out: dict = {"reactions": {}, "torques": {}, "cuts": 0}
        saved = (self.particles.copy(), self.forms.Ug.x.array.copy(), self._motion_state())
        try:
            self._advance(1.0, 0, attempts, out)
        except LostParticlesError:
            self._restore(saved)
            raise
        except _StepFailure as err:
            self._restore(saved)
            raise ConvergenceError(
                f"load step {self.step_index + 1} did not converge after {self.max_cuts} "
                f"step cuts ({err}); the last converged state is kept",
                self.step_index + 1,
                attempts,
            ) from None
        return StepResult(self.step_index, attempts, out["reactions"], out["torques"], out["cuts"])

    def solve(
        self,
        num_steps: int,
        *,
        callback: Callable[[StepResult], None] | None = None,
        progress: bool = True,
    ) -> list[StepResult]:
        """Advance ``num_steps`` load steps (with a progress bar on rank 0 if tqdm is present)."""
        steps = range(num_steps)
        bar = None
        if progress and self.comm.rank == 0:
            try:
                from tqdm import tqdm

                bar = tqdm(total=num_steps, desc="load steps", leave=False)
            except ImportError:
                bar = None
        results = []
        for _ in steps:
            r = self.solve_step()
            results.append(r)
            if callback is not None:
                callback(r)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(newton=r.iterations, cuts=r.cuts)
        if bar is not None:
            bar.close()
        return results

    # ------------------------------------------------------------------ the load step
    def _restore(self, saved) -> None:
        self.particles, ug, motion = saved
        self.forms.Ug.x.array[:] = ug
        self._restore_motion(motion)
        self.step_index -= 1

    def _motion_state(self):
        return self.motion.angle if isinstance(self.motion, RigidRotation) else None

    def _restore_motion(self, state) -> None:
        if isinstance(self.motion, RigidRotation):
            self.motion.angle = state

    def _advance(self, fraction: float, depth: int, attempts: list, out: dict) -> None:
        try:
            self._attempt(fraction, attempts, out)
        except _StepFailure:
            if depth >= self.max_cuts:
                raise
            out["cuts"] += 1
            self._advance(0.5 * fraction, depth + 1, attempts, out)
            self._advance(0.5 * fraction, depth + 1, attempts, out)

    def _begin(self, fraction: float) -> "_Step":
        """Set up a (sub)step: active cells, free DOFs, forms, weights, loads."""
        p, sf = self.particles, self.forms
        st = _Step()
        st.cells = np.unique(p.cell).astype(np.int32)
        st.slot = np.searchsorted(st.cells, p.cell) * 8 + p.child  # particle → active child
        st.forms = {name: sf.create(name, st.cells) for name in sf.compiled}
        st.free, st.active = self._free_dofs(p)
        st.is_free = PETSc.IS().createGeneral(
            (self._global_dof0 + st.free).astype(PETSc.IntType), comm=self.comm
        )
        st.du_bc = np.zeros_like(sf.du.x.array)
        x_nodes = self.grid_nodes
        for bc in self.bcs:
            st.du_bc[bc.dofs] = bc.values(x_nodes, fraction)
        st.N = self._iso.tabulate(0, p.xi)[0, :, :, 0]  # basis at the particles, (n, 10)
        st.fext = self._external_force(p, st.N)
        st.vol_child = np.repeat(self._child_volume0[st.cells], 8)[:, None]
        st.weight = np.zeros(st.cells.size * 8)
        np.add.at(st.weight, st.slot, p.volume)  # particle volume held by each active child
        self._set_quadrature(sf.w, st.cells, st.weight[:, None] / st.vol_child)
        st.K = dolfinx.fem.petsc.create_matrix(st.forms["tangent"])
        return st

    def _evaluate(self, st: "_Step", *, tangent: bool) -> None:
        """Stresses, out-of-balance force (and tangent) at the current Δu, stored on ``st``."""
        p, sf = self.particles, self.forms
        nact = st.cells.size
        dF = sf.dF_expr.eval(self.msh, st.cells).reshape(nact * 8, 3, 3)
        dJ = np.linalg.det(dF)
        inverted = not np.all(np.isfinite(dJ)) or np.any(dJ[st.weight > 0] <= 0.0)
        if self.comm.allreduce(bool(inverted), op=MPI.LOR):  # every rank cuts the step
            raise _StepFailure("a child with particles was inverted (det ΔF ≤ 0)")
        if sf.fbar:
            w = st.weight.reshape(nact, 8)
            Jbar = (w * dJ.reshape(nact, 8)).sum(axis=1) / w.sum(axis=1)
            sf.Jbar.x.array[sf.Q0.dofmap.list[st.cells].ravel()] = Jbar
            dF = np.cbrt(np.repeat(Jbar, 8) / dJ)[:, None, None] * dF
        st.dFp = dF[st.slot]
        st.update = self._constitutive_update(st.dFp, p)
        finite = bool(np.all(np.isfinite(st.update["tau"])))
        if not self.comm.allreduce(finite, op=MPI.LAND):
            raise _StepFailure("the constitutive update returned non-finite stresses")
        S = np.zeros((nact * 8, 9))
        np.add.at(S, st.slot, p.volume0[:, None] * st.update["tau"].reshape(-1, 9))
        self._set_quadrature(sf.S, st.cells, S / st.vol_child)
        b = np.zeros_like(sf.du.x.array)
        dolfinx.fem.assemble_vector(b, st.forms["residual"])
        st.b = self._scatter_add(b)
        st.r = st.b - st.fext
        if tangent:
            self._tangent_only(st)

    def linearisation(self, du: np.ndarray) -> tuple[np.ndarray, PETSc.Mat, np.ndarray]:
        """Out-of-balance force and consistent tangent at a given increment (nothing committed).

        For checks of the tangent (Taylor tests) and for users' own solvers.

        Args:
            du: Increment Δu on the local DOFs (owned and ghost), ``shape=(num_nodes * 3,)``.

        Returns:
            The out-of-balance force on the owned DOFs, the tangent (a PETSc matrix on all
            DOFs; rows of inactive DOFs are empty), and the local indices of the free DOFs.
        """
        st = self._begin(1.0)
        self.forms.du.x.array[:] = du
        self._evaluate(st, tangent=True)
        self.forms.du.x.array[:] = 0.0
        return st.r[: self._num_owned_nodes * 3].copy(), st.K, st.free

    def _attempt(self, fraction: float, attempts: list, out: dict) -> None:
        history = NewtonHistory(fraction)
        attempts.append(history)
        st = self._begin(fraction)
        owned = self._num_owned_nodes * 3
        # The first solve is a linear predictor from Δu = 0 that carries the prescribed
        # increments into the body through the tangent of the start-of-step state
        # (lifting), so a homogeneous problem stays on its homogeneous path.
        predictor = self.comm.allreduce(bool(np.any(st.du_bc != 0.0)), op=MPI.LOR)
        du = self.forms.du.x.array
        du[:] = 0.0
        evaluated = False  # whether st holds the stresses and residual at the current Δu
        try:
            for it in range(self.max_iterations + 2):
                first = predictor and it == 0
                if not evaluated:
                    self._evaluate(st, tangent=False)
                if not first:
                    rnorm, norm = self._residual_norms(st)
                    history.residuals.append(norm)
                    if not np.isfinite(norm):
                        raise _StepFailure("non-finite out-of-balance force")
                    if norm <= self.rtol or rnorm <= self.atol:
                        history.converged = True
                        break
                    if len(history.residuals) > self.max_iterations:
                        raise _StepFailure(
                            f"no convergence in {self.max_iterations} iterations "
                            f"(residual {norm:.3e})"
                        )
                self._tangent_only(st)
                if first:
                    rhs = -(st.r[:owned] + self._matvec(st.K, st.du_bc[:owned]))[st.free]
                    du[:] = st.du_bc
                    self._update_increment(st, self._solve(st, rhs))
                    evaluated = False
                else:
                    delta = self._solve(st, -st.r[st.free])
                    history.backtracks += self._line_search(st, delta, norm)
                    evaluated = True
                history.solves += 1
        except _StepFailure as err:
            history.reason = str(err)
            raise
        finally:
            st.K.destroy()
            self.linear_solver.release()
        self._commit(fraction, st, out)

    def _line_search(self, st: "_Step", delta: np.ndarray, norm0: float) -> int:
        """Add a Newton correction, halved until the out-of-balance force decreases.

        Near a limit load the perfectly plastic tangent is nearly singular across a thin
        band, and the full correction can overshoot so far that Newton never recovers.
        The correction is halved while the normalised out-of-balance force is not below
        ``norm0``, its value before the correction (at most ``self.max_backtracks`` times;
        the last trial is kept). A correction that already reduces the force is taken
        unchanged, so the quadratic convergence near the solution is kept. On exit ``st``
        holds the evaluation at the new Δu.

        Returns:
            How many times the correction was halved.
        """
        du = self.forms.du.x.array
        alpha = self._update_increment(st, delta)
        halvings = 0
        while True:
            try:
                self._evaluate(st, tangent=False)
                norm = self._residual_norms(st)[1]
            except _StepFailure:
                if halvings >= self.max_backtracks:
                    raise
                norm = np.inf
            if norm < norm0 or halvings >= self.max_backtracks:
                return halvings
            halvings += 1
            alpha *= 0.5
            du[st.free] -= alpha * delta
            self.forms.du.x.scatter_forward()

    def _update_increment(self, st: "_Step", delta: np.ndarray, max_halvings: int = 8) -> float:
        """Add a Newton correction, halving it while it would invert a child with particles.

        Near a limit load the plastic tangent is soft, and a full correction can fold a
        thin child inside out although the converged state is far from that; backtracking
        keeps the iterate admissible instead of failing the whole step.

        Returns:
            The fraction of ``delta`` added.
        """
        du = self.forms.du.x.array
        held = st.weight > 0
        alpha = 1.0
        du[st.free] += delta
        for _ in range(max_halvings):
            self.forms.du.x.scatter_forward()
            dF = self.forms.dF_expr.eval(self.msh, st.cells).reshape(-1, 3, 3)
            bad = bool(np.any(np.linalg.det(dF[held]) <= 0.0))
            if not self.comm.allreduce(bad, op=MPI.LOR):
                return alpha
            alpha *= 0.5
            du[st.free] -= alpha * delta
        self.forms.du.x.scatter_forward()  # still inverted: the evaluation fails the attempt
        return alpha

    def _tangent_only(self, st: "_Step") -> None:
        """Assemble the tangent from the constitutive update already stored on ``st``."""
        p, sf = self.particles, self.forms
        A = np.zeros((st.cells.size * 8, 81))
        np.add.at(A, st.slot, p.volume0[:, None] * st.update["dtau_ddF"].reshape(-1, 81))
        self._set_quadrature(sf.A, st.cells, A / st.vol_child)
        self._assemble_tangent(st.K, st.forms)

    # ------------------------------------------------------------------ pieces of a step
    def _free_dofs(self, p: ParticleSet) -> tuple[np.ndarray, np.ndarray]:
        """Owned free DOFs and the mask of owned active DOFs.

        Active: nodes of children holding particles (on any rank); free: active and
        unconstrained.
        """
        imap = self.V.dofmap.index_map
        marker = dolfinx.la.vector(imap, 1, dtype=np.int32)
        marker.array[:] = 0
        nodes = self.V.dofmap.list[p.cell[:, None], CHILD_NODES[p.child]]  # (n, 4)
        marker.array[nodes.ravel()] = 1
        marker.scatter_reverse(dolfinx.la.InsertMode.add)
        active_nodes = marker.array[: imap.size_local] > 0
        active = np.repeat(active_nodes, 3)
        return np.flatnonzero(active & ~self._constrained).astype(np.int64), active

    def _scatter_add(self, b: np.ndarray) -> np.ndarray:
        """Accumulate ghost contributions on owners and refresh ghosts."""
        vec = dolfinx.la.vector(self.V.dofmap.index_map, 3)
        vec.array[:] = b
        vec.scatter_reverse(dolfinx.la.InsertMode.add)
        vec.scatter_forward()
        return vec.array.copy()

    def _set_quadrature(self, f: dolfinx.fem.Function, cells: np.ndarray, values: np.ndarray):
        """Write per-child values ``shape=(len(cells) * 8, bs)`` into a quadrature function."""
        bs = f.function_space.dofmap.bs
        arr = f.x.array.reshape(-1, bs)
        arr[:] = 0.0
        arr[f.function_space.dofmap.list[cells].ravel()] = values

    def _external_force(self, p: ParticleSet, N: np.ndarray) -> np.ndarray:
        f = np.zeros(self.forms.du.x.array.size)
        if self.gravity is not None and len(p):
            nodes = self.V.dofmap.list[p.cell]  # (n, 10)
            force = (N * p.mass[:, None])[:, :, None] * self.gravity[None, None, :]
            dofs = nodes[:, :, None] * 3 + np.arange(3)[None, None, :]
            np.add.at(f, dofs.ravel(), force.ravel())
        return self._scatter_add(f)

    def _constitutive_update(self, dF: np.ndarray, p: ParticleSet) -> dict:
        n = len(p)
        out = {
            "tau": np.empty((n, 3, 3)),
            "be": np.empty((n, 3, 3)),
            "eps_p": np.empty(n),
            "dtau_ddF": np.empty((n, 3, 3, 3, 3)),
        }
        for mid, mat in self.materials.items():
            sel = p.material == mid if len(self.materials) > 1 else slice(None)
            upd = mat.update(dF[sel], p.be[sel], p.eps_p[sel])
            for k in out:
                out[k][sel] = getattr(upd, k)
        return out

    def _assemble_tangent(self, K: PETSc.Mat, forms: dict) -> None:
        K.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(K, forms["tangent"])
        K.assemble()
        if self.forms.fbar:
            C = dolfinx.fem.petsc.assemble_matrix(forms["coupling"])
            C.assemble()
            B = dolfinx.fem.petsc.assemble_matrix(forms["patch_gradient"])
            B.assemble()
            D = dolfinx.fem.petsc.assemble_vector(forms["patch_weight"])
            D.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
            with D.localForm() as d:
                a = d.array
                a[:] = np.divide(1.0, a, out=np.zeros_like(a), where=a != 0.0)
            C.diagonalScale(R=D)
            CDB = C.matMult(B)
            K.axpy(1.0, CDB, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
            for m in (C, B, CDB, D):
                m.destroy()

    def _residual_norms(self, st: "_Step") -> tuple[float, float]:
        """Out-of-balance norm on the free DOFs: absolute, and relative to the force level.

        The force level is the larger of the internal force on all active DOFs (reactions
        included) and the external force.
        """
        owned = self._num_owned_nodes * 3
        ba, fe, rf = st.b[:owned][st.active], st.fext[:owned], st.r[st.free]
        sq = np.array([ba @ ba, fe @ fe, rf @ rf])
        sq = self.comm.allreduce(sq, op=MPI.SUM)
        ref, rnorm = np.sqrt(max(sq[0], sq[1])), float(np.sqrt(sq[2]))
        return rnorm, (rnorm / ref if ref > 0 else 0.0)

    def _matvec(self, K: PETSc.Mat, x_owned: np.ndarray) -> np.ndarray:
        x, y = K.createVecs()
        x.array[:] = x_owned
        K.mult(x, y)
        out = y.array.copy()
        x.destroy()
        y.destroy()
        return out

    def _solve(self, st: "_Step", rhs: np.ndarray) -> np.ndarray:
        """Solve with the tangent on the free DOFs (its block refilled in place)."""
        self.linear_solver.set_operator(st.K, st.is_free, st.free, self.grid_nodes)
        try:
            return self.linear_solver.solve(rhs)
        except LinearSolveError as err:
            raise _StepFailure(str(err)) from err

    def _commit(self, fraction: float, st: "_Step", out: dict):
        """Take the converged increment: particle state, positions, grid, search."""
        p, sf = self.particles, self.forms
        N, update, dFp, r = st.N, st.update, st.dFp, st.r
        du = sf.du.x.array.reshape(-1, 3)
        x_end_nodes = self.grid_nodes + du

        # Reactions and torques from the out-of-balance force at constrained DOFs.
        owned = self._num_owned_nodes
        rn = r.reshape(-1, 3)
        for bc in self.bcs:
            nodes = bc.nodes[bc.nodes < owned]
            react = self.comm.allreduce(rn[nodes].sum(axis=0), op=MPI.SUM)
            out["reactions"][bc.name] = react
            if bc.axis is not None:
                arm = x_end_nodes[nodes] - bc.centre
                torque = float(np.sum(np.cross(arm, rn[nodes]) @ bc.axis))
                out["torques"][bc.name] = self.comm.allreduce(torque, op=MPI.SUM)

        x_new = p.x + np.einsum("pa,pai->pi", N, du[self.V.dofmap.list[p.cell]])
        F_new = dFp @ p.F

        lost = np.zeros(len(p), dtype=bool)
        frame = None
        if self.motion == "follow":  # particles keep their cell and reference coordinates
            cells, xi = p.cell, p.xi
        else:
            X = x_new
            if isinstance(self.motion, RigidRotation):
                angle = self.motion.angle + fraction * self.motion.angle_per_step
                frame = self.motion.frame(angle)
                X = frame.to_mesh_frame(x_new)
            res = self.search.locate(X, p.cell)
            self.search_statistics.append(res)
            cells, xi = res.cells, res.xi
            lost[res.lost] = True
            nlost = self.comm.allreduce(int(lost.sum()), op=MPI.SUM)
            if nlost and self.on_lost == "raise":  # before anything is committed
                gids = np.concatenate(self.comm.allgather(p.gid[lost]))
                raise LostParticlesError(np.sort(gids))
            if nlost:
                warnings.warn(f"dropping {nlost} particles that left the mesh", stacklevel=3)
                self.lost_gids.append(p.gid[lost].copy())
            if frame is not None:
                self.motion.angle = angle

        p.x, p.F = x_new, F_new
        p.be, p.tau, p.eps_p = update["be"], update["tau"], update["eps_p"]
        p.volume = np.linalg.det(F_new) * p.volume0
        p.cell, p.xi = np.asarray(cells, dtype=np.int32), np.asarray(xi)
        if self.motion != "follow":  # a grid that follows the body keeps every child
            inside = p.cell >= 0
            p.child = np.full(len(p), -1, dtype=np.int32)
            p.child[inside] = locate_child(p.xi[inside])
        if np.any(lost):
            p = self.particles = p.take(~lost)

        if self.motion == "follow":
            sf.Ug.x.array[:] += sf.du.x.array
        elif isinstance(self.motion, RigidRotation):
            sf.Ug.x.array[:] = self.motion.grid_displacement(self._X_nodes).ravel()
        else:
            sf.Ug.x.array[:] = 0.0
        self.last_increment = sf.du.x.array.copy()
        self.last_out_of_balance = r.copy()
        sf.du.x.array[:] = 0.0
        if self.comm.size > 1:  # particles in ghost cells or beyond go to their owners
            self.particles = migrate_particles(
                self.msh, self.particles, motion=frame, on_lost=self.on_lost
            )


class _Step:
    """Scratch data of one (sub)step attempt."""

    cells: np.ndarray
    slot: np.ndarray
    forms: dict
    free: np.ndarray
    active: np.ndarray
    is_free: PETSc.IS
    du_bc: np.ndarray
    N: np.ndarray
    fext: np.ndarray
    vol_child: np.ndarray
    weight: np.ndarray
    K: PETSc.Mat
    dFp: np.ndarray
    update: dict
    b: np.ndarray
    r: np.ndarray
