"""The load-step driver: MPMProblem composes assembly, Newton, commit and grid motion.

One load step of implicit quasi-static MPM:

1. the particles sit in cells of the grid at the start of the step; a
   :class:`~fenicsx_mpm.step_assembly.StepSystem` is built for them (active cells, free
   DOFs, forms, the matrix);
2. Newton (:mod:`fenicsx_mpm.newton`) finds the displacement increment Δu (P1-iso-P2),
   started from the previous step's converged increment carried with the grid, or from
   the linear predictor;
3. on convergence the reactions are read, the particle state, positions and cells are
   updated (:mod:`fenicsx_mpm.particle_update`), the grid moves and particles migrate to
   the ranks owning their cells; a step that fails is retried from the linear predictor,
   then cut in halves (bounded), and a step that still fails raises
   :class:`ConvergenceError` with the last converged state intact.
"""

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

import dolfinx
import dolfinx.la

from fenicsx_mpm.boundary import DisplacementBC
from fenicsx_mpm.checkpoint import restore_checkpoint, write_checkpoint
from fenicsx_mpm.forms import StepForms, create_step_forms
from fenicsx_mpm.linear_solver import FreeDofSolver
from fenicsx_mpm.loads import SurfaceLoad, assemble_loads
from fenicsx_mpm.meshes import check_cells
from fenicsx_mpm.migration import LostParticlesError, migrate_particles
from fenicsx_mpm.motion import MeshMotion, RigidBodyMotion, as_mesh_motion, check_vector
from fenicsx_mpm.newton import NewtonHistory, NewtonOptions, solve_increment
from fenicsx_mpm.particle_update import (
    Resultants,
    boundary_reactions,
    patch_volumetric_state,
    update_particles,
)
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.search import WalkingSearch, create_search, face_table
from fenicsx_mpm.step_assembly import StepFailure, StepSystem, wall_faces
from fenicsx_mpm.subdivision import check_parent_mesh
from fenicsx_mpm.timing import Timings
from fenicsx_mpm.validation import (
    check_petsc_options,
    checked_materials,
    is_number,
    particle_errors,
)

__all__ = [
    "INTEGRATIONS",
    "PREDICTORS",
    "ConvergenceError",
    "MPMProblem",
    "NewtonHistory",
    "StepResult",
]

SEARCH_LOG_LENGTH = 10
"""How many (sub)steps' search results ``MPMProblem.search_statistics`` keeps."""

INTEGRATIONS = ("particles", "filled", "mixed")
"""The ways of integrating the children (``MPMProblem(integration=...)``)."""

PREDICTORS = ("extrapolated", "linear")
"""Start of Newton in a load step: the previous converged increment carried with the grid
(the linear predictor when there is none), or always the linear predictor."""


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


