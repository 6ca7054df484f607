"""VTKHDF output read back with VTK's vtkHDFReader (ParaView's reader) and pyvista."""

from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

import basix.ufl
import dolfinx
import dolfinx.fem
import dolfinx.mesh

from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.vtkhdf import MeshVTKHDFWriter, ParticleVTKHDFWriter

vtk = pytest.importorskip("vtk")
pv = pytest.importorskip("pyvista")
from vtk.util.numpy_support import vtk_to_numpy  # noqa: E402

COMM = MPI.COMM_WORLD

# VTK reports problems to its output window, not as exceptions: collect them to check.
VTK_MESSAGES = vtk.vtkStringOutputWindow()
vtk.vtkOutputWindow.SetInstance(VTK_MESSAGES)


def new_vtk_messages(seen=[0]):  # noqa: B006  (the count read so far, kept between calls)
    text = VTK_MESSAGES.GetOutput()[seen[0] :]
    seen[0] += len(text)
    return text


def open_reader(path):
    """vtkHDFReader on ``path`` with its time values (pipeline information)."""
    reader = vtk.vtkHDFReader()
    reader.SetFileName(str(path))
    reader.UpdateInformation()
    assert new_vtk_messages() == ""
    info = reader.GetOutputInformation(0)
    key = vtk.vtkStreamingDemandDrivenPipeline.TIME_STEPS()
    times = list(info.Get(key)) if info.Has(key) else []
    return reader, times


def read_step(reader, t):
    """The data set at time ``t``, its point and cell arrays as numpy arrays."""
    assert reader.UpdateTimeStep(t) == 1
    assert new_vtk_messages() == ""
    out = reader.GetOutput()
    assert out.GetInformation().Get(vtk.vtkDataObject.DATA_TIME_STEP()) == t

    def arrays(data):
        return {
            data.GetArrayName(i): vtk_to_numpy(data.GetArray(i))
            for i in range(data.GetNumberOfArrays())
        }

    points = out.GetPoints()
    x = vtk_to_numpy(points.GetData()) if points is not None else np.zeros((0, 3))
    return out, x, arrays(out.GetPointData()), arrays(out.GetCellData())


# --- particles -----------------------------------------------------------------------

TIMES = [0.0, 0.25, 0.5, 1.0, 2.0]


def known_state(p: ParticleSet, t: float) -> None:
    """Set known values: uniaxial stretch λ along x, τ = diag(a, 0, 0), so J = λ, σ_vm = a/λ."""
    n = len(p)
    gid = p.gid.astype(float)
    lam = 1.0 + 0.1 * t + 0.01 * (p.gid % 7)
    a = 100.0 * t + gid
    p.F = np.zeros((n, 3, 3))
    p.F[:, 0, 0], p.F[:, 1, 1], p.F[:, 2, 2] = lam, 1.0, 1.0
    p.tau = np.zeros((n, 3, 3))
    p.tau[:, 0, 0] = a
    p.tau[:, 0, 1] = p.tau[:, 1, 0] = 0.5 * gid  # off-diagonal: checks the tensor layout
    p.volume = lam * p.volume0
    p.eps_p = 0.001 * gid * t
    p.x = p.x + t * np.array([1.0, 0.0, 0.0])


def subsets(all_particles: ParticleSet, step: int) -> ParticleSet:
    """This rank's particles at ``step``: counts vary per step, particles change rank."""
    gid = all_particles.gid
    keep = [
        np.ones_like(gid, dtype=bool),  # everything
        gid % 3 != 0,  # some leave
        gid % 2 == 0,  # others come back, some leave
        np.zeros_like(gid, dtype=bool),  # none: an empty step
        gid % 5 != 1,  # after the empty step
    ][step]
    # Migration: each step deals the particles to the ranks in another way; rank 1 of 2 has
    # none at step 1.
    owner = (gid + step) % COMM.size if step != 1 else np.zeros_like(gid)
    return all_particles.take(keep & (owner == COMM.rank))


@pytest.fixture(scope="module")
def all_particles():
    """Every particle of a small box (gathered on every rank), with gids 0..N-1."""
    msh = dolfinx.mesh.create_box(
        COMM, [[0, 0, 0], [1, 1, 1]], [2, 2, 2], dolfinx.mesh.CellType.tetrahedron
    )
    p = create_particles(msh, "degree-2")
    return ParticleSet.concatenate(COMM.allgather(p))


