"""Background meshes of the reference problems: the five-tet cube and the vane shear cylinder.

Every mesh here is a mesh of P2 parents (linear tetrahedra as DOLFINx cells; each parent is
split into 8 children by the displacement space), so a parent count ``n`` means ``8 n``
linear tetrahedra in the analysis.

* :func:`create_five_tet_cube`: the cube ``[0, edge]³`` cut into one central regular
  tetrahedron and four corner tetrahedra (the paper's uniaxial stretch test: 5 parents,
  40 children), with :func:`cube_boundary_facets` / :func:`cube_facet_tags` for its faces.
* :func:`create_vane_mesh`: the Griffiths & Lane (1990) vane shear set-up meshed with
  gmsh (OCC kernel: a soil cylinder minus the cruciform blade), refined at the blade tips,
  with cell and facet tags (:data:`VANE_TAGS`).
* :func:`create_layered_vane_mesh`: the same set-up with thin structured layers at the
  failure surface ``r = r_v``: a 2D section (gmsh built-in kernel; structured graded
  quadrilaterals split into triangles around the circle swept by the blade tips,
  unstructured triangles inside and outside) extruded in ``z``. The width of the first
  layer of children is the narrowest possible discrete shear band, which sets how close
  the limit torque comes to ``2π r_v² H c_u``.
* :func:`load_vane_mesh` reads the committed copies shipped with the package in
  :data:`MESH_DIR` (``vane_coarse.xdmf``, ``vane_paper.xdmf``, ``vane_layered.xdmf``,
  ``vane_layered-small.xdmf``), written by ``meshes/vane.py`` of the source tree, or
  generates a mesh when its file is missing.
"""

import os
from pathlib import Path
from xml.etree import ElementTree as ET

from mpi4py import MPI

import numpy as np

import basix.ufl
import dolfinx
import dolfinx.io
import dolfinx.mesh

__all__ = [
    "CUBE_TAGS",
    "DEGENERATE_TOL",
    "MESH_DIR",
    "MESH_FILE_GRIDS",
    "VANE_BLADE",
    "VANE_BOTTOM",
    "VANE_LAYERED",
    "VANE_OUTER",
    "VANE_SIZES",
    "VANE_SOIL",
    "VANE_TAGS",
    "VANE_TOP",
    "check_cells",
    "create_five_tet_cube",
    "create_layered_vane_mesh",
    "create_named_vane_mesh",
    "create_vane_mesh",
    "cube_boundary_facets",
    "cube_facet_tags",
    "load_vane_mesh",
    "write_mesh_with_tags",
]

MESH_DIR: Path = Path(__file__).resolve().parent / "data" / "meshes"
"""Folder of the committed meshes, shipped with the package (``fenicsx_mpm/data/meshes/``).

It is package data, so an installed package (``pip install .``) reads the same files as a
source checkout; ``meshes/`` at the top of the source tree holds the gmsh scripts that write
them (``meshes/vane.py``)."""

CUBE_TAGS: dict[str, int] = {"x0": 1, "x1": 2, "y0": 3, "y1": 4, "z0": 5, "z1": 6}
"""Facet tag of each face of the cube: ``x0`` is ``x = 0``, ``y1`` is ``y = edge``, etc."""

VANE_SOIL: int = 1
"""Cell tag of the soil volume."""
VANE_BLADE: int = 2
"""Facet tag of the blade surfaces (the cruciform slot cut out of the soil)."""
VANE_OUTER: int = 3
"""Facet tag of the outer cylindrical surface ``r = 3 r_v``."""
VANE_TOP: int = 4
"""Facet tag of the top surface ``z = H``."""
VANE_BOTTOM: int = 5
"""Facet tag of the bottom surface ``z = 0``."""
VANE_TAGS: dict[str, int] = {
    "soil": VANE_SOIL,
    "blade": VANE_BLADE,
    "outer": VANE_OUTER,
    "top": VANE_TOP,
    "bottom": VANE_BOTTOM,
}
"""All vane tags by name (``soil`` is a cell tag, the others are facet tags)."""

VANE_SIZES: dict[str, float] = {"coarse": 1.4, "paper": 0.805}
"""``size_factor`` of the named vane meshes: ``coarse`` (≈ 2 800 parents) and ``paper``
(≈ 11 900 parents ≈ the paper's 95 456 linear tetrahedra)."""

