"""The T-bar mesh: a plane-strain slab of soil with a circular hole, one element layer thick.

A rigid cylinder of diameter ``D`` (axis ``z``, centre at the origin) is dragged along
``x`` through a slab of soil ``x_min ≤ x ≤ x_max``, ``|y| ≤ H``, ``0 ≤ z ≤ L``. The 2D
section (gmsh OCC kernel: a rectangle minus the disc, fragmented by the lines
``x = ±w``) is meshed with triangles, finest on the circle, and extruded by ``L`` in one
layer of prisms, each split into 3 tetrahedra (P2 parents; the analysis splits each into 8
children). The planes ``x = ±w`` are then planes of mesh facets, as the zoned moving mesh
(:class:`~fenicsx_mpm.motion.ZonedGrid`) needs: the slab ``|x| ≤ w`` holding the cylinder
moves with it, the zone ahead (``w ≤ x ≤ x_max``) is compressed, the one behind extended.

Lengths are given as multiples of ``D``. Tags: :data:`TBAR_TAGS`. The committed meshes
``MESH_DIR/tbar_<name>.xdmf`` (:data:`TBAR_MESHES`) are written by ``meshes/tbar.py`` and read
by :func:`load_tbar_mesh`.
"""

import os
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx.mesh

from fenicsx_mpm.meshes import (
    MESH_DIR,
    _generate,
    _mesh_file_error,
    _read_mesh_with_tags,
    write_mesh_with_tags,
)

__all__ = [
    "TBAR_MESHES",
    "TBAR_TAGS",
    "create_tbar_mesh",
    "load_tbar_mesh",
    "tbar_layout",
]

TBAR_TAGS: dict[str, int] = {"soil": 1, "cylinder": 2, "outer": 3, "front": 4, "back": 5}
"""Tags of the T-bar mesh: ``soil`` (cells), ``cylinder`` (the hole's surface), ``outer``
(the four sides ``x = x_min``, ``x = x_max``, ``y = ±H``), ``front`` (``z = L``) and
``back`` (``z = 0``)."""

TBAR_DEFAULTS: dict[str, float] = {
    "half_height": 3.0,
    "half_width": 1.75,
    "ahead": 5.0,
    "behind": 3.0,
    "thickness": 0.1,
    "h_cylinder": 0.1,
    "h_near": 0.25,
    "h_far": 1.0,
}
"""Default layout of :func:`create_tbar_mesh`, in multiples of ``D``."""

TBAR_MESHES: dict[str, dict[str, float]] = {
    "small": {"h_cylinder": 0.14, "h_near": 0.3},
    "default": {},
    "paper": {"h_cylinder": 0.05, "h_near": 0.2},
}
"""Named T-bar meshes (overrides of :data:`TBAR_DEFAULTS`): ``small`` (for tests),
``default`` (the demo's) and ``paper`` (the finer run)."""


def tbar_layout(**overrides: float) -> dict[str, float]:
    """The layout of a T-bar mesh: :data:`TBAR_DEFAULTS` with ``overrides`` (in ``D``).

    Raises:
        ValueError: For an unknown key, a length that is not positive, or a hole that does
            not fit inside the structure slab.
    """
    unknown = set(overrides) - set(TBAR_DEFAULTS)
    if unknown:
        raise ValueError(f"tbar mesh: unknown parameters {sorted(unknown)}")
    layout = {**TBAR_DEFAULTS, **{k: float(v) for k, v in overrides.items()}}
    if not all(np.isfinite(v) and v > 0 for v in layout.values()):
        raise ValueError(f"tbar mesh: every length must be finite and > 0, got {layout}")
    if not (layout["half_width"] > 0.5 and layout["half_height"] > 0.5):
        raise ValueError("tbar mesh: the structure slab and the slab height must exceed D/2")
    return layout


