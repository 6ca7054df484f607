"""ParaView output read back with VTK's XDMF reader (through pyvista) against the values written."""

from xml.etree import ElementTree as ET

from mpi4py import MPI

import numpy as np
import pytest

import basix.ufl
import dolfinx
import dolfinx.fem
import dolfinx.mesh

from fenicsx_mpm.io import MeshWriter, ParticleWriter
from fenicsx_mpm.particles import ParticleSet

pv = pytest.importorskip("pyvista")

TIMES = [0.0, 0.25, 1.0]


def read_step(path, t):
    """The grid at time ``t`` as read by VTK's vtkXdmfReader."""
    reader = pv.XdmfReader(str(path))
    assert reader.time_values == pytest.approx(TIMES[: len(reader.time_values)])
    reader.set_active_time_value(t)
    return reader.read()


def stretch(gid, t):
    """Known per-particle values: uniaxial stretch λ along x with τ = diag(a, 0, 0)."""
    lam = 1.0 + 0.1 * t + 0.01 * (gid % 7)
    a = 100.0 * t + gid
    return lam, a


def particles_at(comm, step):
    """This rank's particles at a step: counts vary per rank and step (rank 1 empty at step 1)."""
    counts = [[5, 3, 6], [4, 0, 2]]
    n_per_rank = [counts[r % 2][step] for r in range(comm.size)]
    start = sum(n_per_rank[: comm.rank])
    n = n_per_rank[comm.rank]
    gid = np.arange(start, start + n)[::-1].copy()  # not sorted: the reader check sorts by gid
    t = TIMES[step]
    lam, a = stretch(gid, t)
    F = np.zeros((n, 3, 3))
    F[:, 0, 0], F[:, 1, 1], F[:, 2, 2] = lam, 1.0, 1.0
    tau = np.zeros((n, 3, 3))
    tau[:, 0, 0] = a
    tau[:, 0, 1] = tau[:, 1, 0] = 0.0
    x = np.c_[gid, 2.0 * gid, t + 0.0 * gid].astype(float)
    p = ParticleSet(
        x=x,
        volume0=0.5 + gid,
        mass=np.ones(n),
        cell=np.zeros(n, dtype=np.int32),
        xi=np.zeros((n, 3)),
        child=np.zeros(n, dtype=np.int32),
        gid=gid,
        material=(gid % 3).astype(np.int32),
        F=F,
        tau=tau,
        eps_p=0.001 * gid * t,
    )
    p.volume = np.linalg.det(p.F) * p.volume0
    return p, sum(n_per_rank)


def test_particle_writer_round_trip(mpi_tmp_path):
    comm = MPI.COMM_WORLD
    path = mpi_tmp_path / "particles.xdmf"
    with ParticleWriter(comm, path) as writer:
        for step, t in enumerate(TIMES):
            p, total = particles_at(comm, step)
            extra = {"velocity": np.c_[p.gid, -p.gid, 0 * p.gid].astype(float)}
            writer.write(t, p, extra=extra)
            if comm.rank != 0:
                continue
            # The file is complete after every write: read this step back now.
            grid = read_step(path, t)
            assert grid.n_points == total
            order = np.argsort(grid.point_data["gid"])
            gid = grid.point_data["gid"][order]
            assert np.array_equal(gid, np.arange(total))
            lam, a = stretch(gid, t)
            assert np.allclose(grid.points[order], np.c_[gid, 2.0 * gid, np.full(total, t)])
            data = {k: grid.point_data[k][order] for k in grid.point_data.keys()}
            assert np.allclose(data["J"], lam, rtol=1e-14)
            assert np.allclose(data["volume"], lam * (0.5 + gid), rtol=1e-14)
            # Uniaxial Cauchy stress σ = a / λ: von Mises equals |σ₁₁|.
            assert np.allclose(data["von_mises"], a / lam, rtol=1e-12)
            tau = np.zeros((total, 9))
            tau[:, 0] = a
            assert np.array_equal(data["tau"], tau)
            assert np.allclose(data["eps_p"], 0.001 * gid * t, rtol=1e-14)
            assert np.array_equal(data["material"], gid % 3)
            assert np.array_equal(data["velocity"], np.c_[gid, -gid, 0 * gid])
            assert grid.n_cells == total and np.all(grid.celltypes == pv.CellType.POLY_VERTEX)

    if comm.rank == 0:
        root = ET.parse(path).getroot()
        grids = root.findall("./Domain/Grid[@CollectionType='Temporal']/Grid")
        assert [float(g.find("Time").get("Value")) for g in grids] == TIMES
        tau = grids[0].find("./Attribute[@Name='tau']")
        assert tau.get("AttributeType") == "Tensor"
        assert tau.find("DataItem").get("Dimensions").split()[1] == "9"
    assert writer.times == TIMES


