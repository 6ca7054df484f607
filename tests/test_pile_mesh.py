"""Screw-pile meshes: tags, volumes and areas against the analytical geometry, zone planes.

The references are computed here from the dimensions alone. A mesh of straight-sided
tetrahedra misses the curved surfaces by its facets' sagitta (at the outer wall it is
larger than the whole pile's volume), so the volume references add the exact volume
between each facet and the surface it approximates, from the facet's vertices and the
analytical surface: through a surface ``r = ρ(θ, z)`` (cylinders, cone) radially,
``∫ n_r (ρ² − r²) / (2 r) dA``; through a surface ``z = h(r, θ)`` (the plates' faces)
vertically, ``∫ n_z (h − z) dA``.
"""

import json
import math
from dataclasses import asdict

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx
import dolfinx.fem
import dolfinx.mesh
import ufl

from fenicsx_mpm.meshes import MESH_DIR, check_cells, create_five_tet_cube, write_mesh_with_tags
from fenicsx_mpm.pile_mesh import (
    PILE_AIR,
    PILE_BASE,
    PILE_GROUND,
    PILE_HELIX,
    PILE_MESHES,
    PILE_SHAFT,
    PILE_SOIL,
    PILE_TIP,
    PILE_TOP,
    PILE_WALL,
    PILE_ZONE_LOWER,
    PILE_ZONE_UPPER,
    PileGeometry,
    cell_quality,
    check_zone_planes,
    create_pile_mesh,
    load_pile_mesh,
    mesh_file_geometry,
    straddling_cells,
)

COARSE = {"size_helix": 0.03, "size_shaft": 0.08, "size_far": 0.4}
"""Sizes of the generated test meshes (the committed mesh is tested as committed)."""


@pytest.fixture(scope="module")
def small():
    return PILE_MESHES["small"], *load_pile_mesh(MPI.COMM_WORLD, "small")


@pytest.fixture(scope="module")
def disc():
    """Flat tip, two flat discs (p = 0)."""
    geometry = PileGeometry(tip="flat", pitch=0.0, num_helices=2, helix_spacing=0.2, **COARSE)
    return geometry, *create_pile_mesh(MPI.COMM_WORLD, geometry)


@pytest.fixture(scope="module")
def two_helices():
    """A sharper cone and two helices, the upper plane in the air."""
    geometry = PileGeometry(
        cone_angle=60.0,
        helix_offset=0.2,
        num_helices=2,
        helix_spacing=0.2,
        zone_above=0.23,
        **COARSE,
    )
    return geometry, *create_pile_mesh(MPI.COMM_WORLD, geometry)


@pytest.fixture(scope="module")
def plain_shaft():
    """A plain shaft with a flat tip (no helix)."""
    geometry = PileGeometry(tip="flat", num_helices=0, **COARSE)
    return geometry, *create_pile_mesh(MPI.COMM_WORLD, geometry)


MESHES = ["small", "disc", "two_helices", "plain_shaft"]


def total(value) -> float:
    return MPI.COMM_WORLD.allreduce(float(value), op=MPI.SUM)


def integrate(msh, integrand) -> float:
    return total(dolfinx.fem.assemble_scalar(dolfinx.fem.form(integrand)))


def owned(msh, tags, tag):
    entities = tags.find(tag)
    return entities[entities < msh.topology.index_map(tags.dim).size_local]


def facet_triangles(msh, facet_tags, tag):
    """Owned facets with ``tag`` as triangles ``shape=(m, 3, 3)``, normal out of the mesh."""
    msh.topology.create_connectivity(2, 3)
    facets = owned(msh, facet_tags, tag)
    tri = msh.geometry.x[dolfinx.mesh.entities_to_geometry(msh, 2, facets)]
    f2c = msh.topology.connectivity(2, 3)
    cells = np.array([f2c.links(f)[0] for f in facets], dtype=np.int32)
    centre = msh.geometry.x[msh.geometry.dofmaps[0][cells]].mean(axis=1)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("mi,mi->m", normal, tri[:, 0] - centre) < 0
    tri[inward] = tri[inward][:, [0, 2, 1]]
    return tri


