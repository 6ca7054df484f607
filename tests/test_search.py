"""Walking search and neighbour table against brute force on box and unstructured gmsh meshes."""

from mpi4py import MPI

import numpy as np
import pytest

import basix
import dolfinx
import dolfinx.mesh

from fenicsx_mpm.search import RigidMotion, build_neighbour_table, create_search

TOL = 1e-9  # containment tolerance of the brute-force reference


def _box(n=4, ghost_mode=dolfinx.mesh.GhostMode.shared_facet):
    return dolfinx.mesh.create_box(
        MPI.COMM_WORLD, [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], [n, n, n], ghost_mode=ghost_mode
    )


def _gmsh_mesh():
    """A small non-convex unstructured mesh (L-shaped block) with randomly perturbed nodes."""
    import gmsh

    from dolfinx.io import gmsh as gmshio

    comm = MPI.COMM_WORLD
    gmsh.initialize(["-nt", "1"])
    gmsh.option.setNumber("General.Terminal", 0)
    if comm.rank == 0:
        gmsh.model.add("lblock")
        big = gmsh.model.occ.addBox(0, 0, 0, 1, 1, 1)
        notch = gmsh.model.occ.addBox(0.5, 0.5, -0.1, 0.6, 0.6, 1.2)
        gmsh.model.occ.cut([(3, big)], [(3, notch)])
        gmsh.model.occ.synchronize()
        vols = gmsh.model.getEntities(3)
        gmsh.model.addPhysicalGroup(3, [v[1] for v in vols], 1)
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.22)
        gmsh.option.setNumber("Mesh.Optimize", 0)
        gmsh.option.setNumber("Mesh.Algorithm3D", 1)
        gmsh.model.mesh.generate(3)
        # Perturb the interior nodes: badly shaped cells.
        rng = np.random.default_rng(7)
        for v in vols:
            tags, coords, _ = gmsh.model.mesh.getNodes(3, v[1], includeBoundary=False)
            coords = coords.reshape(-1, 3) + rng.uniform(-0.05, 0.05, (tags.size, 3))
            for t, c in zip(tags, coords, strict=True):
                gmsh.model.mesh.setNode(int(t), c.tolist(), [])
    msh = gmshio.model_to_mesh(gmsh.model, comm, 0, gdim=3).mesh
    gmsh.finalize()
    return msh


@pytest.fixture(scope="module")
def gmsh_mesh():
    return _gmsh_mesh()


def _mesh(kind, gmsh_mesh):
    return gmsh_mesh if kind == "gmsh" else _box()


def _cell_vertices(msh):
    nc = msh.topology.index_map(3).size_local + msh.topology.index_map(3).num_ghosts
    return msh.geometry.x[msh.geometry.dofmaps[0][:nc, :4]]  # (nc, 4, 3)


def _brute_force_bary(msh, points, vertices=None):
    """Barycentric coordinates of every point in every local cell, ``shape=(n, nc, 4)``."""
    v = _cell_vertices(msh) if vertices is None else vertices
    J = np.transpose(v[:, 1:, :] - v[:, :1, :], (0, 2, 1))
    Jinv = np.linalg.inv(J)
    xi = np.einsum("cij,ncj->nci", Jinv, points[:, None, :] - v[None, :, 0, :])
    return np.concatenate([1.0 - xi.sum(axis=2, keepdims=True), xi], axis=2)


def _check_against_brute_force(msh, points, result, vertices=None):
    lam = _brute_force_bary(msh, points, vertices)
    score = lam.min(axis=2)  # (n, nc)
    contained = score >= -TOL
    found = result.cells >= 0
    # Found exactly when some local cell contains the point.
    np.testing.assert_array_equal(found, contained.any(axis=1))
    idx = np.flatnonzero(found)
    # The cell returned really contains the point.
    assert np.all(score[idx, result.cells[idx]] >= -TOL)
    # Where the containing cell is unique, it is that one.
    unique = contained.sum(axis=1) == 1
    u = np.flatnonzero(unique)
    np.testing.assert_array_equal(result.cells[u], np.argmax(score[u], axis=1))
    # ξ reproduces the point through x = x0 + J ξ.
    v = _cell_vertices(msh) if vertices is None else vertices
    vc = v[result.cells[idx]]
    x = vc[:, 0] + np.einsum(
        "nij,nj->ni", np.transpose(vc[:, 1:] - vc[:, :1], (0, 2, 1)), result.xi[idx]
    )
    np.testing.assert_allclose(x, points[idx], atol=1e-12)
    return contained