VANE_LAYERED: dict[str, dict] = {
    "layered": {"first_layer": 0.015, "growth": 1.25, "layers": 8, "n_arc": 12, "n_z": 2},
    "layered-small": {
        "first_layer": 0.015,
        "growth": 1.4,
        "layers": 5,
        "n_arc": 5,
        "n_z": 1,
        "inner_size": 0.5,
        "outer_size": 1.2,
    },
}
"""Parameters of :func:`create_layered_vane_mesh` for the named layered meshes:
``layered`` (11 424 parents = 91 392 linear tetrahedra, the paper's scale, with a first
layer of parents 0.015 r_v thick at ``r = r_v``) and ``layered-small`` (1 488 parents, one
prism layer: the same first layer with coarse elements elsewhere, for quick runs and
tests; not committed, generated in 0.1 s)."""


DEGENERATE_TOL = 1e-10
"""A cell is degenerate when its volume is below this times the cube of its longest edge
(a regular tetrahedron has 0.118)."""


def check_cells(msh: dolfinx.mesh.Mesh, user: str) -> None:
    """Refuse a tetrahedral mesh with degenerate or inverted (folded) cells (collective).

    * **Degenerate**: volume below :data:`DEGENERATE_TOL` times the cube of the cell's
      longest edge (flat or collapsed cells: no inverse Jacobian, zero particle volume).
    * **Inverted**: the mesh folds over itself, i.e. two cells sharing a facet lie on the
      same side of it (their vertices opposite the facet are on the same side of its
      plane). The sign of a single cell's Jacobian is not a defect (DOLFINx does not order
      vertices by orientation), so inversion is a property of neighbours. Facets whose two
      cells are on different ranks without a ghost layer are not checked.

    Args:
        msh: A tetrahedral mesh with affine geometry.
        user: Who needs the mesh, for the message (e.g. ``"MPMProblem"``).

    Raises:
        ValueError: Naming how many cells are degenerate or inverted, and the first one's
            (local index and) midpoint.
    """
    tdim = msh.topology.dim
    num_owned = msh.topology.index_map(tdim).size_local
    c2g = msh.geometry.dofmaps[0]  # same local vertex order as the topology (affine)
    x = msh.geometry.x
    error = None
    v = x[c2g[:num_owned]]
    edges = [(i, j) for i in range(4) for j in range(i + 1, 4)]
    h = np.max([np.linalg.norm(v[:, i] - v[:, j], axis=1) for i, j in edges], axis=0)
    volume = np.abs(np.linalg.det(v[:, 1:] - v[:, :1])) / 6.0
    flat = np.flatnonzero(~(volume > DEGENERATE_TOL * h**3))
    if flat.size:
        error = (
            f"{flat.size} degenerate cells (volume below {DEGENERATE_TOL:g} h³), the first "
            f"cell {flat[0]} at {np.round(v[flat[0]].mean(axis=0), 6).tolist()}"
        )
    else:
        msh.topology.create_connectivity(tdim - 1, tdim)
        msh.topology.create_connectivity(tdim - 1, 0)
        f2c = msh.topology.connectivity(tdim - 1, tdim)
        f2v = msh.topology.connectivity(tdim - 1, 0).array.reshape(-1, 3)
        c2v = msh.topology.connectivity(tdim, 0).array.reshape(-1, 4)
        counts = np.diff(f2c.offsets)
        shared = np.flatnonzero(counts == 2)
        cells = f2c.array[f2c.offsets[shared][:, None] + np.arange(2)]  # (m, 2)
        geo_of_vertex = np.empty(int(c2v.max(initial=-1)) + 1, dtype=np.int64)
        geo_of_vertex[c2v.ravel()] = c2g[: c2v.shape[0]].ravel()
        face = x[geo_of_vertex[f2v[shared]]]  # (m, 3, 3)
        # The vertex of each cell not on the facet: the vertex sums differ by exactly it.
        opposite = (
            c2v[cells].sum(axis=2, dtype=np.int64)
            - f2v[shared].sum(axis=1, dtype=np.int64)[:, None]
        )
        normal = np.cross(face[:, 1] - face[:, 0], face[:, 2] - face[:, 0])
        side = np.einsum("mi,mki->mk", normal, x[geo_of_vertex[opposite]] - face[:, None, 0])
        folded = np.flatnonzero(side[:, 0] * side[:, 1] > 0.0)
        if folded.size:
            c = int(cells[folded[0], 1])
            error = (
                f"{folded.size} pairs of inverted cells (two cells on the same side of their "
                f"shared facet: the mesh folds over itself), the first cell {c} at "
                f"{np.round(x[c2g[c]].mean(axis=0), 6).tolist()}"
            )
    errors = msh.comm.allgather(error)
    rank = next((r for r, e in enumerate(errors) if e is not None), None)
    if rank is not None:
        where = "" if msh.comm.size == 1 else f" (on rank {rank})"
        raise ValueError(f"{user}: the mesh has {errors[rank]}{where}")