# Dunavant's 7-point rule, exact for degree 5: barycentric coordinates and weights.
_A, _B = (6 - math.sqrt(15)) / 21, (6 + math.sqrt(15)) / 21
_WA, _WB = (155 - math.sqrt(15)) / 1200, (155 + math.sqrt(15)) / 1200
RULE = np.array(
    [
        [1 / 3, 1 / 3, 1 / 3],
        *([1 - 2 * _A, _A, _A], [_A, 1 - 2 * _A, _A], [_A, _A, 1 - 2 * _A]),
        *([1 - 2 * _B, _B, _B], [_B, 1 - 2 * _B, _B], [_B, _B, 1 - 2 * _B]),
    ]
)
RULE_WEIGHTS = np.array([9 / 40] + 3 * [_WA] + 3 * [_WB])


def quadrature(tri):
    """Points, weights, unit normals of the triangles: ``(m, 7, 3), (m, 7), (m, 3)``."""
    points = np.einsum("qk,mki->mqi", RULE, tri)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(normal, axis=1)
    return points, area[:, None] * RULE_WEIGHTS, normal / (2 * area[:, None])


def subdivide(tri, levels: int):
    """Each triangle cut into ``4**levels`` (for integrands that vary fast, as at an apex)."""
    for _ in range(levels):
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        ab, bc, ca = (a + b) / 2, (b + c) / 2, (c + a) / 2
        tri = np.concatenate(
            [np.stack(t, axis=1) for t in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))]
        )
    return tri


def radial_excess(tri, radius) -> float:
    """Volume the facets add to the mesh over the surface ``r = radius(z)`` they stand for."""
    x, w, n = quadrature(tri)
    r = np.hypot(x[..., 0], x[..., 1])
    n_r = (n[:, None, 0] * x[..., 0] + n[:, None, 1] * x[..., 1]) / r
    return total(np.sum(-w * n_r * (radius(x[..., 2]) ** 2 - r**2) / (2 * r)))


def helicoid_z(g: PileGeometry, bottom: float, x) -> np.ndarray:
    """Level of the nearer face of the plate starting at ``bottom``, above ``x`` (n, 3)."""
    rise = g.pitch / (2 * math.pi)
    theta = np.mod(np.arctan2(x[:, 1], x[:, 0]), 2 * math.pi)
    faces = np.array(
        [
            bottom + offset + rise * (theta + 2 * math.pi * turn)
            for turn in (-1, 0, 1)
            for offset in (0.0, g.plate_thickness)
        ]
    )
    return faces[np.argmin(np.abs(faces - x[:, 2]), axis=0), np.arange(x.shape[0])]


def helix_excess(g: PileGeometry, k: int, tri) -> float:
    """Volume the facets of helix ``k`` add to the mesh over the exact plate."""
    points, w, n = quadrature(tri)
    faces = np.abs(n[:, 2]) > 0.5
    rim = np.hypot(*tri.mean(axis=1)[:, :2].T) > g.helix_radius - g.plate_thickness
    x = points[faces].reshape(-1, 3)
    h = helicoid_z(g, g.helix_bottoms()[k], x).reshape(-1, RULE.shape[0])
    z = x[:, 2].reshape(h.shape)
    face_part = total(np.sum(-w[faces] * n[faces, None, 2] * (h - z)))
    rim_part = radial_excess(tri[rim & ~faces], lambda z: np.full_like(z, g.helix_radius))
    return face_part + rim_part


def pile_volume(g: PileGeometry) -> float:
    """Volume of the pile below the ground: shaft + cone + plates (``t π (R² − r_s²)`` each)."""
    r_s, R = g.shaft_radius, g.helix_radius
    cone = 0.0 if g.tip == "flat" else r_s / math.tan(math.radians(g.cone_angle) / 2)
    shaft = math.pi * r_s**2 * (g.embedment - cone)
    plates = g.num_helices * g.plate_thickness * math.pi * (R**2 - r_s**2)
    return shaft + math.pi * r_s**2 * cone / 3 + plates


