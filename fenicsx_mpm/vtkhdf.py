"""Output for ParaView as VTKHDF time series: particle clouds and mesh fields.

ParaView 5.12 and later open ``.vtkhdf`` files with VTK's own ``vtkHDFReader``, the reader
in the VTK Python wheel; the files follow the VTKHDF format, version 2 with temporal data:
one ``/VTKHDF`` group, the geometry and the fields of all steps appended to one dataset
each, and a ``Steps`` group saying where each step starts (``Values`` the times,
``PointOffsets``, ``PartOffsets``, ``CellOffsets``, ``ConnectivityIdOffsets``,
``PointDataOffsets/<field>``, ``CellDataOffsets/<field>``).

:class:`ParticleVTKHDFWriter` writes the material points as *PolyData* with one vertex
cell per particle; the count changes from step to step. :class:`MeshVTKHDFWriter` writes
fields on the mesh of the 8 linear children of every parent, like the XDMF
:class:`~fenicsx_mpm.io.MeshWriter` (continuous fields at the P1-iso-P2 nodes, DG0 fields
as cell data), as an *UnstructuredGrid* whose topology is written once and whose nodes
may move.

Which HDF5: the files are written with the parallel HDF5 library that DOLFINx already
loaded (through :mod:`ctypes`, :mod:`fenicsx_mpm._hdf5`; Linux only); every rank writes its
own rows with collective MPI-IO, nothing is gathered. The h5py wheel, which coexists with
it in one process, has no MPI-IO (``scripts/two_hdf5.py``; docs/design.md, "File formats
and their back ends"). VTK's reader uses VTK's own HDF5, whose symbols are renamed
(``vtkhdf5_H5...``).
``dolfinx.io.vtkhdf`` does not serve here: it writes one scalar point field named ``u`` at
the geometry nodes of a fixed mesh.

Each step is one *part* of the file, with the rows of all ranks in rank order; the file is
closed after every step, so a run that stops keeps every step already written (a file of
one step reads as a data set without time).
"""

from collections.abc import Iterable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.fem
import dolfinx.mesh

from fenicsx_mpm._hdf5 import H5File
from fenicsx_mpm.io import (
    DEFAULT_PARTICLE_FIELDS,
    ChildMesh,
    check_particle_fields,
    check_writable_folder,
    is_dg0,
    particle_field_values,
)
from fenicsx_mpm.io import _SeriesWriter as _XDMFSeriesWriter
from fenicsx_mpm.particles import ParticleSet

__all__ = ["MeshVTKHDFWriter", "ParticleVTKHDFWriter"]

# --------------------------------------------------------------------------------------
# A VTKHDF time series
# --------------------------------------------------------------------------------------

_VERSION = np.array([2, 2], dtype=np.int32)
_CHUNK_BYTES = 1 << 20  # per chunk of a bulk dataset (points, connectivity, fields)
_STEP_CHUNK = 64  # rows per chunk of a per-step dataset (times, offsets, counts)


def _field_dtype(values: np.ndarray) -> np.dtype:
    """The stored type: floats as float64 or float32, integers as int32 or int64."""
    if values.dtype in (np.float32, np.float64, np.int32, np.int64):
        return values.dtype
    if np.issubdtype(values.dtype, np.floating):
        return np.dtype(np.float64)
    if np.issubdtype(values.dtype, np.integer) or values.dtype == np.bool_:
        return np.dtype(np.int64)
    raise ValueError(f"dtype {values.dtype} cannot be written")


