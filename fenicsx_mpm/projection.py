"""L2 projection of particle quantities onto DOLFINx functions, for output.

Particle values (stress, plastic strain, J, ...) are projected onto DG0 or
continuous P1 functions on the parent mesh with the particles themselves as
the quadrature: each particle contributes its current volume ``v_p`` as a
weight. Everything is vectorised over particles and cells; contributions of
particles to ghost entries are summed onto the owning rank
(``scatter_reverse(InsertMode.add)``) before the owner values are formed and
sent back to the ghosts (``scatter_forward``), so the result is independent of
the partition.
"""

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

import basix
import dolfinx

from fenicsx_mpm.particles import ParticleSet

__all__ = ["p1_shape_functions", "project_dg0", "project_p1"]

_P1 = basix.create_element(basix.ElementFamily.P, basix.CellType.tetrahedron, 1)


def p1_shape_functions(xi: np.ndarray) -> np.ndarray:
    """Values of the 4 linear shape functions of the reference tet at reference points.

    Args:
        xi: Reference coordinates, ``shape=(n, 3)``.

    Returns:
        ``shape=(n, 4)``, in the order of the cell's vertices (DOLFINx's P1 dofmap order).
    """
    xi = np.ascontiguousarray(np.asarray(xi, dtype=np.float64).reshape(-1, 3))
    return _P1.tabulate(0, xi)[0, :, :, 0]


def _prepare(
    msh: dolfinx.mesh.Mesh, particles: ParticleSet, values: np.ndarray
) -> tuple[np.ndarray, np.ndarray, tuple[int, ...]]:
    """Active particle rows and their values flattened to ``(n_active, bs)``.

    Bad input on any rank is refused on every rank, so no rank is left in a collective.
    """
    values = np.asarray(values, dtype=np.float64)
    n = len(particles)
    num_cells = msh.topology.index_map(3).size_local + msh.topology.index_map(3).num_ghosts
    cell = np.asarray(particles.cell)
    error = None
    if values.ndim == 0 or values.shape[0] != n:
        error = f"values must have one row per particle ({n}), got shape {values.shape}"
    elif np.any(cell >= num_cells):
        error = f"particle cells must be local cell indices below {num_cells} (or -1 for none)"
    errors = msh.comm.allgather(error)
    if any(e is not None for e in errors):
        rank = next(r for r, e in enumerate(errors) if e is not None)
        raise ValueError(error if error is not None else f"on rank {rank}: {errors[rank]}")
    active = np.flatnonzero(cell >= 0)
    shape = values.shape[1:]
    return active, values[active].reshape(active.size, int(np.prod(shape))), shape


def _element(family: str, degree: int, shape: tuple[int, ...]) -> tuple:
    """A DOLFINx element description, scalar when ``shape`` is empty."""
    return (family, degree, shape) if shape else (family, degree)


def project_dg0(
    msh: dolfinx.mesh.Mesh,
    particles: ParticleSet,
    values: np.ndarray,
    *,
    fill_value: float = 0.0,
    name: str | None = None,
) -> dolfinx.fem.Function:
    """L2 projection onto DG0 with the particle quadrature: the volume-weighted cell average.

    ``u_c = Σ_{p in c} v_p f_p / Σ_{p in c} v_p`` with ``v_p = particles.volume``.

    Args:
        msh: The parent mesh the particles live in.
        particles: The particles of this rank (``cell`` local indices, owned or ghost).
        values: Per-particle values, ``shape=(n,)``, ``(n, 3)``, ``(n, 3, 3)`` (any
            trailing shape): the DG0 space gets the same value shape.
        fill_value: Value of cells holding no particle (e.g. ``np.nan`` to mask them).
        name: Name of the returned function (for output).

    Returns:
        The projection, a DG0 function, ghost values updated.

    Raises:
        ValueError: ``values`` without one row per particle, or particle cells out of range.

    Note:
        Particles with ``cell == -1`` (outside the mesh) are ignored.
    """
    active, f, shape = _prepare(msh, particles, values)
    V = dolfinx.fem.functionspace(msh, _element("DG", 0, shape))
    u = dolfinx.fem.Function(V, name=name) if name else dolfinx.fem.Function(V)
    bs = V.dofmap.index_map_bs
    imap = V.dofmap.index_map
    nblocks = imap.size_local + imap.num_ghosts
    dof = V.dofmap.list[:, 0][particles.cell[active]]
    v = np.asarray(particles.volume, dtype=np.float64)[active]

    weight = dolfinx.la.vector(imap, 1)
    weight.array[:] = np.bincount(dof, weights=v, minlength=nblocks)
    weight.scatter_reverse(dolfinx.la.InsertMode.add)
    num = np.stack([np.bincount(dof, weights=v * f[:, k], minlength=nblocks) for k in range(bs)], 1)
    u.x.array[:] = num.ravel()
    u.x.scatter_reverse(dolfinx.la.InsertMode.add)

    own = imap.size_local
    w = weight.array[:own]
    arr = u.x.array.reshape(-1, bs)[:own]
    filled = w > 0.0
    arr[filled] /= w[filled, None]
    arr[~filled] = fill_value
    u.x.scatter_forward()
    return u