def _brute_force_neighbours(msh):
    top = msh.topology
    nc = top.index_map(3).size_local + top.index_map(3).num_ghosts
    c2v = top.connectivity(3, 0).array.reshape(-1, 4)[:nc]
    faces = []
    for j in range(4):
        faces.append(np.sort(np.delete(c2v, j, axis=1), axis=1))
    faces = np.stack(faces, axis=1).reshape(-1, 3)  # (nc*4, 3), row 4i+j: face opposite j of i
    _, inv, counts = np.unique(faces, axis=0, return_inverse=True, return_counts=True)
    owner = np.arange(nc).repeat(4)
    expected = np.full(nc * 4, -1)
    table = {}
    for row, key in enumerate(inv.ravel()):
        if counts[key] == 2:
            if key in table:
                other = table[key]
                expected[row] = owner[other]
                expected[other] = owner[row]
            else:
                table[key] = row
    return expected.reshape(nc, 4)


@pytest.mark.parametrize(
    "ghost_mode", [dolfinx.mesh.GhostMode.shared_facet, dolfinx.mesh.GhostMode.none]
)
def test_neighbour_table_box(ghost_mode):
    msh = _box(3, ghost_mode)
    ne = build_neighbour_table(msh)
    np.testing.assert_array_equal(ne, _brute_force_neighbours(msh))
    assert ne.dtype == np.int32
    # Serially the boundary faces are the 2 n² per side of the box.
    if MPI.COMM_WORLD.size == 1:
        assert np.count_nonzero(ne < 0) == 6 * 2 * 3 * 3


def test_neighbour_table_gmsh(gmsh_mesh):
    np.testing.assert_array_equal(
        build_neighbour_table(gmsh_mesh), _brute_force_neighbours(gmsh_mesh)
    )


def test_vertex_order_matches_geometry(gmsh_mesh):
    for msh in (_box(3), gmsh_mesh):
        top = msh.topology
        top.create_connectivity(0, 3)
        nv = top.index_map(0).size_local + top.index_map(0).num_ghosts
        v2g = dolfinx.mesh.entities_to_geometry(msh, 0, np.arange(nv, dtype=np.int32)).ravel()
        nc = top.index_map(3).size_local + top.index_map(3).num_ghosts
        c2v = top.connectivity(3, 0).array.reshape(-1, 4)[:nc]
        np.testing.assert_array_equal(v2g[c2v], msh.geometry.dofmaps[0][:nc])


@pytest.mark.parametrize("kind", ["box", "gmsh"])
def test_random_points_from_random_cells(kind, gmsh_mesh):
    msh = _mesh(kind, gmsh_mesh)
    search = create_search(msh)
    rng = np.random.default_rng(1 + MPI.COMM_WORLD.rank)
    points = rng.uniform(0.0, 1.0, (300, 3))
    start = rng.integers(0, search.num_cells, 300).astype(np.int32)
    result = search.locate(points, start)
    _check_against_brute_force(msh, points, result)
    if MPI.COMM_WORLD.size == 1:
        # Points in the notch of the L-block are outside the domain.
        np.testing.assert_array_equal(np.sort(result.lost), np.flatnonzero(result.cells < 0))


@pytest.mark.parametrize("kind", ["box", "gmsh"])
def test_moved_by_several_cells(kind, gmsh_mesh):
    msh = _mesh(kind, gmsh_mesh)
    search = create_search(msh)
    v = _cell_vertices(msh)
    rng = np.random.default_rng(3)
    start = np.arange(search.num_cells, dtype=np.int32)
    bary = rng.dirichlet(np.ones(4), start.size)
    points = np.einsum("ck,ckd->cd", bary, v) + rng.uniform(-0.5, 0.5, (start.size, 3))
    points = np.clip(points, 0.0, 1.0)
    result = search.locate(points, start)
    _check_against_brute_force(msh, points, result)
    assert result.max_steps > 2  # the walk really crossed several cells
    # Walking from the cells just found is immediate.
    again = search.locate(points[result.cells >= 0], result.cells[result.cells >= 0])
    np.testing.assert_array_equal(again.cells, result.cells[result.cells >= 0])
    assert again.max_steps == 0


