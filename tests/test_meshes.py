"""Meshes of the reference problems: volumes, orientation and boundary tags against geometry."""

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx
import dolfinx.fem
import dolfinx.mesh
import ufl

from fenicsx_mpm.meshes import (
    CUBE_TAGS,
    VANE_BLADE,
    VANE_BOTTOM,
    VANE_LAYERED,
    VANE_OUTER,
    VANE_SOIL,
    VANE_TAGS,
    VANE_TOP,
    create_five_tet_cube,
    create_layered_vane_mesh,
    create_vane_mesh,
    cube_boundary_facets,
    cube_facet_tags,
    load_vane_mesh,
    write_mesh_with_tags,
)


def integrate(msh, integrand, measure) -> float:
    value = dolfinx.fem.assemble_scalar(dolfinx.fem.form(integrand * measure))
    return msh.comm.allreduce(value, op=MPI.SUM)


def cell_volumes(msh) -> np.ndarray:
    """Signed volumes of the owned cells from their vertex coordinates."""
    n = msh.topology.index_map(3).size_local
    p = msh.geometry.x[msh.geometry.dofmaps[0][:n]]
    return np.linalg.det(p[:, 1:] - p[:, :1]) / 6.0


@pytest.mark.parametrize("edge", [2.0, 0.7])
def test_five_tet_cube_cells(edge):
    comm = MPI.COMM_WORLD
    msh = create_five_tet_cube(comm, edge)
    assert msh.topology.index_map(3).size_global == 5
    assert msh.topology.index_map(0).size_global == 8
    vol = cell_volumes(msh)
    # Positive orientation and the exact split: one regular tet (edge³/3), four corners (edge³/6).
    assert np.all(vol > 0)
    all_vol = np.sort(np.concatenate(comm.allgather(vol)))
    expected = np.sort([edge**3 / 3] + 4 * [edge**3 / 6])
    assert np.allclose(all_vol, expected, rtol=1e-13)
    assert integrate(msh, 1.0, ufl.dx(domain=msh)) == pytest.approx(edge**3, rel=1e-13)


def test_five_tet_cube_faces():
    edge = 2.0
    msh = create_five_tet_cube(MPI.COMM_WORLD, edge)
    tags = cube_facet_tags(msh, edge)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=tags)
    for name, tag in CUBE_TAGS.items():
        # Each face is two triangles of area edge²/2.
        assert integrate(msh, 1.0, ds(tag)) == pytest.approx(edge**2, rel=1e-13), name
    facets = cube_boundary_facets(msh, edge)
    x = dolfinx.mesh.compute_midpoints(msh, 2, np.concatenate(list(facets.values())))
    axis = np.repeat([0, 0, 1, 1, 2, 2], [f.size for f in facets.values()])
    side = np.repeat([0.0, edge] * 3, [f.size for f in facets.values()])
    assert np.allclose(x[np.arange(axis.size), axis], side)
    # The tags cover the whole boundary.
    boundary = integrate(msh, 1.0, ufl.ds(domain=msh))
    assert boundary == pytest.approx(6 * edge**2, rel=1e-13)


def test_five_tet_cube_rejects_bad_edge():
    with pytest.raises(ValueError, match="edge"):
        create_five_tet_cube(MPI.COMM_WORLD, 0.0)


def max_outer_angle(msh, facet_tags, r_out) -> float:
    """Largest angular span (about the axis) of a facet on the outer cylinder, all ranks."""
    facets = facet_tags.find(VANE_OUTER)
    span = 0.0
    if facets.size:
        nodes = dolfinx.mesh.entities_to_geometry(msh, 2, facets)
        x = msh.geometry.x[nodes]
        assert np.allclose(np.hypot(x[..., 0], x[..., 1]), r_out, rtol=1e-8)
        theta = np.arctan2(x[..., 1], x[..., 0])
        wrap = np.ptp(theta, axis=1) > np.pi
        theta[wrap] = np.where(theta[wrap] < 0, theta[wrap] + 2 * np.pi, theta[wrap])
        span = float(np.ptp(theta, axis=1).max())
    return msh.comm.allreduce(span, op=MPI.MAX)


