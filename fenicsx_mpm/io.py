"""Output for ParaView: particle point clouds and mesh fields as XDMF time series.

Both writers keep the light data (XML) and the heavy data (HDF5) apart:

* the HDF5 file is written with PETSc's HDF5 viewer, in parallel (each rank contributes
  its rows, in rank order, through the parallel HDF5 of the DOLFINx/PETSc stack), and
  closed after every step;
* the XDMF file (a Temporal collection of Uniform grids, one per step) is rewritten by
  rank 0 after every step, so a run that stops keeps every step already written.

:class:`ParticleWriter` writes the material points as a Polyvertex grid with scalar,
vector and tensor attributes. :class:`MeshWriter` writes fields on the mesh of children:
each P2 parent is cut into its 8 linear children, whose nodes are the 10 nodes of the
P1-iso-P2 space, so a displacement in that space is shown exactly (it is linear on each
child); other continuous fields are interpolated into the iso space (exact for P1), and
cell-wise constants (DG0) are written as cell data on the 8 children of each parent.

Open the ``.xdmf`` file in ParaView with the *Xdmf3 Reader T* (or *XDMF Reader*); the time
steps appear in the animation toolbar. Particles are best shown with the *Point Gaussian*
representation.

Helpers shared by the writers, the checkpoints and the demos: :func:`check_writable_folder`
(refuse an output folder that cannot be written, on every rank, before any work),
:func:`write_json` (a JSON file replaced atomically), :func:`exit_failed` (end a failed run
with its summary and a one-line reason) and :func:`offscreen_pyvista` (pyvista set up to
render without a display).
"""

import json
import os
import sys
import tempfile
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from types import ModuleType
from typing import Any, NoReturn, Self
from xml.etree import ElementTree as ET

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

import basix.ufl
import dolfinx
import dolfinx.fem
import dolfinx.mesh

from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.subdivision import CHILD_NODES

__all__ = [
    "DEFAULT_PARTICLE_FIELDS",
    "PARTICLE_FIELDS",
    "MeshWriter",
    "ParticleWriter",
    "check_writable_folder",
    "exit_failed",
    "offscreen_pyvista",
    "write_json",
]


def check_writable_folder(comm: MPI.Comm, folder: str | Path, what: str = "output folder") -> Path:
    """Create ``folder`` if needed and check that files can be created in it (collective).

    Rank 0 makes the folder and creates and removes a file in it; its verdict is shared, so
    every rank raises the same error instead of one rank failing while the others wait.

    Args:
        comm: Communicator of the ranks that will write.
        folder: The folder.
        what: What the folder is, for the message (e.g. ``"--out"``).

    Returns:
        The folder as a :class:`~pathlib.Path`.

    Raises:
        ValueError: If the folder cannot be created or written, naming it and why.
    """
    path = Path(folder)
    error = None
    if comm.rank == 0:
        try:
            path.mkdir(parents=True, exist_ok=True)
            fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=path)
            os.close(fd)
            os.unlink(probe)
        except OSError as err:
            error = f"{what} {str(path)!r} cannot be written: {err.strerror or err}"
    error = comm.bcast(error, root=0)
    if error is not None:
        raise ValueError(error)
    return path