def helicoid_area(g: PileGeometry) -> float:
    """Area of one turn of the helicoid ``r_s ≤ r ≤ R``: ``2π ∫ √(r² + c²) dr``, c = p / 2π."""
    c = g.pitch / (2 * math.pi)

    def primitive(r):
        s = math.hypot(r, c)
        return 0.5 * (r * s + (c**2 * math.log(r + s) if c > 0 else 0.0))

    return 2 * math.pi * (primitive(g.helix_radius) - primitive(g.shaft_radius))


@pytest.mark.parametrize("case", MESHES)
def test_tags_present(case, request):
    g, msh, cell_tags, facet_tags = request.getfixturevalue(case)
    for name, tag in g.tags().items():
        tags = cell_tags if name in ("soil", "air") else facet_tags
        assert total(owned(msh, tags, tag).size) > 0, name
    assert sorted(g.tags()) == sorted(
        ["soil", "air", "shaft", "tip", "ground", "wall", "base", "top", "zone_lower"]
        + ["zone_upper"]
        + [f"helix_{k}" for k in range(g.num_helices)]
    )
    # Every cell is soil or air, soil below the ground and air above it.
    num_cells = msh.topology.index_map(3).size_local
    soil, air = owned(msh, cell_tags, PILE_SOIL), owned(msh, cell_tags, PILE_AIR)
    assert soil.size + air.size == num_cells
    assert np.union1d(soil, air).size == num_cells
    x = msh.geometry.x[msh.geometry.dofmaps[0]]
    assert np.all(x[soil, :, 2] <= 1e-12) and np.all(x[air, :, 2] >= -1e-12)
    # Facets on planes: all their vertices on the plane.
    z_a, z_b = g.zone_planes()
    for tag, level in (
        (PILE_GROUND, 0.0),
        (PILE_BASE, -g.embedment - g.soil_depth),
        (PILE_TOP, g.air_height),
        (PILE_ZONE_LOWER, z_a),
        (PILE_ZONE_UPPER, z_b),
    ):
        nodes = dolfinx.mesh.entities_to_geometry(msh, 2, owned(msh, facet_tags, tag))
        assert np.allclose(msh.geometry.x[nodes, 2], level, atol=1e-12), tag
    for tag, radius in ((PILE_WALL, g.soil_radius), (PILE_SHAFT, g.shaft_radius)):
        nodes = dolfinx.mesh.entities_to_geometry(msh, 2, owned(msh, facet_tags, tag))
        r = np.hypot(msh.geometry.x[nodes, 0], msh.geometry.x[nodes, 1])
        assert np.allclose(r, radius, rtol=1e-6), tag


@pytest.mark.parametrize("case", MESHES)
def test_soil_and_air_volumes(case, request):
    g, msh, cell_tags, facet_tags = request.getfixturevalue(case)
    dx = ufl.Measure("dx", domain=msh, subdomain_data=cell_tags)
    soil, air = integrate(msh, 1.0 * dx(PILE_SOIL)), integrate(msh, 1.0 * dx(PILE_AIR))
    rho, r_s = g.soil_radius, g.shaft_radius

    def split(tag):
        tri = facet_triangles(msh, facet_tags, tag)
        below = tri[:, :, 2].mean(axis=1) < 0
        return tri[below], tri[~below]

    wall_soil, wall_air = split(PILE_WALL)
    shaft_soil, shaft_air = split(PILE_SHAFT)

    def constant(value):
        return lambda z: np.full_like(z, value)

    excess = radial_excess(wall_soil, constant(rho)) + radial_excess(shaft_soil, constant(r_s))
    if g.tip == "cone":
        slope = math.tan(math.radians(g.cone_angle) / 2)
        tip = facet_triangles(msh, facet_tags, PILE_TIP)
        excess += radial_excess(subdivide(tip, 3), lambda z: (z + g.embedment) * slope)
    for k in range(g.num_helices):
        excess += helix_excess(g, k, facet_triangles(msh, facet_tags, PILE_HELIX + k))
    cylinder = math.pi * rho**2 * (g.embedment + g.soil_depth)
    # The facets' sagitta is a sizeable part of the pile's volume: the excess carries it.
    assert abs(excess) > 0.05 * pile_volume(g)
    # Measured: within 5e-5 of the pile's volume. The plates' volume t π (R² − r_s²) is their
    # faces' area times their thickness normal to them, t cos α; with t instead (the
    # thin-plate A t) the reference would move by 7e-4 of the pile's volume.
    assert abs(soil - (cylinder - pile_volume(g) + excess)) < 2e-4 * pile_volume(g)
    air_ref = math.pi * (rho**2 - r_s**2) * g.air_height
    air_excess = radial_excess(wall_air, constant(rho)) + radial_excess(shaft_air, constant(r_s))
    assert air == pytest.approx(air_ref + air_excess, rel=1e-6)