def _build_tbar_model(gmsh, D: float, layout: dict[str, float]) -> None:
    """Add the section, its size field, the extrusion and the physical groups to gmsh."""
    lay = {k: v * D for k, v in layout.items()}
    H, w, L = lay["half_height"], lay["half_width"], lay["thickness"]
    x_min, x_max = -w - lay["behind"], w + lay["ahead"]
    occ = gmsh.model.occ
    rectangle = occ.addRectangle(x_min, -H, 0.0, x_max - x_min, 2 * H)
    disc = occ.addDisk(0.0, 0.0, 0.0, D / 2, D / 2)
    section, _ = occ.cut([(2, rectangle)], [(2, disc)])
    cuts = [occ.addLine(occ.addPoint(x, -H - D, 0.0), occ.addPoint(x, H + D, 0.0)) for x in (-w, w)]
    pieces, _ = occ.fragment(section, [(1, c) for c in cuts])
    occ.synchronize()
    surfaces = [tag for dim, tag in pieces if dim == 2]
    # The parts of the cut lines outside the rectangle are left over: remove them.
    for _, curve in [p for p in pieces if p[0] == 1]:
        occ.remove([(1, curve)], recursive=True)
    occ.synchronize()
    if len(surfaces) != 3:
        raise RuntimeError(f"tbar mesh: the section has {len(surfaces)} parts, expected 3")
    circle = [
        c
        for _, c in gmsh.model.getBoundary([(2, s) for s in surfaces], oriented=False)
        if max(np.abs(gmsh.model.getBoundingBox(1, c))) < 0.5 * D * (1 + 1e-6)
    ]

    # Size: h_cylinder on the circle, growing to h_near at D from it (the mechanism of a
    # rough bar lies within about 1.5 D of the centre), h_near over the slab and the part
    # of the zone ahead that will stream past the bar, growing to h_far beyond.
    fields = gmsh.model.mesh.field
    distance = fields.add("Distance")
    fields.setNumbers(distance, "CurvesList", circle)
    fields.setNumber(distance, "Sampling", 200)
    near = fields.add("Threshold")
    fields.setNumber(near, "InField", distance)
    for key, value in (
        ("SizeMin", lay["h_cylinder"]),
        ("SizeMax", lay["h_far"]),
        ("DistMin", 0.0),
        ("DistMax", 2.0 * D),
    ):
        fields.setNumber(near, key, value)
    band = fields.add("Box")
    for key, value in (
        ("VIn", lay["h_near"]),
        ("VOut", lay["h_far"]),
        ("XMin", -w),
        ("XMax", w + 0.5 * lay["ahead"]),
        ("YMin", -1.25 * D),
        ("YMax", 1.25 * D),
        ("Thickness", 1.5 * D),
    ):
        fields.setNumber(band, key, value)
    inner = fields.add("Threshold")
    fields.setNumber(inner, "InField", distance)
    for key, value in (
        ("SizeMin", lay["h_cylinder"]),
        ("SizeMax", lay["h_near"]),
        ("DistMin", 0.0),
        ("DistMax", 1.0 * D),
        ("StopAtDistMax", 1),  # no size beyond DistMax: the other fields decide there
    ):
        fields.setNumber(inner, key, value)
    smallest = fields.add("Min")
    fields.setNumbers(smallest, "FieldsList", [near, band, inner])
    fields.setAsBackgroundMesh(smallest)
    for option in (
        "Mesh.MeshSizeExtendFromBoundary",
        "Mesh.MeshSizeFromPoints",
        "Mesh.MeshSizeFromCurvature",
    ):
        gmsh.option.setNumber(option, 0)

    extruded = occ.extrude([(2, s) for s in surfaces], 0.0, 0.0, L, numElements=[1])
    occ.synchronize()
    volumes = [tag for dim, tag in extruded if dim == 3]
    boundary = gmsh.model.getBoundary([(3, v) for v in volumes], oriented=False)
    groups: dict[str, list[int]] = {"cylinder": [], "outer": [], "front": [], "back": []}
    eps = 1e-6 * D
    for _, s in boundary:
        xmin, ymin, zmin, xmax, ymax, zmax = gmsh.model.getBoundingBox(2, s)
        if zmax < eps:
            groups["back"].append(s)
        elif zmin > L - eps:
            groups["front"].append(s)
        elif max(abs(xmin), abs(xmax), abs(ymin), abs(ymax)) < 0.5 * D + eps:
            groups["cylinder"].append(s)
        else:
            groups["outer"].append(s)
    for name, tagged in groups.items():
        if not tagged:
            raise RuntimeError(f"tbar mesh: no surface classified as {name}")
        gmsh.model.addPhysicalGroup(2, tagged, TBAR_TAGS[name], name=name)
    gmsh.model.addPhysicalGroup(3, volumes, TBAR_TAGS["soil"], name="soil")