def _tet_element():
    return basix.ufl.element("Lagrange", "tetrahedron", 1, shape=(3,))


def create_five_tet_cube(comm: MPI.Comm, edge: float = 2.0) -> dolfinx.mesh.Mesh:
    """The cube ``[0, edge]³`` split into 5 tetrahedra.

    The central tetrahedron joins the four corners with an even number of unit coordinates
    ((0,0,0), (1,1,0), (1,0,1), (0,1,1) scaled by ``edge``), a regular tetrahedron of volume
    ``edge³/3``; each of the four other corners makes a corner tetrahedron with its three
    neighbours (volume ``edge³/6``). All cells are positively oriented.

    Args:
        comm: Communicator; all cells are given on rank 0 and DOLFINx distributes them.
        edge: Edge length of the cube.

    Returns:
        The mesh, 5 cells, 8 vertices.

    Raises:
        ValueError: If ``edge`` is not positive.
    """
    if not edge > 0.0:
        raise ValueError(f"create_five_tet_cube: edge must be positive, got {edge}")
    corners = np.array(
        [[i, j, k] for k in (0, 1) for j in (0, 1) for i in (0, 1)], dtype=np.float64
    )  # corner c = i + 2 j + 4 k
    cells = np.array(
        [
            [0, 3, 5, 6],  # central: the even corners
            [1, 0, 3, 5],  # corner (1,0,0)
            [2, 0, 6, 3],  # corner (0,1,0)
            [4, 0, 5, 6],  # corner (0,0,1)
            [7, 3, 6, 5],  # corner (1,1,1)
        ],
        dtype=np.int64,
    )
    # Orient every cell positively (swap two vertices where the Jacobian is negative).
    p = corners[cells]
    det = np.linalg.det(p[:, 1:] - p[:, :1])
    cells[det < 0] = cells[det < 0][:, [0, 2, 1, 3]]
    if comm.rank != 0:
        cells = np.empty((0, 4), dtype=np.int64)
        x = np.empty((0, 3), dtype=np.float64)
    else:
        x = edge * corners
    return dolfinx.mesh.create_mesh(comm, cells, _tet_element(), x)


def cube_boundary_facets(
    msh: dolfinx.mesh.Mesh, edge: float = 2.0, *, tol: float = 1e-10
) -> dict[str, np.ndarray]:
    """Local indices of the boundary facets on each face of the box ``[0, edge]³``.

    Args:
        msh: A mesh of the box (e.g. from :func:`create_five_tet_cube`), in its current
            geometry.
        edge: Edge length of the box.
        tol: Tolerance on the face coordinate, as a fraction of ``edge``.

    Returns:
        ``{"x0": facets on x = 0, "x1": facets on x = edge, "y0", "y1", "z0", "z1"}``, each a
        sorted int32 array of local facet indices (owned and ghost facets of this rank).
    """
    fdim = msh.topology.dim - 1
    msh.topology.create_connectivity(fdim, fdim + 1)
    out = {}
    for axis, name in enumerate("xyz"):
        for side, value in ((0, 0.0), (1, edge)):
            out[f"{name}{side}"] = dolfinx.mesh.locate_entities_boundary(
                msh, fdim, lambda x, a=axis, v=value: np.abs(x[a] - v) <= tol * edge
            )
    return out


