"""The screw pile: its geometry and its gmsh mesh (soil and air around a rigid pile).

A screw pile is a closed shaft (flat or conical tip) carrying one or more helical plates,
wished in place in a soil cylinder with an air layer above the ground for heave. The pile
is a void: its surface is a boundary of the mesh, where the rigid pile is imposed as a
boundary condition on its facets. Every cell is a P2 parent (linear tetrahedron), split
into 8 children by the displacement space.

* :class:`PileGeometry`: the dimensions, validated on construction (a :class:`ValueError`
  names the parameter before any meshing), with the derived levels (tip, helices, zone
  planes) and the tag ids (:meth:`PileGeometry.tags`).
* :func:`create_pile_mesh`: the gmsh model (OCC kernel: stacked soil and air cylinders
  minus the pile, fragmented so the zone planes lie on mesh facets), refined at the helix
  edges and the shaft, handed to DOLFINx with cell and facet tags.
* :func:`straddling_cells` / :func:`check_zone_planes`: cells crossing a horizontal plane
  (none may cross the zone planes of the zoned moving mesh).
* :func:`cell_quality`: minimum dihedral angle and maximum aspect ratio of the cells.
* :func:`load_pile_mesh` reads the committed copies ``pile_<name>.xdmf`` in
  :data:`~fenicsx_mpm.meshes.MESH_DIR` (package data), written by ``meshes/pile.py``
  (:data:`PILE_MESHES`).

Coordinates: the axis of the pile is ``z`` (up), the ground is ``z = 0``, the tip's
lowest point is at ``z = -embedment``. Helix ``k`` (``k = 0`` the lowest) is a
right-handed single turn: its mid-surface is the helicoid ``z = z_k + p θ / 2π`` for
``r_s ≤ r ≤ R``, ``0 ≤ θ ≤ 2π`` (``θ`` from the ``x`` axis), and the plate spans
``t`` vertically about it, so its volume is exactly ``t π (R² − r_s²)`` and its thickness
normal to the plate is ``t cos α`` with ``tan α = p / (2π r)``. With ``p = 0`` it is a
flat annular disc.
"""

import itertools
import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.mesh

from fenicsx_mpm.meshes import (
    MESH_DIR,
    _generate,
    _mesh_file_error,
    _read_mesh_with_tags,
    check_cells,
)

__all__ = [
    "PILE_AIR",
    "PILE_BASE",
    "PILE_GROUND",
    "PILE_HELIX",
    "PILE_MESHES",
    "PILE_SHAFT",
    "PILE_SOIL",
    "PILE_TIP",
    "PILE_TOP",
    "PILE_WALL",
    "PILE_ZONE_LOWER",
    "PILE_ZONE_UPPER",
    "PileGeometry",
    "cell_quality",
    "check_zone_planes",
    "create_pile_mesh",
    "load_pile_mesh",
    "mesh_file_geometry",
    "straddling_cells",
]

PILE_SOIL: int = 1
"""Cell tag of the soil (``z < 0``)."""
PILE_AIR: int = 2
"""Cell tag of the air layer above the ground (a material region without particles)."""
PILE_SHAFT: int = 3
"""Facet tag of the shaft's cylindrical surface (in the soil and in the air)."""
PILE_TIP: int = 4
"""Facet tag of the closed tip (the flat end disc or the cone)."""
PILE_GROUND: int = 5
"""Facet tag of the ground ``z = 0`` (interior facets between soil and air)."""
PILE_WALL: int = 6
"""Facet tag of the outer wall ``r = soil_radius`` (soil and air)."""
PILE_BASE: int = 7
"""Facet tag of the base of the soil."""
PILE_TOP: int = 8
"""Facet tag of the top of the air layer."""
PILE_ZONE_LOWER: int = 9
"""Facet tag of the lower zone plane ``z = z_a`` (interior facets)."""
PILE_ZONE_UPPER: int = 10
"""Facet tag of the upper zone plane ``z = z_b`` (interior facets)."""
PILE_HELIX: int = 11
"""Facet tag of the lowest helix; helix ``k`` (``k = 0`` the lowest) has ``PILE_HELIX + k``.
A helix's facets are its two faces, its rim ``r = R`` and its two end faces."""

