"""The discrete system of one load (sub)step: kinematics, particle sums, residual, tangent.

A :class:`StepSystem` is built at the start of a (sub)step from the particles where they
are and lives until the step is committed or abandoned. At a trial increment Δu it
evaluates, in order:

1. ΔF at the 8 child points of every active parent (a compiled expression), and for F̄
   the patch average ΔJ̄ weighted by the particle volume each child holds, so
   ΔF̄ = (ΔJ̄/ΔJ)^{1/3} ΔF (the numpy half of F̄);
2. the return map at every particle (:mod:`fenicsx_mpm.materials`);
3. the particle sums per child (Σ V₀ τ and Σ V₀ ∂τ/∂ΔF̄) as sorted segment sums, written
   into the forms' quadrature coefficients;
4. the internal force (residual form) and, on request, the tangent K_loc with the F̄
   condensation C D⁻¹ B (the form half of F̄).

Particles are kept in the order of their child within the step (sorted once), so the
return map reads and writes contiguous segments and the child sums need no scatter-add.
Every PETSc object of the step (tangent, F̄ blocks, work vectors) is created once here and
refilled in place at each Newton iteration.
"""

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

import basix
import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import dolfinx.la

from fenicsx_mpm._assembly_kernels import moduli, segment_sums
from fenicsx_mpm.forms import StepForms
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.subdivision import CHILD_NODES
from fenicsx_mpm.timing import Timings

__all__ = [
    "FILL_FRACTION",
    "ChildSums",
    "StepFailure",
    "StepSystem",
    "enclosed_voids",
    "filled_parents",
    "parent_sums",
    "void_states",
    "wall_faces",
]

_ISO = basix.create_element(basix.ElementFamily.iso, basix.CellType.tetrahedron, 1)

FILL_FRACTION = 0.9
"""Mixed integration: a parent counts as filled when its particles' current volumes add up
to at least this fraction of its own (or when it is enclosed, see :func:`filled_parents`).
A parent at a free surface is then integrated as filled only if at most a tenth of it may
be void; one below the fraction keeps its particles' volumes."""


class StepFailure(Exception):
    """An attempt at a (sub)step failed (inverted child, non-finite state, failed solve)."""