@pytest.mark.parametrize("kind", ["box", "gmsh"])
def test_points_on_vertices_edges_faces(kind, gmsh_mesh):
    msh = _mesh(kind, gmsh_mesh)
    search = create_search(msh)
    v = _cell_vertices(msh)
    vertices = v.reshape(-1, 3)
    faces = v[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].mean(axis=2).reshape(-1, 3)
    edges = 0.5 * (v[:, [0, 0, 0, 1, 1, 2]] + v[:, [1, 2, 3, 2, 3, 3]]).reshape(-1, 3)
    rng = np.random.default_rng(5)
    points = np.concatenate([vertices, faces, edges])
    points = points[rng.choice(points.shape[0], min(600, points.shape[0]), replace=False)]
    start = rng.integers(0, search.num_cells, points.shape[0]).astype(np.int32)
    first = search.locate(points, start)
    second = search.locate(points, start)
    np.testing.assert_array_equal(first.cells, second.cells)
    np.testing.assert_array_equal(first.xi, second.xi)
    assert np.all(first.cells >= 0)  # every such point is in a local cell
    contained = _check_against_brute_force(msh, points, first)
    assert contained.sum(axis=1).max() > 1  # the points really are shared


def test_points_pushed_out_are_lost():
    msh = _box(4)
    search = create_search(msh)
    v = _cell_vertices(msh)
    rng = np.random.default_rng(11)
    start = rng.integers(0, search.num_cells, 200).astype(np.int32)
    centre = v[start].mean(axis=1)
    # Push each point out of the cube through a random side.
    side = rng.integers(0, 6, 200)
    points = centre.copy()
    axis = side % 3
    points[np.arange(200), axis] = np.where(side < 3, -0.1, 1.1)
    inside = rng.uniform(0.0, 1.0, (50, 3))
    points = np.concatenate([points, inside])
    start = np.concatenate([start, rng.integers(0, search.num_cells, 50).astype(np.int32)])
    result = search.locate(points, start)
    _check_against_brute_force(msh, points, result)
    out = np.arange(200)
    assert np.all(result.cells[out] == -1)
    if MPI.COMM_WORLD.size == 1:
        np.testing.assert_array_equal(result.lost, out)
        assert result.num_lost == 200
    else:
        # In parallel a point can leave the local mesh between processes first;
        # a point inside the (convex) cube never leaves through its boundary.
        missing = np.sort(np.concatenate([result.lost, result.off_process]))
        np.testing.assert_array_equal(missing, np.flatnonzero(result.cells < 0))
        assert np.all(result.lost < 200)
        assert result.lost.size > 0


@pytest.mark.parametrize("kind", ["box", "gmsh"])
def test_rotating_mesh(kind, gmsh_mesh):
    msh = _mesh(kind, gmsh_mesh)
    search = create_search(msh)
    motion = RigidMotion.about_axis(0.7, axis=(1.0, 2.0, 0.5), centre=(0.5, 0.4, 0.5))
    v = _cell_vertices(msh)
    v_current = motion.to_current(v.reshape(-1, 3)).reshape(v.shape)
    rng = np.random.default_rng(13)
    start = rng.integers(0, search.num_cells, 400).astype(np.int32)
    # Points near the rotated cells, a few cells away from the start.
    centre = v_current[start].mean(axis=1)
    points = centre + rng.uniform(-0.3, 0.3, centre.shape)
    result = search.locate(points, start, motion=motion)
    _check_against_brute_force(msh, points, result, vertices=v_current)
    np.testing.assert_allclose(motion.to_mesh_frame(motion.to_current(points)), points, atol=1e-14)


def test_fallback_when_step_cap_hit():
    msh = _box(4)
    search = create_search(msh, max_steps=1)
    rng = np.random.default_rng(17)
    points = rng.uniform(0.0, 1.0, (100, 3))
    start = np.full(100, 0, dtype=np.int32)
    result = search.locate(points, start)
    _check_against_brute_force(msh, points, result)
    assert result.num_fallback > 50
    assert result.max_steps <= 1
    # Start cell -1: the locator answers directly.
    direct = search.locate(points, np.full(100, -1, dtype=np.int32))
    _check_against_brute_force(msh, points, direct)
    assert direct.num_fallback == 100