@pytest.mark.parametrize("case", MESHES)
def test_helix_and_shaft_areas(case, request):
    g, msh, _, facet_tags = request.getfixturevalue(case)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=facet_tags)
    r_s, R, t = g.shaft_radius, g.helix_radius, g.plate_thickness
    # Two faces, the rim (a strip of height t round r = R) and two end faces.
    plate = 2 * helicoid_area(g) + 2 * math.pi * R * t + 2 * (R - r_s) * t * (g.pitch > 0)
    if g.pitch == 0.0:
        assert helicoid_area(g) == pytest.approx(math.pi * (R**2 - r_s**2), rel=1e-14)
    for k in range(g.num_helices):
        area = integrate(msh, 1.0 * ds(PILE_HELIX + k))
        assert area == pytest.approx(plate, rel=1e-3), k  # measured: 2e-4 to 3e-4 short
    # The shaft from the top of the tip to the top of the air, less a strip of height t
    # under each plate; its facets, projected radially onto the cylinder, cover exactly that.
    cone = 0.0 if g.tip == "flat" else r_s / math.tan(math.radians(g.cone_angle) / 2)
    shaft = 2 * math.pi * r_s * (g.embedment - cone + g.air_height - g.num_helices * t)
    x, w, n = quadrature(facet_triangles(msh, facet_tags, PILE_SHAFT))
    r = np.hypot(x[..., 0], x[..., 1])
    n_r = (n[:, None, 0] * x[..., 0] + n[:, None, 1] * x[..., 1]) / r
    projected = total(np.sum(w * np.abs(n_r) * r_s / r))
    assert projected == pytest.approx(shaft, rel=1e-4)  # measured: 1e-5 to 1.4e-5
    assert integrate(msh, 1.0 * ds(PILE_SHAFT)) == pytest.approx(shaft, rel=0.05)
    tip = math.pi * r_s**2 if g.tip == "flat" else math.pi * r_s * math.hypot(r_s, cone)
    tip_area = integrate(msh, 1.0 * ds(PILE_TIP))
    assert tip_area == pytest.approx(tip, rel=0.12)  # 8 to 9 facets round the shaft
    tri = facet_triangles(msh, facet_tags, PILE_TIP)
    if g.tip == "flat":  # the polygon of the vertices on the rim, exactly
        x = msh.comm.allgather(tri.reshape(-1, 3))
        rim = np.unique(np.concatenate(x), axis=0)
        rim = rim[np.hypot(rim[:, 0], rim[:, 1]) > r_s * (1 - 1e-9)]
        angle = np.sort(np.arctan2(rim[:, 1], rim[:, 0]))
        gaps = np.diff(np.append(angle, angle[0] + 2 * math.pi))
        assert tip_area == pytest.approx(0.5 * r_s**2 * np.sum(np.sin(gaps)), rel=1e-12)
    else:  # projected radially onto the cone r = (z − z_tip) r_s / cone, exactly its area
        x, w, n = quadrature(subdivide(tri, 3))
        r = np.hypot(x[..., 0], x[..., 1])
        n_r = (n[:, None, 0] * x[..., 0] + n[:, None, 1] * x[..., 1]) / r
        rho = (x[..., 2] + g.embedment) * r_s / cone
        stretch = math.hypot(1.0, r_s / cone)
        assert total(np.sum(w * stretch * rho * np.abs(n_r) / r)) == pytest.approx(tip, rel=2e-3)