def _node_sums(imap: dolfinx.common.IndexMap, dofs: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Sum ``weights`` (``shape=(n, 4)``) into nodes ``dofs``; owned nodes get every rank's sum."""
    vec = dolfinx.la.vector(imap, 1)
    vec.array[:] = np.bincount(
        dofs.ravel(), weights=weights.ravel(), minlength=imap.size_local + imap.num_ghosts
    )
    vec.scatter_reverse(dolfinx.la.InsertMode.add)
    return vec.array[: imap.size_local].copy()


def _mass_matrix(
    comm: MPI.Comm,
    imap: dolfinx.common.IndexMap,
    cell_dofs: np.ndarray,
    cells: np.ndarray,
    N: np.ndarray,
    v: np.ndarray,
    unsupported: np.ndarray,
) -> PETSc.Mat:
    """Consistent particle mass matrix ``Σ_p N_i N_j v_p``, identity rows on unsupported nodes."""
    ucells, inv = np.unique(cells, return_inverse=True)
    local = np.einsum("pi,pj,p->pij", N, N, v).reshape(-1, 16)
    elem = np.stack(
        [np.bincount(inv, weights=local[:, k], minlength=ucells.size) for k in range(16)], 1
    )
    # Each filled cell's particle mass matrix must be positive definite (>= 4 affinely
    # independent particles): then M is positive definite on the supported nodes.
    eig = np.linalg.eigvalsh(elem.reshape(-1, 4, 4)) if ucells.size else np.ones((0, 4))
    bad = int(np.count_nonzero(eig[:, 0] <= 1e-10 * eig[:, 3]))
    bad = comm.allreduce(bad, op=MPI.SUM)
    if bad:
        raise RuntimeError(
            f"consistent P1 projection: {bad} filled cells have a singular particle mass matrix "
            "(fewer than 4 affinely independent particles); use lumped=True"
        )
    l2g = imap.local_to_global(np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32))
    gd = l2g[cell_dofs[ucells]]  # (k, 4) global node indices
    rows = np.repeat(gd, 4, axis=1).ravel()
    cols = np.tile(gd, (1, 4)).ravel()
    diag = imap.local_range[0] + np.flatnonzero(unsupported)
    rows = np.concatenate([rows, diag]).astype(PETSc.IntType)
    cols = np.concatenate([cols, diag]).astype(PETSc.IntType)
    vals = np.concatenate([elem.ravel(), np.ones(diag.size)])
    A = PETSc.Mat().create(comm=comm)
    A.setSizes(((imap.size_local, imap.size_global), (imap.size_local, imap.size_global)))
    A.setType(PETSc.Mat.Type.AIJ)
    A.setPreallocationCOO(rows, cols)
    A.setValuesCOO(vals, addv=PETSc.InsertMode.ADD_VALUES)
    A.assemble()
    return A