def test_xi_is_dolfinx_reference_map(gmsh_mesh):
    msh = gmsh_mesh
    search = create_search(msh)
    v = _cell_vertices(msh)
    rng = np.random.default_rng(19)
    cells = rng.integers(0, search.num_cells, 50).astype(np.int32)
    points = np.einsum("ck,ckd->cd", rng.dirichlet(np.ones(4), 50), v[cells])
    result = search.locate(points, cells)
    np.testing.assert_array_equal(result.cells, cells)
    cmap = msh.geometry.cmaps[0]
    for i in range(5):
        ref = cmap.pull_back(points[i : i + 1], v[cells[i]])
        np.testing.assert_allclose(result.xi[i], ref[0], atol=1e-12)
    # P1 Lagrange from basix interpolates the geometry at ξ.
    element = basix.create_element(
        basix.ElementFamily.P, basix.CellType.tetrahedron, 1, basix.LagrangeVariant.equispaced
    )
    phi = element.tabulate(0, result.xi)[0, :, :, 0]  # (n, 4)
    np.testing.assert_allclose(np.einsum("nk,nkd->nd", phi, v[cells]), points, atol=1e-12)


def test_ghost_cells_are_not_lost():
    msh = _box(4)
    search = create_search(msh)
    imap = msh.topology.index_map(3)
    ghosts = np.arange(imap.size_local, imap.size_local + imap.num_ghosts, dtype=np.int32)
    v = _cell_vertices(msh)
    centre = v[ghosts].mean(axis=1)
    owned = np.zeros(ghosts.size, dtype=np.int32)
    result = search.locate(centre, owned)
    np.testing.assert_array_equal(result.cells, ghosts)
    assert result.num_lost == 0
    if MPI.COMM_WORLD.size > 1:
        assert ghosts.size > 0
        # A point in the other rank's part, beyond the ghost layer: off-process, not lost.
        lam = _brute_force_bary(msh, np.array([[0.02, 0.02, 0.02], [0.98, 0.98, 0.98]]))
        far = np.flatnonzero(lam.min(axis=2).max(axis=1) < -TOL)
        res = search.locate(
            np.array([[0.02, 0.02, 0.02], [0.98, 0.98, 0.98]])[far],
            np.zeros(far.size, dtype=np.int32),
        )
        assert res.num_lost == 0
        np.testing.assert_array_equal(res.off_process, np.arange(far.size))


def test_bad_input():
    msh = _box(2)
    search = create_search(msh)
    with pytest.raises(ValueError, match="shape"):
        search.locate(np.zeros((3, 2)), np.zeros(3, dtype=np.int32))
    with pytest.raises(ValueError, match="start cells"):
        search.locate(np.zeros((3, 3)), np.zeros(2, dtype=np.int32))
    with pytest.raises(ValueError, match="start cells"):
        search.locate(np.zeros((1, 3)), np.array([search.num_cells]))
    with pytest.raises(ValueError, match="orthogonal"):
        RigidMotion(rotation=2 * np.eye(3))


def test_facet_opposite_general_numbering():
    from fenicsx_mpm.search import _facet_opposite

    msh = _box(2)
    top = msh.topology
    top.create_connectivity(3, 2)
    top.create_connectivity(2, 0)
    nc = top.index_map(3).size_local + top.index_map(3).num_ghosts
    c2v = top.connectivity(3, 0).array.reshape(-1, 4)[:nc]
    c2f = top.connectivity(3, 2).array.reshape(-1, 4)[:nc]
    f2v = top.connectivity(2, 0).array.reshape(-1, 3)
    rng = np.random.default_rng(41)
    perm = np.argsort(rng.random((nc, 4)), axis=1)
    opposite = _facet_opposite(c2v, np.take_along_axis(c2f, perm, axis=1), f2v)
    # Facet k of the shuffled table is DOLFINx's facet perm[k], opposite vertex perm[k].
    np.testing.assert_array_equal(opposite, perm)