def cube_facet_tags(
    msh: dolfinx.mesh.Mesh, edge: float = 2.0, *, tol: float = 1e-10
) -> dolfinx.mesh.MeshTags:
    """The faces of the box ``[0, edge]³`` as facet tags with the ids of :data:`CUBE_TAGS`.

    Args:
        msh: A mesh of the box.
        edge: Edge length of the box.
        tol: Relative tolerance on the face coordinate.

    Returns:
        Facet tags; every boundary facet carries the tag of its face.
    """
    facets = cube_boundary_facets(msh, edge, tol=tol)
    index = np.concatenate([facets[k] for k in CUBE_TAGS]).astype(np.int32)
    value = np.concatenate(
        [np.full(facets[k].size, tag, dtype=np.int32) for k, tag in CUBE_TAGS.items()]
    )
    order = np.argsort(index, kind="stable")
    tags = dolfinx.mesh.meshtags(msh, msh.topology.dim - 1, index[order], value[order])
    tags.name = "facet_tags"
    return tags


def _add_vane_groups(gmsh, surfaces: list[int], volumes: list[int], r_v: float, height: float):
    """Physical groups of the vane model: boundary surfaces classified by position."""
    groups: dict[int, list[int]] = {VANE_BLADE: [], VANE_OUTER: [], VANE_TOP: [], VANE_BOTTOM: []}
    eps = 1e-3 * r_v
    for surface in surfaces:
        xmin, ymin, zmin, xmax, ymax, zmax = gmsh.model.getBoundingBox(2, surface)
        if abs(zmin - height) < eps and abs(zmax - height) < eps:
            groups[VANE_TOP].append(surface)
        elif abs(zmin) < eps and abs(zmax) < eps:
            groups[VANE_BOTTOM].append(surface)
        elif max(abs(xmin), abs(xmax), abs(ymin), abs(ymax)) > 1.5 * r_v:
            groups[VANE_OUTER].append(surface)
        else:
            groups[VANE_BLADE].append(surface)
    names = {v: k for k, v in VANE_TAGS.items()}
    for tag, tagged in groups.items():
        if not tagged:
            raise RuntimeError(f"vane mesh: no surface classified as {names[tag]}")
        gmsh.model.addPhysicalGroup(2, tagged, tag, name=names[tag])
    gmsh.model.addPhysicalGroup(3, volumes, VANE_SOIL, name="soil")


def _build_vane_model(gmsh, r_v: float, size_factor: float, tip_size: float, outer_size: float):
    """Add the vane geometry, physical groups and size field to the current gmsh model."""
    radius, height, thickness = 3.0 * r_v, r_v, 0.1 * r_v
    occ = gmsh.model.occ
    cylinder = occ.addCylinder(0.0, 0.0, 0.0, 0.0, 0.0, height, radius)
    # The plates stick out above and below so that no face of the cut is coplanar.
    over = 0.1 * height
    plate_x = occ.addBox(-r_v, -thickness / 2, -over, 2 * r_v, thickness, height + 2 * over)
    plate_y = occ.addBox(-thickness / 2, -r_v, -over, thickness, 2 * r_v, height + 2 * over)
    soil, _ = occ.cut([(3, cylinder)], [(3, plate_x), (3, plate_y)])
    occ.synchronize()
    if len(soil) != 1:
        raise RuntimeError(f"vane mesh: the OCC cut gave {len(soil)} volumes, expected 1")

    surfaces = [s for _, s in gmsh.model.getBoundary(soil, oriented=False)]
    _add_vane_groups(gmsh, surfaces, [soil[0][1]], r_v, height)

    # Size: finest on the cylinder r = r_v swept by the blade tips (where the failure
    # surface forms), growing linearly with |r - r_v| up to the outer size at 2 r_v away.
    h_tip = tip_size * r_v * size_factor
    h_out = outer_size * r_v * size_factor
    field = gmsh.model.mesh.field.add("MathEval")
    gmsh.model.mesh.field.setString(
        field, "F", f"{h_tip}+({h_out}-{h_tip})*Min(1,Abs(Sqrt(x*x+y*y)-{r_v})/{2 * r_v})"
    )
    gmsh.model.mesh.field.setAsBackgroundMesh(field)
    for option in (
        "Mesh.MeshSizeExtendFromBoundary",
        "Mesh.MeshSizeFromPoints",
        "Mesh.MeshSizeFromCurvature",
    ):
        gmsh.option.setNumber(option, 0)