def expected_particles(all_particles, step):
    """What the file must hold at ``step``: the particles of every rank, sorted by gid."""
    parts = ParticleSet.concatenate(COMM.allgather(subsets(all_particles, step)))
    known_state(parts, TIMES[step])
    return parts.take(np.argsort(parts.gid))


def test_particle_round_trip(all_particles, mpi_tmp_path):
    path = mpi_tmp_path / "particles.vtkhdf"
    expected = [expected_particles(all_particles, step) for step in range(len(TIMES))]
    with ParticleVTKHDFWriter(COMM, path) as writer:
        for step, t in enumerate(TIMES):
            p = subsets(all_particles, step)
            known_state(p, t)
            writer.write(t, p, extra={"velocity": np.c_[p.gid, -p.gid, 0 * p.gid].astype(float)})
            if COMM.rank == 0:  # complete after every step: readable while the run goes on
                reader, times = open_reader(path)
                assert reader.GetNumberOfSteps() == step + 1
                # A file of one step reads as a data set without time.
                assert times == (TIMES[: step + 1] if step else [])
                if step == 0:
                    reader.Update()
                    assert reader.GetOutput().GetNumberOfPoints() == len(expected[0])
    assert writer.times == TIMES
    if COMM.rank != 0:
        return
    reader, times = open_reader(path)
    assert reader.GetNumberOfSteps() == len(TIMES)
    assert times == TIMES
    counts = []
    for step, t in enumerate(TIMES):
        want = expected[step]
        out, x, point_data, _ = read_step(reader, t)
        assert out.GetClassName() == "vtkPolyData"
        n = len(want)
        counts.append(n)
        assert out.GetNumberOfPoints() == n
        assert out.GetNumberOfVerts() == n
        if n == 0:
            continue
        # Every vertex cell is one point, each point once.
        conn = vtk_to_numpy(out.GetVerts().GetConnectivityArray())
        assert np.array_equal(np.sort(conn), np.arange(n))
        order = np.argsort(point_data["gid"])
        assert np.array_equal(point_data["gid"][order], want.gid)
        assert np.allclose(x[order], want.x)
        lam = want.F[:, 0, 0]
        a = want.tau[:, 0, 0]
        b = want.tau[:, 0, 1]
        # von Mises of σ = τ/J with σ_xx = a/λ and σ_xy = b/λ: √(σ_xx² + 3 σ_xy²).
        assert np.allclose(point_data["von_mises"][order], np.hypot(a, np.sqrt(3) * b) / lam)
        assert np.allclose(point_data["J"][order], lam)
        assert np.allclose(point_data["volume"][order], lam * want.volume0)
        assert np.allclose(point_data["eps_p"][order], 0.001 * want.gid * t)
        assert np.array_equal(point_data["material"][order], want.material)
        tau = point_data["tau"][order]
        assert tau.shape == (n, 9)
        assert np.allclose(tau[:, 0], a) and np.allclose(tau[:, 1], b)
        assert np.allclose(tau[:, 3], b) and np.allclose(tau[:, [2, 4, 5, 6, 7, 8]], 0.0)
        v = point_data["velocity"][order]
        assert np.allclose(v, np.c_[want.gid, -want.gid, 0 * want.gid])
    assert counts[3] == 0 and len(set(counts)) == len(counts)

    # pyvista's reader (vtkHDFReader underneath) gives the same first and last steps.
    hdf = pv.get_reader(str(path))
    first = hdf.read()
    assert first.n_points == counts[0]
    assert np.array_equal(np.sort(first.point_data["gid"]), np.arange(counts[0]))
    hdf.reader.UpdateTimeStep(TIMES[-1])
    last = pv.wrap(hdf.reader.GetOutput())
    want = expected[-1]
    order = np.argsort(last.point_data["gid"])
    assert np.allclose(np.asarray(last.points)[order], want.x)


# --- mesh ------------------------------------------------------------------------------

MESH_TIMES = [0.0, 0.5, 1.5]


def rotation(theta):
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def f_scalar(X, t):
    return X[0] + 2 * X[1] + 3 * X[2] + t


def u_vector(X, t):
    return np.array([X[0] ** 2, X[1] * X[2], 1.0 + t + 0 * X[0]])


def g_cell(X, t):
    return 1.0 + X[0] - X[2] + 10 * t


@pytest.fixture(scope="module")
def box():
    return dolfinx.mesh.create_box(
        COMM, [[0, 0, 0], [1.0, 2.0, 1.0]], [2, 3, 2], dolfinx.mesh.CellType.tetrahedron
    )