def create_tbar_mesh(
    comm: MPI.Comm,
    *,
    diameter: float = 1.0,
    rank: int = 0,
    verbose: bool = False,
    **layout: float,
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags, dolfinx.mesh.MeshTags]:
    """Mesh the T-bar slab with gmsh (see the module docstring).

    Args:
        comm: Communicator of the mesh.
        diameter: The cylinder's diameter ``D``.
        rank: Rank on which gmsh builds the model.
        verbose: Let gmsh print its progress.
        layout: Overrides of :data:`TBAR_DEFAULTS`, in multiples of ``D``:
            ``half_height`` (H), ``half_width`` (w, the structure slab ``|x| ≤ w``),
            ``ahead`` (length of the zone ``x ≥ w``), ``behind`` (of ``x ≤ −w``),
            ``thickness`` (L), ``h_cylinder`` (triangle size on the circle), ``h_near``
            (in the slab near the bar's path) and ``h_far`` (elsewhere).

    Returns:
        ``(msh, cell_tags, facet_tags)`` with the tags of :data:`TBAR_TAGS`.

    Raises:
        ValueError: For a bad diameter or layout (:func:`tbar_layout`).
        RuntimeError: If gmsh's geometry is not the expected one.
    """
    if not (np.isfinite(diameter) and diameter > 0):
        raise ValueError(f"create_tbar_mesh: diameter must be finite and > 0, got {diameter!r}")
    lay = tbar_layout(**layout)
    return _generate(comm, rank, verbose, lambda gmsh: _build_tbar_model(gmsh, diameter, lay))


def load_tbar_mesh(
    comm: MPI.Comm, name: str | Path = "default", *, diameter: float = 1.0
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags, dolfinx.mesh.MeshTags]:
    """Read a T-bar mesh, or generate a named one.

    A named mesh (:data:`TBAR_MESHES`) of diameter 1 is read from
    ``MESH_DIR/tbar_<name>.xdmf`` when that file exists, and generated otherwise (and
    written there if the folder is writable); another diameter is generated.

    Args:
        comm: Communicator of the mesh.
        name: A name of :data:`TBAR_MESHES` or an XDMF file of
            :func:`~fenicsx_mpm.meshes.write_mesh_with_tags` (of the diameter given).
        diameter: The cylinder's diameter ``D`` of a named mesh.

    Raises:
        ValueError: If ``name`` is neither a named mesh nor a readable mesh file.
    """
    if isinstance(name, str) and name in TBAR_MESHES:
        path = MESH_DIR / f"tbar_{name}.xdmf"
        if diameter == 1.0 and path.exists():
            return _read_mesh_with_tags(comm, path)
        mesh_and_tags = create_tbar_mesh(comm, diameter=diameter, **TBAR_MESHES[name])
        writable = comm.bcast(
            bool(comm.rank != 0 or (MESH_DIR.is_dir() and os.access(MESH_DIR, os.W_OK))), root=0
        )
        if diameter == 1.0 and writable:
            write_mesh_with_tags(path, *mesh_and_tags)
        return mesh_and_tags
    path = Path(name)
    error = comm.bcast(_mesh_file_error(path) if comm.rank == 0 else None, root=0)
    if error is not None:
        raise ValueError(
            f"load_tbar_mesh: {error}. Accepted: a named mesh ({', '.join(TBAR_MESHES)}) or "
            "an XDMF file written by write_mesh_with_tags"
        )
    return _read_mesh_with_tags(comm, path)