class _Series:
    """A VTKHDF file grown step by step: dataset sizes, times, fields, the file's mode."""

    def __init__(self, comm: MPI.Comm, filename: str | Path, name: str, kind: str):
        path = Path(filename)
        if path.suffix != ".vtkhdf":
            raise ValueError(f"{name}: the file name must end in .vtkhdf, got {str(filename)!r}")
        self.comm = comm
        self.path = path
        self.name = name
        self.kind = kind
        self.rows: dict[str, int] = {}
        self.times: list[float] = []
        self.signature: dict[str, tuple[str, np.dtype, tuple[int, ...]]] | None = None
        self.closed = self.failed = False
        check_writable_folder(comm, path.parent, f"{name}: the output folder")

    def check_open(self) -> None:
        if self.failed:
            raise RuntimeError(f"{self.name}: an earlier write failed ({self.path})")
        if self.closed:
            raise RuntimeError(f"{self.name}: write after close ({self.path})")

    def check_time(self, t: float) -> None:
        if not np.isfinite(t):
            raise ValueError(f"{self.name}: time {t} is not finite")
        if self.times and not float(t) > self.times[-1]:
            raise ValueError(f"{self.name}: time {t} does not follow the last one {self.times[-1]}")

    def agree(self, fields: Mapping[str, tuple[str, np.ndarray]]) -> dict[str, np.ndarray]:
        """Check the fields against the other ranks and the first step (collective).

        ``fields`` maps a name to ``(center, local values)``, ``center`` ``"Point"`` or
        ``"Cell"``. Ranks without rows take the type and shape of the others; every later
        step must bring the same names, centers and per-entity shapes, and values of the
        same kind (float or integer) as the first.

        Raises:
            ValueError: On every rank, naming the field, if ranks or steps disagree.
        """
        local = {}
        for name, (center, values) in fields.items():
            dtype = _field_dtype(values)
            local[name] = (center, dtype.str, values.shape[1:], values.shape[0] > 0)
        everyone = self.comm.allgather(local)
        error = None
        if any(set(d) != set(local) for d in everyone):
            error = f"{self.name}: the ranks write different fields"
        agreed: dict[str, tuple[str, np.dtype, tuple[int, ...]]] = {}
        for name in local if error is None else ():
            sigs = {(d[name][0], d[name][1], d[name][2]) for d in everyone if d[name][3]}
            if not sigs:  # no rank has rows: take rank 0's
                sigs = {everyone[0][name][:3]}
            if len(sigs) > 1:
                error = f"{self.name}: field {name!r} differs between ranks: {sorted(sigs)}"
                break
            center, dtype, shape = sigs.pop()
            agreed[name] = (center, np.dtype(dtype), tuple(shape))
        if error is None and self.signature is not None:
            old, new = self.signature, agreed
            if set(old) != set(new):
                error = (
                    f"{self.name}: the fields {sorted(new)} differ from those of the first "
                    f"step {sorted(old)}"
                )
            for name in old if error is None else ():
                if old[name][0] != new[name][0] or old[name][2] != new[name][2]:
                    error = (
                        f"{self.name}: field {name!r} is {new[name][0]} data of shape "
                        f"{new[name][2]}, at the first step {old[name][0]} data of shape "
                        f"{old[name][2]}"
                    )
                elif old[name][1].kind != new[name][1].kind and old[name][1].kind != "f":
                    error = (
                        f"{self.name}: field {name!r} has dtype {new[name][1]}, "
                        f"at the first step {old[name][1]}"
                    )
                if error is not None:
                    break
            agreed = {name: old[name] for name in new} if error is None else agreed
        if error is not None:
            raise ValueError(error)
        if self.signature is None:
            self.signature = agreed
        out = {}
        for name, (_, values) in fields.items():
            _, dtype, shape = agreed[name]
            # VTK arrays are tuples of components: a tensor becomes 9 of them, row-major.
            rows = values.shape[0]
            values = np.asarray(values, dtype=dtype).reshape(rows, *shape)
            out[name] = values.reshape(rows, int(np.prod(shape))) if len(shape) > 1 else values
        return out

    @contextmanager
    def step(self, t: float) -> Iterator[H5File]:
        """The open file to append the step at time ``t``; then its time and the step count.

        The file is closed in any case. A step that fails half-written ends the series
        (later writes raise): its datasets would no longer agree with each other.
        """
        first = not self.times
        f = H5File(self.comm, self.path, "w" if first else "a")
        try:
            if first:  # the /VTKHDF group and its attributes
                self.rows = {}
                for group in ("/VTKHDF", "/VTKHDF/Steps"):
                    f.group(group)
                f.attribute("/VTKHDF", "Version", _VERSION)
                f.attribute("/VTKHDF", "Type", self.kind)
            yield f
            self.append_root(f, "/VTKHDF/Steps/Values", np.float64(t))
            nsteps = np.array([len(self.times) + 1], dtype=np.int32)
            f.attribute("/VTKHDF/Steps", "NSteps", nsteps)
        except BaseException:
            self.closed = self.failed = True
            raise
        finally:
            f.close()
        self.times.append(float(t))

    def append(
        self,
        f: H5File,
        name: str,
        local: np.ndarray,
        start: int,
        total: int,
        *,
        at: int | None = None,
        step: bool = False,
    ) -> None:
        """Write ``total`` rows to dataset ``name`` from row ``at`` (its end by default).

        This rank's ``local`` rows go to ``at + start``; the dataset grows to hold them.
        ``step`` marks a dataset with one row per step (smaller chunks). Collective.
        """
        local = np.asarray(local)
        if name not in self.rows:
            row_bytes = local.dtype.itemsize * int(np.prod(local.shape[1:], dtype=int))
            chunk = _STEP_CHUNK if step else max(1, _CHUNK_BYTES // max(row_bytes, 1))
            f.create(name, local.dtype, local.shape[1:], chunk)
            self.rows[name] = 0
        old = self.rows[name]
        at = old if at is None else at
        new = max(old, at + total)
        f.append(name, local, at + start - old, old, new)
        self.rows[name] = new

    def append_root(self, f: H5File, name: str, values) -> None:
        """Append rows known on every rank (a count, an offset, the time), written by rank 0."""
        values = np.asarray(values)
        values = values.reshape(1) if values.ndim == 0 else values
        local = values if self.comm.rank == 0 else values[:0]
        self.append(f, name, local, 0, values.shape[0], step=True)


class _SeriesWriter(_XDMFSeriesWriter):
    """Times, closing and context management as for the XDMF writers; the file is VTKHDF."""

    _series: _Series  # type: ignore[assignment]

    @property
    def filename(self) -> Path:
        """The ``.vtkhdf`` file."""
        return self._series.path


def _raise_on_any_rank(comm: MPI.Comm, error: str | None) -> None:
    """Raise the first rank's ``error`` on every rank, so that no rank waits for the others."""
    errors = [e for e in comm.allgather(error) if e is not None]
    if errors:
        raise ValueError(errors[0])


def _int64(values) -> np.ndarray:
    return np.asarray(values, dtype=np.int64)


class ParticleVTKHDFWriter(_SeriesWriter):
    """A time series of particle point clouds as a VTKHDF PolyData file.

    Every rank writes the particles it owns, in parallel; in each step they follow in rank
    order (use the ``gid`` field to follow a particle). Each call to :meth:`write` adds a
    step whose points are the particle positions, each a vertex cell, with one point-data
    array per field; the number of particles may change from step to step and between
    ranks.

    Args:
        comm: Communicator of the particle sets (collective: all ranks call every method).
        filename: The ``.vtkhdf`` file.
        fields: Names from :data:`~fenicsx_mpm.io.PARTICLE_FIELDS` to write at every step.

    Note:
        Fields keep their type: integer fields (``material``, ``gid``, ...) are stored as
        int32 or int64 as they come, tensors (``tau``, ``F``) as 9 components in row-major
        order. Every step must write the same fields. A step where no rank has a particle is
        written with no points. The vtkHDFReader of VTK 9.4 and later reads it and the
        steps after it; the one of VTK 9.3 would misplace the vertex offsets of the steps
        after an empty one (a series without empty steps reads the same in both).

    Example:
        >>> with ParticleVTKHDFWriter(MPI.COMM_WORLD, "out/particles.vtkhdf") as writer:
        ...     writer.write(0.0, particles)
    """

    def __init__(
        self,
        comm: MPI.Comm,
        filename: str | Path,
        *,
        fields: Iterable[str] = DEFAULT_PARTICLE_FIELDS,
    ):
        self.fields = check_particle_fields(fields, "ParticleVTKHDFWriter")
        self._series = _Series(comm, filename, "ParticleVTKHDFWriter", "PolyData")
        self._offsets_end = 0  # where the next step's vertex offsets start

    def write(
        self, t: float, particles: ParticleSet, extra: Mapping[str, np.ndarray] | None = None
    ) -> None:
        """Append the particles at time ``t`` (collective).

        Args:
            t: Time (or load factor) of the step; must increase from step to step.
            particles: This rank's particles.
            extra: More per-particle fields, each ``shape=(n, ...)`` with
                ``n = len(particles)``; the same names at every step.

        Raises:
            ValueError: If ``t`` does not increase, an extra field has a wrong shape or
                clashes with a field name, or the fields differ from those of the first
                step or between ranks.
            RuntimeError: After :meth:`close`.
        """
        series = self._series
        series.check_open()
        series.check_time(t)
        n = len(particles)
        values, error = particle_field_values(particles, self.fields, extra, "ParticleVTKHDFWriter")
        _raise_on_any_rank(series.comm, error)
        data = series.agree({name: ("Point", v) for name, v in values.items()})
        comm = series.comm
        counts = comm.allgather(n)
        start, total = sum(counts[: comm.rank]), sum(counts)
        x = np.asarray(particles.x, dtype=np.float64)

        with series.step(t) as f:
            root = "/VTKHDF"
            if not series.times:
                for group in ("PointData", "Steps/PointDataOffsets", *_TOPOLOGIES):
                    f.group(f"{root}/{group}")
            before = series.rows.get(f"{root}/Points", 0)  # points of the earlier steps
            series.append_root(f, f"{root}/NumberOfPoints", _int64(total))
            series.append(f, f"{root}/Points", x, start, total)
            # One vertex cell per particle: connectivity 0..N-1 within the step, offsets 0..N.
            vertices = f"{root}/Vertices"
            series.append_root(f, f"{vertices}/NumberOfCells", _int64(total))
            series.append_root(f, f"{vertices}/NumberOfConnectivityIds", _int64(total))
            series.append(
                f, f"{vertices}/Connectivity", _int64(np.arange(start, start + n)), start, total
            )
            # vtkHDFReader finds a step's offsets after N + 1 entries of each earlier step with
            # particles and none of an empty step (it counts the earlier parts whose cells come
            # before the step's first cell). So an empty step owns no entry: it reads the single
            # 0 at the next position, which the next step with particles overwrites with its own
            # leading 0.
            at = self._offsets_end
            first = 0 if comm.rank == 0 else start + 1
            offsets = _int64(np.arange(first, start + n + 1))
            series.append(f, f"{vertices}/Offsets", offsets, first, total + 1, at=at)
            self._offsets_end = at + total + 1 if total else at
            for topology in _TOPOLOGIES[1:]:
                for count in ("NumberOfCells", "NumberOfConnectivityIds"):
                    series.append_root(f, f"{root}/{topology}/{count}", _int64(0))
                series.append(f, f"{root}/{topology}/Connectivity", _int64([]), 0, 0)
                series.append_root(f, f"{root}/{topology}/Offsets", _int64(0))
            for name, values in data.items():
                series.append(f, f"{root}/PointData/{name}", values, start, total)
                series.append_root(f, f"{root}/Steps/PointDataOffsets/{name}", _int64(before))
            steps = f"{root}/Steps"
            series.append_root(f, f"{steps}/PartOffsets", _int64(len(series.times)))
            series.append_root(f, f"{steps}/NumberOfParts", _int64(1))
            series.append_root(f, f"{steps}/PointOffsets", _int64(before))
            cells_before = _int64([[before, 0, 0, 0]])  # vertices, lines, polygons, strips
            series.append_root(f, f"{steps}/CellOffsets", cells_before)
            series.append_root(f, f"{steps}/ConnectivityIdOffsets", cells_before)


_TOPOLOGIES = ("Vertices", "Lines", "Polygons", "Strips")
_VTK_TETRA = 10


class MeshVTKHDFWriter(_SeriesWriter):
    """Fields on the mesh of children as a VTKHDF UnstructuredGrid time series.

    The grid is the one of the XDMF :class:`~fenicsx_mpm.io.MeshWriter`: the 8 linear
    children (VTK tetrahedra) of every parent, whose nodes are the nodes of P1-iso-P2. So a
    function in a P1-iso-P2 space is written exactly, another continuous function (P1, P2)
    is interpolated into the iso space of its value shape first (exact for P1), and a DG0
    function is written as cell data, its parent's value on each of the 8 children. The
    topology is written once; the node positions once, or at every step with ``moving``.

    Args:
        filename: The ``.vtkhdf`` file.
        msh: The parent mesh (tetrahedral); collective over ``msh.comm``.
        moving: Write the node positions at every step (the rotating vane mesh, a mesh
            that follows the body); otherwise once.

    Raises:
        ValueError: If the mesh is not tetrahedral or the file name does not end in
            ``.vtkhdf``.
    """

    def __init__(self, filename: str | Path, msh: dolfinx.mesh.Mesh, *, moving: bool = False):
        if msh.topology.cell_type != dolfinx.mesh.CellType.tetrahedron:
            raise ValueError("MeshVTKHDFWriter: the mesh must be tetrahedral")
        self.msh = msh
        self.moving = moving
        self._series = _Series(msh.comm, filename, "MeshVTKHDFWriter", "UnstructuredGrid")
        self._grid = ChildMesh(msh)

    def write(
        self,
        t: float,
        functions: Iterable[dolfinx.fem.Function],
        *,
        displacement: dolfinx.fem.Function | None = None,
    ) -> None:
        """Append the functions at time ``t`` (collective).

        Args:
            t: Time (or load factor) of the step; must increase from step to step.
            functions: Functions on the writer's mesh, each with a distinct ``name``; the
                same names at every step.
            displacement: With ``moving=True``, a vector function moving the nodes from
                the mesh's geometry to their position at this step (e.g. the problem's grid
                displacement ``prob.forms.Ug``: the analysis never moves DOLFINx's geometry).

        Raises:
            ValueError: If ``t`` does not increase, a function lives on another mesh, two
                functions share a name, the functions differ from those of the first step,
                or a displacement is given without ``moving=True``.
            RuntimeError: After :meth:`close`.
        """
        series = self._series
        series.check_open()
        series.check_time(t)
        if displacement is not None and not self.moving:
            raise ValueError("MeshVTKHDFWriter: a displacement needs moving=True")
        functions = list(functions)
        names = [u.name for u in functions]
        if len(set(names)) != len(names):
            raise ValueError(f"MeshVTKHDFWriter: function names must differ, got {names}")
        grid = self._grid
        fields: dict[str, tuple[str, np.ndarray]] = {}
        for u in functions:
            if u.function_space.mesh is not self.msh:
                raise ValueError(f"MeshVTKHDFWriter: function {u.name!r} is on another mesh")
            if is_dg0(u.function_space):
                fields[u.name] = ("Cell", grid.child_values(u))
            else:
                fields[u.name] = ("Point", grid.node_values(u))
        data = series.agree(fields)
        comm = series.comm
        start, total = grid.node_start, grid.num_global_nodes
        cells = 8 * grid.num_parents
        cell_start = comm.exscan(cells) or 0
        total_cells = comm.allreduce(cells)

        first = not series.times
        with series.step(t) as f:
            root = "/VTKHDF"
            if first:
                for group in (
                    "PointData",
                    "CellData",
                    "Steps/PointDataOffsets",
                    "Steps/CellDataOffsets",
                ):
                    f.group(f"{root}/{group}")
                series.append_root(f, f"{root}/NumberOfPoints", _int64(total))
                series.append_root(f, f"{root}/NumberOfCells", _int64(total_cells))
                series.append_root(f, f"{root}/NumberOfConnectivityIds", _int64(4 * total_cells))
                types = np.full(cells, _VTK_TETRA, dtype=np.uint8)
                series.append(f, f"{root}/Types", types, cell_start, total_cells)
                series.append(
                    f, f"{root}/Connectivity", grid.connectivity, 4 * cell_start, 4 * total_cells
                )
                lead = 1 if comm.rank == 0 else 0  # rank 0 also writes the leading 0
                offsets = _int64(4 * np.arange(cell_start + 1 - lead, cell_start + cells + 1))
                series.append(f, f"{root}/Offsets", offsets, cell_start + 1 - lead, total_cells + 1)
            points_before = series.rows.get(f"{root}/Points", 0)
            if first or self.moving:
                x = grid.points()
                if displacement is not None:
                    x = x + grid.node_values(displacement)
                series.append(f, f"{root}/Points", x, start, total)
            else:
                points_before = 0
            for name, values in data.items():
                center = series.signature[name][0]
                own_start, own_total = (
                    (start, total) if center == "Point" else (cell_start, total_cells)
                )
                before = series.rows.get(f"{root}/{center}Data/{name}", 0)
                series.append(f, f"{root}/{center}Data/{name}", values, own_start, own_total)
                series.append_root(f, f"{root}/Steps/{center}DataOffsets/{name}", _int64(before))
            steps = f"{root}/Steps"
            # The topology (and without motion the points) of step 0 serve every step.
            series.append_root(f, f"{steps}/PartOffsets", _int64(0))
            series.append_root(f, f"{steps}/NumberOfParts", _int64(1))
            series.append_root(f, f"{steps}/PointOffsets", _int64(points_before))
            series.append_root(f, f"{steps}/CellOffsets", _int64(0))
            series.append_root(f, f"{steps}/ConnectivityIdOffsets", _int64(0))