def create_vane_mesh(
    comm: MPI.Comm,
    *,
    r_v: float = 0.05,
    size_factor: float = VANE_SIZES["coarse"],
    tip_size: float = 0.15,
    outer_size: float = 0.6,
    rank: int = 0,
    verbose: bool = False,
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags, dolfinx.mesh.MeshTags]:
    """Mesh the vane shear set-up with gmsh.

    Soil cylinder of radius ``3 r_v`` and height ``H = r_v`` (axis ``z``, ``0 ≤ z ≤ H``) with
    the blade cut out: two crossed plates through the axis, each ``2 r_v`` wide and
    ``0.1 r_v`` thick, over the full height. The blade leaves a slot in the soil whose walls
    are the blade surfaces.

    Args:
        comm: Communicator of the mesh.
        r_v: Vane radius.
        size_factor: Scales all element sizes (``VANE_SIZES`` holds the named meshes).
        tip_size: Element size at ``r = r_v`` (the blade tips), as a multiple of
            ``r_v * size_factor``.
        outer_size: Element size at ``|r - r_v| ≥ 2 r_v`` (the outer surface), as a multiple
            of ``r_v * size_factor``.
        rank: Rank on which gmsh builds the model.
        verbose: Let gmsh print its progress.

    Returns:
        ``(msh, cell_tags, facet_tags)``: the mesh of linear tetrahedra (P2 parents), cells
        tagged :data:`VANE_SOIL`, facets tagged :data:`VANE_BLADE`, :data:`VANE_OUTER`,
        :data:`VANE_TOP`, :data:`VANE_BOTTOM`.

    Raises:
        ValueError: If a size is not positive.
        RuntimeError: If gmsh's geometry is not the expected one.
    """
    if not (r_v > 0 and size_factor > 0 and tip_size > 0 and outer_size > 0):
        raise ValueError(
            "create_vane_mesh: r_v, size_factor, tip_size and outer_size must be positive"
        )
    return _generate(
        comm,
        rank,
        verbose,
        lambda gmsh: _build_vane_model(gmsh, r_v, size_factor, tip_size, outer_size),
    )


def _generate(comm: MPI.Comm, rank: int, verbose: bool, build):
    """Run ``build(gmsh)`` on ``rank``, mesh in 3D and hand the mesh and tags to DOLFINx."""
    import gmsh

    model = None
    started = False
    if comm.rank == rank:
        started = not gmsh.isInitialized()
        if started:
            gmsh.initialize(interruptible=False)
        gmsh.option.setNumber("General.Terminal", int(verbose))
        gmsh.option.setNumber("General.NumThreads", 1)  # deterministic meshes
        gmsh.model.add("vane")
        try:
            build(gmsh)
            gmsh.model.mesh.generate(3)
        except Exception:
            gmsh.model.remove()
            if started:
                gmsh.finalize()
            raise
        model = gmsh.model
    try:
        data = dolfinx.io.gmsh.model_to_mesh(model, comm, rank, gdim=3)
    finally:
        if comm.rank == rank:
            gmsh.model.remove()
            if started:
                gmsh.finalize()
    data.mesh.name = "mesh"
    data.cell_tags.name = "cell_tags"
    data.facet_tags.name = "facet_tags"
    return data.mesh, data.cell_tags, data.facet_tags


