"""Particle generation: rules, volumes, positions, children, ids, regions, refusals."""

import math

from mpi4py import MPI

import numpy as np
import pytest

import basix
import basix.ufl
import dolfinx
import ufl

from fenicsx_mpm.generation import create_particles, paper11_rule, particle_rule
from fenicsx_mpm.subdivision import CHILD_NODES, REFERENCE_NODES

L = np.array([2.0, 1.0, 1.5])  # box [0, 2] x [0, 1] x [0, 1.5]
N = (4, 2, 2)

# (rule, polynomial degree it integrates exactly)
RULES = [
    ("degree-0", 1),
    ("degree-1", 1),
    ("degree-2", 2),
    ("degree-6", 6),
    ("xg-1", 1),
    ("xg-2", 2),
    ("xg-3", 3),
    ("xg-4", 4),
    ("xg-5", 5),
    ("xg-6", 6),
    ("gj-2", 2),
    ("gj-4", 4),
    ("paper11", 3),
    ("child-centroid", 1),
]

# Keast's 11-point degree-4 rule (orbits 1 + 4 + 6): negative centroid weight.
KEAST_A = 1.0 / 14.0
KEAST_B = 0.399403576166799219
KEAST_W = (-74.0 / 5625.0, 343.0 / 45000.0, 56.0 / 2250.0)


def _keast11():
    bary = [[0.25] * 4]
    for k in range(4):
        lam = [KEAST_A] * 4
        lam[k] = 1 - 3 * KEAST_A
        bary.append(lam)
    for i, j in [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]:
        lam = [0.5 - KEAST_B] * 4
        lam[i] = lam[j] = KEAST_B
        bary.append(lam)
    w = np.array([KEAST_W[0]] + [KEAST_W[1]] * 4 + [KEAST_W[2]] * 6)
    return np.array(bary)[:, 1:], w


def _box(comm=MPI.COMM_WORLD):
    return dolfinx.mesh.create_box(
        comm, [[0.0, 0.0, 0.0], L.tolist()], list(N), dolfinx.mesh.CellType.tetrahedron
    )


def _distorted(comm=MPI.COMM_WORLD):
    """Box mesh with interior vertices moved by a smooth deterministic field of the coordinates."""
    msh = _box(comm)
    x = msh.geometry.x
    h = (L / np.array(N)).min()
    inside = np.all((x > 1e-12) & (x < L - 1e-12), axis=1)
    p = x[inside]
    d = np.stack(
        [
            np.sin(7 * p[:, 0] + 3 * p[:, 1] + p[:, 2]),
            np.cos(2 * p[:, 0] - 5 * p[:, 1] + 3 * p[:, 2]),
            np.sin(3 * p[:, 0] + 4 * p[:, 1] - 6 * p[:, 2]),
        ],
        axis=1,
    )
    nodes0 = x[msh.geometry.dofmaps[0]].copy()
    x[inside] += 0.2 * h * d
    nodes1 = x[msh.geometry.dofmaps[0]]
    det0 = np.linalg.det(nodes0[:, 1:] - nodes0[:, :1])
    det1 = np.linalg.det(nodes1[:, 1:] - nodes1[:, :1])
    assert np.all(det0 * det1 > 0) and np.abs(det1).min() > 0.2 * np.abs(det0).min()
    assert np.abs(nodes1 - nodes0).max() > 0.05 * h  # really distorted
    return msh


MESHES = {"box": _box, "distorted": _distorted}


def _allsum(comm, a):
    return comm.allreduce(float(np.sum(a)), op=MPI.SUM)


@pytest.mark.parametrize("kind", MESHES)
@pytest.mark.parametrize("rule", [r for r, _ in RULES])
def test_volumes_sum_to_mesh_volume(kind, rule):
    msh = MESHES[kind]()
    p = create_particles(msh, rule, density=2.5)
    vol = _allsum(msh.comm, p.volume0)
    assert vol == pytest.approx(np.prod(L), rel=1e-13)
    np.testing.assert_array_equal(p.volume, p.volume0)
    np.testing.assert_allclose(p.mass, 2.5 * p.volume0, rtol=1e-15)
    assert np.all(p.volume0 > 0)


def _monomials(deg):
    return [
        (a, b, c)
        for a in range(deg + 1)
        for b in range(deg + 1 - a)
        for c in range(deg + 1 - a - b)
    ]