_PILE_NAMES = {
    PILE_SOIL: "soil",
    PILE_AIR: "air",
    PILE_SHAFT: "shaft",
    PILE_TIP: "tip",
    PILE_GROUND: "ground",
    PILE_WALL: "wall",
    PILE_BASE: "base",
    PILE_TOP: "top",
    PILE_ZONE_LOWER: "zone_lower",
    PILE_ZONE_UPPER: "zone_upper",
}

_HELIX_POINTS = 65
"""Points per turn of the spline that carries a helical sweep (the plate's faces then lie
within 2e-5 of the exact helicoids and its end faces within 1e-5 rad of ``θ = 0, 2π`` for
the default dimensions)."""


@dataclass(frozen=True)
class PileGeometry:
    """Dimensions of a screw pile wished in place in a soil cylinder with an air layer.

    Lengths are in any consistent unit; the defaults (dimensionless) are the committed
    ``small`` mesh: one helix of radius 0.25 on a shaft of radius 0.1.

    Attributes:
        shaft_radius: ``r_s``, radius of the shaft.
        tip: ``"flat"`` (the shaft ends in a disc) or ``"cone"``.
        cone_angle: Full apex angle of the conical tip in degrees (``0 < angle < 180``); the
            cone is ``r_s / tan(angle / 2)`` high.
        num_helices: Number of helical plates (``0``: a plain shaft with its tip).
        helix_radius: ``R``, outer radius of the plates.
        plate_thickness: ``t``, vertical thickness of the plates.
        pitch: ``p``, rise of a plate over its one turn (``0``: a flat disc; else ``p > t``).
        helix_offset: Height of the lowest point of the lowest plate above the tip's lowest
            point (above the cone).
        helix_spacing: Vertical distance between the lowest points of consecutive plates
            (``> p + t``: plates do not overlap).
        embedment: Depth of the tip's lowest point below the ground (> 0; every plate
            must be below the ground too).
        soil_radius: Radius of the soil (and air) cylinder.
        soil_depth: Depth of soil below the tip's lowest point.
        air_height: Height of the air layer above the ground.
        zone_below: Distance of the lower zone plane ``z_a`` below the tip's lowest point.
        zone_above: Distance of the upper zone plane ``z_b`` above the top of the highest
            plate, or of the tip for a plain shaft (in the soil or in the air).
        size_helix: Element size at the plate edges.
        size_shaft: Element size at the shaft and the tip.
        size_far: Element size far from the pile.
        size_gradient: Growth of the element size per unit distance from the pile.
        size_faces: Element size on the plates' faces (``0``: not refined there, the size
            then grows from the edges and the shaft).

    Raises:
        ValueError: On construction, naming the first bad parameter: a non-positive or
            non-finite dimension or size, a helix narrower than the shaft or wider than
            the soil, ``0 < p ≤ t``, a helix overlapping the tip or the next helix, a helix
            at or above the ground, a zone plane not inside the soil and air or within
            ``size_helix`` of the ground, the base or the top (slivers of cells).
    """

    shaft_radius: float = 0.1
    tip: str = "cone"
    cone_angle: float = 90.0
    num_helices: int = 1
    helix_radius: float = 0.25
    plate_thickness: float = 0.02
    pitch: float = 0.1
    helix_offset: float = 0.15
    helix_spacing: float = 0.5
    embedment: float = 0.6
    soil_radius: float = 1.0
    soil_depth: float = 0.6
    air_height: float = 0.2
    zone_below: float = 0.15
    zone_above: float = 0.1
    size_helix: float = 0.025
    size_shaft: float = 0.07
    size_far: float = 0.4
    size_gradient: float = 0.8
    size_faces: float = 0.0

    def __post_init__(self) -> None:
        self._validate()

    def _refuse(self, name: str, why: str) -> None:
        raise ValueError(f"PileGeometry: {name} = {getattr(self, name)!r}: {why}")

    def _validate(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name == "tip":
                if value not in ("flat", "cone"):
                    self._refuse("tip", "must be 'flat' or 'cone'")
            elif isinstance(value, bool) or not isinstance(value, int | float):
                self._refuse(f.name, "must be a number")
            elif not math.isfinite(value):
                self._refuse(f.name, "must be finite")
            elif f.name == "pitch":
                if value < 0:
                    self._refuse("pitch", "must be ≥ 0 (0 is a flat disc)")
            elif f.name == "size_faces":
                if value < 0:
                    self._refuse("size_faces", "must be ≥ 0 (0: not refined)")
            elif f.name == "num_helices":
                if value != int(value) or value < 0:
                    self._refuse("num_helices", "must be an integer ≥ 0 (0: a plain shaft)")
            elif not value > 0:
                self._refuse(f.name, "must be positive")
        if not self.cone_angle < 180.0:
            self._refuse("cone_angle", "must be below 180 degrees")
        if not self.shaft_radius < self.soil_radius:
            self._refuse("shaft_radius", f"the shaft is wider than the soil ({self.soil_radius})")
        plates = self.num_helices > 0  # a plain shaft's plate dimensions are unused
        if plates and not self.helix_radius > self.shaft_radius:
            self._refuse("helix_radius", f"must exceed shaft_radius = {self.shaft_radius}")
        if plates and not self.helix_radius < self.soil_radius:
            self._refuse("helix_radius", f"the helix is wider than the soil ({self.soil_radius})")
        if plates and self.pitch > 0 and not self.pitch > self.plate_thickness:
            self._refuse("pitch", f"must exceed plate_thickness = {self.plate_thickness} (or be 0)")
        if self.num_helices > 0 and not self.helix_offset > self.tip_height:
            self._refuse(
                "helix_offset", f"the lowest helix overlaps the tip ({self.tip_height:.6g} high)"
            )
        if self.num_helices > 1 and not self.helix_spacing > self.pitch + self.plate_thickness:
            self._refuse(
                "helix_spacing",
                f"the helices overlap (each spans pitch + plate_thickness = "
                f"{self.pitch + self.plate_thickness:.6g} vertically)",
            )
        if not self.helix_top < 0.0:
            self._refuse(
                "embedment",
                f"the {'top helix' if self.num_helices else 'tip'} reaches z = "
                f"{self.helix_top:.6g}, above the ground z = 0",
            )
        margin = self.size_helix  # the zone planes must not make slivers of cells
        z_a, z_b = self.zone_planes()
        if not z_a > self.z_base + margin:
            self._refuse(
                "zone_below",
                f"z_a = {z_a:.6g} is not above the base z = {self.z_base:.6g} by size_helix",
            )
        if not z_b < self.z_top - margin:
            self._refuse(
                "zone_above",
                f"z_b = {z_b:.6g} is not below the top of the air z = {self.z_top:.6g} by "
                "size_helix",
            )
        if abs(z_b) < margin:
            self._refuse("zone_above", f"z_b = {z_b:.6g} is within size_helix of the ground z = 0")

    @property
    def tip_height(self) -> float:
        """Height of the tip: 0 for a flat tip, ``r_s / tan(cone_angle / 2)`` for a cone."""
        if self.tip == "flat":
            return 0.0
        return self.shaft_radius / math.tan(math.radians(self.cone_angle) / 2)

    @property
    def z_tip(self) -> float:
        """Level of the tip's lowest point (``-embedment``)."""
        return -float(self.embedment)

    @property
    def z_base(self) -> float:
        """Level of the base of the soil."""
        return self.z_tip - self.soil_depth

    @property
    def z_top(self) -> float:
        """Level of the top of the air layer."""
        return float(self.air_height)

    def helix_bottoms(self) -> list[float]:
        """Level of the lowest point of each plate, the lowest plate first."""
        start = self.z_tip + self.helix_offset
        return [start + k * self.helix_spacing for k in range(int(self.num_helices))]

    @property
    def helix_top(self) -> float:
        """Level of the highest point of the highest plate (a plain shaft: the tip's top)."""
        if not self.num_helices:
            return self.z_tip + self.tip_height
        return self.helix_bottoms()[-1] + self.pitch + self.plate_thickness

    def zone_planes(self) -> tuple[float, float]:
        """The levels ``(z_a, z_b)`` of the zone planes, on which mesh facets lie.

        ``z_a`` is ``zone_below`` under the tip (bottom of the structure zone, top of the
        compressing zone); ``z_b`` is ``zone_above`` over the highest plate (top of the
        structure zone, bottom of the extending zone).
        """
        return self.z_tip - self.zone_below, self.helix_top + self.zone_above

    def tags(self) -> dict[str, int]:
        """Tag ids by name: ``soil`` and ``air`` (cells), then the facets and ``helix_<k>``."""
        names = {name: tag for tag, name in _PILE_NAMES.items()}
        for k in range(int(self.num_helices)):
            names[f"helix_{k}"] = PILE_HELIX + k
        return names

    def replace(self, **changes) -> "PileGeometry":
        """A copy with some dimensions changed (validated)."""
        return PileGeometry(**{**asdict(self), **changes})


PILE_MESHES: dict[str, PileGeometry] = {
    "small": PileGeometry(),
    "fine": PileGeometry(size_helix=0.0125, size_shaft=0.035),
    "finer": PileGeometry(size_helix=0.00625, size_shaft=0.0175),
    "paper": PileGeometry(size_helix=0.003, size_faces=0.00625, size_shaft=0.00875),
}
"""Named pile meshes: ``small`` (committed, the default), ``fine`` and ``finer`` (twice and
four times as fine at the helix edges and the shaft), and ``paper`` (the plates' faces
refined too, their edges eight times as fine as ``small``'s: the demo's ``--paper``). All
but ``small`` are made on request by ``meshes/pile.py --name NAME``, or meshed by the demo
when missing."""


def _add_pile(gmsh, g: PileGeometry) -> list[tuple[int, int]]:
    """Add the pile (shaft, tip and plates fused into one volume) to the OCC model."""
    occ = gmsh.model.occ
    r_s, t = g.shaft_radius, g.plate_thickness
    # The shaft runs out through the top of the air so that no face of the cut coincides.
    z_start = g.z_tip + g.tip_height
    shaft = occ.addCylinder(0, 0, z_start, 0, 0, g.z_top + g.size_far - z_start, r_s)
    parts = []
    if g.tip == "cone":
        parts.append((3, occ.addCone(0, 0, g.z_tip, 0, 0, g.tip_height, 0.0, r_s)))
    # OCC puts the seam of a cylinder or cone at θ = 0, where the plates' end faces are:
    # turned half a turn, it crosses each plate once instead of making slivers beside them.
    occ.rotate([(3, shaft), *parts], 0, 0, 0, 0, 0, 1, math.pi)
    # Plates start inside the shaft (r_s / 2) so the fuse cuts them cleanly at r = r_s.
    r_in, r_out = 0.5 * r_s, g.helix_radius
    for z0 in g.helix_bottoms():
        if g.pitch == 0.0:
            parts.append((3, occ.addCylinder(0, 0, z0, 0, 0, t, r_out)))
            continue
        # Sweep the radial rectangle along a helix: with Frenet's frame the profile turns
        # about the axis as it rises, which is exactly the helical motion.
        rise = g.pitch / (2 * math.pi)
        r_path = 0.5 * (r_in + r_out)
        angles = np.linspace(0.0, 2 * math.pi, _HELIX_POINTS)
        points = [
            occ.addPoint(r_path * math.cos(a), r_path * math.sin(a), z0 + t / 2 + rise * a)
            for a in angles
        ]
        # The helix's own tangents at every point: without them the spline's end tangents
        # turn the last end face by 1e-3 rad.
        tangents = np.column_stack(
            [-r_path * np.sin(angles), r_path * np.cos(angles), np.full_like(angles, rise)]
        )
        wire = occ.addWire([occ.addSpline(points, tangents=tangents.ravel().tolist())])
        corners = [(r_in, z0), (r_out, z0), (r_out, z0 + t), (r_in, z0 + t)]
        q = [occ.addPoint(x, 0.0, z) for x, z in corners]
        loop = occ.addCurveLoop([occ.addLine(q[i], q[(i + 1) % 4]) for i in range(4)])
        profile = occ.addPlaneSurface([loop])
        swept = occ.addPipe([(2, profile)], wire, "Frenet")
        parts.extend(d for d in swept if d[0] == 3)
        occ.remove([(2, profile)], recursive=True)
        occ.remove([(1, wire)], recursive=True)
    if not parts:  # a plain shaft with a flat tip
        return [(3, shaft)]
    pile, _ = occ.fuse([(3, shaft)], parts)
    if len(pile) != 1:
        raise RuntimeError(f"pile mesh: the OCC fuse gave {len(pile)} volumes, expected 1")
    return pile


def _sample_surface(gmsh, surface: int, n: int = 9) -> np.ndarray:
    """Points of a surface (its underlying surface over its parameter box), ``shape=(n², 3)``."""
    lo, hi = gmsh.model.getParametrizationBounds(2, surface)
    u, v = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    uv = np.column_stack([u.ravel(), v.ravel()]).ravel()
    return np.asarray(gmsh.model.getValue(2, surface, uv)).reshape(-1, 3)


def _classify_surface(gmsh, surface: int, g: PileGeometry) -> int:
    """The facet tag of one surface of the model, from points on it."""
    x = _sample_surface(gmsh, surface)
    r, z = np.hypot(x[:, 0], x[:, 1]), x[:, 2]
    tol = 1e-3 * g.shaft_radius  # the swept plates are within 3e-5 of exact
    z_a, z_b = g.zone_planes()

    def near(values, level):
        return bool(np.all(np.abs(values - level) < tol))

    if np.ptp(z) < tol:
        for level, tag in (
            (g.z_base, PILE_BASE),
            (g.z_top, PILE_TOP),
            (0.0, PILE_GROUND),
            (z_a, PILE_ZONE_LOWER),
            (z_b, PILE_ZONE_UPPER),
        ):
            if near(z, level):
                return tag
        if g.tip == "flat" and near(z, g.z_tip):
            return PILE_TIP
    elif near(r, g.soil_radius):
        return PILE_WALL
    elif near(r, g.shaft_radius):
        return PILE_SHAFT
    elif g.tip == "cone" and z.max() < g.z_tip + g.tip_height + tol:
        return PILE_TIP
    for k, bottom in enumerate(g.helix_bottoms()):
        top = bottom + g.pitch + g.plate_thickness
        if z.min() > bottom - tol and z.max() < top + tol:
            return PILE_HELIX + k
    raise RuntimeError(
        f"pile mesh: surface {surface} (r in [{r.min():.6g}, {r.max():.6g}], z in "
        f"[{z.min():.6g}, {z.max():.6g}]) is no part of the model"
    )


def _build_pile_model(gmsh, g: PileGeometry) -> None:
    """Add the pile model, its physical groups and its size field to the current model."""
    occ = gmsh.model.occ
    pile = _add_pile(gmsh, g)
    # Stacked cylinders: their interfaces are the ground and the zone planes, so every cell
    # lies on one side of each.
    levels = sorted({g.z_base, *g.zone_planes(), 0.0, g.z_top})
    slabs = [
        (3, occ.addCylinder(0, 0, lo, 0, 0, hi - lo, g.soil_radius))
        for lo, hi in itertools.pairwise(levels)
    ]
    pieces, _ = occ.cut(slabs, pile)
    volumes, _ = occ.fragment(pieces[:1], pieces[1:])
    occ.synchronize()
    if len(volumes) != len(slabs):
        raise RuntimeError(f"pile mesh: {len(volumes)} volumes, expected {len(slabs)}")

    cells: dict[int, list[int]] = {PILE_SOIL: [], PILE_AIR: []}
    for _, v in volumes:
        cells[PILE_SOIL if occ.getCenterOfMass(3, v)[2] < 0 else PILE_AIR].append(v)
    groups: dict[int, list[int]] = {tag: [] for tag in g.tags().values() if tag not in cells}
    for _, s in gmsh.model.getEntities(2):
        groups[_classify_surface(gmsh, s, g)].append(s)
    names = {tag: name for name, tag in g.tags().items()}
    for tag, tagged in {**cells, **groups}.items():
        if not tagged:
            raise RuntimeError(f"pile mesh: no entity classified as {names[tag]}")
        gmsh.model.addPhysicalGroup(3 if tag in cells else 2, tagged, tag, name=names[tag])

    # Size: fine at the plate edges and at the shaft, growing linearly with the distance.
    field = gmsh.model.mesh.field
    helix_surfaces = [(2, s) for k in range(int(g.num_helices)) for s in groups[PILE_HELIX + k]]
    edges = sorted(
        {c for _, c in gmsh.model.getBoundary(helix_surfaces, combined=False, oriented=False)}
    )
    pile_surfaces = groups[PILE_SHAFT] + groups[PILE_TIP]
    span = g.z_top - g.z_base
    thresholds = []
    faces = [s for _, s in helix_surfaces] if g.size_faces > 0 else []
    for kind, entities, size, reach in (
        ("CurvesList", edges, g.size_helix, 2 * math.pi * g.helix_radius),
        ("SurfacesList", pile_surfaces, g.size_shaft, max(span, 2 * math.pi * g.shaft_radius)),
        ("SurfacesList", faces, g.size_faces, 2 * math.pi * g.helix_radius),
    ):
        if not entities:  # no plate edges (a plain shaft), or the faces not refined
            continue
        distance = field.add("Distance")
        field.setNumbers(distance, kind, entities)
        field.setNumber(distance, "Sampling", math.ceil(2 * reach / size))
        threshold = field.add("Threshold")
        field.setNumber(threshold, "InField", distance)
        field.setNumber(threshold, "SizeMin", size)
        field.setNumber(threshold, "SizeMax", g.size_far)
        field.setNumber(threshold, "DistMin", 0.0)
        field.setNumber(threshold, "DistMax", max(g.size_far - size, 0.0) / g.size_gradient)
        thresholds.append(threshold)
    smallest = field.add("Min")
    field.setNumbers(smallest, "FieldsList", thresholds)
    field.setAsBackgroundMesh(smallest)
    for option, value in (
        ("Mesh.MeshSizeExtendFromBoundary", 0),
        ("Mesh.MeshSizeFromPoints", 0),
        ("Mesh.MeshSizeFromCurvature", 0),
        ("Mesh.MeshSizeMax", g.size_far),
        ("Mesh.Optimize", 1),
        # Netgen's optimiser on the small mesh: min dihedral angle 9° → 16°, mean aspect
        # ratio 1.85 → 1.66.
        ("Mesh.OptimizeNetgen", 1),
    ):
        gmsh.option.setNumber(option, value)


def create_pile_mesh(
    comm: MPI.Comm,
    geometry: PileGeometry | None = None,
    *,
    rank: int = 0,
    verbose: bool = False,
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags, dolfinx.mesh.MeshTags]:
    """Mesh the soil and air around a screw pile with gmsh.

    The soil cylinder ``z_base ≤ z ≤ 0`` and the air cylinder ``0 ≤ z ≤ air_height``
    (radius ``soil_radius``) are cut at the zone planes ``z_a``, ``z_b``
    (:meth:`PileGeometry.zone_planes`) into stacked cylinders, the pile is cut out of them
    and the pieces are fragmented: the ground and the zone planes are then unions of mesh
    facets and no cell crosses them. The element size is ``size_helix`` at the plate
    edges and ``size_shaft`` at the shaft and tip, growing by ``size_gradient`` per unit
    distance up to ``size_far``. The mesh is checked for degenerate and inverted cells
    and for cells crossing the zone planes.

    Args:
        comm: Communicator of the mesh.
        geometry: The dimensions (default :class:`PileGeometry` ``()``, the ``small`` mesh).
        rank: Rank on which gmsh builds the model.
        verbose: Let gmsh print its progress.

    Returns:
        ``(msh, cell_tags, facet_tags)``: the mesh of linear tetrahedra (P2 parents), cells
        tagged :data:`PILE_SOIL` and :data:`PILE_AIR`, facets tagged with the ids of
        :meth:`PileGeometry.tags` (pile parts, ground, wall, base, top, zone planes).

    Raises:
        RuntimeError: If gmsh's geometry is not the expected one.
        ValueError: If the mesh has degenerate or inverted cells or cells crossing a zone
            plane.
    """
    g = PileGeometry() if geometry is None else geometry
    msh, cell_tags, facet_tags = _generate(comm, rank, verbose, lambda gm: _build_pile_model(gm, g))
    check_cells(msh, "create_pile_mesh")
    check_zone_planes(msh, g.zone_planes(), user="create_pile_mesh")
    return msh, cell_tags, facet_tags


def straddling_cells(msh: dolfinx.mesh.Mesh, z: float, *, tol: float | None = None) -> np.ndarray:
    """The owned cells that cross the horizontal plane at level ``z``.

    A cell crosses the plane when one of its vertices is more than ``tol`` below it and
    another more than ``tol`` above it; a cell with a face (or an edge, a vertex) on the
    plane and the rest on one side does not.

    Args:
        msh: A mesh with affine geometry, in its current geometry.
        z: Level of the plane.
        tol: Tolerance on the vertex levels (default ``1e-9`` times the mesh's height).

    Returns:
        Local indices of the crossing cells on this rank, sorted, int32.
    """
    tdim = msh.topology.dim
    num_owned = msh.topology.index_map(tdim).size_local
    vertex_z = msh.geometry.x[msh.geometry.dofmaps[0][:num_owned], 2]
    if tol is None:
        low = msh.comm.allreduce(float(msh.geometry.x[:, 2].min(initial=np.inf)), op=MPI.MIN)
        high = msh.comm.allreduce(float(msh.geometry.x[:, 2].max(initial=-np.inf)), op=MPI.MAX)
        tol = 1e-9 * (high - low)
    below = np.any(vertex_z < z - tol, axis=1)
    above = np.any(vertex_z > z + tol, axis=1)
    return np.flatnonzero(below & above).astype(np.int32)


def check_zone_planes(
    msh: dolfinx.mesh.Mesh,
    planes: tuple[float, ...],
    *,
    tol: float | None = None,
    user: str = "check_zone_planes",
) -> None:
    """Refuse a mesh in which a cell crosses one of the horizontal ``planes`` (collective).

    Args:
        msh: The mesh.
        planes: Levels of the planes (e.g. :meth:`PileGeometry.zone_planes`).
        tol: Tolerance of :func:`straddling_cells`.
        user: Who needs the mesh, for the message.

    Raises:
        ValueError: Naming the plane, how many cells cross it and the first one's midpoint.
    """
    for z in planes:
        crossing = straddling_cells(msh, z, tol=tol)
        count = msh.comm.allreduce(int(crossing.size), op=MPI.SUM)
        if count:
            found = msh.comm.allgather(
                msh.geometry.x[msh.geometry.dofmaps[0][crossing[0]]].mean(axis=0).tolist()
                if crossing.size
                else None
            )
            first = next(f for f in found if f is not None)
            raise ValueError(
                f"{user}: {count} cells cross the plane z = {z:.9g}, the first at "
                f"{np.round(first, 6).tolist()}"
            )


def cell_quality(msh: dolfinx.mesh.Mesh) -> dict[str, float]:
    """Shape measures of the tetrahedra over all ranks (collective).

    * dihedral angles between the faces of each cell (a regular tetrahedron has
      ``arccos(1/3) = 70.53°`` at every edge; slivers have angles near 0° and 180°);
    * aspect ratio: longest edge over ``2√6`` times the inradius (1 for a regular
      tetrahedron, large for needles, caps and slivers).

    Args:
        msh: A tetrahedral mesh with affine geometry.

    Returns:
        ``{"min_dihedral_deg", "max_dihedral_deg", "max_aspect_ratio",
        "mean_aspect_ratio", "num_cells"}``.
    """
    num_owned = msh.topology.index_map(msh.topology.dim).size_local
    v = msh.geometry.x[msh.geometry.dofmaps[0][:num_owned]]  # (n, 4, 3)
    normals, areas = [], []
    for i in range(4):
        a, b, c = (v[:, j] for j in range(4) if j != i)
        n = np.cross(b - a, c - a)
        outward = np.einsum("ni,ni->n", n, a - v[:, i]) > 0  # away from the opposite vertex
        n = np.where(outward[:, None], n, -n)
        area = np.linalg.norm(n, axis=1)
        normals.append(n / area[:, None])
        areas.append(area / 2)
    angles = np.array(
        [
            np.arccos(np.clip(-np.einsum("ni,ni->n", normals[i], normals[j]), -1.0, 1.0))
            for i in range(4)
            for j in range(i + 1, 4)
        ]
    )
    volume = np.abs(np.linalg.det(v[:, 1:] - v[:, :1])) / 6.0
    inradius = 3.0 * volume / np.sum(areas, axis=0)
    longest = np.max(
        [np.linalg.norm(v[:, i] - v[:, j], axis=1) for i in range(4) for j in range(i + 1, 4)],
        axis=0,
    )
    aspect = longest / (2.0 * math.sqrt(6.0) * inradius)
    comm = msh.comm
    num = comm.allreduce(num_owned, op=MPI.SUM)
    return {
        "min_dihedral_deg": math.degrees(comm.allreduce(float(angles.min(initial=np.pi)), MPI.MIN)),
        "max_dihedral_deg": math.degrees(comm.allreduce(float(angles.max(initial=0.0)), MPI.MAX)),
        "max_aspect_ratio": comm.allreduce(float(aspect.max(initial=0.0)), op=MPI.MAX),
        "mean_aspect_ratio": comm.allreduce(float(aspect.sum()), op=MPI.SUM) / num,
        "num_cells": num,
    }


def mesh_file_geometry(path: str | Path) -> "PileGeometry | None":
    """The geometry a mesh file was made for, from the JSON ``meshes/pile.py`` writes beside it.

    Returns:
        The :class:`PileGeometry` recorded in ``<path>.json``, or ``None`` if there is no
        such file or it records no geometry (a mesh made some other way).

    Raises:
        ValueError: If the JSON is unreadable or its geometry is not a valid pile.
    """
    side = Path(path).with_suffix(".json")
    if not side.is_file():
        return None
    try:
        record = json.loads(side.read_text())
    except (OSError, ValueError) as err:
        raise ValueError(f"{str(side)!r} is not readable JSON ({err})") from err
    if not isinstance(record, dict) or not isinstance(record.get("geometry"), dict):
        return None
    known = {f.name for f in fields(PileGeometry)}
    unknown = sorted(set(record["geometry"]) - known)
    if unknown:
        raise ValueError(f"{str(side)!r} records unknown geometry fields {unknown}")
    return PileGeometry(**record["geometry"])


def load_pile_mesh(
    comm: MPI.Comm, name: str | Path = "small", *, generate: bool = False
) -> tuple[dolfinx.mesh.Mesh, dolfinx.mesh.MeshTags, dolfinx.mesh.MeshTags]:
    """Read a pile mesh with its tags.

    Args:
        comm: Communicator of the mesh.
        name: A named mesh of :data:`PILE_MESHES` (the file ``MESH_DIR/pile_<name>.xdmf``,
            of the geometry ``PILE_MESHES[name]``), or the path of an XDMF file written by
            :func:`~fenicsx_mpm.meshes.write_mesh_with_tags`.
        generate: For a named mesh whose file is missing, generate it with gmsh (not
            written) instead of raising.

    Returns:
        ``(msh, cell_tags, facet_tags)`` with the tag ids of :meth:`PileGeometry.tags`.

    Raises:
        ValueError: If the file is missing or is not a mesh of ``write_mesh_with_tags``
            (another format, grids or heavy data missing, unreadable), with the reason.
    """
    if isinstance(name, str) and name in PILE_MESHES:
        path = MESH_DIR / f"pile_{name}.xdmf"
        hint = f" (run meshes/pile.py --name {name}, or pass generate=True)"
        if generate and not comm.bcast(path.exists() if comm.rank == 0 else None, root=0):
            return create_pile_mesh(comm, PILE_MESHES[name])
    else:
        path, hint = Path(name), ""
    error = _mesh_file_error(path) if comm.rank == 0 else None
    error = comm.bcast(error, root=0)  # every rank refuses, none is left waiting in the read
    if error is None:
        try:
            return _read_mesh_with_tags(comm, path)
        except RuntimeError as err:  # e.g. truncated heavy data
            error = f"{str(path)!r} could not be read ({err})"
    accepted = ", ".join(sorted(PILE_MESHES))
    raise ValueError(
        f"load_pile_mesh: {error}{hint}. Accepted: a named mesh ({accepted}) or an XDMF "
        "file written by write_mesh_with_tags (grids 'mesh', 'cell_tags' and 'facet_tags', "
        "its .h5 file beside it)"
    )
