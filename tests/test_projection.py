"""Projection of particle values to DG0 and P1: exactness, brute force, partition independence."""

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx

from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.projection import p1_shape_functions, project_dg0, project_p1

L = np.array([2.0, 1.0, 1.5])
N = (4, 2, 2)
HALF = 0.5 * L[0]


def _mesh(comm=MPI.COMM_WORLD, distort=True):
    msh = dolfinx.mesh.create_box(
        comm, [[0.0, 0.0, 0.0], L.tolist()], list(N), dolfinx.mesh.CellType.tetrahedron
    )
    if distort:  # move interior vertices off the plane x = HALF too (cells stay valid)
        x = msh.geometry.x
        h = (L / np.array(N)).min()
        inside = np.all((x > 1e-12) & (x < L - 1e-12), axis=1)
        p = x[inside]
        x[inside, 1] += 0.15 * h * np.sin(5 * p[:, 0] + 3 * p[:, 2])
        x[inside, 2] += 0.15 * h * np.cos(4 * p[:, 0] - 2 * p[:, 1])
    return msh


def _in_half(x):
    return x[0] < HALF


def _linear(x):
    """A scalar, a vector and a tensor field, each linear in x (``shape=(n, 3)``)."""
    s = 1.0 + 2.0 * x[:, 0] - x[:, 1] + 0.5 * x[:, 2]
    vec = np.stack([s, 3.0 * x[:, 1] - 1.0, x[:, 0] + x[:, 2]], axis=1)
    ten = np.einsum("n,ij->nij", s, np.arange(9.0).reshape(3, 3)) + np.einsum(
        "n,ij->nij", x[:, 2], np.eye(3)
    )
    return {"scalar": s, "vector": vec, "tensor": ten}


def _smooth(x):
    return np.sin(2 * x[:, 0]) * np.cos(x[:, 1]) + x[:, 2] ** 2


@pytest.mark.parametrize("rule", ["degree-1", "xg-2", "paper11", "child-centroid"])
@pytest.mark.parametrize("kind", ["scalar", "vector", "tensor"])
def test_dg0_linear_field_gives_centroid_values(rule, kind):
    msh = _mesh()
    p = create_particles(msh, rule, predicate=_in_half)
    u = project_dg0(msh, p, _linear(p.x)[kind], fill_value=np.nan)
    ncells = msh.topology.index_map(3).size_local
    cent = msh.geometry.x[msh.geometry.dofmaps[0][:ncells]].mean(axis=1)
    exact = _linear(cent)[kind].reshape(ncells, -1)
    bs = u.function_space.dofmap.index_map_bs
    dofs = u.function_space.dofmap.list[:ncells, 0]
    got = u.x.array.reshape(-1, bs)[dofs]
    filled = cent[:, 0] < HALF
    np.testing.assert_allclose(got[filled], exact[filled], rtol=1e-12, atol=1e-12)
    assert np.all(np.isnan(got[~filled]))


def test_dg0_constant_and_zero_fill_and_weights():
    msh = _mesh()
    p = create_particles(msh, "xg-3", predicate=_in_half)
    u = project_dg0(msh, p, np.full((len(p), 3), 7.5), name="c")
    assert u.name == "c"
    ncells = msh.topology.index_map(3).size_local
    cent = msh.geometry.x[msh.geometry.dofmaps[0][:ncells]].mean(axis=1)
    got = u.x.array.reshape(-1, 3)[u.function_space.dofmap.list[:ncells, 0]]
    np.testing.assert_allclose(got[cent[:, 0] < HALF], 7.5, rtol=1e-14)
    np.testing.assert_array_equal(got[cent[:, 0] >= HALF], 0.0)
    # The current volume weights: brute-force weighted mean in one cell.
    rng = np.random.default_rng(0)
    p.volume = p.volume0 * rng.uniform(0.5, 2.0, len(p))
    f = _smooth(p.x)
    u = project_dg0(msh, p, f)
    if len(p):
        c = p.cell[0]
        rows = p.cell == c
        ref = np.sum(f[rows] * p.volume[rows]) / np.sum(p.volume[rows])
        assert u.x.array[u.function_space.dofmap.list[c, 0]] == pytest.approx(ref, rel=1e-13)


def _nodes_and_support(u, msh):
    """Dof coordinates and the nodes of filled cells (the mesh moves no vertex in x)."""
    X = u.function_space.tabulate_dof_coordinates()
    return X, X[:, 0] <= HALF + 1e-12