def test_mesh_round_trip_moving(box, mpi_tmp_path):
    msh = box
    P1 = dolfinx.fem.functionspace(msh, ("Lagrange", 1))
    P2v = dolfinx.fem.functionspace(msh, ("Lagrange", 2, (3,)))
    DG0 = dolfinx.fem.functionspace(msh, ("DG", 0))
    DG0t = dolfinx.fem.functionspace(msh, ("DG", 0, (3, 3)))
    iso = basix.ufl.element(basix.ElementFamily.iso, "tetrahedron", 1, shape=(3,))
    D = dolfinx.fem.functionspace(msh, iso)
    f, u, g, s, d = (
        dolfinx.fem.Function(V, name=n)
        for V, n in ((P1, "f"), (P2v, "u"), (DG0, "g"), (DG0t, "s"), (D, "d"))
    )
    M = np.arange(9.0).reshape(3, 3)
    path = mpi_tmp_path / "mesh.vtkhdf"
    with MeshVTKHDFWriter(path, msh, moving=True) as writer:
        for t in MESH_TIMES:
            f.interpolate(lambda X, t=t: f_scalar(X, t))
            u.interpolate(lambda X, t=t: u_vector(X, t))
            g.interpolate(lambda X, t=t: g_cell(X, t))
            s.interpolate(lambda X, t=t: np.tile((t * M).reshape(9, 1), X.shape[1]))
            d.interpolate(lambda X, t=t: rotation(t) @ X - X)
            writer.write(t, [f, u, g, s], displacement=d)

    num_parents = msh.topology.index_map(3).size_global
    msh.topology.create_entities(1)
    num_nodes = msh.topology.index_map(0).size_global + msh.topology.index_map(1).size_global
    if COMM.rank != 0:
        return
    reader, times = open_reader(path)
    assert times == MESH_TIMES
    for t in MESH_TIMES:
        out, x, point_data, cell_data = read_step(reader, t)
        assert out.GetClassName() == "vtkUnstructuredGrid"
        assert out.GetNumberOfPoints() == num_nodes
        assert out.GetNumberOfCells() == 8 * num_parents
        assert np.all(np.asarray(out.GetCellTypes()) == vtk.VTK_TETRA)
        X = (rotation(t).T @ x.T).T  # the nodes before the rotation of this step
        assert np.allclose(X.min(axis=0), [0, 0, 0]) and np.allclose(X.max(axis=0), [1, 2, 1])
        assert np.allclose(point_data["f"], f_scalar(X.T, t))
        assert np.allclose(point_data["u"], u_vector(X.T, t).T)
        # Each parent's 8 children follow each other; their centroids average to the
        # parent's centroid, where DG0 interpolation samples g.
        conn = vtk_to_numpy(out.GetCells().GetConnectivityArray()).reshape(-1, 4)
        centroids = X[conn].mean(axis=1).reshape(-1, 8, 3).mean(axis=1)
        assert np.allclose(cell_data["g"], np.repeat(g_cell(centroids.T, t), 8))
        volumes = np.abs(np.linalg.det(X[conn[:, 1:]] - X[conn[:, :1]])).reshape(-1, 8)
        assert np.allclose(volumes, volumes[:, :1])  # the children of a parent: equal volumes
        assert np.allclose(cell_data["s"], np.tile((t * M).ravel(), (8 * num_parents, 1)))

    # pyvista reads the first step the same way.
    grid = pv.read(str(path))
    assert grid.n_cells == 8 * num_parents and grid.n_points == num_nodes
    assert np.allclose(grid.point_data["f"], f_scalar(np.asarray(grid.points).T, 0.0))


def test_mesh_fixed_geometry_written_once(box, mpi_tmp_path):
    P1 = dolfinx.fem.functionspace(box, ("Lagrange", 1))
    f = dolfinx.fem.Function(P1, name="f")
    path = mpi_tmp_path / "fixed.vtkhdf"
    with MeshVTKHDFWriter(path, box) as writer:
        for t in MESH_TIMES:
            f.interpolate(lambda X, t=t: f_scalar(X, t))
            writer.write(t, [f])
    if COMM.rank != 0:
        return
    reader, times = open_reader(path)
    assert times == MESH_TIMES
    for t in MESH_TIMES:
        _, x, point_data, _ = read_step(reader, t)
        assert np.allclose(point_data["f"], f_scalar(x.T, t))


# --- bad input -------------------------------------------------------------------------