@pytest.mark.parametrize("case", MESHES)
def test_zone_planes_on_facets(case, request):
    g, msh, _, facet_tags = request.getfixturevalue(case)
    z_a, z_b = g.zone_planes()
    assert z_a == pytest.approx(-g.embedment - g.zone_below, abs=1e-15)
    if g.num_helices:
        top = g.helix_bottoms()[-1] + g.pitch + g.plate_thickness
    else:  # a plain shaft: above its tip
        top = -g.embedment + (0.0 if g.tip == "flat" else g.shaft_radius)  # 90° cone
    assert z_b == pytest.approx(top + g.zone_above, abs=1e-15)
    check_zone_planes(msh, (z_a, z_b, 0.0))
    for z in (z_a, z_b, 0.0):
        assert total(straddling_cells(msh, z).size) == 0
    # The facets of each plane tile its section: the disc (less the shaft on z_b) less the
    # circular segments cut off by the wall's chords.
    for tag, hole in ((PILE_ZONE_LOWER, 0.0), (PILE_ZONE_UPPER, g.shaft_radius)):
        nodes = dolfinx.mesh.entities_to_geometry(msh, 2, owned(msh, facet_tags, tag))
        segments = 0.0
        for radius in (g.soil_radius, hole):
            x = msh.geometry.x[nodes]
            on = np.abs(np.hypot(x[..., 0], x[..., 1]) - radius) < 1e-9 * g.soil_radius
            for tri, mask in zip(x, on, strict=True):
                if mask.sum() == 2 and radius > 0:
                    chord = np.linalg.norm(np.diff(tri[mask][:, :2], axis=0))
                    phi = 2 * math.asin(chord / (2 * radius))
                    segments += radius**2 / 2 * (phi - math.sin(phi)) * (1 if radius > hole else -1)
        section = math.pi * (g.soil_radius**2 - hole**2) - total(segments)
        x = msh.geometry.x[nodes]  # owned facets: each once over the ranks
        area = total(
            0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1).sum()
        )
        assert area == pytest.approx(section, rel=1e-10)
    # Another plane between the facets does cut cells.
    assert total(straddling_cells(msh, z_a + 0.5 * g.size_far).size) > 0
    with pytest.raises(ValueError, match="cross the plane z = "):
        check_zone_planes(msh, (z_a, z_a - 0.5 * g.size_far))


def test_straddling_cells_five_tet_cube():
    # Every cell of the cube has vertices on z = 0 and on z = 2 (drawn by hand).
    msh = create_five_tet_cube(MPI.COMM_WORLD, 2.0)
    assert total(straddling_cells(msh, 1.0).size) == 5
    assert total(straddling_cells(msh, 0.0).size) == 0
    assert total(straddling_cells(msh, 2.0).size) == 0
    # A box of 2 layers of cubes: the plane between them cuts none, one inside a layer all
    # of that layer's cells.
    box = dolfinx.mesh.create_box(
        MPI.COMM_WORLD, [[0, 0, 0], [1, 1, 1]], [2, 2, 2], dolfinx.mesh.CellType.tetrahedron
    )
    assert total(straddling_cells(box, 0.5).size) == 0
    assert total(straddling_cells(box, 0.25).size) == 6 * 8 // 2
    check_zone_planes(box, (0.0, 0.5, 1.0))
    with pytest.raises(ValueError, match=r"24 cells cross the plane z = 0\.75"):
        check_zone_planes(box, (0.5, 0.75))