def test_particle_writer_errors(mpi_tmp_path):
    comm = MPI.COMM_WORLD
    with pytest.raises(ValueError, match="unknown fields"):
        ParticleWriter(comm, mpi_tmp_path / "a.xdmf", fields=["nonsense"])
    with pytest.raises(ValueError, match=r"\.xdmf"):
        ParticleWriter(comm, mpi_tmp_path / "a.h5")
    p, _ = particles_at(comm, 0)
    writer = ParticleWriter(comm, mpi_tmp_path / "b.xdmf", fields=["J"])
    with pytest.raises(ValueError, match="extra field 'bad'"):
        writer.write(0.0, p, extra={"bad": np.zeros(len(p) + 1)})
    writer.write(0.0, p)
    with pytest.raises(ValueError, match="does not follow"):
        writer.write(0.0, p)
    writer.close()
    with pytest.raises(RuntimeError, match="after close"):
        writer.write(1.0, p)


def quadratic(x):
    return np.vstack([x[0] ** 2, x[1] * x[2], x[0] + 3 * x[1]])


@pytest.fixture
def unit_cube():
    return dolfinx.mesh.create_unit_cube(
        MPI.COMM_WORLD, 2, 3, 2, cell_type=dolfinx.mesh.CellType.tetrahedron
    )


def child_volumes(grid):
    cells = grid.cells_dict[pv.CellType.TETRA]
    p = grid.points[cells]
    return cells, np.linalg.det(p[:, 1:] - p[:, :1]) / 6.0


def test_mesh_writer_round_trip(mpi_tmp_path, unit_cube):
    comm = MPI.COMM_WORLD
    msh = unit_cube
    iso = basix.ufl.element(basix.ElementFamily.iso, "tetrahedron", 1, shape=(3,))
    u = dolfinx.fem.Function(dolfinx.fem.functionspace(msh, iso), name="u")
    p = dolfinx.fem.Function(dolfinx.fem.functionspace(msh, ("Lagrange", 1)), name="p")
    s = dolfinx.fem.Function(dolfinx.fem.functionspace(msh, ("DG", 0, (3, 3))), name="stress")
    path = mpi_tmp_path / "mesh.xdmf"
    num_parents = msh.topology.index_map(3).size_global
    msh.topology.create_entities(1)
    num_nodes = msh.topology.index_map(0).size_global + msh.topology.index_map(1).size_global
    with MeshWriter(path, msh) as writer:
        for t in TIMES:
            u.interpolate(lambda x, t=t: (1 + t) * quadratic(x))
            p.interpolate(lambda x, t=t: t + x[0] + 2 * x[1] - x[2])
            # DG0 interpolation takes the value at each parent's centroid.
            s.interpolate(lambda x, t=t: np.vstack([x[0] + t * x[1]] * 9))
            writer.write(t, [u, p, s])
    if comm.rank != 0:
        return
    for t in TIMES:
        grid = read_step(path, t)
        X = grid.points
        # The nodes: parent vertices and edge midpoints.
        assert grid.n_points == num_nodes
        cells, vol = child_volumes(grid)
        assert cells.shape[0] == 8 * num_parents
        assert np.all(vol > 0) and vol.sum() == pytest.approx(1.0, rel=1e-13)
        # The iso field at every node is the quadratic there (a P1 output would only hold
        # the vertex values).
        assert np.allclose(grid.point_data["u"], (1 + t) * quadratic(X.T).T, atol=1e-14)
        assert np.allclose(grid.point_data["p"], t + X[:, 0] + 2 * X[:, 1] - X[:, 2], atol=1e-14)
        # Cell data: each run of 8 children is one parent; their centroids average to it.
        centroid = grid.points[cells].mean(axis=1).reshape(-1, 8, 3).mean(axis=1)
        stress = grid.cell_data["stress"].reshape(-1, 8, 9)
        assert np.all(stress == stress[:, :1])
        assert np.allclose(stress[:, 0, 0], centroid[:, 0] + t * centroid[:, 1], atol=1e-14)