class ChildSums:
    """Sums of per-particle values over the particles of each active child.

    Args:
        slot: Active child of each particle (``8 × position of its parent among the active
            cells + child``), ``shape=(n,)``.
        num_slots: Number of active children (8 per active parent).

    Attributes:
        order: Permutation that sorts the particles by ``slot`` (stable).
    """

    def __init__(self, slot: np.ndarray, num_slots: int):
        self.order = np.argsort(slot, kind="stable")
        s = slot[self.order]
        self.starts = np.flatnonzero(np.r_[True, s[1:] != s[:-1]]) if s.size else s
        self.slots = s[self.starts]
        self.num_slots = num_slots
        self._out: dict[int, np.ndarray] = {}

    def __call__(self, values: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """Per-child sums of ``weights · values`` (sorted order, ``shape=(n, k)``, ``(n,)``).

        Returns:
            ``shape=(num_slots, k)``, overwritten by the next call with the same ``k``
            (reusing the memory saves its page faults at every Newton iteration).
        """
        k = values.shape[1]
        if k not in self._out:  # children without particles stay 0
            self._out[k] = np.zeros((self.num_slots, k))
        out = self._out[k]
        values, weights = np.ascontiguousarray(values), np.ascontiguousarray(weights)
        segment_sums(values, weights, self.starts, self.slots, out)
        return out


class StepSystem:
    """Residual and tangent of a (sub)step at the current increment ``forms.du``.

    Args:
        forms: The compiled forms of the problem (``forms.du`` is the Newton iterate).
        particles: The particles at the start of the step.
        materials: Material by id.
        constrained_owned: Mask of constrained owned DOFs, ``shape=(num_owned_nodes * 3,)``.
        du_bc: Prescribed increments on the local DOFs (0 elsewhere).
        bc_dofs: Local DOFs (owned and ghost) of every boundary condition.
        child_volume0: Initial volume of the children of each local cell, ``shape=(ncells,)``.
        grid_nodes: Grid nodes at the start of the step, ``shape=(num_nodes, 3)``.
        gravity: Body force per unit mass, or ``None``.
        timings: Where the time of each part is added.
        integration: ``"particles"`` (each particle over its own volume), ``"filled"``
            (every child of a parent holding particles over its whole volume, see
            :func:`_integration_points`) or ``"mixed"`` (filled where the material fills
            the parent, see :func:`filled_parents`).
        surface_force: Nodal forces of surface loads on the local DOFs, or ``None``.
        faces: The neighbour table, its walls and the parents that held material at the
            start (:func:`enclosed_voids`): with filled or mixed integration the voids the
            material encloses are then integrated too; ``None``: never.

    Attributes:
        cells: Active parents (holding particles, or enclosed voids), sorted.
        voids: The enclosed empty parents among them.
        filled: Which active parents are integrated over their whole volume.
        free: Owned free DOFs (active, unconstrained), local indices.
        active: Mask of owned active DOFs.
        is_free: The free DOFs as a PETSc index set (global numbering).
        N: Basis of the P1-iso-P2 element at the particles, ``shape=(n, 10)``.
        K: Tangent on all DOFs (refilled by :meth:`assemble_tangent`).
        b: Internal force at the current Δu (local DOFs, ghosts accumulated).
        r: Out-of-balance force b − f_ext.
    """

    def __init__(
        self,
        forms: StepForms,
        particles: ParticleSet,
        materials: dict,
        *,
        constrained_owned: np.ndarray,
        du_bc: np.ndarray,
        bc_dofs: np.ndarray,
        child_volume0: np.ndarray,
        grid_nodes: np.ndarray,
        gravity: np.ndarray | None,
        timings: Timings,
        integration: str = "particles",
        surface_force: np.ndarray | None = None,
        faces: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
    ):
        self.forms, self.particles, self.materials = forms, particles, materials
        self.msh, self.V = forms.V.mesh, forms.V
        self.comm = self.msh.comm
        self.timings = timings
        self.du_bc, self.bc_dofs, self.grid_nodes = du_bc, bc_dofs, grid_nodes
        imap = self.V.dofmap.index_map
        self.num_owned = imap.size_local * 3
        p = particles
        occupied = np.unique(p.cell).astype(np.int32)
        self.voids = np.empty(0, dtype=np.int32)
        void_state = None
        if integration != "particles" and faces is not None:  # collective
            voids = enclosed_voids(self.msh, occupied, *faces)
            sums, material, found = void_states(self.msh, p, voids, faces[0])
            self.voids, void_state = voids[found], (sums[found], material[found])
        self.cells = np.union1d(occupied, self.voids).astype(np.int32)
        nslots = self.cells.size * 8
        slot = np.searchsorted(self.cells, p.cell) * 8 + p.child
        self.vol_child = np.repeat(child_volume0[self.cells], 8)[:, None]
        self._Pg = None  # Fg⁻¹ of the grid at the start of the step, per child
        grid_J = 1.0
        if not forms.small_strain:
            Fg = forms.Fg_expr.eval(self.msh, self.cells).reshape(-1, 3, 3)
            grid_J = _det3(Fg)
            self._Pg = _inv3(Fg, grid_J)
        # The particle volume each child holds (the weight of the F̄ patch average).
        held = np.bincount(slot, weights=p.volume, minlength=nslots)
        volume = self.vol_child[:, 0] * grid_J  # of each active child, at the start
        fill = filled_parents(
            integration,
            self.V,
            self.cells,
            held.reshape(-1, 8).sum(axis=1),
            volume.reshape(-1, 8).sum(axis=1),
        )
        void_at = np.searchsorted(self.cells, self.voids)
        fill[void_at] = True
        self.filled = fill
        self._fill_slot = np.repeat(fill, 8)
        voids = None if void_state is None else (void_at, *void_state)
        points = _integration_points(p, slot, held, volume, self._fill_slot, voids)
        self.num_particles = len(p)
        self.num_virtual = points["slot"].size - len(p)
        self.sums = ChildSums(points["slot"], nslots)
        order = self.sums.order
        self.slot = points["slot"][order]
        # Start-of-step state in child order (fixed within the step).
        self._be_n, self._eps_p_n = points["be"][order], points["eps_p"][order]
        self._volume0 = np.ascontiguousarray(points["volume0"][order])
        self._material = points["material"][order]
        strength = points["strength"][order]
        self._strength = None if np.all(strength == 1.0) else np.ascontiguousarray(strength)
        if self.num_virtual == 0:  # the particles' own volumes, in child order
            held = self.sums(np.ones((len(p), 1)), p.volume[order])[:, 0].copy()
        self.weight = np.where(self._fill_slot, volume, held)
        # The tangent form includes F̄'s condensed term (fenicsx_mpm.tangent_kernel).
        self.compiled = {name: forms.create(name, self.cells) for name in ("residual", "tangent")}
        self.free, self.active = self._free_dofs(constrained_owned)
        self.is_free = PETSc.IS().createGeneral(
            (imap.local_range[0] * 3 + self.free).astype(PETSc.IntType), comm=self.comm
        )
        self._ghosted = dolfinx.la.vector(imap, 3)
        self.N = _ISO.tabulate(0, p.xi)[0, :, :, 0]
        self.fext = self._external_force(gravity)
        if surface_force is not None:  # tractions and pressures (fenicsx_mpm.loads)
            self.fext += surface_force
        # V₀ / |child|₀ per point: the sums are then the densities the forms take.
        self._density_weight = self._volume0 / self.vol_child[self.slot, 0]
        self._outputs = None  # the return map's outputs, reused across iterations
        self._moduli_out = None
        self._held = self.weight > 0
        _set_quadrature(forms.w, self.cells, self.weight[:, None] / self.vol_child)
        self.K = dolfinx.fem.petsc.create_matrix(self.compiled["tangent"])
        self._x, self._y = self.K.createVecs()
        self._dF = None  # ΔF at the children for the current Δu, if already computed
        self.update: dict = {}
        self.b = self.r = None

    # ------------------------------------------------------------------ the increment
    @property
    def du(self) -> np.ndarray:
        """The Newton iterate Δu on the local DOFs (a view of ``forms.du``)."""
        return self.forms.du.x.array

    def set_increment(self, values: np.ndarray) -> None:
        """Set Δu on the owned free and the constrained DOFs (0 elsewhere), ghosts updated."""
        du = self.du
        du[:] = 0.0
        du[self.free] = values[self.free]
        du[self.bc_dofs] = self.du_bc[self.bc_dofs]
        self.forms.du.x.scatter_forward()
        self._dF = None

    def clear_increment(self) -> None:
        """Set Δu = 0 on every DOF."""
        self.du[:] = 0.0
        self._dF = None

    def add_correction(self, delta: np.ndarray, alpha: float = 1.0, max_halvings: int = 8):
        """Add ``alpha · delta`` on the free DOFs, halved while it would invert a held child.

        Near a limit load the plastic tangent is soft, and a full correction can fold a
        thin child inside out although the converged state is far from that; halving keeps
        the iterate admissible instead of failing the whole step.

        Returns:
            The multiple of ``delta`` added.
        """
        du = self.du
        du[self.free] += alpha * delta
        for _ in range(max_halvings):
            self.forms.du.x.scatter_forward()
            dF = self._child_dF()
            bad = bool(np.any(_det3(dF[self._held]) <= 0.0))
            if not self.comm.allreduce(bad, op=MPI.LOR):
                self._dF = dF
                return alpha
            alpha *= 0.5
            du[self.free] -= alpha * delta
        self.forms.du.x.scatter_forward()  # still inverted: the evaluation fails the attempt
        self._dF = None
        return alpha

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, *, tangent: bool = False) -> None:
        """Stresses and out-of-balance force (and the tangent) at the current Δu.

        Raises:
            StepFailure: If a held child is inverted or a stress is not finite (collective).
        """
        sf, t = self.forms, self.timings
        nact = self.cells.size
        with t.measure("kinematics"):
            dF = self._child_dF() if self._dF is None else self._dF
            self._dF = None
            dJ = _det3(dF)
            inverted = not np.all(np.isfinite(dJ)) or np.any(dJ[self._held] <= 0.0)
            if self.comm.allreduce(bool(inverted), op=MPI.LOR):  # every rank cuts the step
                raise StepFailure("a child with particles was inverted (det ΔF ≤ 0)")
            ratio = Jbar = None
            dFbar = dF
            if sf.fbar:
                w = self.weight.reshape(nact, 8)
                Jbar = np.repeat((w * dJ.reshape(nact, 8)).sum(axis=1) / w.sum(axis=1), 8)
                ratio = np.cbrt(Jbar / dJ)
                dFbar = ratio[:, None, None] * dF
            # ∇ₓ at the end of the step is ∇₀ M on a child (identity at small strain).
            M = None if sf.small_strain else self._Pg @ _inv3(dF, dJ)
            self._kinematics = (dF, dJ, ratio, Jbar, M)
            self.dFp = dFbar[self.slot]  # per particle, in child order
        with t.measure("constitutive"):
            # With its tangent always: an accepted iterate needs it next, and one pass is
            # cheaper than a second return map.
            self.update = self._constitutive_update(self.dFp)
        finite = bool(np.all(np.isfinite(self.update["tau"])))
        if not self.comm.allreduce(finite, op=MPI.LAND):
            raise StepFailure("the constitutive update returned non-finite stresses")
        with t.measure("child_sums"):
            S = self.sums(self.update["tau"].reshape(-1, 9), self._volume0) / self.vol_child
            S = S.reshape(-1, 3, 3)
            self._P = S if M is None else S @ np.swapaxes(M, 1, 2)
            _set_quadrature(sf.P, self.cells, self._P.reshape(-1, 9))
        with t.measure("residual_assembly"):
            vec = self._ghosted
            vec.array[:] = 0.0
            dolfinx.fem.assemble_vector(vec.array, self.compiled["residual"])
            vec.scatter_reverse(dolfinx.la.InsertMode.add)
            vec.scatter_forward()
            self.b = vec.array.copy()
            self.r = self.b - self.fext
        if tangent:
            self.assemble_tangent()

    def assemble_tangent(self) -> None:
        """Assemble K from the return-map tangent of the last :meth:`evaluate`."""
        sf, t = self.forms, self.timings
        with t.measure("child_sums"):
            A = self.sums(self.update["dtau_ddF"].reshape(-1, 81), self._density_weight)
            A = A.reshape(-1, 9, 9)  # [ij, ab] = Σ V₀ ∂τ_ij/∂ΔF̄_ab / |e|₀
        with t.measure("tangent_moduli"):
            _set_quadrature(sf.A, self.cells, self._moduli(A).reshape(-1, 81))
            if sf.fbar:
                c, beta = self._fbar_densities(A)
                _set_quadrature(sf.c, self.cells, c.reshape(-1, 9))
                _set_quadrature(sf.beta, self.cells, beta.reshape(-1, 9))
        with t.measure("tangent_assembly"):  # for F̄ with its condensed term C D⁻¹ B
            self.K.zeroEntries()
            dolfinx.fem.petsc.assemble_matrix(self.K, self.compiled["tangent"])
            self.K.assemble()

    def residual_norms(self) -> tuple[float, float]:
        """Out-of-balance norm on the free DOFs: absolute, and relative to the force level.

        The force level is the larger of the internal force on all active DOFs (reactions
        included) and the external force.
        """
        owned = self.num_owned
        ba, fe, rf = self.b[:owned][self.active], self.fext[:owned], self.r[self.free]
        sq = self.comm.allreduce(np.array([ba @ ba, fe @ fe, rf @ rf]), op=MPI.SUM)
        ref, rnorm = np.sqrt(max(sq[0], sq[1])), float(np.sqrt(sq[2]))
        return rnorm, (rnorm / ref if ref > 0 else 0.0)

    def lifted_rhs(self) -> np.ndarray:
        """−(r + K Δu_bc) on the free DOFs: the right-hand side of the linear predictor."""
        self._x.array[:] = self.du_bc[: self.num_owned]
        self.K.mult(self._x, self._y)
        return -(self.r[: self.num_owned] + self._y.array)[self.free]

    def plastic_points(self) -> np.ndarray:
        """Which integration points yielded at the last :meth:`evaluate` (a copy)."""
        return np.array(self.update["plastic"], dtype=bool)

    def strain_increment(self) -> float:
        """The largest spectral norm of ΔF − I over the children integrated, at the current Δu.

        A measure of how far the step distorts the material (a step controller bounds it).
        """
        if self.cells.size == 0 or not np.any(self._held):
            return 0.0
        dF = self._child_dF()[self._held] - np.eye(3)
        return float(np.sqrt(np.linalg.eigvalsh(np.einsum("nki,nkj->nij", dF, dF))[:, -1].max()))

    def particle_state(self) -> dict:
        """The converged update in the particles' own order (τ, bᵉ, ε_p, ΔF̄)."""
        order = self.sums.order
        out = {}
        for key, value in (*self.update.items(), ("dFp", self.dFp)):
            if key in ("dtau_ddF", "plastic") or value is None:
                continue
            arr = np.empty_like(value)
            arr[order] = value
            out[key] = arr[: self.num_particles]  # the centroid points of empty children go
        return out

    def destroy(self) -> None:
        """Free the PETSc objects of the step."""
        objs = [self.K, self.is_free, self._x, self._y]
        for obj in objs:
            if obj is not None:
                obj.destroy()

    # ------------------------------------------------------------------ pieces
    def _moduli(self, A: np.ndarray) -> np.ndarray:
        """Â with ∂P_ik/∂H_ml = Â_ikml per child, ``shape=(n, 3, 3, 3, 3)``.

        P = S Mᵀ with S = S(ΔF̄(H)) and M = Fg⁻¹ ΔF⁻¹, ΔF = I + H Fg⁻¹. The return map's
        part is Σ_j M_kj A_ij,ab L_ab,ml with L = ∂ΔF̄/∂H at fixed ΔJ̄; the geometric
        part, from ∂ΔF⁻¹/∂H, is −M_km P_il.
        """
        dF, dJ, ratio, _, M = self._kinematics
        if M is None:  # small strain: P = σ, H = ∇δu
            return A.reshape(-1, 3, 3, 3, 3)
        fbar = ratio is not None
        if self._moduli_out is None:
            self._moduli_out = np.empty((A.shape[0], 3, 3, 3, 3))
        moduli(A, self._Pg, dF, M, self._P, ratio if fbar else dJ, fbar, self._moduli_out)
        return self._moduli_out

    def _fbar_densities(self, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-child densities of C (∂P/∂ΔJ̄) and B (W ΔJ ∂ΔJ-rate/∂H), each (n, 3, 3)."""
        dF, dJ, ratio, Jbar, M = self._kinematics
        n = A.shape[0]
        Mt = np.swapaxes(M, 1, 2)
        # ∂ΔF̄/∂ΔJ̄ = ΔF̄ / (3 ΔJ̄) = r ΔF / (3 ΔJ̄)
        AdF = (A @ dF.reshape(n, 9, 1)).reshape(n, 3, 3)
        c = (ratio / (3.0 * Jbar))[:, None, None] * (AdF @ Mt)
        w = self.weight / self.vol_child[:, 0]
        beta = (w * dJ)[:, None, None] * Mt
        return c, beta

    def _child_dF(self) -> np.ndarray:
        nact = self.cells.size
        return self.forms.dF_expr.eval(self.msh, self.cells).reshape(nact * 8, 3, 3)

    def _constitutive_update(self, dF: np.ndarray) -> dict:
        keys = ("tau", "be", "eps_p", "dtau_ddF", "plastic")
        own = {} if self._strength is None else {"strength": self._strength}
        if len(self.materials) == 1:
            (mat,) = self.materials.values()
            if getattr(mat, "accepts_out", False):
                if self._outputs is None:
                    n = dF.shape[0]
                    self._outputs = {
                        "tau": np.empty((n, 3, 3)),
                        "be": np.empty((n, 3, 3)),
                        "eps_p": np.empty(n),
                        "dtau_ddF": np.empty((n, 3, 3, 3, 3)),
                        "plastic": np.empty(n, dtype=np.bool_),
                    }
                upd = mat.update(dF, self._be_n, self._eps_p_n, out=self._outputs, **own)
            else:
                upd = mat.update(dF, self._be_n, self._eps_p_n, **own)
            return {k: getattr(upd, k) for k in keys}
        n = dF.shape[0]
        out = {
            "tau": np.empty((n, 3, 3)),
            "be": np.empty((n, 3, 3)),
            "eps_p": np.empty(n),
            "dtau_ddF": np.empty((n, 3, 3, 3, 3)),
            "plastic": np.empty(n, dtype=bool),
        }
        for mid, mat in self.materials.items():
            sel = self._material == mid
            own = {} if self._strength is None else {"strength": self._strength[sel]}
            upd = mat.update(dF[sel], self._be_n[sel], self._eps_p_n[sel], **own)
            for k in keys:
                out[k][sel] = getattr(upd, k)
        return out

    def _free_dofs(self, constrained_owned: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Owned free DOFs and the mask of owned active DOFs.

        Active: nodes of children holding particles (on any rank) and of every child of a
        filled parent; free: active and unconstrained.
        """
        p = self.particles
        imap = self.V.dofmap.index_map
        marker = dolfinx.la.vector(imap, 1, dtype=np.int32)
        marker.array[:] = 0
        marker.array[self.V.dofmap.list[self.cells[self.filled]].ravel()] = 1
        nodes = self.V.dofmap.list[p.cell[:, None], CHILD_NODES[p.child]]  # (n, 4)
        marker.array[nodes.ravel()] = 1
        marker.scatter_reverse(dolfinx.la.InsertMode.add)
        active = np.repeat(marker.array[: imap.size_local] > 0, 3)
        return np.flatnonzero(active & ~constrained_owned).astype(np.int64), active

    def _external_force(self, gravity: np.ndarray | None) -> np.ndarray:
        vec = self._ghosted
        vec.array[:] = 0.0
        p = self.particles
        if gravity is not None and len(p):
            nodes = self.V.dofmap.list[p.cell]  # (n, 10)
            force = (self.N * p.mass[:, None])[:, :, None] * gravity[None, None, :]
            dofs = nodes[:, :, None] * 3 + np.arange(3)[None, None, :]
            vec.array[:] = np.bincount(dofs.ravel(), force.ravel(), minlength=vec.array.size)
        vec.scatter_reverse(dolfinx.la.InsertMode.add)
        vec.scatter_forward()
        return vec.array.copy()


def filled_parents(
    integration: str,
    V: dolfinx.fem.FunctionSpace,
    cells: np.ndarray,
    held: np.ndarray,
    volume: np.ndarray,
) -> np.ndarray:
    """Which active parents are integrated over their whole volume.

    ``"particles"``: none (standard MPM). ``"filled"``: all. ``"mixed"`` (after Beuth,
    Więckowski & Vermeer 2011, who integrate the elements the material fills at Gauss
    points and the others at the material points): a parent is filled when

    * it is *enclosed*: every parent sharing a vertex with it holds particles (on any
      rank; the mesh boundary counts as closed, as a container wall), so no void touches
      it; or
    * the particle volume it holds is at least :data:`FILL_FRACTION` of its own volume.

    A parent at a free surface or an interface with void that the material fills only in
    part therefore keeps its particles' volumes, while inside the body, where crossing
    empties some children and doubles others, every parent is filled. The decision is
    taken once per (sub)step from the start-of-step particles, so the weights and the
    tangent stay consistent within it, and it is the same on every rank: the emptiness of
    the parents around a node is summed over the ranks owning them.

    Args:
        integration: ``"particles"``, ``"filled"`` or ``"mixed"``.
        V: The P1-iso-P2 space (its nodes carry the neighbourhood).
        cells: Active (owned) parents, sorted, ``shape=(m,)``.
        held: Particle volume each active parent holds at the start of the step,
            ``shape=(m,)``.
        volume: Volume of each active parent at the start of the step, ``shape=(m,)``.

    Returns:
        Mask of the filled active parents, ``shape=(m,)``.

    Raises:
        ValueError: For another ``integration``.
    """
    if integration == "particles":
        return np.zeros(cells.size, dtype=bool)
    if integration == "filled":
        return np.ones(cells.size, dtype=bool)
    if integration != "mixed":
        raise ValueError(f"unknown integration {integration!r}")
    # Mark the nodes of every owned parent without particles; summed over the ranks, a
    # node with a zero mark has no empty parent around it anywhere.
    num_owned = V.mesh.topology.index_map(3).size_local
    empty = np.ones(num_owned, dtype=bool)
    empty[cells] = False
    marker = dolfinx.la.vector(V.dofmap.index_map, 1, dtype=np.int32)
    marker.array[:] = 0
    marker.array[V.dofmap.list[:num_owned][empty].ravel()] = 1
    marker.scatter_reverse(dolfinx.la.InsertMode.add)
    marker.scatter_forward()
    enclosed = ~np.any(marker.array[V.dofmap.list[cells]] > 0, axis=1)
    return enclosed | (held >= FILL_FRACTION * volume)


def _integration_points(
    p: ParticleSet,
    slot: np.ndarray,
    held: np.ndarray,
    volume: np.ndarray,
    fill: np.ndarray,
    voids: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> dict:
    """The points the children are integrated at: the particles, and in filled parents more.

    Standard MPM integrates each child with the volumes of the particles it holds. Once
    particles stream through the mesh, a child holds more or less than its own volume
    (some are emptied, others doubled), so even a uniform stress is no longer a discrete
    equilibrium: the cell-crossing error. Where the material fills a parent, every child
    of it is integrated over its whole volume: the weights of a held child's particles
    are scaled so that they add up to the child, and an emptied child gets one point at
    its centroid whose history (bᵉ, ε_p) is the volume-weighted mean of its parent's
    particles (as Gauss points of filled elements take their state from the material
    points). Children of the other parents keep their particles' volumes. The scaling is
    fixed within the step, so the tangent stays consistent. The children of an enclosed
    void (:func:`enclosed_voids`) get the volume-weighted mean history of the particles of
    the parents around it.

    Args:
        p: The particles at the start of the step.
        slot: Active child of each particle.
        held: Particle volume each active child holds, ``shape=(num_slots,)``.
        volume: Each active child's volume at the start of the step.
        fill: Whether each active child's parent is filled, ``shape=(num_slots,)``.
        voids: The positions of the voids among the active parents, their sums and
            their material (:func:`void_states`), or ``None``.

    Returns:
        ``slot``, ``be``, ``eps_p``, ``volume0`` and ``material`` of the points, the
        particles first.
    """
    points = {
        "slot": slot,
        "be": p.be,
        "eps_p": p.eps_p,
        "volume0": p.volume0,
        "material": p.material,
        "strength": p.strength,
    }
    if not np.any(fill):
        return points
    nparents = held.size // 8
    scale = np.divide(volume, held, out=np.ones_like(held), where=fill & (held > 0))
    parent = slot // 8
    # An empty child of a filled parent was emptied (or belongs to a void).
    empty = np.flatnonzero((held == 0) & fill)
    of = empty // 8  # the parent of each emptied child
    sums = parent_sums(p, parent, nparents)
    material = np.zeros(nparents, dtype=p.material.dtype)
    material[parent[::-1]] = p.material[::-1]  # of a particle of each parent
    if voids is not None and voids[0].size:
        at, void_sums, void_material = voids
        sums[at], material[at] = void_sums, void_material
    v, v0, be, eps_p, strength = sums[:, 0], sums[:, 1], sums[:, 2:11], sums[:, 11], sums[:, 12]
    return {
        "slot": np.concatenate([slot, empty]),
        "be": np.concatenate([p.be, (be[of] / v[of, None]).reshape(-1, 3, 3)]),
        "eps_p": np.concatenate([p.eps_p, eps_p[of] / v[of]]),
        # V₀ such that V₀ J = the child's volume, J the parent's mean J = Σ V / Σ V₀.
        "volume0": np.concatenate([p.volume0 * scale[slot], volume[empty] * v0[of] / v[of]]),
        "material": np.concatenate([p.material, material[of]]),
        "strength": np.concatenate([p.strength, strength[of] / v[of]]),
    }


def parent_sums(p: ParticleSet, parent: np.ndarray, n: int) -> np.ndarray:
    """Volume-weighted sums over each parent's particles, ``shape=(n, 13)``.

    Columns: V, V₀, V bᵉ (9, row-major), V ε_p, V strength.
    """
    weights = [p.volume, p.volume0, *(p.volume * p.be.reshape(-1, 9).T), p.volume * p.eps_p]
    weights.append(p.volume * p.strength)
    return np.stack([np.bincount(parent, w, minlength=n) for w in weights], axis=1)


def enclosed_voids(
    msh: dolfinx.mesh.Mesh,
    occupied: np.ndarray,
    neighbours: np.ndarray,
    walls: np.ndarray,
    material: np.ndarray,
) -> np.ndarray:
    """The empty parents the material encloses: holes that streaming particles leave.

    With 8 particles per parent, parents inside the material are left without any once
    particles stream through the mesh (ahead of a T-bar where the flow divides, in its wake
    where it closes again at its rear). Unintegrated, they are a void in the body: their
    own nodes have no stiffness, the increment there is arbitrary, and when particles enter
    again Newton starts from that increment and stalls. A void is a face-connected group of
    parents (on any ranks) that held material at the start and hold no particles now,
    whose every outer face borders a parent holding particles or a wall (a face of the
    domain boundary where a displacement condition holds). A group that reaches a free
    surface borders empty parents that never held material (the air) or a boundary
    without a condition, so it is never taken.

    Collective: a group's openness is passed from parent to parent, across the ranks'
    ghost cells, until nothing changes (as many passes as a group is wide).

    Args:
        msh: The mesh (its cells ghosted across the ranks' shared facets).
        occupied: Owned parents holding particles, sorted.
        neighbours: The neighbour table of :func:`~fenicsx_mpm.search.face_table`.
        walls: Which faces of that table are walls, ``shape=(num_cells, 4)``.
        material: Which owned parents held material at the start, ``shape=(num_owned,)``.

    Returns:
        The voids (owned parents), sorted.
    """
    imap = msh.topology.index_map(3)
    num_owned = imap.size_local
    comm = msh.comm

    def shared(values: np.ndarray) -> np.ndarray:
        """Owned values with their ghosts' copies from the owners (float64 per cell)."""
        vec = dolfinx.la.vector(imap, 1)
        vec.array[:num_owned] = values
        vec.scatter_forward()
        return vec.array.copy()

    state = np.zeros(num_owned)  # 1: holds particles, 2: an empty parent that held material
    state[material] = 2.0
    state[occupied] = 1.0
    state = shared(state)
    candidate = np.flatnonzero(state[:num_owned] == 2.0)
    if not comm.allreduce(candidate.size, op=MPI.SUM):
        return candidate.astype(np.int32)
    around = neighbours[candidate]
    inside = around >= 0
    nb_state = np.where(inside, state[np.maximum(around, 0)], 0.0)
    linked = nb_state == 2.0
    closed = (nb_state == 1.0) | linked | (~inside & walls[candidate])
    opened = np.zeros(state.size)
    opened[candidate] = (~closed).any(axis=1)
    nb = np.maximum(around, 0)
    while True:  # an open face opens the whole group, through the ranks' ghosts
        new = np.maximum(opened[candidate], np.where(linked, opened[nb], 0.0).max(axis=1))
        changed = bool(np.any(new != opened[candidate]))
        if not comm.allreduce(changed, op=MPI.LOR):
            break
        opened[candidate] = new
        opened = shared(opened[:num_owned])
    return candidate[opened[candidate] == 0.0].astype(np.int32)


def void_states(
    msh: dolfinx.mesh.Mesh, p: ParticleSet, voids: np.ndarray, neighbours: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The history each void is integrated with: that of the particles around it.

    A void's sums (:func:`parent_sums`) are those of its face neighbours holding
    particles; a void inside a group with none takes those of its neighbours once they
    have theirs, so the state spreads inwards from the material around the group, across
    the ranks' ghost cells. Its material is that of its neighbour with the most volume.

    Collective.

    Returns:
        The sums, ``shape=(len(voids), 13)``, the material ids, ``shape=(len(voids),)``,
        and which voids got a state (one whose group touches no particles gets none).
    """
    imap = msh.topology.index_map(3)
    num_owned = imap.size_local
    width = 15  # the 13 sums, the material id, and whether the cell has a state
    vec = dolfinx.la.vector(imap, width)
    table = vec.array.reshape(-1, width)
    table[:] = 0.0
    if len(p):
        table[:num_owned, :13] = parent_sums(p, p.cell, num_owned)
        table[p.cell[::-1], 13] = p.material[::-1]  # of a particle of the cell
        table[p.cell, 14] = 1.0
    vec.scatter_forward()
    around = neighbours[voids]
    nb = np.maximum(around, 0)
    while True:  # inwards through the groups, a layer of parents per pass
        todo = table[voids, 14] == 0.0
        known = (around >= 0) & (table[nb, 14] == 1.0)
        ready = todo & known.any(axis=1)
        if not msh.comm.allreduce(bool(ready.any()), op=MPI.LOR):
            break
        rows, k = voids[ready], known[ready]
        table[rows, :13] = np.where(k[:, :, None], table[nb[ready], :13], 0.0).sum(axis=1)
        volume = np.where(k, table[nb[ready], 0], -1.0)
        table[rows, 13] = table[nb[ready], 13][np.arange(rows.size), volume.argmax(axis=1)]
        table[rows, 14] = 1.0
        vec.scatter_forward()
    found = table[voids, 14] == 1.0
    return table[voids, :13].copy(), table[voids, 13].astype(p.material.dtype), found


def wall_faces(V: dolfinx.fem.FunctionSpace, exterior: np.ndarray, constrained: np.ndarray):
    """Which faces of the neighbour table are walls (boundary faces held by a condition).

    A wall is a face on the domain boundary whose three vertices all carry a displacement
    condition (in any component): a container wall, a structure's surface, a roller
    plane, as opposed to a free surface.

    Args:
        V: The P1-iso-P2 space (its first 4 nodes of a cell are the vertices, in the
            table's order).
        exterior: The exterior mask of :func:`~fenicsx_mpm.search.face_table`.
        constrained: Local DOFs (owned and ghost) of the displacement conditions.

    Returns:
        ``shape=exterior.shape``.
    """
    fixed_node = np.zeros(V.dofmap.index_map.size_local + V.dofmap.index_map.num_ghosts, bool)
    fixed_node[np.asarray(constrained, dtype=np.int64) // 3] = True
    vertex = fixed_node[V.dofmap.list[: exterior.shape[0], :4]]
    # Face j is opposite vertex j: it is fixed when the other three are.
    others = vertex.sum(axis=1, keepdims=True) - vertex
    return exterior & (others == 3)


def _set_quadrature(f: dolfinx.fem.Function, cells: np.ndarray, values: np.ndarray) -> None:
    """Write per-child values ``shape=(len(cells) * 8, bs)`` into a quadrature function."""
    bs = f.function_space.dofmap.bs
    arr = f.x.array.reshape(-1, bs)
    arr[:] = 0.0
    arr[f.function_space.dofmap.list[cells].ravel()] = values


def _inv3(A: np.ndarray, det: np.ndarray) -> np.ndarray:
    """Inverses of 3 × 3 matrices from their adjugates, ``shape=(n, 3, 3)``."""
    inv = np.empty_like(A)
    inv[:, 0, 0] = A[:, 1, 1] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 1]
    inv[:, 0, 1] = A[:, 0, 2] * A[:, 2, 1] - A[:, 0, 1] * A[:, 2, 2]
    inv[:, 0, 2] = A[:, 0, 1] * A[:, 1, 2] - A[:, 0, 2] * A[:, 1, 1]
    inv[:, 1, 0] = A[:, 1, 2] * A[:, 2, 0] - A[:, 1, 0] * A[:, 2, 2]
    inv[:, 1, 1] = A[:, 0, 0] * A[:, 2, 2] - A[:, 0, 2] * A[:, 2, 0]
    inv[:, 1, 2] = A[:, 0, 2] * A[:, 1, 0] - A[:, 0, 0] * A[:, 1, 2]
    inv[:, 2, 0] = A[:, 1, 0] * A[:, 2, 1] - A[:, 1, 1] * A[:, 2, 0]
    inv[:, 2, 1] = A[:, 0, 1] * A[:, 2, 0] - A[:, 0, 0] * A[:, 2, 1]
    inv[:, 2, 2] = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
    with np.errstate(divide="ignore", invalid="ignore"):  # empty, degenerate children
        return inv / det[:, None, None]


def _det3(A: np.ndarray) -> np.ndarray:
    """Determinants of 3 × 3 matrices, ``shape=(n,)`` (faster than np.linalg.det here)."""
    return (
        A[:, 0, 0] * (A[:, 1, 1] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 1])
        - A[:, 0, 1] * (A[:, 1, 0] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 0])
        + A[:, 0, 2] * (A[:, 1, 0] * A[:, 2, 1] - A[:, 1, 1] * A[:, 2, 0])
    )