def check_vane(msh, cell_tags, facet_tags, r_v=0.05):
    comm = msh.comm
    R, H, t = 3 * r_v, r_v, 0.1 * r_v
    num_cells = msh.topology.index_map(3).size_local
    assert np.all(cell_tags.values == VANE_SOIL)
    owned = np.count_nonzero(cell_tags.indices < num_cells)
    assert comm.allreduce(owned) == msh.topology.index_map(3).size_global
    assert np.all(cell_volumes(msh) != 0)

    # Every boundary vertex of the outer surface lies on r = R, so each outer facet is a chord
    # plane of the circle over an angle <= dtheta; the mesh misses at most the shell
    # R cos(dtheta/2) <= r <= R, of volume pi R² H sin²(dtheta/2). The slot is polygonal: exact.
    dtheta = max_outer_angle(msh, facet_tags, R)
    shell = np.sin(dtheta / 2) ** 2
    assert shell < 0.1
    section = 2 * (2 * r_v * t) - t**2
    dx = ufl.dx(domain=msh)
    ds = ufl.Measure("ds", domain=msh, subdomain_data=facet_tags)
    volume = integrate(msh, 1.0, dx)
    exact = np.pi * R**2 * H - section * H
    assert exact * (1 - 1e-12) - np.pi * R**2 * H * shell <= volume <= exact * (1 + 1e-12)

    # The blade walls: 4 tip faces t x H and 8 side faces (r_v - t/2) x H, total 8 r_v H.
    assert integrate(msh, 1.0, ds(VANE_BLADE)) == pytest.approx(8 * r_v * H, rel=1e-12)
    annulus = np.pi * R**2 - section
    for tag in (VANE_TOP, VANE_BOTTOM):
        area = integrate(msh, 1.0, ds(tag))
        assert annulus * (1 - 1e-12) - np.pi * R**2 * shell <= area <= annulus * (1 + 1e-12)
    # Faceted cylinder: relative area error O(dtheta²) (vertical strips: 1 - dtheta²/24);
    # sin²(dtheta/2) ~ dtheta²/4 bounds it.
    outer = integrate(msh, 1.0, ds(VANE_OUTER))
    assert outer == pytest.approx(2 * np.pi * R * H, rel=shell)

    # Every tagged facet is where its name says.
    mid = {
        tag: dolfinx.mesh.compute_midpoints(msh, 2, facet_tags.find(tag))
        for tag in (VANE_BLADE, VANE_TOP, VANE_BOTTOM)
    }
    assert np.allclose(mid[VANE_TOP][:, 2], H) and np.allclose(mid[VANE_BOTTOM][:, 2], 0.0)
    ax, ay = np.abs(mid[VANE_BLADE][:, 0]), np.abs(mid[VANE_BLADE][:, 1])
    on_side = np.isclose(np.minimum(ax, ay), t / 2) & (np.maximum(ax, ay) <= r_v + 1e-12)
    on_tip = np.isclose(np.maximum(ax, ay), r_v) & (np.minimum(ax, ay) <= t / 2 + 1e-12)
    assert np.all(on_side | on_tip)
    return volume


def test_vane_coarse_committed():
    msh, cell_tags, facet_tags = load_vane_mesh(MPI.COMM_WORLD, "coarse", generate=False)
    assert 2000 <= msh.topology.index_map(3).size_global <= 5000
    check_vane(msh, cell_tags, facet_tags)


def test_vane_generated_and_round_trip(mpi_tmp_path):
    comm = MPI.COMM_WORLD
    msh, cell_tags, facet_tags = create_vane_mesh(comm, r_v=0.05, size_factor=2.5)
    assert set(VANE_TAGS.values()) == {VANE_SOIL, *np.unique(facet_tags.values).tolist()}
    volume = check_vane(msh, cell_tags, facet_tags)
    path = mpi_tmp_path / "vane.xdmf"
    write_mesh_with_tags(path, msh, cell_tags, facet_tags)
    msh2, cell_tags2, facet_tags2 = load_vane_mesh(comm, path)
    assert msh2.topology.index_map(3).size_global == msh.topology.index_map(3).size_global
    assert check_vane(msh2, cell_tags2, facet_tags2) == pytest.approx(volume, rel=1e-13)