def test_cell_quality():
    # The cube's central cell is regular (70.53° at every edge, aspect 1); a corner cell has
    # 90° at the right-angled corner's edges and arccos(1/√3) at the others.
    q = cell_quality(create_five_tet_cube(MPI.COMM_WORLD, 2.0))
    assert q["num_cells"] == 5
    assert q["min_dihedral_deg"] == pytest.approx(math.degrees(math.acos(1 / math.sqrt(3))))
    assert q["max_dihedral_deg"] == pytest.approx(90.0)
    inradius = 3 * (1 / 6) / (1.5 + math.sqrt(3) / 2)  # unit corner cell: 3 V / area
    corner = math.sqrt(2) / (2 * math.sqrt(6) * inradius)
    assert q["max_aspect_ratio"] == pytest.approx(corner)
    assert q["mean_aspect_ratio"] == pytest.approx((1 + 4 * corner) / 5)


@pytest.mark.parametrize("case", MESHES)
def test_mesh_quality(case, request):
    _, msh, _, _ = request.getfixturevalue(case)
    check_cells(msh, "test")
    q = cell_quality(msh)
    assert q["min_dihedral_deg"] > 4.0  # measured: 5.9° (two helices) to 16.1° (small)
    assert q["max_aspect_ratio"] < 12.0  # measured: 3.4 (small) to 9.2 (two helices)


def test_committed_small_mesh(small):
    g, msh, _, _ = small
    summary = json.loads((MESH_DIR / "pile_small.json").read_text())
    assert summary["geometry"] == asdict(g)  # the committed mesh is the current geometry
    assert msh.topology.index_map(3).size_global == summary["parent_cells"]
    assert 2000 <= summary["parent_cells"] <= 6500  # a small default: about 2 000 to 6 000
    assert summary["zone_planes"] == pytest.approx(g.zone_planes(), abs=1e-15)


BAD_GEOMETRY = [
    ({"helix_radius": 1.2}, "helix_radius", "wider than the soil"),
    ({"shaft_radius": 0.3}, "helix_radius", "must exceed shaft_radius"),
    ({"pitch": 0.01}, "pitch", "must exceed plate_thickness"),
    ({"pitch": -0.1}, "pitch", "≥ 0"),
    ({"embedment": -0.1}, "embedment", "positive"),
    ({"embedment": 0.2}, "embedment", "above the ground"),
    ({"size_far": 0.0}, "size_far", "positive"),
    ({"size_helix": -0.02}, "size_helix", "positive"),
    ({"size_shaft": float("nan")}, "size_shaft", "finite"),
    ({"num_helices": 2, "helix_spacing": 0.1}, "helix_spacing", "overlap"),
    ({"num_helices": 1.5}, "num_helices", "integer"),
    ({"num_helices": -1}, "num_helices", "integer ≥ 0"),
    ({"size_faces": -0.01}, "size_faces", "≥ 0"),
    ({"num_helices": 0, "shaft_radius": 1.0}, "shaft_radius", "wider than the soil"),
    ({"helix_offset": 0.05}, "helix_offset", "overlaps the tip"),
    ({"tip": "flat", "helix_offset": 0.0}, "helix_offset", "positive"),
    ({"tip": "round"}, "tip", "'flat' or 'cone'"),
    ({"cone_angle": 180.0}, "cone_angle", "below 180"),
    ({"zone_below": 0.6}, "zone_below", "above the base"),
    ({"zone_above": 0.33}, "zone_above", "ground"),
    ({"zone_above": 0.55}, "zone_above", "below the top of the air"),
    ({"soil_radius": "1"}, "soil_radius", "a number"),
]


@pytest.mark.parametrize(("changes", "name", "why"), BAD_GEOMETRY)
def test_bad_geometry_refused(changes, name, why):
    with pytest.raises(ValueError, match=f"PileGeometry: {name} = .*{why}"):
        PileGeometry(**changes)
    with pytest.raises(ValueError, match=name):
        PILE_MESHES["small"].replace(**changes)