@dataclass
class StepResult:
    """Outcome of one load step.

    Attributes:
        step: Index of the step (from 1).
        attempts: Newton history of every attempt, converged or not, in order.
        reactions: Resultant force (``shape=(3,)``) on each boundary condition, by name.
        torques: Torque about its axis on each boundary condition with an axis (a rotation,
            a moving structure), by name.
        cuts: How many times the step was halved.
        wall_time: Seconds the step took.
        particles_crossed: Particles (all ranks) whose cell changed, summed over the
            converged parts of the step; 0 for a grid that follows the body.
        moments: Moment (``shape=(3,)``) of each boundary condition's reactions about its
            reference point (:meth:`~fenicsx_mpm.boundary.DisplacementBC.reference_point`:
            a structure's current centre, a rotation's centre, the given ``moment_point``
            or the origin), at the end of the step, by name.
        moment_points: Those reference points, by name.
        axial_forces: The force along its axis of each condition with an axis, by name.
        size: The step as a multiple of the nominal load step.
        strain_increment: The largest strain of the step in any active child (all ranks):
            the spectral norm of ΔF − I, the largest over the converged parts of the step.
        choice: Why the step has its size, when a step controller chose it
            (:class:`~fenicsx_mpm.step_control.StepChoice`), else ``None``.
    """

    step: int
    attempts: list[NewtonHistory]
    reactions: dict[str, np.ndarray]
    torques: dict[str, float]
    cuts: int
    wall_time: float = 0.0
    particles_crossed: int = 0
    moments: dict[str, np.ndarray] = field(default_factory=dict)
    moment_points: dict[str, np.ndarray] = field(default_factory=dict)
    axial_forces: dict[str, float] = field(default_factory=dict)
    size: float = 1.0
    strain_increment: float = 0.0
    choice: Any = None

    @property
    def forces(self) -> dict[str, np.ndarray]:
        """Resultant force on each boundary condition (the same as :attr:`reactions`)."""
        return self.reactions

    def moment_about(self, name: str, point: Sequence[float]) -> np.ndarray:
        """Moment of condition ``name``'s reactions about another ``point``, ``shape=(3,)``."""
        arm = self.moment_points[name] - np.asarray(point, dtype=np.float64)
        return self.moments[name] + np.cross(arm, self.reactions[name])

    @property
    def iterations(self) -> int:
        """Newton iterations (linear solves, predictor included) of the converged attempts."""
        return sum(a.solves for a in self.attempts if a.converged)

    @property
    def solves(self) -> int:
        """Linear solves of every attempt, converged or not."""
        return sum(a.solves for a in self.attempts)

    @property
    def evaluations(self) -> int:
        """Residual evaluations of every attempt (line-search trials included)."""
        return sum(a.evaluations for a in self.attempts)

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
        loads: Tractions and pressures on facets, ramped over the steps
            (:mod:`fenicsx_mpm.loads`).
        formulation: ``"F"`` (standard) or ``"Fbar"`` (F̄-patch).
        mesh_motion: ``"reset"``, ``"follow"`` or a :class:`~fenicsx_mpm.motion.GridMotion`
            (:class:`~fenicsx_mpm.motion.RigidRotation`, :class:`~fenicsx_mpm.motion.RigidGrid`,
            :class:`~fenicsx_mpm.motion.ZonedGrid`).
        gravity: Body force per unit mass, ``shape=(3,)``, or ``None``.
        gravity_per_step: Added to ``gravity`` by each load step (a step of size ``s``
            adds ``s`` times it, a cut step its part), so that gravity is ramped on with
            the steps a controller chooses; ``None``: ``gravity`` stays as set.
        petsc_options: PETSc options of the linear solver (default: MUMPS LU inside GMRES,
            a step's factors kept for its later Newton solves, up to
            :data:`~fenicsx_mpm.linear_solver.DIRECT_MAX_DOFS` DOFs, GMRES + GAMG above;
            ``ksp_type: preonly`` factorises at every solve).
        petsc_options_prefix: Options prefix, as for DOLFINx problems.
        rtol: Tolerance on the normalised out-of-balance force.
        atol: Absolute tolerance on the out-of-balance force (for load-free steps).
        max_iterations: Newton iterations per attempt.
        max_cuts: How many times a failing step may be halved.
        max_backtracks: How many times the line search may halve a Newton correction
            (0: full Newton steps only).
        predictor: Start of Newton (see :mod:`fenicsx_mpm.newton`): ``"extrapolated"``
            (the previous step's converged increment carried with the grid, falling back to
            the linear predictor) or ``"linear"``.
        integration: How the children are integrated (see :mod:`fenicsx_mpm.step_assembly`):
            ``"particles"`` (standard MPM: each particle carries its own volume) or
            ``"filled"`` (every child of a parent holding particles is integrated over its
            whole volume: its particles' weights are scaled to it, and a child left
            without particles gets a point at its centroid carrying the parent's mean
            history). ``"filled"`` removes the cell-crossing error where the material
            fills the mesh (a confined soil, as in the vane test); at a free surface it
            would count a parent's empty part as material. ``"mixed"`` integrates a parent
            as ``"filled"`` where the material fills it and as ``"particles"`` where it
            does not (a free surface; :func:`~fenicsx_mpm.step_assembly.filled_parents`).
        search: Particle locator with ``locate(x, cells)`` (default: the walking search).
        on_lost: ``"raise"`` or ``"drop"`` (with a warning) for particles leaving the mesh.
        V: The displacement space (:func:`~fenicsx_mpm.forms.displacement_space`), so that
            ``bcs`` can be built on it before the problem; built here if not given.
        form_compiler_options: Passed to FFCx.
        jit_options: Passed to the JIT compiler.

    Raises:
        ValueError: Before any work, for a mesh that is not tetrahedral and affine or has
            degenerate or inverted cells (:func:`~fenicsx_mpm.meshes.check_cells`); an
            unknown formulation, motion, predictor or ``on_lost``; a material that is not
            a :class:`~fenicsx_mpm.materials.Material`; NaN or inf in ``gravity``,
            ``gravity_per_step``, ``rtol`` or ``atol``, ``rtol ≤ 0``; negative or
            non-integer counts; PETSc options that name no available solver or
            preconditioner; particles
            outside the owned cells, of unknown material, with NaN/inf, non-positive
            volumes, ``det F ≤ 0`` or repeated gids; bad boundary conditions (see
            :meth:`set_bcs`).
    """

    def __init__(
        self,
        msh: dolfinx.mesh.Mesh,
        particles: ParticleSet,
        material,
        *,
        bcs: Sequence[DisplacementBC] = (),
        loads: Sequence[SurfaceLoad] = (),
        formulation: str = "Fbar",
        mesh_motion: MeshMotion = "reset",
        gravity: Sequence[float] | None = None,
        gravity_per_step: Sequence[float] | None = None,
        petsc_options: dict | None = None,
        petsc_options_prefix: str = "mpm_",
        rtol: float = 1e-9,
        atol: float = 0.0,
        max_iterations: int = 25,
        max_cuts: int = 5,
        max_backtracks: int = 6,
        predictor: str = "extrapolated",
        integration: str = "particles",
        search=None,
        on_lost: str = "raise",
        V: dolfinx.fem.FunctionSpace | None = None,
        form_compiler_options: dict | None = None,
        jit_options: dict | None = None,
    ):
        # Every argument is checked before anything is built (forms are compiled below).
        check_parent_mesh(msh, "MPMProblem")
        check_cells(msh, "MPMProblem")
        if formulation not in ("F", "Fbar"):
            raise ValueError(f"formulation must be 'F' or 'Fbar', got {formulation!r}")
        if on_lost not in ("raise", "drop"):
            raise ValueError(f"on_lost must be 'raise' or 'drop', got {on_lost!r}")
        self.msh = msh
        self.comm = msh.comm
        self.materials = checked_materials(material)
        small = {bool(getattr(m, "small_strain", False)) for m in self.materials.values()}
        if len(small) != 1:
            raise ValueError("materials mix small-strain and finite-strain kinematics")
        self.small_strain = small.pop()
        self.formulation = formulation
        self.motion = as_mesh_motion(mesh_motion)
        self.gravity = None if gravity is None else check_vector(gravity, "MPMProblem: gravity")
        self.gravity_per_step = (
            None
            if gravity_per_step is None
            else check_vector(gravity_per_step, "MPMProblem: gravity_per_step")
        )
        for name, value, lowest in (
            ("max_iterations", max_iterations, 0),
            ("max_cuts", max_cuts, 0),
            ("max_backtracks", max_backtracks, 0),
        ):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise ValueError(f"MPMProblem: {name} must be an integer, got {value!r}")
            if value < lowest:
                raise ValueError(f"MPMProblem: {name} must be ≥ {lowest}, got {value}")
        if not (is_number(rtol) and np.isfinite(rtol) and rtol > 0.0):
            raise ValueError(f"MPMProblem: rtol must be finite and > 0, got rtol={rtol!r}")
        if not (is_number(atol) and np.isfinite(atol) and atol >= 0.0):
            raise ValueError(f"MPMProblem: atol must be finite and ≥ 0, got atol={atol!r}")
        check_petsc_options(petsc_options)
        self.max_cuts = int(max_cuts)
        self.newton_options = NewtonOptions(
            float(rtol), float(atol), int(max_iterations), int(max_backtracks)
        )
        if predictor not in PREDICTORS:
            raise ValueError(f"predictor must be one of {PREDICTORS}, got {predictor!r}")
        self.predictor = predictor
        if integration not in INTEGRATIONS:
            raise ValueError(f"integration must be one of {INTEGRATIONS}, got {integration!r}")
        self.integration = integration
        self._faces = self._walls = self._material_parents = None
        self.timings = Timings()
        self._last_grid_rotation: np.ndarray | None = None  # the grid's turn in the last step
        self.on_lost = on_lost
        self.step_index = 0
        self.lost_gids: list[np.ndarray] = []
        # The SearchResults of the last (sub)steps with a search (bounded: each holds 28 bytes
        # per particle, and a long run must not grow by them).
        self.search_statistics: deque = deque(maxlen=SEARCH_LOG_LENGTH)
        # Δu and the out-of-balance force (reactions at constrained DOFs) of the last
        # converged (sub)step, on the local DOFs.
        self.last_increment: np.ndarray | None = None
        self.last_out_of_balance: np.ndarray | None = None

        particles = self._validated(particles)  # before the forms are compiled

        self.forms: StepForms = create_step_forms(
            msh,
            fbar=formulation == "Fbar",
            small_strain=self.small_strain,
            V=V,
            form_compiler_options=form_compiler_options,
            jit_options=jit_options,
        )
        V = self.forms.V
        self.V = V
        imap = V.dofmap.index_map
        self._num_owned_nodes = imap.size_local
        self._X_nodes = V.tabulate_dof_coordinates()[:, :3].copy()  # initial grid nodes
        ncells = msh.topology.index_map(3).size_local
        x = msh.geometry.x[msh.geometry.dofmaps[0][:ncells]]
        self._child_volume0 = np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 48.0  # |parent|/8
        self.motion.bind(msh, self._X_nodes)
        if search is None and self.motion.locates_particles:
            search = create_search(msh)
        self.search = search
        if integration != "particles":  # the voids the material encloses are integrated too
            walking = isinstance(search, WalkingSearch) and search.msh is msh
            self._faces = (search.neighbours, search.exterior) if walking else face_table(msh)
        self.set_bcs(bcs)
        self.set_loads(loads)

        self.linear_solver = FreeDofSolver(
            self.comm, petsc_options, petsc_options_prefix, 3 * imap.size_global
        )
        self.particles = particles
        if self._faces is not None:  # the parents the material filled at the start
            self._material_parents = np.zeros(msh.topology.index_map(3).size_local, bool)
            self._material_parents[particles.cell] = True

    # ------------------------------------------------------------------ set-up helpers
    def _validated(self, particles: ParticleSet) -> ParticleSet:
        if not isinstance(particles, ParticleSet):
            raise ValueError(
                f"MPMProblem: particles must be a ParticleSet, got {type(particles).__name__}"
            )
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
        for mid, mat in self.materials.items():
            own = particles.strength[particles.material == mid]
            varied = self.comm.allreduce(bool(np.any(own != 1.0)), op=MPI.LOR)
            if varied and not mat.accepts_strength:
                raise ValueError(
                    f"particles of material {mid} carry their own strength, but "
                    f"{type(mat).__name__} has no strength to scale"
                )
        # Values: checked on every rank and refused on all (one rank's NaN must not leave
        # the others waiting in the first collective of a load step).
        errors = particle_errors(particles)
        gids = np.concatenate(self.comm.allgather(particles.gid))
        if np.unique(gids).size != gids.size:
            errors.append(f"{gids.size - np.unique(gids).size} particle gids are repeated")
        errors = [e for rank in self.comm.allgather(errors) for e in rank]
        if errors:
            raise ValueError(f"MPMProblem: particles: {errors[0]}")
        return particles

    def synchronise_bc(self, bc: DisplacementBC) -> DisplacementBC:
        """The condition with every node any rank constrains, on each rank holding it.

        Collective. A node seen as constrained by one rank's facets is then constrained on
        every rank that holds it (owned or ghost), so node sets agree across ranks.
        """
        imap = self.V.dofmap.index_map
        marker = dolfinx.la.vector(imap, 1, dtype=np.int32)
        marker.array[:] = 0
        marker.array[bc.nodes] = 1
        marker.scatter_reverse(dolfinx.la.InsertMode.add)
        marker.scatter_forward()
        return bc.on_nodes(np.flatnonzero(marker.array > 0).astype(np.int32))

    # ------------------------------------------------------------------ public API
    def set_bcs(self, bcs: Sequence[DisplacementBC]) -> None:
        """Replace the boundary conditions (e.g. between the stages of an analysis).

        Collective.

        Raises:
            ValueError: If an entry is not a :class:`DisplacementBC`, one constrains no
                node on any rank (its facets select nothing), its nodes are not local nodes,
                or its increment is not finite.
        """
        bcs = list(bcs)
        for bc in bcs:
            if not isinstance(bc, DisplacementBC):
                raise ValueError(
                    f"set_bcs: boundary conditions must be DisplacementBC (from fixed, "
                    f"prescribed, ...), got {type(bc).__name__}"
                )
        num_nodes = self._X_nodes.shape[0]
        for bc in bcs:
            nodes = np.asarray(bc.nodes)
            outside = nodes.size and (nodes.min() < 0 or nodes.max() >= num_nodes)
            if self.comm.allreduce(bool(outside), op=MPI.LOR):
                raise ValueError(
                    f"set_bcs: boundary condition {bc.name!r} has nodes that are not local "
                    f"nodes of this problem's space (another mesh or space?)"
                )
            if self.comm.allreduce(int(nodes.size), op=MPI.SUM) == 0:
                raise ValueError(
                    f"set_bcs: boundary condition {bc.name!r} constrains no node: its facets "
                    "select nothing (an empty tag, or a locator that matches no facet)"
                )
            finite = np.all(np.isfinite(bc.values(self.grid_nodes, 1.0)))
            if not self.comm.allreduce(bool(finite), op=MPI.LAND):
                raise ValueError(
                    f"set_bcs: boundary condition {bc.name!r} prescribes non-finite increments"
                )
        self.bcs = [self.synchronise_bc(bc) for bc in bcs]
        owned = self._num_owned_nodes * 3
        self._constrained = np.zeros(owned, dtype=bool)
        for bc in self.bcs:
            d = bc.dofs
            self._constrained[d[d < owned]] = True
        self._bc_dofs = (
            np.concatenate([bc.dofs for bc in self.bcs]) if self.bcs else np.zeros(0, np.int64)
        )
        if self._faces is not None:
            self._walls = wall_faces(self.V, self._faces[1], self._bc_dofs)

    def set_loads(self, loads: Sequence[SurfaceLoad]) -> None:
        """Replace the surface loads (each keeps the load it has applied so far).

        Raises:
            ValueError: If an entry is not a :class:`~fenicsx_mpm.loads.SurfaceLoad`.
        """
        loads = list(loads)
        for load in loads:
            if not isinstance(load, SurfaceLoad):
                raise ValueError(
                    f"set_loads: loads must be SurfaceLoad (from traction, pressure), got "
                    f"{type(load).__name__}"
                )
        self.loads = loads

    def bodies(self) -> list[RigidBodyMotion]:
        """The moving structures of the problem (of the grid motion and the conditions).

        Each is advanced once per converged (sub)step, however many objects refer to it.
        """
        out: list[RigidBodyMotion] = []
        for body in [*self.motion.bodies(), *(bc.body for bc in self.bcs)]:
            if body is not None and all(body is not b for b in out):
                out.append(body)
        return out

    def checkpoint(self, path: str | Path, *, user_data: Any = None) -> Path:
        """Write the full state to the checkpoint folder ``path``, atomically (collective).

        Between load steps. The state is every particle field (with global ids), the step
        counter, the grid displacement and rotation angle, the last converged increment,
        out-of-balance force and grid turn (the Newton predictor's start), the dropped
        particles, and, for checks on restart, the settings, materials, boundary
        conditions and an identity of the mesh (:mod:`fenicsx_mpm.checkpoint`).

        Args:
            path: The checkpoint folder; a previous checkpoint in it is replaced only once
                the new one is complete.
            user_data: JSON-serialisable data kept with the checkpoint (rank 0's), e.g. the
                history of the steps so far; :meth:`restore` returns it.

        Returns:
            The path of the checkpoint's manifest.

        Raises:
            ValueError: If ``path`` cannot be written or ``user_data`` is not JSON.
            CheckpointError: If a rank could not write its file.
        """
        return write_checkpoint(self, path, user_data=user_data)

    def restore(self, path: str | Path) -> Any:
        """Continue from the checkpoint in folder ``path`` (collective).

        Call it on a freshly built problem set up as the checkpointed one was when the
        checkpoint was written: the same mesh, materials, settings, grid motion and
        boundary conditions for the next step. The restored state is exact; the steps
        that follow are those of the uninterrupted run bit for bit when the linear solves
        are reproducible (serially; MUMPS on several ranks need not be, from run to run),
        and on another number of ranks to the round-off of the parallel solves.

        Returns:
            The ``user_data`` stored by :meth:`checkpoint`.

        Raises:
            CheckpointError: If the checkpoint is missing, truncated or corrupted (naming
                the file), of another mesh, or of a problem set up differently; the
                problem is then left unchanged.
        """
        return restore_checkpoint(self, path)

    @property
    def grid_nodes(self) -> np.ndarray:
        """Current positions of the grid nodes (owned and ghost), ``shape=(num_nodes, 3)``."""
        return self._X_nodes + self.forms.Ug.x.array.reshape(-1, 3)

    def solve_step(self, size: float = 1.0) -> StepResult:
        """Advance one load step, cutting it in halves where Newton fails.

        Args:
            size: The step as a multiple of the nominal load step: the prescribed
                increments, the structures' motion and the loads' increments all scale by
                it (a step controller, :mod:`fenicsx_mpm.step_control`, chooses it).

        Returns:
            The step's Newton histories, reactions and torques.

        Raises:
            ConvergenceError: If the step fails after ``max_cuts`` halvings; the problem is
                left in its last converged state.
            LostParticlesError: If particles left the mesh (``on_lost="raise"``); the
                problem is left in its last converged state.
        """
        start = time.perf_counter()
        if not (is_number(size) and np.isfinite(size) and size > 0.0):
            raise ValueError(f"solve_step: size must be finite and > 0, got {size!r}")
        size = float(size)
        self.motion.check_step(size)  # a grid that cannot take the step: refused before work
        self.step_index += 1
        attempts: list[NewtonHistory] = []
        out: dict = {"resultants": Resultants(), "cuts": 0, "crossed": 0, "strain": 0.0}
        saved = self._save()
        try:
            self._advance(size, 0, attempts, out)
        except LostParticlesError:
            self._restore(saved)
            raise
        except StepFailure as err:
            self._restore(saved)
            raise ConvergenceError(
                f"load step {self.step_index + 1} did not converge after {self.max_cuts} "
                f"step cuts ({err}); the last converged state is kept",
                self.step_index + 1,
                attempts,
            ) from None
        wall = time.perf_counter() - start
        self.timings["step"] += wall
        res = out["resultants"]
        return StepResult(
            self.step_index,
            attempts,
            res.forces,
            res.torques,
            out["cuts"],
            wall,
            out["crossed"],
            res.moments,
            res.points,
            res.axial_forces,
            size,
            out["strain"],
        )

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
    def _save(self):
        return (
            None if self.gravity is None else self.gravity.copy(),
            self.particles.copy(),
            self.forms.Ug.x.array.copy(),
            self.motion.state(),
            [(b, b.state()) for b in [*self.bodies(), *self.loads]],
            self.last_increment,
            self._last_grid_rotation,
        )

    def _restore(self, saved) -> None:
        (self.gravity, self.particles, ug, motion, bodies, self.last_increment,
         self._last_grid_rotation) = saved  # fmt: skip
        self.forms.Ug.x.array[:] = ug
        self.motion.set_state(motion)
        for body, state in bodies:
            body.set_state(state)
        self.step_index -= 1

    def _advance(self, fraction: float, depth: int, attempts: list, out: dict) -> None:
        try:
            self._attempt(fraction, attempts, out, extrapolate=self.predictor == "extrapolated")
        except StepFailure:
            retried = attempts[-1].predictor == "extrapolated"
            try:
                if not retried:
                    raise
                self._attempt(fraction, attempts, out, extrapolate=False)
            except StepFailure:
                if depth >= self.max_cuts:
                    raise
                out["cuts"] += 1
                self._advance(0.5 * fraction, depth + 1, attempts, out)
                self._advance(0.5 * fraction, depth + 1, attempts, out)

    def _system(self, fraction: float) -> StepSystem:
        """The discrete system of a (sub)step covering ``fraction`` of the load step."""
        with self.timings.measure("setup"):
            du_bc = np.zeros_like(self.forms.du.x.array)
            x_nodes = self.grid_nodes
            for bc in self.bcs:
                du_bc[bc.dofs] = bc.values(x_nodes, fraction)
            return StepSystem(
                self.forms,
                self.particles,
                self.materials,
                constrained_owned=self._constrained,
                du_bc=du_bc,
                bc_dofs=self._bc_dofs,
                child_volume0=self._child_volume0,
                grid_nodes=x_nodes,
                gravity=self._gravity_at(fraction),
                timings=self.timings,
                integration=self.integration,
                surface_force=assemble_loads(self.loads, self.V, self._X_nodes, x_nodes, fraction),
                faces=None
                if self._faces is None
                else (self._faces[0], self._walls, self._material_parents),
            )

    def _gravity_at(self, fraction: float) -> np.ndarray | None:
        """Gravity at the end of a (sub)step covering ``fraction`` of the load step."""
        if self.gravity_per_step is None:
            return self.gravity
        start = np.zeros(3) if self.gravity is None else self.gravity
        return start + fraction * self.gravity_per_step

    def _attempt(self, fraction: float, attempts: list, out: dict, *, extrapolate: bool):
        history = NewtonHistory(fraction)
        attempts.append(history)
        system = self._system(fraction)
        try:
            guess = self._extrapolated_increment(system) if extrapolate else None
            solve_increment(system, self.linear_solver, self.newton_options, history, guess)
            self._commit(fraction, system, out)
        finally:
            system.destroy()

    def _extrapolated_increment(self, system: StepSystem) -> np.ndarray | None:
        """The last converged increment carried with the grid, scaled to the new one.

        With a rotating grid the increment's vectors turn with the grid, since the last
        step's deformation mode is attached to the mesh (about a common axis this also
        maps the blade's rotation increment onto the new one exactly). The scale is the
        least-squares fit of the carried increment to the new prescribed increments at the
        constrained DOFs; without prescribed increments there is nothing to scale by, and
        ``None`` is returned (as when there is no previous increment).
        """
        if self.last_increment is None:
            return None
        prev = self.last_increment.reshape(-1, 3)
        if self._last_grid_rotation is not None:
            prev = prev @ self._last_grid_rotation.T
        prev = prev.ravel()
        owned = self._num_owned_nodes * 3
        dofs = self._bc_dofs[self._bc_dofs < owned]
        a, b = prev[dofs], system.du_bc[dofs]
        num, den = self.comm.allreduce(np.array([a @ b, a @ a]), op=MPI.SUM)
        if not den > 0.0:
            return None
        return (num / den) * prev

    def linearisation(self, du: np.ndarray) -> tuple[np.ndarray, PETSc.Mat, np.ndarray]:
        """Out-of-balance force and consistent tangent at a given increment (nothing committed).

        For checks of the tangent (Taylor tests) and for users' own solvers.

        Args:
            du: Increment Δu on the local DOFs (owned and ghost), ``shape=(num_nodes * 3,)``.

        Returns:
            The out-of-balance force on the owned DOFs, the tangent (a PETSc matrix on all
            DOFs, owned by the caller; rows of inactive DOFs are empty), and the local
            indices of the free DOFs.
        """
        system = self._system(1.0)
        self.forms.du.x.array[:] = du
        try:
            system.evaluate(tangent=True)
            K, system.K = system.K, None  # the caller's now
            return system.r[: self._num_owned_nodes * 3].copy(), K, system.free
        finally:
            self.forms.du.x.array[:] = 0.0
            system.destroy()

    def _commit(self, fraction: float, system: StepSystem, out: dict) -> None:
        """Take the converged increment: reactions, particle state, positions, grid."""
        sf, p = self.forms, self.particles
        du = sf.du.x.array.reshape(-1, 3)
        strain = system.strain_increment()
        out["strain"] = max(out["strain"], self.comm.allreduce(strain, op=MPI.MAX))
        grid = self.motion.step(self._X_nodes, sf.Ug.x.array, sf.du.x.array, fraction)
        with self.timings.measure("particle_update"):
            x_end_nodes = self.grid_nodes + du  # where the material at the nodes went
            displacement = np.einsum("pa,pai->pi", system.N, du[self.V.dofmap.list[p.cell]])
            cells_before = p.cell.copy()
            self.particles, dropped, found = update_particles(
                p,
                system.particle_state(),
                displacement,
                search=None if grid.to_mesh is None else self.search,
                to_mesh=grid.to_mesh,
                on_lost=self.on_lost,
                comm=self.comm,
                timings=self.timings,
            )
        if found is not None:
            self.search_statistics.append(found)
            # A particle that left this rank's cells (-1) crossed too; counted before migration.
            crossed = int(np.count_nonzero(np.asarray(found.cells) != cells_before))
            out["crossed"] += self.comm.allreduce(crossed, op=MPI.SUM)
        if dropped is not None:
            self.lost_gids.append(dropped)

        # The structures and the grid take the step's motion; the moments are about the
        # structures' positions at the end of it.
        for body in [*self.bodies(), *self.loads]:
            body.commit(fraction)
        self.gravity = self._gravity_at(fraction)
        self.motion.commit(grid)
        out["resultants"] = boundary_reactions(
            self.bcs, system.r, x_end_nodes, self._num_owned_nodes, self.comm
        )
        self._last_grid_rotation = grid.turn
        sf.Ug.x.array[:] = grid.Ug
        self.last_increment = sf.du.x.array.copy()
        self.last_out_of_balance = system.r.copy()
        sf.du.x.array[:] = 0.0
        if self.comm.size > 1:  # particles in ghost cells or beyond go to their owners
            with self.timings.measure("migration"):
                self.particles = migrate_particles(
                    self.msh, self.particles, to_mesh=grid.to_mesh, on_lost=self.on_lost
                )
        fills = self.integration in ("filled", "mixed")
        if fills and self.formulation == "Fbar" and not self.small_strain:
            # Particles that crossed into a patch bring their own volumetric history, which
            # the patch's single ΔJ̄ could never relax (Newton then stalls): give them the
            # patch's. Without crossing every particle of a patch has it already.
            with self.timings.measure("particle_update"):
                patch_volumetric_state(
                    self.particles, self.materials, self.msh.topology.index_map(3).size_local
                )