def _build_layered_vane_model(
    gmsh,
    r_v: float,
    r_band: float,
    growth: float,
    layers: int,
    n_arc: int,
    n_tip: int,
    n_z: int,
    inner_size: float,
    outer_size: float,
):
    """Add the layered vane model: a 2D section with a band ``r_tip ≤ r ≤ r_band``, extruded."""
    half, radius, height = 0.05 * r_v, 3.0 * r_v, r_v
    geo = gmsh.model.geo
    r_tip = float(np.hypot(r_v, half))  # radius of the blade's tip corners
    h_in, h_out = inner_size * r_v, outer_size * r_v
    h_band = 2 * np.pi * r_band / (4 * (n_arc + n_tip))  # spacing along the band's outer arc

    def turned(x, y, quarter):
        c, s = np.cos(quarter * np.pi / 2), np.sin(quarter * np.pi / 2)
        return float(c * x - s * y), float(s * x + c * y)

    centre = geo.addPoint(0.0, 0.0, 0.0)
    # Corners counter-clockwise: tip q has corners 2q (lower) and 2q + 1 (upper).
    corners, band_points, roots, rim = [], [], [], []
    for q in range(4):
        for side in (-1.0, 1.0):
            x, y = turned(r_v, side * half, q)
            corners.append(geo.addPoint(x, y, 0.0, h_in))
            band_points.append(geo.addPoint(x * r_band / r_tip, y * r_band / r_tip, 0.0, h_band))
        roots.append(geo.addPoint(*turned(half, half, q), 0.0, h_in))  # between arms q, q + 1
        rim.append(geo.addPoint(*turned(radius, 0.0, q), 0.0, h_out))
    # The band's inner edge alternates tip faces (even) and arcs of radius r_tip (odd).
    inner, outer_edge, radial = [], [], []
    for i in range(8):
        j = (i + 1) % 8
        if i % 2 == 0:
            inner.append(geo.addLine(corners[i], corners[j]))
        else:
            inner.append(geo.addCircleArc(corners[i], centre, corners[j]))
        outer_edge.append(geo.addCircleArc(band_points[i], centre, band_points[j]))
        radial.append(geo.addLine(corners[i], band_points[i]))
    rim_arcs = [geo.addCircleArc(rim[q], centre, rim[(q + 1) % 4]) for q in range(4)]
    lower_sides = [geo.addLine(roots[(q - 1) % 4], corners[2 * q]) for q in range(4)]
    upper_sides = [geo.addLine(corners[2 * q + 1], roots[q]) for q in range(4)]

    band_surfaces = [
        geo.addPlaneSurface(
            [geo.addCurveLoop([inner[i], radial[(i + 1) % 8], -outer_edge[i], -radial[i]])]
        )
        for i in range(8)
    ]
    inside = [  # between the arms q and q + 1, inside the circle of the tips
        geo.addPlaneSurface(
            [geo.addCurveLoop([inner[2 * q + 1], -lower_sides[(q + 1) % 4], -upper_sides[q]])]
        )
        for q in range(4)
    ]
    outside = geo.addPlaneSurface([geo.addCurveLoop(rim_arcs), geo.addCurveLoop(outer_edge)])
    for i in range(8):
        if i % 2 == 0:  # across a tip: uniform
            geo.mesh.setTransfiniteCurve(inner[i], n_tip + 1)
            geo.mesh.setTransfiniteCurve(outer_edge[i], n_tip + 1)
        else:  # between tips: finer towards the tips
            geo.mesh.setTransfiniteCurve(inner[i], n_arc + 1, "Bump", 0.6)
            geo.mesh.setTransfiniteCurve(outer_edge[i], n_arc + 1, "Bump", 0.6)
        geo.mesh.setTransfiniteCurve(radial[i], layers + 1, "Progression", growth)
    for surface in band_surfaces:
        geo.mesh.setTransfiniteSurface(surface, "Alternate")
    sections = band_surfaces + inside + [outside]
    extruded = geo.extrude([(2, s) for s in sections], 0.0, 0.0, height, numElements=[n_z])
    geo.synchronize()

    volumes = [tag for dim, tag in extruded if dim == 3]
    boundary = [s for _, s in gmsh.model.getBoundary([(3, v) for v in volumes], oriented=False)]
    _add_vane_groups(gmsh, boundary, volumes, r_v, height)
    for option, value in (("Mesh.MeshSizeFromPoints", 1), ("Mesh.MeshSizeExtendFromBoundary", 1)):
        gmsh.option.setNumber(option, value)