def test_mesh_writer_moving_mesh(mpi_tmp_path, unit_cube):
    comm = MPI.COMM_WORLD
    msh = unit_cube
    scalar = basix.ufl.element(basix.ElementFamily.iso, "tetrahedron", 1)
    w = dolfinx.fem.Function(dolfinx.fem.functionspace(msh, scalar), name="w")
    path = mpi_tmp_path / "moving.xdmf"
    x0 = msh.geometry.x.copy()
    with MeshWriter(path, msh, moving=True) as writer:
        for t in TIMES:
            msh.geometry.x[:, 0] = x0[:, 0] + t  # a rigid translation of the mesh
            w.interpolate(lambda x: x[0] * x[1])
            writer.write(t, [w])
    msh.geometry.x[:] = x0
    if comm.rank == 0:
        for t in TIMES:
            grid = read_step(path, t)
            assert grid.bounds[0] == pytest.approx(t) and grid.bounds[1] == pytest.approx(1 + t)
            X = grid.points
            assert np.allclose(grid.point_data["w"], X[:, 0] * X[:, 1], atol=1e-14)


def test_mesh_writer_errors(mpi_tmp_path, unit_cube):
    comm = MPI.COMM_WORLD
    other = dolfinx.mesh.create_unit_cube(
        comm, 1, 1, 1, cell_type=dolfinx.mesh.CellType.tetrahedron
    )
    f = dolfinx.fem.Function(dolfinx.fem.functionspace(other, ("Lagrange", 1)), name="f")
    g = dolfinx.fem.Function(dolfinx.fem.functionspace(unit_cube, ("Lagrange", 1)), name="f")
    h = dolfinx.fem.Function(dolfinx.fem.functionspace(unit_cube, ("Lagrange", 1)), name="f")
    writer = MeshWriter(mpi_tmp_path / "e.xdmf", unit_cube)
    with pytest.raises(ValueError, match="another mesh"):
        writer.write(0.0, [f])
    with pytest.raises(ValueError, match="names must differ"):
        writer.write(0.0, [g, h])


def test_mesh_writer_moves_nodes_by_a_displacement(mpi_tmp_path):
    pyvista = pytest.importorskip("pyvista")
    from fenicsx_mpm.forms import iso_element

    msh = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 2, 2, 2, dolfinx.mesh.CellType.tetrahedron)
    V = dolfinx.fem.functionspace(msh, iso_element())
    u = dolfinx.fem.Function(V, name="u")
    u.interpolate(lambda x: np.vstack([0.1 * x[1], 0.2 * x[0] * x[2], 0 * x[0]]))
    path = mpi_tmp_path / "moving.xdmf"
    with MeshWriter(path, msh, moving=True) as w:
        w.write(0.0, [u])
        w.write(1.0, [u], displacement=u)
    with pytest.raises(ValueError, match="moving"):
        MeshWriter(mpi_tmp_path / "fixed.xdmf", msh).write(0.0, [u], displacement=u)
    if MPI.COMM_WORLD.rank == 0:
        ET.parse(path)
        reader = pyvista.get_reader(str(path))
        reader.set_active_time_value(reader.time_values[-1])
        grid = reader.read()
        grid = grid[0] if hasattr(grid, "n_blocks") else grid
        X = grid.points - grid.point_data["u"]  # the original node positions
        expected = np.stack([0.1 * X[:, 1], 0.2 * X[:, 0] * X[:, 2], 0 * X[:, 0]], axis=1)
        np.testing.assert_allclose(grid.point_data["u"], expected, atol=1e-12)