def project_p1(
    msh: dolfinx.mesh.Mesh,
    particles: ParticleSet,
    values: np.ndarray,
    *,
    lumped: bool = True,
    name: str | None = None,
    rtol: float = 1e-12,
) -> dolfinx.fem.Function:
    """L2 projection onto continuous P1 with the particle quadrature.

    With ``M_ij = Σ_p N_i(ξ_p) N_j(ξ_p) v_p`` and ``b_i = Σ_p N_i(ξ_p) f_p v_p``
    (``v_p = particles.volume``), solve ``M u = b`` per component
    (``lumped=False``: PETSc CG with Jacobi preconditioning on the assembled
    matrix), or use the row-sum diagonal ``u_i = b_i / Σ_j M_ij`` (``lumped=True``,
    the default: a volume- and shape-function-weighted average of the particle
    values around node ``i``, which reproduces constants exactly and never
    overshoots).

    Args:
        msh: The parent mesh the particles live in.
        particles: The particles of this rank (``cell`` local indices, ``xi``).
        values: Per-particle values, ``shape=(n,)``, ``(n, 3)``, ``(n, 3, 3)`` (any
            trailing shape): the P1 space gets the same value shape.
        lumped: Row-sum (lumped) mass if ``True``, consistent mass if ``False``.
        name: Name of the returned function (for output).
        rtol: Relative tolerance of the CG solve (consistent mass only).

    Returns:
        The projection, a P1 function, ghost values updated.

    Raises:
        ValueError: ``values`` without one row per particle, or particle cells out of range.
        RuntimeError: ``lumped=False`` and some filled cell holds fewer than 4 affinely
            independent particles (its particle mass matrix is singular), or the CG solve
            did not converge.

    Note:
        Nodes with no particle support (``Σ_p N_i v_p = 0``) get 0. Particles with
        ``cell == -1`` are ignored. The consistent projection reproduces a field linear
        over the filled cells exactly at every supported node whenever the particle
        mass matrix is non-singular, which ``lumped=False`` requires of every filled cell.
    """
    active, f, shape = _prepare(msh, particles, values)
    V = dolfinx.fem.functionspace(msh, _element("Lagrange", 1, shape))
    u = dolfinx.fem.Function(V, name=name) if name else dolfinx.fem.Function(V)
    bs = V.dofmap.index_map_bs
    imap = V.dofmap.index_map
    own = imap.size_local
    cells = np.asarray(particles.cell)[active]
    dofs = V.dofmap.list[cells]  # (n, 4) node indices (blocks)
    v = np.asarray(particles.volume, dtype=np.float64)[active]
    N = p1_shape_functions(np.asarray(particles.xi)[active])
    Nv = N * v[:, None]

    m = _node_sums(imap, dofs, Nv)
    b = np.stack([_node_sums(imap, dofs, Nv * f[:, k, None]) for k in range(bs)], axis=1)
    supported = m > 0.0
    out = np.zeros((own, bs))
    if lumped:
        out[supported] = b[supported] / m[supported, None]
    else:
        A = _mass_matrix(msh.comm, imap, V.dofmap.list, cells, N, v, ~supported)
        ksp = PETSc.KSP().create(msh.comm)
        ksp.setOperators(A)
        ksp.setType(PETSc.KSP.Type.CG)
        ksp.getPC().setType(PETSc.PC.Type.JACOBI)
        ksp.setTolerances(rtol=rtol, atol=0.0, max_it=10 * max(imap.size_global, 100))
        rhs, sol = A.createVecs()
        try:
            for k in range(bs):
                rhs.array[:] = np.where(supported, b[:, k], 0.0)
                sol.set(0.0)
                ksp.solve(rhs, sol)
                if ksp.getConvergedReason() <= 0:
                    raise RuntimeError(
                        "consistent P1 projection: the CG solve did not converge (reason "
                        f"{ksp.getConvergedReason()}); use lumped=True"
                    )
                out[:, k] = sol.array
        finally:
            for obj in (rhs, sol, ksp, A):
                obj.destroy()
    u.x.array[: own * bs] = out.ravel()
    u.x.scatter_forward()
    return u