def test_load_errors_and_round_trip(mpi_tmp_path, disc):
    comm = MPI.COMM_WORLD
    with pytest.raises(ValueError, match="does not exist"):
        load_pile_mesh(comm, mpi_tmp_path / "none.xdmf")
    g, msh, cell_tags, facet_tags = disc
    path = mpi_tmp_path / "disc.xdmf"
    write_mesh_with_tags(path, msh, cell_tags, facet_tags)
    msh2, cell_tags2, facet_tags2 = load_pile_mesh(comm, path)
    assert msh2.topology.index_map(3).size_global == msh.topology.index_map(3).size_global
    for tag in g.tags().values():
        tags, tags2 = (cell_tags, cell_tags2) if tag <= PILE_AIR else (facet_tags, facet_tags2)
        assert total(owned(msh2, tags2, tag).size) == total(owned(msh, tags, tag).size)
    comm.barrier()
    heavy = path.with_suffix(".h5")
    if comm.rank == 0:
        heavy.write_bytes(heavy.read_bytes()[:3000])
    comm.barrier()
    with pytest.raises(ValueError, match=r"disc.xdmf' could not be read"):
        load_pile_mesh(comm, path)
    comm.barrier()
    if comm.rank == 0:
        heavy.unlink()
    comm.barrier()
    with pytest.raises(ValueError, match=r"heavy data .* does not exist"):
        load_pile_mesh(comm, path)
    if comm.rank == 0:
        path.write_text("<Xdmf><Domain><Grid Name='mesh'/></Domain></Xdmf>")
    comm.barrier()
    with pytest.raises(ValueError, match="has no grid named 'cell_tags', 'facet_tags'"):
        load_pile_mesh(comm, path)
    with pytest.raises(ValueError, match=r"Accepted: a named mesh \(fine, finer, paper, small\)"):
        load_pile_mesh(comm, "coarse")


def test_missing_named_mesh_is_explained(monkeypatch, mpi_tmp_path):
    import fenicsx_mpm.pile_mesh as pile_mesh

    monkeypatch.setattr(pile_mesh, "MESH_DIR", mpi_tmp_path)
    with pytest.raises(ValueError, match=r"pile_fine.xdmf' does not exist \(run meshes/pile.py"):
        load_pile_mesh(MPI.COMM_WORLD, "fine")
    # generate=True meshes the named geometry instead (here a coarse one, for speed).
    coarse = PileGeometry(size_helix=0.05, size_shaft=0.1, size_far=0.5)
    monkeypatch.setitem(pile_mesh.PILE_MESHES, "fine", coarse)
    msh, cell_tags, _ = load_pile_mesh(MPI.COMM_WORLD, "fine", generate=True)
    dx = ufl.Measure("dx", domain=msh, subdomain_data=cell_tags)
    air = math.pi * (coarse.soil_radius**2 - coarse.shaft_radius**2) * coarse.air_height
    assert integrate(msh, 1.0 * dx(PILE_AIR)) == pytest.approx(air, rel=0.05)


@pytest.mark.serial
def test_mesh_file_geometry_is_read_from_the_json_beside_the_mesh(tmp_path):
    path = tmp_path / "disc.xdmf"
    assert mesh_file_geometry(path) is None  # no JSON: a mesh made some other way
    made = PILE_MESHES["small"].replace(pitch=0.0, size_helix=0.0125)
    path.with_suffix(".json").write_text(json.dumps({"geometry": asdict(made)}))
    assert mesh_file_geometry(path) == made
    path.with_suffix(".json").write_text(json.dumps({"geometry": {"pitch": 0.0, "spin": 1}}))
    with pytest.raises(ValueError, match=r"unknown geometry fields \['spin'\]"):
        mesh_file_geometry(path)
    path.with_suffix(".json").write_text("{")
    with pytest.raises(ValueError, match="is not readable JSON"):
        mesh_file_geometry(path)