def create_layered_vane_mesh(
    comm: MPI.Comm,
    *,
    r_v: float = 0.05,
    first_layer: float = 0.015,
    growth: float = 1.25,
    layers: int = 8,
    n_arc: int = 12,
    n_tip: int = 2,
    n_z: int = 2,
    inner_size: float = 0.2,
    outer_size: float = 0.5,
    rank: int = 0,
    verbose: bool = False,
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags, dolfinx.mesh.MeshTags]:
    """Mesh the vane shear set-up with thin layers at the failure surface ``r = r_v``.

    Same geometry and tags as :func:`create_vane_mesh`. The problem does not vary along
    the axis (blade over the full height, smooth ends), so the mesh is a section in the
    ``x``–``y`` plane extruded over ``0 ≤ z ≤ H`` in ``n_z`` layers of prisms, each split
    into 3 tetrahedra. In the section, a band around the circle through the blade's tip
    corners (radius ``√(r_v² + (0.05 r_v)²)``) is structured: ``layers`` rings of
    quadrilaterals (each split into 2 triangles), the first ``first_layer · r_v`` thick
    and each next ``growth`` times thicker; ``n_tip`` divisions across each tip and
    ``n_arc`` along each arc between tips (finer towards the tips). Inside the band (the
    soil between the arms, which turns nearly rigidly) and outside it (to the fixed outer
    surface) the triangles are unstructured, of size ``inner_size · r_v`` at the blade
    and ``outer_size · r_v`` at ``r = 3 r_v``.

    Args:
        comm: Communicator of the mesh.
        r_v: Vane radius.
        first_layer: Radial thickness of the first ring of parents at the tips, as a
            multiple of ``r_v`` (its children are half as thick).
        growth: Thickness ratio of consecutive rings (≥ 1).
        layers: Rings in the band.
        n_arc: Divisions along each of the 4 arcs between tips.
        n_tip: Divisions across each tip face.
        n_z: Layers along the axis.
        inner_size: Element size at the blade's arms, as a multiple of ``r_v``.
        outer_size: Element size at the outer surface, as a multiple of ``r_v``.
        rank: Rank on which gmsh builds the model.
        verbose: Let gmsh print its progress.

    Returns:
        ``(msh, cell_tags, facet_tags)`` as for :func:`create_vane_mesh`.

    Raises:
        ValueError: If a size or count is not positive, ``growth < 1``, or the band
            reaches the outer surface.
        RuntimeError: If gmsh's geometry is not the expected one.
    """
    counts = (layers, n_arc, n_tip, n_z)
    if not (r_v > 0 and first_layer > 0 and inner_size > 0 and outer_size > 0):
        raise ValueError("create_layered_vane_mesh: r_v and the sizes must be positive")
    if min(counts) < 1 or any(int(c) != c for c in counts):
        raise ValueError("create_layered_vane_mesh: layers, n_arc, n_tip, n_z must be ≥ 1")
    if not growth >= 1.0:
        raise ValueError(f"create_layered_vane_mesh: growth must be ≥ 1, got {growth}")
    rings = layers if growth == 1.0 else (growth**layers - 1) / (growth - 1)
    r_band = float(np.hypot(r_v, 0.05 * r_v)) + first_layer * r_v * rings  # band's outer radius
    if r_band >= 2.7 * r_v:  # checked on every rank, before gmsh runs on one
        raise ValueError(f"create_layered_vane_mesh: the band reaches r = {r_band / r_v:.2f} r_v")
    return _generate(
        comm,
        rank,
        verbose,
        lambda gmsh: _build_layered_vane_model(
            gmsh, r_v, r_band, growth, layers, n_arc, n_tip, n_z, inner_size, outer_size
        ),
    )


def write_mesh_with_tags(
    filename: str | Path,
    msh: dolfinx.mesh.Mesh,
    cell_tags: dolfinx.mesh.MeshTags,
    facet_tags: dolfinx.mesh.MeshTags,
) -> None:
    """Write a mesh and its cell and facet tags to one XDMF file (HDF5 heavy data beside it).

    The grids are named ``mesh``, ``cell_tags`` and ``facet_tags``; :func:`load_vane_mesh`
    reads them back.

    Args:
        filename: The ``.xdmf`` file.
        msh: The mesh.
        cell_tags: Cell tags of ``msh``.
        facet_tags: Facet tags of ``msh``.
    """
    msh.topology.create_connectivity(msh.topology.dim - 1, msh.topology.dim)
    cell_tags.name = "cell_tags"
    facet_tags.name = "facet_tags"
    with dolfinx.io.XDMFFile(msh.comm, str(filename), "w") as xdmf:
        xdmf.write_mesh(msh)
        xdmf.write_meshtags(cell_tags, msh.geometry)
        xdmf.write_meshtags(facet_tags, msh.geometry)


def _read_mesh_with_tags(
    comm: MPI.Comm, filename: Path
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags, dolfinx.mesh.MeshTags]:
    with dolfinx.io.XDMFFile(comm, str(filename), "r") as xdmf:
        msh = xdmf.read_mesh(name="mesh")
        msh.topology.create_connectivity(msh.topology.dim - 1, msh.topology.dim)
        cell_tags = xdmf.read_meshtags(msh, name="cell_tags")
        facet_tags = xdmf.read_meshtags(msh, name="facet_tags")
    return msh, cell_tags, facet_tags