@pytest.mark.parametrize("rule", ["xg-2", "paper11", "child-centroid"])
@pytest.mark.parametrize("kind", ["scalar", "vector", "tensor"])
def test_p1_consistent_reproduces_linear_field(rule, kind):
    msh = _mesh()
    p = create_particles(msh, rule, predicate=_in_half)
    u = project_p1(msh, p, _linear(p.x)[kind], lumped=False)
    X, supported = _nodes_and_support(u, msh)
    bs = u.function_space.dofmap.index_map_bs
    got = u.x.array.reshape(-1, bs)
    exact = _linear(X)[kind].reshape(X.shape[0], -1)
    np.testing.assert_allclose(got[supported], exact[supported], rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(got[~supported], 0.0)


def test_p1_lumped_constant_exact_and_linear_not():
    msh = _mesh()
    p = create_particles(msh, "paper11", predicate=_in_half)
    u = project_p1(msh, p, np.full(len(p), -3.25))
    X, supported = _nodes_and_support(u, msh)
    np.testing.assert_allclose(u.x.array[supported], -3.25, rtol=1e-14)
    np.testing.assert_array_equal(u.x.array[~supported], 0.0)
    # Lumping smears a linear field at the region boundary: the consistent mass is needed there.
    w = project_p1(msh, p, _linear(p.x)["scalar"])
    err = np.abs(w.x.array - _linear(X)["scalar"])[supported]
    assert msh.comm.allreduce(err.max(initial=0.0), op=MPI.MAX) > 1e-3


def _brute_force_p1(msh, p, f):
    """Dense particle mass matrix and right-hand side, one particle at a time (one rank)."""
    V = dolfinx.fem.functionspace(msh, ("Lagrange", 1))
    n = V.dofmap.index_map.size_local
    M = np.zeros((n, n))
    b = np.zeros(n)
    for k in range(len(p)):
        dofs = V.dofmap.list[p.cell[k]]
        # Shape functions from barycentric coordinates of the physical point.
        verts = msh.geometry.x[msh.geometry.dofmaps[0][p.cell[k]]]
        lam = np.linalg.solve((verts[1:] - verts[0]).T, p.x[k] - verts[0])
        Nk = np.array([1 - lam.sum(), *lam])
        M[np.ix_(dofs, dofs)] += np.outer(Nk, Nk) * p.volume[k]
        b[dofs] += Nk * f[k] * p.volume[k]
    return M, b


@pytest.mark.serial
@pytest.mark.parametrize("lumped", [True, False])
def test_p1_matches_brute_force(lumped):
    msh = _mesh(MPI.COMM_SELF)
    p = create_particles(msh, "xg-3", predicate=_in_half)
    f = _smooth(p.x)
    M, b = _brute_force_p1(msh, p, f)
    m = M.sum(axis=1)
    sup = m > 0
    ref = np.zeros_like(b)
    if lumped:
        ref[sup] = b[sup] / m[sup]
    else:
        ref[sup] = np.linalg.solve(M[np.ix_(sup, sup)], b[sup])
    u = project_p1(msh, p, f, lumped=lumped)
    np.testing.assert_allclose(u.x.array, ref, rtol=1e-9, atol=1e-11)


def test_shape_functions_are_barycentrics():
    xi = np.array([[0.1, 0.2, 0.3], [0.0, 0.0, 0.0], [0.25, 0.25, 0.25]])
    np.testing.assert_allclose(
        p1_shape_functions(xi), np.hstack([1 - xi.sum(1, keepdims=True), xi]), atol=1e-15
    )


def _gather_by_coordinates(u):
    """(coordinates, values) of the owned dofs of all ranks, sorted by coordinates."""
    V = u.function_space
    own = V.dofmap.index_map.size_local
    bs = V.dofmap.index_map_bs
    X = V.tabulate_dof_coordinates()[:own]
    data = np.hstack([np.round(X, 12), u.x.array.reshape(-1, bs)[:own]])
    allv = np.vstack(MPI.COMM_WORLD.allgather(data))
    return allv[np.lexsort(allv[:, :3].T[::-1])]


@pytest.mark.parametrize("what", ["dg0", "p1-lumped", "p1-consistent"])
def test_parallel_equals_serial(what):
    results = []
    for comm in (MPI.COMM_WORLD, MPI.COMM_SELF):
        msh = _mesh(comm)
        p = create_particles(msh, "paper11", predicate=_in_half)
        p.volume = p.volume0 * (1.0 + 0.3 * np.sin(p.x[:, 1]))
        f = np.stack([_smooth(p.x), p.x[:, 0] ** 2], axis=1)
        if what == "dg0":
            u = project_dg0(msh, p, f)
        else:
            u = project_p1(msh, p, f, lumped=what == "p1-lumped")
        results.append(u)
    par = _gather_by_coordinates(results[0])
    V = results[1].function_space
    bs = V.dofmap.index_map_bs
    X = V.tabulate_dof_coordinates()
    ser = np.hstack([np.round(X, 12), results[1].x.array.reshape(-1, bs)])
    ser = ser[np.lexsort(ser[:, :3].T[::-1])]
    assert par.shape == ser.shape
    np.testing.assert_allclose(par, ser, rtol=1e-10, atol=1e-12)
    assert np.abs(ser[:, 3:]).max() > 0.1


def test_particles_outside_ignored_and_bad_values_refused():
    msh = _mesh()
    p = create_particles(msh, "xg-2")
    f = _smooth(p.x)
    u0 = project_p1(msh, p, f)
    q = p.copy()
    extra = q.take(np.arange(min(3, len(q))))
    extra.cell[:] = -1

    both = ParticleSet.concatenate([q, extra])
    u1 = project_p1(msh, both, np.concatenate([f, np.full(len(extra), 1e6)]))
    np.testing.assert_allclose(u1.x.array, u0.x.array, rtol=1e-14)
    d1 = project_dg0(msh, both, np.concatenate([f, np.full(len(extra), 1e6)]))
    assert np.abs(d1.x.array).max() < 10.0
    with pytest.raises(ValueError, match="one row per particle"):
        # Wrong on rank 0 only: every rank refuses (none is left waiting in a scatter).
        project_dg0(msh, p, np.zeros(len(f) + 1) if msh.comm.rank == 0 else f)
    bad = p.copy()
    bad.cell[:] = 10**8
    with pytest.raises(ValueError, match="local cell indices"):
        project_p1(msh, bad, f)


def test_consistent_singular_refused():
    """One particle in a cell: its particle mass matrix has rank 1, the solve is refused."""
    msh = _mesh()
    cells = np.array([0]) if msh.comm.rank == 0 else np.zeros(0, dtype=np.int32)
    p = create_particles(msh, "xg-3", cells=cells)
    keep = np.arange(len(p)) != 1  # drop one of the 6 points of cell 0: 5 left, still fine
    u = project_p1(msh, p.take(keep), _linear(p.x)["scalar"][keep], lumped=False)
    assert np.isfinite(u.x.array).all()
    one = p.take(np.arange(len(p)) == 0)
    with pytest.raises(RuntimeError, match="singular"):
        project_p1(msh, one, np.ones(len(one)), lumped=False)
    lumped = project_p1(msh, one, np.full(len(one), 2.0))
    own = lumped.function_space.dofmap.index_map.size_local
    owned = lumped.x.array[:own]
    assert msh.comm.allreduce(int(np.count_nonzero(owned == 2.0)), op=MPI.SUM) == 4
    assert msh.comm.allreduce(int(np.count_nonzero(owned)), op=MPI.SUM) == 4


def test_dg0_sums_particles_in_ghost_cells_onto_owner():
    """Every rank puts one particle, of value rank + 1, in each of its local cells, ghosts too."""
    msh = _mesh()
    comm = msh.comm
    imap = msh.topology.index_map(3)
    nloc = imap.size_local + imap.num_ghosts
    p = ParticleSet(
        x=msh.geometry.x[msh.geometry.dofmaps[0][:nloc]].mean(axis=1),
        volume0=np.full(nloc, 0.5),
        mass=np.full(nloc, 0.5),
        cell=np.arange(nloc, dtype=np.int32),
        xi=np.full((nloc, 3), 0.25),
        child=np.zeros(nloc, dtype=np.int32),
        gid=np.arange(nloc, dtype=np.int64),
    )
    u = project_dg0(msh, p, np.full(nloc, comm.rank + 1.0))
    # Expected: the mean of (rank + 1) over the owner and every rank that ghosts the cell.
    ghosts = comm.allgather(imap.ghosts)
    owned_g = imap.local_range[0] + np.arange(imap.size_local)
    total = np.full(imap.size_local, comm.rank + 1.0)
    count = np.ones(imap.size_local)
    for r, g in enumerate(ghosts):
        hit = np.isin(owned_g, g)
        total[hit] += r + 1.0
        count[hit] += 1.0
    dofs = u.function_space.dofmap.list[: imap.size_local, 0]
    np.testing.assert_allclose(u.x.array[dofs], total / count, rtol=1e-14)
    if comm.size > 1:
        assert comm.allreduce(int(np.count_nonzero(count > 1)), op=MPI.SUM) > 0
    # Ghost entries carry the owners' values after the forward scatter.
    ref = project_dg0(msh, p.take(np.arange(imap.size_local)), np.full(imap.size_local, 1.0))
    np.testing.assert_allclose(ref.x.array, 1.0)