def write_json(path: str | Path, data: Any, *, indent: int | None = 1) -> None:
    """Write ``data`` as JSON, replacing ``path`` atomically (temporary file, fsync, rename).

    A reader (or a run killed while writing) sees either the previous file or the new one,
    never a truncated one. Call it on one rank.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump(data, f, indent=indent)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def exit_failed(
    comm: MPI.Comm,
    reason: str,
    *,
    summary: Mapping[str, Any] | None = None,
    summary_path: str | Path | None = None,
    indent: int | None = 1,
) -> NoReturn:
    """End a failed run on every rank: its summary, one line on stderr, exit status 1.

    Collective (call it on every rank, with the same reason). Rank 0 writes ``summary``
    with ``"error": reason`` added to ``summary_path`` (if both are given; atomically) and
    the line ``<script>: error: <reason>`` to stderr, ``<script>`` the name of the running
    script; then every rank exits with status 1.
    """
    if comm.rank == 0:
        if summary is not None and summary_path is not None:
            write_json(summary_path, {**summary, "error": reason}, indent=indent)
        print(f"{Path(sys.argv[0]).name}: error: {reason}", file=sys.stderr, flush=True)
    sys.exit(1)


def offscreen_pyvista() -> ModuleType:
    """Import pyvista set up to render off-screen, without a display.

    On Linux without ``DISPLAY`` (or ``WAYLAND_DISPLAY``) VTK's default render window would
    first try to open an X connection, fail with the warning "bad X server connection",
    and only then fall back to EGL; asking for the EGL window at once renders the same
    picture without the failed attempt. An explicit ``VTK_DEFAULT_OPENGL_WINDOW`` is kept.

    Returns:
        The ``pyvista`` module with ``pyvista.OFF_SCREEN = True``.

    Raises:
        ImportError: If pyvista is not installed.
    """
    headless = not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    if sys.platform.startswith("linux") and headless:
        # Read by VTK when a render window is created, so it works after import too.
        os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")
    import pyvista

    pyvista.OFF_SCREEN = True
    return pyvista


def _von_mises(p: ParticleSet) -> np.ndarray:
    """√(3/2) ‖dev σ‖ of the Cauchy stress σ = τ / J."""
    sigma = p.tau / p.J[:, None, None]
    dev = sigma - np.einsum("nii->n", sigma)[:, None, None] / 3.0 * np.eye(3)
    return np.sqrt(1.5 * np.einsum("nij,nij->n", dev, dev))


PARTICLE_FIELDS: dict[str, Callable[[ParticleSet], np.ndarray]] = {
    "volume": lambda p: p.volume,
    "volume0": lambda p: p.volume0,
    "mass": lambda p: p.mass,
    "J": lambda p: p.J,
    "von_mises": _von_mises,
    "tau": lambda p: p.tau,
    "F": lambda p: p.F,
    "be": lambda p: p.be,
    "eps_p": lambda p: p.eps_p,
    "material": lambda p: p.material,
    "gid": lambda p: p.gid,
    "cell": lambda p: p.cell,
    "child": lambda p: p.child,
}
"""Particle fields :class:`ParticleWriter` knows by name, each a function of the set."""

DEFAULT_PARTICLE_FIELDS: tuple[str, ...] = (
    "volume",
    "J",
    "von_mises",
    "tau",
    "eps_p",
    "material",
    "gid",
)
"""Fields written when none are named: J = det F, von Mises of the Cauchy stress τ/J."""

_INT_MAX = np.iinfo(PETSc.IntType).max


class _Series:
    """An XDMF temporal collection with its heavy data in one HDF5 file written by PETSc."""

    def __init__(self, comm: MPI.Comm, filename: str | Path, name: str):
        path = Path(filename)
        if path.suffix != ".xdmf":
            raise ValueError(f"{name}: the file name must end in .xdmf, got {filename!r}")
        self.comm = comm
        self.xdmf = path
        self.h5 = path.with_suffix(".h5")
        self.name = name
        self.grids: list[ET.Element] = []
        self.times: list[float] = []
        self._mode = "w"
        self.closed = False
        check_writable_folder(comm, path.parent, f"{name}: the output folder")

    def write_heavy(self, group: str, data: Mapping[str, np.ndarray]) -> dict[str, ET.Element]:
        """Write the local rows of each array as ``/group/name``; return their DataItems.

        Float arrays become PETSc Vecs (float64), integer arrays PETSc ISs (PetscInt), with
        the trailing dimension as block size, so the datasets have ``shape=(N,)`` or
        ``shape=(N, k)`` where ``N`` is the row count summed over ranks.
        """
        viewer = PETSc.ViewerHDF5().create(str(self.h5), mode=self._mode, comm=self.comm)
        self._mode = "a"
        items = {}
        try:
            viewer.pushGroup(group)
            for name, local in data.items():
                local = np.asarray(local)
                rows = local.shape[0]
                bs = int(np.prod(local.shape[1:], dtype=int))
                total = self.comm.allreduce(rows)
                integer = np.issubdtype(local.dtype, np.integer)
                if integer:
                    too_big = local.size and (local.max() > _INT_MAX or local.min() < -_INT_MAX)
                    integer = not self.comm.allreduce(bool(too_big), op=MPI.LOR)
                if integer:
                    obj = PETSc.IS().createGeneral(
                        np.ascontiguousarray(local, dtype=PETSc.IntType).ravel(), comm=self.comm
                    )
                    obj.setBlockSize(bs)
                    kind = ("Int", np.dtype(PETSc.IntType).itemsize)
                else:
                    flat = np.ascontiguousarray(local, dtype=PETSc.ScalarType).ravel()
                    obj = PETSc.Vec().createWithArray(
                        flat, size=(flat.size, PETSc.DECIDE), bsize=bs, comm=self.comm
                    )
                    kind = ("Float", 8)
                obj.setName(name)
                obj.view(viewer)
                obj.destroy()
                dims = f"{total}" if local.ndim == 1 else f"{total} {bs}"
                item = ET.Element(
                    "DataItem",
                    Dimensions=dims,
                    NumberType=kind[0],
                    Precision=str(kind[1]),
                    Format="HDF",
                )
                item.text = f"{self.h5.name}:{group}/{name}"
                items[name] = item
            viewer.popGroup()
        finally:
            viewer.destroy()
        return items

    def add_grid(self, t: float, grid: ET.Element) -> None:
        """Append a grid at time ``t`` and rewrite the XDMF file (rank 0)."""
        ET.SubElement(grid, "Time", Value=repr(float(t)))
        self.grids.append(grid)
        self.times.append(float(t))
        if self.comm.rank == 0:
            root = ET.Element("Xdmf", Version="3.0")
            domain = ET.SubElement(root, "Domain")
            series = ET.SubElement(
                domain, "Grid", Name=self.name, GridType="Collection", CollectionType="Temporal"
            )
            series.extend(self.grids)
            ET.indent(root)
            tmp = self.xdmf.with_name(self.xdmf.name + ".tmp")
            with open(tmp, "wb") as f:
                f.write(b'<?xml version="1.0"?>\n<!DOCTYPE Xdmf SYSTEM "Xdmf.dtd" []>\n')
                ET.ElementTree(root).write(f, encoding="utf-8", xml_declaration=False)
            os.replace(tmp, self.xdmf)
        self.comm.Barrier()

    def check_open(self) -> None:
        if self.closed:
            raise RuntimeError(f"{self.name}: write after close ({self.xdmf})")

    def check_time(self, t: float) -> None:
        if self.times and not float(t) > self.times[-1]:
            raise ValueError(f"{self.name}: time {t} does not follow the last one {self.times[-1]}")


def _attribute(name: str, item: ET.Element, shape: tuple[int, ...], center: str) -> ET.Element:
    """An XDMF Attribute for a field whose per-entity value has ``shape``."""
    kinds = {(): "Scalar", (3,): "Vector", (3, 3): "Tensor", (9,): "Tensor"}
    if shape not in kinds:
        raise ValueError(
            f"field {name!r}: per-entity shape {shape} is not scalar, (3,), (3, 3) or (9,)"
        )
    attr = ET.Element("Attribute", Name=name, AttributeType=kinds[shape], Center=center)
    attr.append(item)
    return attr


class _SeriesWriter:
    """File name, times, closing and context management shared by the writers of a series."""

    _series: "_Series"

    @property
    def filename(self) -> Path:
        """The XDMF file."""
        return self._series.xdmf

    @property
    def times(self) -> list[float]:
        """The times written so far."""
        return list(self._series.times)

    def close(self) -> None:
        """Finish the series (the file is already complete after each write)."""
        self._series.closed = True

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def check_particle_fields(fields: Iterable[str], who: str) -> tuple[str, ...]:
    """The names of a particle writer's fields, each one of :data:`PARTICLE_FIELDS`.

    Raises:
        ValueError: For an unknown name (``who`` names the writer).
    """
    fields = tuple(fields)
    if unknown := [f for f in fields if f not in PARTICLE_FIELDS]:
        raise ValueError(f"{who}: unknown fields {unknown}; known: {sorted(PARTICLE_FIELDS)}")
    return fields


def particle_field_values(
    particles: ParticleSet,
    fields: Iterable[str],
    extra: Mapping[str, np.ndarray] | None,
    who: str,
) -> tuple[dict[str, np.ndarray], str | None]:
    """The values of a writer's fields and of the extra ones, and what is wrong with them.

    Returns:
        ``{name: values}`` (fields first), and a message naming ``who`` if an extra field
        clashes with a field or is not ``shape=(n, ...)`` (``None`` if all is well): the
        caller raises it, on every rank if it writes collectively.
    """
    n = len(particles)
    values = {name: np.asarray(PARTICLE_FIELDS[name](particles)) for name in fields}
    error = None
    for name, value in (extra or {}).items():
        value = np.asarray(value)
        if name in values:
            error = f"{who}: extra field {name!r} clashes with a field"
        elif value.shape[:1] != (n,):
            error = f"{who}: extra field {name!r} has shape {value.shape}, expected ({n}, ...)"
        values[name] = value
    return values, error


class ParticleWriter(_SeriesWriter):
    """A time series of particle point clouds: XDMF (Polyvertex) with HDF5 heavy data.

    Every rank writes the particles it owns; in the file they follow in rank order (use the
    ``gid`` field to follow a particle). Each call to :meth:`write` adds one grid whose
    points are the particle positions, with one attribute per field.

    Args:
        comm: Communicator of the particle sets (collective: all ranks call every method).
        filename: The ``.xdmf`` file; the heavy data goes to the ``.h5`` file beside it.
        fields: Names from :data:`PARTICLE_FIELDS` to write at every step.

    Note:
        Integer fields (``material``, ``gid``, ...) are stored as PETSc integers (int32 in
        this build) and fall back to float64 when a value does not fit. A step where no rank
        has a particle is written with empty datasets, which VTK's reader reports as an
        error and shows as an empty grid; the other steps are unaffected.

    Example:
        >>> with ParticleWriter(MPI.COMM_WORLD, "out/particles.xdmf") as writer:
        ...     writer.write(0.0, particles)
    """

    def __init__(
        self,
        comm: MPI.Comm,
        filename: str | Path,
        *,
        fields: Iterable[str] = DEFAULT_PARTICLE_FIELDS,
    ):
        self.fields = check_particle_fields(fields, "ParticleWriter")
        self._series = _Series(comm, filename, "particles")

    def write(
        self, t: float, particles: ParticleSet, extra: Mapping[str, np.ndarray] | None = None
    ) -> None:
        """Append the particles at time ``t``.

        Args:
            t: Time (or load factor) of the step; must increase from step to step.
            particles: This rank's particles.
            extra: More per-particle fields, each ``shape=(n,)``, ``(n, 3)``, ``(n, 3, 3)``
                or ``(n, 9)`` with ``n = len(particles)``.

        Raises:
            ValueError: If ``t`` does not increase or an extra field has a wrong shape or
                clashes with a field name.
            RuntimeError: After :meth:`close`.
        """
        series = self._series
        series.check_open()
        series.check_time(t)
        n = len(particles)
        values, error = particle_field_values(particles, self.fields, extra, "ParticleWriter")
        if error is not None:
            raise ValueError(error)
        data: dict[str, np.ndarray] = {"x": particles.x, **values}
        data["topology"] = np.arange(n, dtype=PETSc.IntType) + (series.comm.exscan(n) or 0)
        shapes = {k: v.shape[1:] for k, v in data.items()}
        for k, s in shapes.items():
            if k not in ("x", "topology"):
                _attribute(k, ET.Element("DataItem"), s, "Node")  # validate before writing
        step = len(series.times)
        items = series.write_heavy(f"/Step{step}", data)

        total = series.comm.allreduce(n)
        grid = ET.Element("Grid", Name="particles", GridType="Uniform")
        topology = ET.SubElement(
            grid,
            "Topology",
            TopologyType="Polyvertex",
            NumberOfElements=str(total),
            NodesPerElement="1",
        )
        topology.append(items.pop("topology"))
        geometry = ET.SubElement(grid, "Geometry", GeometryType="XYZ")
        geometry.append(items.pop("x"))
        for name, item in items.items():
            grid.append(_attribute(name, item, shapes[name], "Node"))
        series.add_grid(t, grid)


def is_dg0(V: dolfinx.fem.FunctionSpace) -> bool:
    """Whether ``V`` is a (scalar, vector or tensor) DG0 space: cell data for the writers."""
    element = V.element.basix_element
    return element.discontinuous and element.degree == 0


class ChildMesh:
    """The mesh of the 8 linear children of each parent, its nodes those of P1-iso-P2.

    What the XDMF and VTKHDF mesh writers write: rows are the owned iso nodes of each rank
    in rank order (the global numbering of the iso space's index map) and the children of
    the owned parents, 8 per parent in order.
    """

    def __init__(self, msh: dolfinx.mesh.Mesh):
        self.msh = msh
        element = basix.ufl.element(basix.ElementFamily.iso, "tetrahedron", 1)
        self.S = dolfinx.fem.functionspace(msh, element)
        imap = self.S.dofmap.index_map
        self.num_nodes = imap.size_local
        self.node_start = imap.local_range[0]
        self.num_global_nodes = imap.size_global
        self.num_parents = msh.topology.index_map(msh.topology.dim).size_local
        nodes = self.S.dofmap.list[: self.num_parents][:, CHILD_NODES].reshape(-1, 4)
        self.connectivity = imap.local_to_global(nodes.ravel().astype(np.int32))
        self._iso: dict[tuple[int, ...], dolfinx.fem.Function] = {}
        self._maps: dict[int, tuple[dolfinx.fem.FunctionSpace, np.ndarray]] = {}

    def points(self) -> np.ndarray:
        """The owned nodes, ``shape=(num_nodes, 3)``."""
        return self.S.tabulate_dof_coordinates()[: self.num_nodes]

    def _node_map(self, V: dolfinx.fem.FunctionSpace) -> np.ndarray:
        """The (block) dof of ``V`` at each owned node (both spaces nodal at the iso nodes)."""
        cached = self._maps.get(id(V))
        if cached is None or cached[0] is not V:
            imap = self.S.dofmap.index_map
            dof = np.empty(imap.size_local + imap.num_ghosts, dtype=np.int32)
            dof[self.S.dofmap.list] = V.dofmap.list
            cached = self._maps[id(V)] = (V, dof[: self.num_nodes])
        return cached[1]

    def node_values(self, u: dolfinx.fem.Function) -> np.ndarray:
        """A continuous ``u`` at the owned nodes (interpolated into iso first if it is not)."""
        V = u.function_space
        shape = tuple(V.value_shape)
        if V.element.basix_element.family != basix.ElementFamily.iso:
            if shape not in self._iso:
                element = basix.ufl.element(basix.ElementFamily.iso, "tetrahedron", 1, shape=shape)
                self._iso[shape] = dolfinx.fem.Function(
                    dolfinx.fem.functionspace(self.msh, element)
                )
            w = self._iso[shape]
            w.interpolate(u)
            u, V = w, w.function_space
        u.x.scatter_forward()
        values = u.x.array.real.reshape(-1, V.dofmap.bs)[self._node_map(V)]
        return values.reshape(-1, *shape)

    def child_values(self, u: dolfinx.fem.Function) -> np.ndarray:
        """A DG0 ``u`` on each child of the owned parents (the parent's value, 8 times)."""
        V = u.function_space
        u.x.scatter_forward()
        values = u.x.array.real.reshape(-1, V.dofmap.bs)[V.dofmap.list[: self.num_parents, 0]]
        return np.repeat(values.reshape(-1, *V.value_shape), 8, axis=0)


class MeshWriter(_SeriesWriter):
    """Fields on the mesh of children as an XDMF time series (HDF5 heavy data).

    The grid is the mesh of the 8 linear children of every parent cell; its nodes are the
    nodes of the P1-iso-P2 space (parent vertices and edge midpoints). So

    * a function in the (scalar, vector or tensor) P1-iso-P2 space is written exactly: its
      nodal values, linear on each child, as ParaView shows them;
    * another continuous function (P1, P2 Lagrange, ...) is first interpolated into the
      iso space of the same value shape (exact for P1; the nodal values for P2);
    * a DG0 function (e.g. a patch stress) is written as cell data, its parent value on
      each of the 8 children.

    DOLFINx's own ``XDMFFile`` writes a function only at the nodes of the coordinate element
    (the parent vertices for this P1 mesh), losing the edge-midpoint values of the iso space;
    ``VTXWriter`` with a P2 interpolant shows the quadratic interpolant rather than the
    piecewise-linear field. This writer shows the field the analysis computes.

    Args:
        filename: The ``.xdmf`` file; the heavy data goes to the ``.h5`` file beside it.
        msh: The parent mesh.
        moving: Write the node positions at every step (for a mesh that moves: the
            rotating vane mesh, a mesh that follows the body); otherwise once.
    """

    def __init__(self, filename: str | Path, msh: dolfinx.mesh.Mesh, *, moving: bool = False):
        if msh.topology.cell_type != dolfinx.mesh.CellType.tetrahedron:
            raise ValueError("MeshWriter: the mesh must be tetrahedral")
        self.msh = msh
        self.moving = moving
        self._series = _Series(msh.comm, filename, "mesh")
        self._grid = ChildMesh(msh)
        self._topology = self._grid.connectivity.reshape(-1, 4)
        self._topology_item: ET.Element | None = None
        self._geometry_item: ET.Element | None = None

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
            functions: Functions on the writer's mesh, each with a distinct ``name``, of
                scalar, ``(3,)`` or ``(3, 3)`` value shape.
            displacement: With ``moving=True``, a vector function moving the nodes from
                the mesh's geometry to their position at this step (e.g. the problem's grid
                displacement ``prob.forms.Ug``: the analysis never moves DOLFINx's geometry).

        Raises:
            ValueError: If ``t`` does not increase, a function lives on another mesh, two
                functions share a name, or a shape is not supported.
            RuntimeError: After :meth:`close`.
        """
        series = self._series
        series.check_open()
        series.check_time(t)
        functions = list(functions)
        names = [u.name for u in functions]
        if len(set(names)) != len(names):
            raise ValueError(f"MeshWriter: function names must differ, got {names}")
        nodal: dict[str, np.ndarray] = {}
        cell: dict[str, np.ndarray] = {}
        for u in functions:
            if u.function_space.mesh is not self.msh:
                raise ValueError(f"MeshWriter: function {u.name!r} is on another mesh")
            if is_dg0(u.function_space):
                cell[u.name] = self._grid.child_values(u)
            else:
                nodal[u.name] = self._grid.node_values(u)
        for name, values in (*nodal.items(), *cell.items()):
            _attribute(name, ET.Element("DataItem"), values.shape[1:], "Node")

        step = len(series.times)
        data: dict[str, np.ndarray] = {}
        if displacement is not None and not self.moving:
            raise ValueError("MeshWriter: a displacement needs moving=True")
        if self._geometry_item is None or self.moving:
            x = self._grid.points()
            if displacement is not None:
                x = x + self._grid.node_values(displacement)
            data["geometry"] = x
        if self._topology_item is None:
            data["topology"] = self._topology
        items = series.write_heavy(f"/Step{step}", {**data, **nodal, **cell})
        self._topology_item = items.pop("topology", self._topology_item)
        self._geometry_item = items.pop("geometry", self._geometry_item)

        total_cells = series.comm.allreduce(self._topology.shape[0])
        grid = ET.Element("Grid", Name="mesh", GridType="Uniform")
        topology = ET.SubElement(
            grid, "Topology", TopologyType="Tetrahedron", NumberOfElements=str(total_cells)
        )
        topology.append(_copy(self._topology_item))
        geometry = ET.SubElement(grid, "Geometry", GeometryType="XYZ")
        geometry.append(_copy(self._geometry_item))
        for name in nodal:
            grid.append(_attribute(name, items[name], nodal[name].shape[1:], "Node"))
        for name in cell:
            grid.append(_attribute(name, items[name], cell[name].shape[1:], "Cell"))
        series.add_grid(t, grid)


def _copy(item: ET.Element) -> ET.Element:
    new = ET.Element(item.tag, item.attrib)
    new.text = item.text
    return new