@pytest.mark.parametrize(("rule", "degree"), RULES)
def test_rule_exact_to_stated_degree(rule, degree):
    pts, wts = particle_rule(rule)
    for a, b, c in _monomials(degree):
        exact = (
            math.factorial(a)
            * math.factorial(b)
            * math.factorial(c)
            / math.factorial(a + b + c + 3)
        )
        got = np.sum(wts * pts[:, 0] ** a * pts[:, 1] ** b * pts[:, 2] ** c)
        assert got == pytest.approx(exact, rel=1e-12, abs=1e-16), (a, b, c)


def test_paper11_is_degree_3_not_4_equal_weights_interior():
    pts, wts = paper11_rule()
    assert pts.shape == (11, 3)
    np.testing.assert_allclose(wts, 1.0 / 66.0, rtol=1e-15)
    bary = np.hstack([1 - pts.sum(axis=1, keepdims=True), pts])
    assert bary.min() > 0.08
    # Not exact for some degree-4 monomial: degree 3 is the rule's degree.
    errs = []
    for a, b, c in _monomials(4):
        if a + b + c == 4:
            exact = math.factorial(a) * math.factorial(b) * math.factorial(c) / math.factorial(7)
            errs.append(abs(np.sum(wts * pts[:, 0] ** a * pts[:, 1] ** b * pts[:, 2] ** c) - exact))
    assert max(errs) > 1e-6


def test_keast11_is_degree_4_and_refused():
    pts, wts = _keast11()
    assert wts.sum() == pytest.approx(1.0 / 6.0, rel=1e-14)
    for a, b, c in _monomials(4):
        exact = (
            math.factorial(a)
            * math.factorial(b)
            * math.factorial(c)
            / math.factorial(a + b + c + 3)
        )
        got = np.sum(wts * pts[:, 0] ** a * pts[:, 1] ** b * pts[:, 2] ** c)
        assert got == pytest.approx(exact, rel=1e-12, abs=1e-16)
    with pytest.raises(ValueError, match="non-positive weights"):
        particle_rule((pts, wts))
    msh = _box()
    with pytest.raises(ValueError, match="non-positive weights"):
        create_particles(msh, (pts, wts))