def create_named_vane_mesh(
    comm: MPI.Comm, name: str
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags, dolfinx.mesh.MeshTags]:
    """Generate a named vane mesh (:data:`VANE_SIZES` or :data:`VANE_LAYERED`) with gmsh."""
    if name in VANE_SIZES:
        return create_vane_mesh(comm, size_factor=VANE_SIZES[name])
    if name in VANE_LAYERED:
        return create_layered_vane_mesh(comm, **VANE_LAYERED[name])
    raise ValueError(f"no vane mesh is named {name!r}: {sorted(VANE_SIZES | VANE_LAYERED)}")


def load_vane_mesh(
    comm: MPI.Comm, name: str | Path = "coarse", *, generate: bool = True
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags, dolfinx.mesh.MeshTags]:
    """Read a vane mesh with its tags.

    Args:
        comm: Communicator of the mesh.
        name: ``"coarse"``, ``"paper"``, ``"layered"`` or ``"layered-small"`` (the files
            ``vane_<name>.xdmf`` in :data:`MESH_DIR`), or the
            path of an XDMF file written by :func:`write_mesh_with_tags`.
        generate: For a named mesh whose file is missing, generate it with gmsh (and try to
            write it to :data:`MESH_DIR` for the next time) instead of raising.

    Returns:
        ``(msh, cell_tags, facet_tags)`` with the tag ids of :data:`VANE_TAGS`.

    Raises:
        ValueError: If ``name`` is neither a named mesh nor an XDMF file of
            :func:`write_mesh_with_tags` (missing, another format, grids or heavy data
            missing), with the reason and the accepted formats.
    """
    if isinstance(name, str) and (name in VANE_SIZES or name in VANE_LAYERED):
        path = MESH_DIR / f"vane_{name}.xdmf"
        if not path.exists():
            if not generate:
                raise ValueError(f"load_vane_mesh: {path} is missing (run meshes/vane.py)")
            mesh_and_tags = create_named_vane_mesh(comm, name)
            writable = comm.bcast(
                bool(comm.rank != 0 or (MESH_DIR.is_dir() and os.access(MESH_DIR, os.W_OK))), root=0
            )
            if writable:
                write_mesh_with_tags(path, *mesh_and_tags)
            return mesh_and_tags
        return _read_mesh_with_tags(comm, path)
    path = Path(name)
    error = _mesh_file_error(path) if comm.rank == 0 else None
    error = comm.bcast(error, root=0)  # every rank refuses, none is left waiting in the read
    if error is not None:
        raise ValueError(
            f"load_vane_mesh: {error}. Accepted: a named mesh "
            f"({', '.join(sorted(VANE_SIZES | VANE_LAYERED))}) or an XDMF file written by "
            "write_mesh_with_tags (grids 'mesh', 'cell_tags' and 'facet_tags', its .h5 file "
            "beside it)"
        )
    return _read_mesh_with_tags(comm, path)


MESH_FILE_GRIDS = ("mesh", "cell_tags", "facet_tags")
"""Grids of an XDMF file written by :func:`write_mesh_with_tags`."""


def _mesh_file_error(path: Path) -> str | None:
    """Why ``path`` is not a mesh file of :func:`write_mesh_with_tags`, or ``None``.

    Checked before DOLFINx reads the file, whose errors ("Unable to open HDF5 file") name
    neither the file given nor what was expected.
    """
    if not path.exists():
        return f"{str(path)!r} does not exist"
    if not path.is_file():
        return f"{str(path)!r} is not a file"
    if path.suffix.lower() != ".xdmf":
        return (
            f"{str(path)!r} is not a mesh written by write_mesh_with_tags (not an XDMF file: "
            f"suffix {path.suffix or 'none'!r})"
        )
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as err:
        return f"{str(path)!r} is not readable XDMF ({err})"
    names = {g.get("Name") for g in root.iter("Grid")}
    missing = [g for g in MESH_FILE_GRIDS if g not in names]
    if missing:
        return f"{str(path)!r} has no grid named {', '.join(map(repr, missing))}"
    for item in root.iter("DataItem"):
        if (item.get("Format") or "").upper() == "HDF" and item.text:
            heavy = path.parent / item.text.strip().split(":")[0]
            if not heavy.is_file():
                return f"the heavy data of {str(path)!r}, {str(heavy)!r}, does not exist"
    return None