def test_bad_input(all_particles, box, mpi_tmp_path):
    with pytest.raises(ValueError, match=r"must end in \.vtkhdf"):
        ParticleVTKHDFWriter(COMM, mpi_tmp_path / "p.xdmf")
    with pytest.raises(ValueError, match="unknown fields"):
        ParticleVTKHDFWriter(COMM, mpi_tmp_path / "p.vtkhdf", fields=["nonsense"])
    p = subsets(all_particles, 0)
    known_state(p, 0.0)
    writer = ParticleVTKHDFWriter(COMM, mpi_tmp_path / "p.vtkhdf", fields=["J"])
    writer.write(1.0, p)
    with pytest.raises(ValueError, match=r"does not follow the last one 1\.0"):
        writer.write(1.0, p)
    with pytest.raises(ValueError, match=r"extra field 'w' has shape \(2,\)"):
        writer.write(2.0, p, extra={"w": np.zeros(2)})
    # Only the last rank's field is wrong: every rank raises (none waits in a collective).
    wrong = np.zeros(len(p) + (COMM.rank == COMM.size - 1))
    with pytest.raises(ValueError, match="extra field 'w' has shape"):
        writer.write(2.0, p, extra={"w": wrong})
    with pytest.raises(ValueError, match="extra field 'J' clashes"):
        writer.write(2.0, p, extra={"J": np.zeros(len(p))})
    with pytest.raises(ValueError, match="differ from those of the first step"):
        writer.write(2.0, p, extra={"w": np.zeros(len(p))})
    writer.write(2.0, p)  # the failed calls left the series as it was
    assert writer.times == [1.0, 2.0]
    writer.close()
    with pytest.raises(RuntimeError, match="write after close"):
        writer.write(3.0, p)

    P1 = dolfinx.fem.functionspace(box, ("Lagrange", 1))
    f = dolfinx.fem.Function(P1, name="f")
    other = dolfinx.mesh.create_unit_cube(COMM, 1, 1, 1, dolfinx.mesh.CellType.tetrahedron)
    h = dolfinx.fem.Function(dolfinx.fem.functionspace(other, ("Lagrange", 1)), name="h")
    mesh_writer = MeshVTKHDFWriter(mpi_tmp_path / "m.vtkhdf", box)
    with pytest.raises(ValueError, match="'h' is on another mesh"):
        mesh_writer.write(0.0, [h])
    with pytest.raises(ValueError, match="names must differ"):
        mesh_writer.write(0.0, [f, f])
    with pytest.raises(ValueError, match="displacement needs moving=True"):
        mesh_writer.write(0.0, [f], displacement=f)
    mesh_writer.write(0.0, [f])
    with pytest.raises(ValueError, match="does not follow"):
        mesh_writer.write(-1.0, [f])
    with pytest.raises(ValueError, match="time nan is not finite"):
        mesh_writer.write(float("nan"), [f])
    quads = dolfinx.mesh.create_unit_cube(COMM, 1, 1, 1, dolfinx.mesh.CellType.hexahedron)
    with pytest.raises(ValueError, match="must be tetrahedral"):
        MeshVTKHDFWriter(mpi_tmp_path / "q.vtkhdf", quads)


def test_one_hdf5_library(all_particles, mpi_tmp_path):
    """The writers use the HDF5 DOLFINx loaded: no second HDF5 (VTK's own is renamed)."""
    maps = Path("/proc/self/maps")
    if not maps.exists():
        pytest.skip("needs /proc/self/maps")
    with ParticleVTKHDFWriter(COMM, mpi_tmp_path / "one.vtkhdf", fields=["gid"]) as writer:
        writer.write(0.0, subsets(all_particles, 0))
    libraries = {
        Path(line.split()[-1]).name for line in maps.read_text().splitlines() if "/" in line
    }
    hdf5 = sorted(n for n in libraries if n.startswith(("libhdf5.so", "libhdf5-")))
    assert len(hdf5) == 1, hdf5


def test_hdf5_lookup_fails_clearly_without_proc_maps(tmp_path):
    """Off Linux there is no /proc/self/maps: the writers say so instead of guessing a library."""
    from fenicsx_mpm._hdf5 import _loaded_hdf5_path

    with pytest.raises(RuntimeError, match="works on Linux only; write XDMF"):
        _loaded_hdf5_path(tmp_path / "no-maps")
    empty = tmp_path / "maps"
    empty.write_text("00400000-00452000 r-xp 00000000 08:02 173521 /usr/bin/python3\n")
    with pytest.raises(RuntimeError, match="no HDF5 library is loaded"):
        _loaded_hdf5_path(empty)