def test_documented_basix_defaults_and_point_counts():
    """The degree-N names accepted are exactly basix's positive, interior defaults."""
    accepted = []
    for d in range(0, 13):
        pts, wts = basix.make_quadrature(basix.CellType.tetrahedron, d)
        bary = np.hstack([1 - np.sum(pts, axis=1, keepdims=True), pts])
        try:
            particle_rule(f"degree-{d}")
            accepted.append(d)
            assert np.min(wts) > 0 and bary.min() > 0
        except ValueError:
            assert np.min(wts) < 0 or bary.min() < 1e-12
    assert accepted == [0, 1, 2, 6, 9, 10, 11, 12]
    for d in range(0, 7):
        assert particle_rule(f"gj-{d}")[0].shape[0] == (d // 2 + 1) ** 3


@pytest.mark.parametrize("rule", ["degree-3", "degree-7", "degree-8"])
def test_basix_negative_weight_defaults_refused(rule):
    with pytest.raises(ValueError, match="negative weights"):
        particle_rule(rule)


@pytest.mark.parametrize("rule", ["degree-4", "degree-5"])
def test_basix_boundary_point_defaults_refused(rule):
    with pytest.raises(ValueError, match="cell boundary"):
        particle_rule(rule)


def test_bad_custom_rules_and_names_refused():
    with pytest.raises(ValueError, match="outside the reference tetrahedron"):
        particle_rule((np.array([[0.5, 0.5, 0.5]]), np.array([1.0 / 6.0])))
    with pytest.raises(ValueError, match="sum to"):
        particle_rule((np.array([[0.25, 0.25, 0.25]]), np.array([0.1])))
    with pytest.raises(ValueError, match="shape"):
        particle_rule((np.array([0.25, 0.25, 0.25]), np.array([1.0 / 6.0])))
    with pytest.raises(ValueError, match="unknown particle rule"):
        particle_rule("gauss-11")
    with pytest.raises(ValueError, match="Xiao"):
        particle_rule("xg-16")
    # A valid custom rule passes unchanged.
    pts, _ = particle_rule((np.array([[0.25, 0.25, 0.25]]), np.array([1.0 / 6.0])))
    np.testing.assert_array_equal(pts, [[0.25, 0.25, 0.25]])


@pytest.mark.parametrize("kind", MESHES)
@pytest.mark.parametrize(
    ("rule", "degree"), [("degree-1", 1), ("xg-2", 2), ("paper11", 3), ("degree-6", 6)]
)
def test_physical_monomial_integral(kind, rule, degree):
    msh = MESHES[kind]()
    p = create_particles(msh, rule)
    x, y = p.x[:, 0], p.x[:, 1]
    # Exact integrals over the box of x, x y, x² y.
    cases = [(x, L[0] ** 2 / 2 * L[1] * L[2]), (x * y, L[0] ** 2 / 2 * L[1] ** 2 / 2 * L[2])]
    cases.append((x**2 * y, L[0] ** 3 / 3 * L[1] ** 2 / 2 * L[2]))
    for f, exact in cases[: min(degree, 3)]:
        assert _allsum(msh.comm, f * p.volume0) == pytest.approx(exact, rel=1e-12)


@pytest.mark.parametrize("rule", ["paper11", "xg-3", "child-centroid"])
def test_positions_match_dolfinx_push_forward(rule):
    msh = _distorted()
    pts, _ = particle_rule(rule)
    p = create_particles(msh, rule)
    m = pts.shape[0]
    cmap = msh.geometry.cmaps[0]
    ncells = msh.topology.index_map(3).size_local
    for c in np.linspace(0, ncells - 1, 5).astype(int):
        ref = cmap.push_forward(pts, msh.geometry.x[msh.geometry.dofmaps[0][c]])
        rows = np.flatnonzero(p.cell == c)
        assert rows.size == m
        np.testing.assert_allclose(p.x[rows], ref, atol=1e-14)
        np.testing.assert_allclose(p.xi[rows], pts, atol=0)


def _physical_children(msh):
    geo = msh.geometry.dofmaps[0]
    ncells = msh.topology.index_map(3).size_local
    verts = msh.geometry.x[geo[:ncells]]
    bary = np.hstack([1.0 - REFERENCE_NODES.sum(axis=1, keepdims=True), REFERENCE_NODES])
    nodes = np.einsum("ka,cad->ckd", bary, verts)
    return nodes[:, CHILD_NODES, :]  # (ncells, 8, 4, 3)


def _bary_in(tets, x):
    """Barycentric coordinates of x (n, 3) in tets (n, 4, 3)."""
    jac = np.transpose(tets[:, 1:] - tets[:, :1], (0, 2, 1))
    lam = np.linalg.solve(jac, (x - tets[:, 0])[:, :, None])[:, :, 0]
    return np.hstack([1 - lam.sum(axis=1, keepdims=True), lam])


def test_child_centroid_particle_k_in_child_k():
    msh = _distorted()
    p = create_particles(msh, "child-centroid")
    ncells = msh.topology.index_map(3).size_local
    np.testing.assert_array_equal(p.child, np.tile(np.arange(8), ncells))
    kids = _physical_children(msh)[p.cell, p.child]
    np.testing.assert_allclose(p.x, kids.mean(axis=1), atol=1e-14)
    # Particle volume equals its child's volume.
    vol = np.abs(np.linalg.det(kids[:, 1:] - kids[:, :1])) / 6
    np.testing.assert_allclose(p.volume0, vol, rtol=1e-12)


@pytest.mark.parametrize("rule", ["paper11", "xg-4", "degree-6", "gj-4", "degree-2"])
def test_child_index_brute_force(rule):
    msh = _distorted()
    p = create_particles(msh, rule)
    kids = _physical_children(msh)[p.cell]  # (n, 8, 4, 3)
    n = len(p)
    lam = np.stack([_bary_in(kids[:, k], p.x) for k in range(8)], axis=1).min(axis=2)  # (n, 8)
    # The assigned child contains the particle (closed child, round-off tolerance).
    assert lam[np.arange(n), p.child].min() > -1e-12
    # Where exactly one child contains the particle strictly, it is the assigned one.
    strict = lam > 1e-9
    unique = strict.sum(axis=1) == 1
    np.testing.assert_array_equal(p.child[unique], np.argmax(lam[unique], axis=1))
    assert unique.any()


def test_paper11_children():
    """4 points strictly inside the corner children; the other 7 on inner-child boundaries."""
    pts, _ = paper11_rule()
    kids = np.broadcast_to(REFERENCE_NODES[CHILD_NODES], (11, 8, 4, 3))
    lam = np.stack([_bary_in(kids[:, k], pts) for k in range(8)], axis=1).min(axis=2)
    inside = lam > 1e-9
    on = np.abs(lam) <= 1e-12
    np.testing.assert_array_equal(inside[1:5].sum(axis=1), 1)
    assert set(np.argmax(lam[1:5], axis=1)) == {0, 1, 2, 3}
    assert not inside[[0, *range(5, 11)]].any()
    assert np.all(on[[0, *range(5, 11)]].sum(axis=1) >= 2)


def test_ids_counts_and_positions_match_serial():
    comm = MPI.COMM_WORLD
    msh = _distorted()
    p = create_particles(msh, "paper11", material=3)
    ncells_global = msh.topology.index_map(3).size_global
    assert ncells_global == 6 * np.prod(N)
    gids = np.sort(np.concatenate(comm.allgather(p.gid)))
    np.testing.assert_array_equal(gids, np.arange(11 * ncells_global))
    np.testing.assert_array_equal(p.material, 3)
    assert p.gid.dtype == np.int64 and p.cell.dtype == np.int32
    # Every rank holds the particles of its own owned cells only.
    assert p.cell.max() < msh.topology.index_map(3).size_local
    # The same mesh on one rank gives the same particles (positions and volumes).
    ser = create_particles(_distorted(MPI.COMM_SELF), "paper11")
    assert len(ser) == gids.size
    par = np.vstack(comm.allgather(np.hstack([p.x, p.volume0[:, None]])))
    ref = np.hstack([ser.x, ser.volume0[:, None]])
    key = lambda a: a[np.lexsort(np.round(a[:, :3], 10).T)]  # noqa: E731
    np.testing.assert_allclose(key(par), key(ref), atol=1e-13)


def _half(x):
    return x[0] < 0.5 * L[0]


def test_regions_predicate_cells_tags():
    msh = _box()
    comm = msh.comm
    half = 0.5 * np.prod(L)
    p = create_particles(msh, "xg-3", predicate=_half)
    assert _allsum(comm, p.volume0) == pytest.approx(half, rel=1e-13)
    assert np.all(p.x[:, 0] < 0.5 * L[0])
    ncells = msh.topology.index_map(3).size_local
    ids = np.arange(ncells, dtype=np.int32)
    mids = msh.geometry.x[msh.geometry.dofmaps[0][:ncells]].mean(axis=1)
    tagvals = np.where(mids[:, 0] < 0.5 * L[0], 1, 2).astype(np.int32)
    ct = dolfinx.mesh.meshtags(msh, 3, ids, tagvals)
    q = create_particles(msh, "xg-3", cell_tags=ct, tags=1)
    np.testing.assert_array_equal(q.x, p.x)
    q2 = create_particles(msh, "xg-3", cell_tags=ct, tags=[1, 2])
    assert _allsum(comm, q2.volume0) == pytest.approx(np.prod(L), rel=1e-13)
    r = create_particles(msh, "xg-3", cells=np.flatnonzero(tagvals == 2))
    assert _allsum(comm, r.volume0) == pytest.approx(half, rel=1e-13)
    # Per-cell material and density arrays.
    s = create_particles(msh, "xg-3", material=tagvals, density=tagvals.astype(float))
    np.testing.assert_array_equal(s.material, np.repeat(tagvals, 6))
    assert _allsum(comm, s.mass) == pytest.approx(1 * half + 2 * half, rel=1e-13)


def test_bad_regions_refused():
    msh = _box()
    ncells = msh.topology.index_map(3).size_local
    with pytest.raises(ValueError, match="owned local cell"):
        create_particles(msh, "xg-1", cells=np.array([ncells]))
    with pytest.raises(ValueError, match="owned local cell"):
        create_particles(msh, "xg-1", cells=np.array([-1]))
    # A bad region on one rank only is refused on every rank (no rank is left waiting).
    bad = np.array([ncells]) if msh.comm.rank == 0 else np.array([0])
    with pytest.raises(ValueError, match="owned local cell"):
        create_particles(msh, "xg-1", cells=bad)
    with pytest.raises(ValueError, match="repeated"):
        create_particles(msh, "xg-1", cells=np.array([0, 0]))
    with pytest.raises(ValueError, match="at most one region"):
        create_particles(msh, "xg-1", cells=np.array([0]), predicate=_half)
    with pytest.raises(ValueError, match="together"):
        create_particles(msh, "xg-1", tags=1)
    with pytest.raises(ValueError, match="one boolean per cell"):
        create_particles(msh, "xg-1", predicate=lambda x: x[0, :2] > 0)
    with pytest.raises(ValueError, match="selects no cell"):
        create_particles(msh, "xg-1", predicate=lambda x: x[0] > 10.0)
    msh.topology.create_entities(2)
    facets = np.arange(msh.topology.index_map(2).size_local, dtype=np.int32)
    ft = dolfinx.mesh.meshtags(msh, 2, facets, 1)
    with pytest.raises(ValueError, match="dim 3"):
        create_particles(msh, "xg-1", cell_tags=ft, tags=1)
    with pytest.raises(ValueError, match="material"):
        create_particles(msh, "xg-1", material=np.zeros(ncells - 1, dtype=np.int32))
    with pytest.raises(ValueError, match="density"):
        create_particles(msh, "xg-1", density=-1.0)


def test_bad_meshes_refused():
    comm = MPI.COMM_WORLD
    hexes = dolfinx.mesh.create_unit_cube(comm, 1, 1, 1, dolfinx.mesh.CellType.hexahedron)
    with pytest.raises(ValueError, match="tetrahedral"):
        create_particles(hexes, "xg-1")
    # One curved (P2-geometry) tetrahedron.
    nodes = np.vstack([np.eye(3, k=0)[[0]] * 0, np.eye(3)])
    nodes = np.vstack([nodes, 0.5 * (nodes[[0, 0, 0, 1, 1, 2]] + nodes[[1, 2, 3, 2, 3, 3]])])
    nodes[4] += 0.05
    cells = np.arange(10, dtype=np.int64)[None, :]
    if comm.rank != 0:
        nodes, cells = np.zeros((0, 3)), np.zeros((0, 10), dtype=np.int64)
    domain = ufl.Mesh(basix.ufl.element("Lagrange", "tetrahedron", 2, shape=(3,)))
    curved = dolfinx.mesh.create_mesh(comm, cells, domain, nodes)
    with pytest.raises(ValueError, match="affine"):
        create_particles(curved, "xg-1")


def test_split_ties_shares_points_on_child_boundaries():
    from fenicsx_mpm.generation import particle_rule
    from fenicsx_mpm.subdivision import child_barycentric, locate_child

    p11, _ = particle_rule("paper11")
    on_faces = (child_barycentric(p11).min(axis=2) >= -1e-12).sum(axis=1) > 1
    assert on_faces.sum() == 7  # the centroid and the 6 edge-orbit points
    pts, wts = particle_rule("paper11-split")
    assert wts.sum() == pytest.approx(1.0 / 6.0, rel=1e-14)
    children = locate_child(pts)
    depth = child_barycentric(pts)[np.arange(len(pts)), children].min(axis=1)
    assert np.all(depth > 0)  # strictly inside their own child: no tie-break left
    per_child = np.bincount(children, weights=wts, minlength=8)
    # Equal shares in the 4 corner children and in the 4 inner ones (by symmetry of the rule).
    np.testing.assert_allclose(per_child[:4], per_child[0], rtol=1e-12)
    np.testing.assert_allclose(per_child[4:], per_child[4], rtol=1e-12)
    assert np.all(per_child > 0)
    # A rule with no point on a child boundary is left as it is.
    c, w = particle_rule("child-centroid")
    c2, w2 = particle_rule("child-centroid-split")
    np.testing.assert_allclose(c2, c, atol=1e-8)
    np.testing.assert_array_equal(w2, w)


@pytest.mark.parametrize(("base", "per_child"), [("degree-2", 4), ("xg-3", 6), ("degree-1", 1)])
def test_children_rule_puts_the_base_rule_in_every_child(base, per_child):
    """``children-<rule>``: m points in each of the 8 children, integrating exactly what the
    base rule integrates on each child (checked against a monomial's exact integral)."""
    from fenicsx_mpm.subdivision import locate_child

    points, weights = particle_rule(f"children-{base}")
    assert points.shape == (8 * per_child, 3)
    assert np.array_equal(np.bincount(locate_child(points), minlength=8), [per_child] * 8)
    assert weights.sum() == pytest.approx(1.0 / 6.0, rel=1e-14)
    # On the reference tetrahedron ∫ x y = 1/120 and ∫ x = 1/24; a rule of degree ≥ 2 on
    # each child integrates the first exactly, one of degree 1 the second.
    if base == "degree-1":
        assert weights @ points[:, 0] == pytest.approx(1.0 / 24.0, rel=1e-12)
    else:
        assert weights @ (points[:, 0] * points[:, 1]) == pytest.approx(1.0 / 120.0, rel=1e-12)
    with pytest.raises(ValueError, match="unknown particle rule"):
        particle_rule("children-nonsense")