def corner_ray_radii(msh, r_v=0.05):
    """Radii of the vertices on the ray from the axis through the tip corner (r_v, t/2)."""
    x = msh.geometry.x
    angle = np.arctan2(0.05 * r_v, r_v)
    on_ray = np.isclose(np.arctan2(x[:, 1], x[:, 0]), angle, atol=1e-9) & (x[:, 0] > 0.9 * r_v)
    radii = np.concatenate(msh.comm.allgather(np.hypot(x[on_ray, 0], x[on_ray, 1])))
    return np.unique(np.round(radii / r_v, 10))


def test_vane_layered_committed():
    """The committed layered mesh: the vane geometry, paper scale, and its rings at r_v."""
    name = "layered"
    msh, cell_tags, facet_tags = load_vane_mesh(MPI.COMM_WORLD, name, generate=False)
    assert 10_000 <= msh.topology.index_map(3).size_global <= 13_000  # paper: 95 456 / 8
    check_vane(msh, cell_tags, facet_tags)
    p = VANE_LAYERED[name]
    g, n = p["growth"], p["layers"]
    rings = np.hypot(1.0, 0.05) + p["first_layer"] * (g ** np.arange(n + 1) - 1) / (g - 1)
    radii = corner_ray_radii(msh)
    assert radii.shape == rings.shape  # the ray is a structured edge of the band only
    assert np.allclose(radii, rings, rtol=0, atol=1e-8)
    # n_z layers of prisms of 3 tetrahedra: the vertices sit on n_z + 1 planes.
    z = np.unique(np.round(np.concatenate(msh.comm.allgather(msh.geometry.x[:, 2])), 10))
    assert np.allclose(z, np.linspace(0.0, 0.05, p["n_z"] + 1))


def test_vane_layered_generated():
    msh, cell_tags, facet_tags = create_layered_vane_mesh(
        MPI.COMM_WORLD, first_layer=0.02, growth=1.5, layers=3, n_arc=4, n_z=1, inner_size=0.5
    )
    check_vane(msh, cell_tags, facet_tags)
    ring = np.hypot(1.0, 0.05) + 0.02 * np.array([0.0, 1.0, 2.5, 4.75])
    assert np.allclose(corner_ray_radii(msh), ring, rtol=0, atol=1e-8)


def test_vane_layered_rejects_bad_input():
    comm = MPI.COMM_WORLD
    with pytest.raises(ValueError, match="growth"):
        create_layered_vane_mesh(comm, growth=0.9)
    with pytest.raises(ValueError, match="n_z"):
        create_layered_vane_mesh(comm, n_z=0)
    with pytest.raises(ValueError, match="band reaches"):
        create_layered_vane_mesh(comm, first_layer=0.5, layers=8)


def test_vane_rejects_bad_input():
    with pytest.raises(ValueError, match="size_factor"):
        create_vane_mesh(MPI.COMM_WORLD, size_factor=-1.0)
    with pytest.raises(ValueError, match="nowhere"):
        load_vane_mesh(MPI.COMM_WORLD, "nowhere")


def test_load_vane_generates_missing_file(mpi_tmp_path, monkeypatch):
    import fenicsx_mpm.meshes as meshes

    comm = MPI.COMM_WORLD
    monkeypatch.setattr(meshes, "MESH_DIR", mpi_tmp_path)
    monkeypatch.setitem(meshes.VANE_SIZES, "coarse", 2.5)
    with pytest.raises(ValueError, match="missing"):
        load_vane_mesh(comm, "coarse", generate=False)
    msh, cell_tags, facet_tags = load_vane_mesh(comm, "coarse")
    assert (mpi_tmp_path / "vane_coarse.xdmf").exists()
    msh2, cell_tags2, facet_tags2 = load_vane_mesh(comm, "coarse", generate=False)
    n = msh.topology.index_map(3).size_global
    assert msh2.topology.index_map(3).size_global == n
    assert check_vane(msh2, cell_tags2, facet_tags2) == pytest.approx(
        check_vane(msh, cell_tags, facet_tags), rel=1e-13
    )
