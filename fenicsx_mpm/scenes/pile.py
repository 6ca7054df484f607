"""The screw-pile installation scene: soil, installation, conditions, reports and estimates.

A screw pile (:mod:`fenicsx_mpm.pile_mesh`: a closed shaft with helical plates, wished in
place in a soil cylinder under an air layer) is turned and advanced into undrained clay.
The whole mesh turns with the pile, and along its axis the zoned moving mesh
(:class:`~fenicsx_mpm.motion.ZonedGrid`) advances the slab holding the helices and the tip
with it, compressing the soil below and extending the air above. The pile is rough: its
surface nodes follow its rigid motion (:func:`~fenicsx_mpm.boundary.prescribed_motion`),
the outer wall and the base are fixed, the ground is free.

Sign conventions: the pile is installed turning clockwise seen from above (a right-handed
helix advances downwards so), and :func:`pile_resultants` reports the **torque** that
drives it (positive in the sense of installation) and the **vertical force** that pushes
it down (positive: the pile must be pushed, "crowd"; negative: it pulls itself in and must
be held back, as when over-flighting).

The analytical decomposition (:func:`estimates`, weightless soil, pitch-matched
installation) is DESIGN's: the helix faces sliding along themselves carry
``T = 2 (2π/3) c_u (R³ − r_s³)`` and ``F = 2 c_u p (R − r_s)``, its rim ``2π R² t c_u``,
its leading edge bears ``N_edge c_u t (R − r_s)`` at the mean radius, the shaft
``2π r_s² L c_u cos β`` and ``2π r_s L c_u sin β`` with ``tan β = v / (ω r_s)``, and the
closed tip bears ``N_tip c_u π r_s²`` (and turns with ``(2π/3) c_u r_s³ / sin(ψ)``, ψ the
cone's half angle). The interface factor α scales every shear term.
"""

import math
from dataclasses import asdict, dataclass
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.fem

from fenicsx_mpm.boundary import DisplacementBC, fixed, prescribed_motion
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.io import MeshWriter, ParticleWriter
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.motion import RigidBodyMotion, ZonedGrid
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.pile_mesh import PileGeometry
from fenicsx_mpm.projection import project_dg0, project_p1
from fenicsx_mpm.scenes.pile_elastic import (
    face_resultants,
    face_traction_split,
    helix_face_groups,
)
from fenicsx_mpm.vtkhdf import MeshVTKHDFWriter, ParticleVTKHDFWriter

__all__ = [
    "N_EDGE",
    "N_TIP",
    "Installation",
    "PileParts",
    "PileWriter",
    "Soil",
    "estimates",
    "pile_bcs",
    "pile_body",
    "pile_grid",
    "soil_particles",
]

AXIS = np.array([0.0, 0.0, 1.0])
"""The pile's axis (up)."""
N_TIP = 9.0
"""Bearing factor of the closed tip (a deep circular footing, Skempton's 9)."""
N_EDGE = 11.94
"""Bearing factor of a helix's leading edge cutting the soil (a rough plate edge flowing
through the soil as a bar does: Randolph & Houlsby's 2π + 4√2)."""
GRAVITY = 1.0
"""Gravity (units of the unit weight: the particles' density is ``unit_weight``)."""


@dataclass(frozen=True)
class Soil:
    """Undrained clay: von Mises with ``c_u = c_u0 + k z`` at depth ``z`` (c_u = ρ_y/√2).

    Attributes:
        c_u: Undrained shear strength at the ground ``c_u0``.
        cu_gradient: Its increase per unit depth ``k``.
        E: Young's modulus.
        nu: Poisson's ratio (near 1/2 for undrained clay; use F̄).
        unit_weight: Unit weight γ (0: weightless), with the geostatic stress
            ``σ_v = −γ z``, ``σ_h = K0 σ_v`` set before the pile moves.
        K0: Coefficient of earth pressure at rest.
        alpha: Adhesion factor α ≤ 1: the layer of soil cells touching the pile has
            strength α c_u (1: a rough pile in uniform soil).

    Raises:
        ValueError: Naming the parameter, for values out of range.
    """

    c_u: float = 1.0
    cu_gradient: float = 0.0
    E: float = 500.0
    nu: float = 0.49
    unit_weight: float = 0.0
    K0: float = 1.0
    alpha: float = 1.0

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if not math.isfinite(value):
                raise ValueError(f"Soil: {name} must be finite, got {value!r}")
        if self.c_u < 0.0:
            raise ValueError(f"Soil: c_u must be ≥ 0, got {self.c_u}")
        if not self.E > 0.0:
            raise ValueError(f"Soil: E must be > 0, got {self.E}")
        if not -1.0 < self.nu < 0.5:
            raise ValueError(f"Soil: nu must be in (-1, 0.5), got {self.nu}")
        if self.unit_weight < 0.0 or not self.K0 > 0.0:
            raise ValueError(f"Soil: unit_weight ≥ 0 and K0 > 0, got {self.unit_weight}, {self.K0}")
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"Soil: alpha must be in (0, 1], got {self.alpha}")

    def c_u_at(self, depth):
        """Strength at ``depth`` below the ground (array or number)."""
        return self.c_u + self.cu_gradient * np.asarray(depth)

    def check_depth(self, depth: float) -> None:
        """Refuse a soil whose strength is not positive down to ``depth``."""
        for z in (0.0, depth):
            if not self.c_u_at(z) > 0.0:
                raise ValueError(
                    f"Soil: c_u + cu_gradient · z = {float(self.c_u_at(z)):g} at depth {z:g}: "
                    "the strength must be positive at every depth of the soil"
                )

    @property
    def reference_strength(self) -> float:
        """The material's ρ_y: √2 max(c_u0, |k|); particles carry c_u(z) as a multiple of it."""
        return math.sqrt(2.0) * max(self.c_u, abs(self.cu_gradient), 1e-300)

    def material(self) -> HenckyVonMises:
        """The clay (particles scale its strength to their depth)."""
        return HenckyVonMises(E=self.E, nu=self.nu, rho_y=self.reference_strength)


@dataclass(frozen=True)
class Installation:
    """How the pile is installed.

    The pile turns at a constant rate and advances at ``advance_ratio``; optionally it first
    turns by ``first_rotation`` at ``first_advance_ratio`` (for example 0: turned in place
    until the soil at the plates yields, then advanced). The vertical force of a
    pitch-matched helix depends on that history (``demos/SCREW_PILE.md`` §4.3).

    Attributes:
        rotation: Total rotation (rad, > 0), the first stage included.
        dtheta: Rotation of a nominal load step (rad, > 0).
        advance_ratio: AR = advance per revolution / pitch (1 pitch-matched, < 1
            over-flighting, > 1 under-flighting); ignored if ``advance_per_rev`` is given.
        advance_per_rev: The advance per revolution directly (a pile without a helix), or
            ``None``.
        first_rotation: Rotation of the first stage (rad, ≥ 0; 0: none). A first stage
            beyond ``rotation`` is the whole run (one piece of a run continued later).
        first_advance_ratio: The first stage's advance per revolution / pitch.

    Raises:
        ValueError: Naming the parameter.
    """

    rotation: float = 0.5
    dtheta: float = 0.02
    advance_ratio: float = 1.0
    advance_per_rev: float | None = None
    first_rotation: float = 0.0
    first_advance_ratio: float = 0.0

    def __post_init__(self) -> None:
        for name in ("rotation", "dtheta"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"Installation: {name} must be finite and > 0, got {value!r}")
        for name in ("advance_ratio", "first_advance_ratio"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"Installation: {name} must be ≥ 0, got {value}")
        if self.advance_per_rev is not None and not (
            math.isfinite(self.advance_per_rev) and self.advance_per_rev >= 0.0
        ):
            raise ValueError(
                f"Installation: advance_per_rev must be ≥ 0, got {self.advance_per_rev}"
            )
        if not (math.isfinite(self.first_rotation) and self.first_rotation >= 0.0):
            raise ValueError(
                f"Installation: first_rotation must be finite and ≥ 0, got {self.first_rotation!r}"
            )

    def in_first_stage(self, rotation: float) -> bool:
        """Whether the pile, turned by ``rotation``, is still in (or ending) the first stage.

        A step that ends on the stage's end belongs to it.
        """
        return self.first_rotation > 0 and rotation <= self.first_rotation * (1.0 + 1e-12)

    def _stage_advance_per_rev(self, geometry: PileGeometry, first: bool) -> float:
        if first:
            return self.first_advance_ratio * geometry.pitch
        if self.advance_per_rev is not None:
            return float(self.advance_per_rev)
        return self.advance_ratio * geometry.pitch

    def advance_per_revolution(
        self, geometry: PileGeometry, rotation: float | None = None
    ) -> float:
        """The advance per revolution of the main stage, or of the stage at ``rotation``."""
        first = rotation is not None and self.in_first_stage(rotation)
        return self._stage_advance_per_rev(geometry, first)

    def advance(self, geometry: PileGeometry, rotation: float | None = None) -> float:
        """The pile's advance after ``rotation`` (default: the whole installation)."""
        rot = self.rotation if rotation is None else rotation
        first = min(rot, self.first_rotation)
        return (
            self._stage_advance_per_rev(geometry, True) * first
            + self._stage_advance_per_rev(geometry, False) * (rot - first)
        ) / (2.0 * math.pi)

    def advance_per_step(self, geometry: PileGeometry, rotation: float) -> float:
        """The advance per nominal step of the step that starts at ``rotation``."""
        starts_first = self.first_rotation > 0 and rotation < self.first_rotation * (1 - 1e-12)
        return self._stage_advance_per_rev(geometry, starts_first) * self.dtheta / (2 * math.pi)

    @property
    def steps(self) -> float:
        """The installation in nominal load steps."""
        return self.rotation / self.dtheta

    @property
    def stage_ends(self) -> list[float]:
        """Where each stage ends, in nominal load steps."""
        inside = 0.0 < self.first_rotation < self.rotation
        first = [self.first_rotation / self.dtheta] if inside else []
        return [*first, self.steps]


def check_installation(
    geometry: PileGeometry, soil: Soil, installation: Installation, max_compression: float
) -> None:
    """Refuse, before any meshing or solving, an installation the mesh cannot take.

    Raises:
        ValueError: If the advance would squeeze the compressing zone below the pile by
            more than ``max_compression`` of its length, or the soil's strength is not
            positive down to the base.
    """
    z_a, _ = geometry.zone_planes()
    zone = z_a - geometry.z_base
    advance = installation.advance(geometry)
    if advance > max_compression * zone:
        raise ValueError(
            f"the advance {advance:.4g} (advance per revolution "
            f"{installation.advance_per_revolution(geometry):.4g} over "
            f"{installation.rotation:.4g} rad) would squeeze the compressing zone below the "
            f"pile ({zone:.4g} long) by more than max_compression = {max_compression:g}: "
            "turn less, advance less, or mesh deeper soil"
        )
    soil.check_depth(-geometry.z_base)


def pile_body(geometry: PileGeometry, installation: Installation) -> RigidBodyMotion:
    """The pile's motion per nominal step, as it starts.

    It turns clockwise from above and advances downwards; ``set_stage`` changes the advance
    between stages.
    """
    advance = installation.advance_per_step(geometry, 0.0)
    return RigidBodyMotion(
        AXIS,
        (0.0, 0.0, 0.0),
        angle_per_step=-installation.dtheta,
        translation_per_step=(0.0, 0.0, -advance),
        name="pile",
    )


def set_stage(
    body: RigidBodyMotion, geometry: PileGeometry, installation: Installation, rotation: float
) -> None:
    """Give ``body`` the advance of the stage whose next step starts at ``rotation``."""
    body.translation_per_step = (0.0, 0.0, -installation.advance_per_step(geometry, rotation))


def pile_grid(geometry: PileGeometry, body: RigidBodyMotion, max_compression: float) -> ZonedGrid:
    """The zoned moving mesh: the slab between the zone planes moves with the pile."""
    return ZonedGrid(body, geometry.zone_planes(), max_compression=max_compression)


def _facets(facet_tags, tags) -> np.ndarray:
    return np.unique(np.concatenate([facet_tags.find(t) for t in tags])).astype(np.int32)


def pile_part_tags(geometry: PileGeometry) -> dict[str, int]:
    """Facet tag of each pile part: ``shaft``, ``helix_<k>``, ``tip``."""
    tags = geometry.tags()
    parts = {"shaft": tags["shaft"]}
    parts.update({f"helix_{k}": tags[f"helix_{k}"] for k in range(int(geometry.num_helices))})
    parts["tip"] = tags["tip"]
    return parts


def pile_bcs(
    V: dolfinx.fem.FunctionSpace, facet_tags, geometry: PileGeometry, body: RigidBodyMotion
) -> list[DisplacementBC]:
    """Wall and base fixed, the whole pile moving with ``body`` (``"pile"``)."""
    tags = geometry.tags()
    return [
        fixed(V, facet_tags.find(tags["wall"]), name="wall"),
        fixed(V, facet_tags.find(tags["base"]), name="base"),
        prescribed_motion(
            V, _facets(facet_tags, pile_part_tags(geometry).values()), body, name="pile"
        ),
    ]


class PileParts:
    """Each pile part's nodes, disjoint, for the torque and force of each part.

    A node on two parts counts for the tip, then a helix, then the shaft.

    Args:
        prob: The problem (its ``"pile"`` condition holds every part's nodes).
        facet_tags: The mesh's facet tags.
        geometry: The pile.
    """

    def __init__(self, prob, facet_tags, geometry: PileGeometry):
        owned = prob.V.dofmap.index_map.size_local
        parts = pile_part_tags(geometry)
        taken = np.zeros(0, dtype=np.int32)
        self.nodes: dict[str, np.ndarray] = {}
        for name in reversed(list(parts)):  # tip, helices (top down), shaft
            bc = prob.synchronise_bc(fixed(prob.V, facet_tags.find(parts[name]), name=name))
            mine = np.setdiff1d(bc.nodes, taken)
            taken = np.union1d(taken, bc.nodes)
            self.nodes[name] = mine[mine < owned]
        self.nodes = {name: self.nodes[name] for name in parts}  # in the parts' order
        self.comm = prob.comm
        self.pitch = float(geometry.pitch)
        # Each helix node's face, from where it starts (the grid's nodes at the start).
        x0 = prob.grid_nodes
        self.faces = {
            name: helix_face_groups(x0[nodes], geometry, int(name.split("_")[1]))
            for name, nodes in self.nodes.items()
            if name.startswith("helix_")
        }

    def resultants(self, prob) -> tuple[dict[str, float], dict[str, float]]:
        """Driving torque and downward force of each part, from the last converged step."""
        r = prob.last_out_of_balance.reshape(-1, 3)
        # The grid's nodes at the end of the step: they differ from where the pile's material
        # went only along the axis (the zoned grid turns with the pile), which leaves the
        # torque about the axis unchanged.
        x = prob.grid_nodes
        centre = next(bc for bc in prob.bcs if bc.name == "pile").reference_point()
        local = []
        for nodes in self.nodes.values():
            f = r[nodes]
            m = np.cross(x[nodes] - centre, f).sum(axis=0)
            local.append([-(m @ AXIS), -(f.sum(axis=0) @ AXIS)])
        total = self.comm.allreduce(np.array(local, dtype=np.float64).reshape(-1, 2), op=MPI.SUM)
        names = list(self.nodes)
        return (
            {n: float(total[i, 0]) for i, n in enumerate(names)},
            {n: float(total[i, 1]) for i, n in enumerate(names)},
        )

    def face_resultants(self, prob) -> dict[str, dict[str, tuple[float, float]]]:
        """Driving torque and downward force on each face of each helix, from the last step.

        Returns:
            By helix, by face (:data:`~fenicsx_mpm.scenes.pile_elastic.HELIX_FACES`):
            ``(torque, force)``.
        """
        return {
            name: face_resultants(x, f, groups, centre, self.comm)
            for name, x, f, groups, centre in self._helix_reactions(prob)
        }

    def _helix_reactions(self, prob):
        """Each helix's nodes after the last step, with what the splits need.

        Yields:
            The helix's name, its nodes' positions and reactions, their face groups and a
            point of the axis.
        """
        r = prob.last_out_of_balance.reshape(-1, 3)
        x = prob.grid_nodes
        centre = next(bc for bc in prob.bcs if bc.name == "pile").reference_point()
        for name, groups in self.faces.items():
            nodes = self.nodes[name]
            yield name, x[nodes], r[nodes], groups, centre

    def face_tractions(self, prob) -> dict[str, dict[str, float]]:
        """Each helix's torque and force split into shear, pressure and bearing, last step.

        Returns:
            By helix: ``shear_torque``, ``shear_force``, ``pressure_torque``,
            ``pressure_force`` and ``bearing_torque``
            (:func:`~fenicsx_mpm.scenes.pile_elastic.face_traction_split`; the bearing's
            force is zero).
        """
        out = {}
        for name, x, f, groups, centre in self._helix_reactions(prob):
            split = face_traction_split(x, f, groups, centre, self.comm, self.pitch)
            out[name] = {
                "shear_torque": split["shear"][0],
                "shear_force": split["shear"][1],
                "pressure_torque": split["pressure"][0],
                "pressure_force": split["pressure"][1],
                "bearing_torque": split["bearing"][0],
            }
        return out


def pile_resultants(result) -> tuple[float, float]:
    """Driving torque and downward force of the whole pile from a step's result."""
    return -result.torques["pile"], -result.axial_forces["pile"]


def interface_cells(msh: dolfinx.mesh.Mesh, facet_tags, geometry: PileGeometry) -> np.ndarray:
    """Owned cells with a facet on the pile: the interface layer (of local element size)."""
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    f2c = msh.topology.connectivity(tdim - 1, tdim)
    facets = _facets(facet_tags, pile_part_tags(geometry).values())
    offsets = f2c.offsets
    # Each pile facet is on the boundary: one cell, at its offset.
    cells = f2c.array[offsets[facets]] if facets.size else np.zeros(0, dtype=np.int32)
    owned = msh.topology.index_map(tdim).size_local
    return np.unique(cells[cells < owned]).astype(np.int32)


def soil_particles(
    msh: dolfinx.mesh.Mesh,
    cell_tags,
    facet_tags,
    geometry: PileGeometry,
    soil: Soil,
    rule: str = "child-centroid",
) -> ParticleSet:
    """Particles in the soil with their own strength and the geostatic state.

    Each particle's strength is ``c_u(z)`` at its depth (times α in the interface layer,
    the cells touching the pile), as a multiple of the material's; with weight, its stress
    is the geostatic ``σ_v = −γ z``, ``σ_h = K0 σ_v`` and its ``bᵉ`` the elastic strain of
    that stress (Hencky), so the soil starts in equilibrium under gravity.
    """
    tags = geometry.tags()
    p = create_particles(
        msh, rule, cell_tags=cell_tags, tags=tags["soil"], density=max(soil.unit_weight, 1e-300)
    )
    depth = np.maximum(-p.x[:, 2], 0.0)
    p.strength[:] = np.sqrt(2.0) * soil.c_u_at(depth) / soil.reference_strength
    if soil.alpha < 1.0:
        layer = np.isin(p.cell, interface_cells(msh, facet_tags, geometry))
        p.strength[layer] *= soil.alpha
    if soil.unit_weight > 0.0:
        mat = soil.material()
        sv = -soil.unit_weight * GRAVITY * depth
        sigma = np.zeros((len(p), 3, 3))
        sigma[:, 0, 0] = sigma[:, 1, 1] = soil.K0 * sv
        sigma[:, 2, 2] = sv
        tr = np.trace(sigma, axis1=1, axis2=2)
        eps = sigma - (mat.lmbda / (3 * mat.lmbda + 2 * mat.mu)) * tr[:, None, None] * np.eye(3)
        eps /= 2.0 * mat.mu
        p.be = np.zeros_like(sigma)
        for i in range(3):
            p.be[:, i, i] = np.exp(2.0 * eps[:, i, i])
        p.tau = sigma  # J = 1 at the start: Kirchhoff = Cauchy
    return p


def gravity(soil: Soil) -> np.ndarray | None:
    """The body force per unit mass, or ``None`` for a weightless soil."""
    return np.array([0.0, 0.0, -GRAVITY]) if soil.unit_weight > 0.0 else None


def work_per_radian(torque: float, vertical_force: float, advance_per_rev: float) -> float:
    """The work done on the soil per radian turned, T + F v / ω.

    A limit analysis of a mechanism fixes this (its dissipation), not T and F apart: at
    AR = 1 a pressure jump across a plate that slides along itself does no work. The runs
    find both the work and the force the same whatever the start (``demos/SCREW_PILE.md``
    §4.3).
    """
    return torque + vertical_force * advance_per_rev / (2.0 * math.pi)


def estimates(
    geometry: PileGeometry,
    soil: Soil,
    installation: Installation,
    advance: float = 0.0,
    rotation: float | None = None,
) -> dict:
    """The analytical decomposition of the steady torque and vertical force, by part.

    Evaluated with the pile's tip ``advance`` deeper than its embedment. Pitch-matched
    installation is assumed for the helix faces (they slide along themselves); the shaft
    uses the helix angle of the actual motion, ``tan β = v / (ω r_s)``, that of the stage
    at ``rotation`` (default: the main stage).

    Returns:
        ``torque`` and ``vertical_force`` (totals), ``torque_parts`` and
        ``vertical_force_parts`` (shaft, helix_<k>, tip), ``work_per_radian`` (what the
        mechanism dissipates per radian turned), the terms of each helix
        (``helix_terms``), ``N_tip`` and ``N_edge``.
    """
    g, a = geometry, soil.alpha
    rs, R, t, p = g.shaft_radius, g.helix_radius, g.plate_thickness, g.pitch
    tip_depth = g.embedment + advance
    apr = installation.advance_per_revolution(g, rotation)
    beta = math.atan2(apr / (2.0 * math.pi), rs)
    shaft_top, shaft_bottom = 0.0, tip_depth - g.tip_height  # the shaft in the soil
    length = max(shaft_bottom - shaft_top, 0.0)
    cu_shaft = float(soil.c_u_at(0.5 * (shaft_top + shaft_bottom)))
    torque_parts = {"shaft": a * 2 * math.pi * rs**2 * length * cu_shaft * math.cos(beta)}
    force_parts = {"shaft": a * 2 * math.pi * rs * length * cu_shaft * math.sin(beta)}
    terms = {}
    for k, bottom in enumerate(g.helix_bottoms()):
        cu = float(soil.c_u_at(advance - bottom - 0.5 * (p + t)))  # at the plate's mid-depth
        faces_t = a * 2 * (2 * math.pi / 3) * cu * (R**3 - rs**3)
        faces_f = a * 2 * cu * p * (R - rs)
        rim_t = a * 2 * math.pi * R**2 * t * cu
        # A helix's leading edge (its radial end face) bears; a flat disc (p = 0) is a
        # closed annulus with no edge.
        edge = N_EDGE * cu * t * (R - rs) if p > 0 else 0.0
        terms[f"helix_{k}"] = {
            "faces_torque": faces_t,
            "faces_force": faces_f,
            "rim_torque": rim_t,
            "edge_torque": edge * 0.5 * (R + rs),
            "edge_force": edge * math.sin(math.atan2(p, math.pi * (R + rs))),
        }
        torque_parts[f"helix_{k}"] = faces_t + rim_t + edge * 0.5 * (R + rs)
        force_parts[f"helix_{k}"] = faces_f + terms[f"helix_{k}"]["edge_force"]
    cu_tip = float(soil.c_u_at(tip_depth))
    half = math.radians(g.cone_angle) / 2.0 if g.tip == "cone" else math.pi / 2.0
    torque_parts["tip"] = a * (2 * math.pi / 3) * cu_tip * rs**3 / math.sin(half)
    force_parts["tip"] = (N_TIP * cu_tip + soil.unit_weight * GRAVITY * tip_depth) * math.pi * rs**2
    torque, force = sum(torque_parts.values()), sum(force_parts.values())
    return {
        "torque": torque,
        "vertical_force": force,
        "work_per_radian": work_per_radian(torque, force, apr),
        "torque_parts": torque_parts,
        "vertical_force_parts": force_parts,
        "helix_terms": terms,
        "N_tip": N_TIP,
        "N_edge": N_EDGE,
        "shaft_helix_angle": math.degrees(beta),
    }


class PileWriter:
    """XDMF and VTKHDF series of an installation: the moved mesh and the particles.

    The mesh files hold the grid displacement and, projected from the particles, the
    displacement ``u`` (P1), ``eps_p`` and ``von_mises`` (DG0); the particle files the
    particle fields with ``u``. Time is the rotation (rad).
    """

    def __init__(self, folder: Path, msh, particles: ParticleSet, name: str):
        comm = msh.comm
        self.msh = msh
        self.X0 = initial_positions(particles, comm)
        folder = Path(folder)
        self.meshes = [
            MeshWriter(folder / f"mesh_{name}.xdmf", msh, moving=True),
            MeshVTKHDFWriter(folder / f"mesh_{name}.vtkhdf", msh, moving=True),
        ]
        self.clouds = [
            ParticleWriter(comm, folder / f"particles_{name}.xdmf"),
            ParticleVTKHDFWriter(comm, folder / f"particles_{name}.vtkhdf"),
        ]
        self.grid_u = None

    def write(self, prob, rotation: float) -> None:
        """Write the state of ``prob`` (collective)."""
        from fenicsx_mpm.io import PARTICLE_FIELDS

        p = prob.particles
        if self.grid_u is None:
            self.grid_u = dolfinx.fem.Function(prob.V, name="grid_displacement")
        self.grid_u.x.array[:] = prob.forms.Ug.x.array
        u_p = p.x - self.X0[p.gid]
        fields = [
            self.grid_u,
            project_p1(self.msh, p, u_p, name="u"),
            project_dg0(self.msh, p, p.eps_p, name="eps_p"),
            project_dg0(self.msh, p, PARTICLE_FIELDS["von_mises"](p), name="von_mises"),
        ]
        for writer in self.meshes:
            writer.write(rotation, fields, displacement=self.grid_u)
        for writer in self.clouds:
            writer.write(rotation, p, extra={"u": u_p})


def initial_positions(p: ParticleSet, comm: MPI.Comm) -> np.ndarray:
    """Every particle's initial position, indexed by its global id (collective, each rank)."""
    x0 = np.empty((comm.allreduce(len(p)), 3))
    x0[np.concatenate(comm.allgather(p.gid))] = np.concatenate(comm.allgather(p.x))
    return x0


HELIX_SOIL_LAYERS = {
    "below_near": (-0.2, 0.0),
    "below_far": (-0.8, -0.4),
    "above_near": (0.0, 0.2),
    "above_far": (0.4, 0.8),
}
"""Layers of soil over the helix's plate (r_s < r < R, away from its end faces), as
distances from its bottom face (below) or its top face (above) in units of R − r_s."""


def helix_soil(
    p: ParticleSet, x0: np.ndarray, geometry: PileGeometry, body: RigidBodyMotion, comm
) -> dict[str, dict]:
    """How the soil around the lowest helix moves with it, and its pressure (collective).

    For each layer of :data:`HELIX_SOIL_LAYERS`, found in the pile's own frame (the pile's
    motion undone), and for the soil just outside the rim at the plate's level
    (``outside_rim``: R < r < R + 0.5 (R − r_s)): the particles, their mean vertical
    displacement as a fraction of the pile's advance (``advance_fraction``; 1: carried
    down with the pile, 0: left in place), their mean turn as a fraction of the pile's
    (``turn_fraction``), their mean pressure −tr(τ)/3 and plastic strain.

    Args:
        p: The particles now.
        x0: Their initial positions by global id (:func:`initial_positions`).
        geometry: The pile (its lowest helix is used).
        body: The pile's motion (its pose now).
        comm: The communicator.
    """
    g = geometry
    span, t = g.helix_radius - g.shaft_radius, g.plate_thickness
    turned, advance = -body.angle, -body.translation[2]
    u = p.x - x0[p.gid]
    c, s = math.cos(turned), math.sin(turned)
    x = p.x
    # The pile's frame: turn back by the pile's turn (clockwise), lift by its advance.
    xp = np.column_stack([c * x[:, 0] - s * x[:, 1], s * x[:, 0] + c * x[:, 1], x[:, 2] + advance])
    r = np.hypot(xp[:, 0], xp[:, 1])
    theta = np.mod(np.arctan2(xp[:, 1], xp[:, 0]), 2 * math.pi)
    above = xp[:, 2] - (g.helix_bottoms()[0] + g.pitch / (2 * math.pi) * theta)
    # Turn of each particle about the axis: the angle between its start and now.
    phi0 = np.arctan2(x0[p.gid, 1], x0[p.gid, 0])
    turn = -np.angle(np.exp(1j * (np.arctan2(x[:, 1], x[:, 0]) - phi0)))
    pressure = -np.trace(p.tau, axis1=1, axis2=2) / 3.0
    annulus = (r > g.shaft_radius + 0.1 * span) & (r < g.helix_radius - 0.1 * span)
    annulus &= (theta > 0.3) & (theta < 2 * math.pi - 0.3)
    selections = {}
    for name, (lo, hi) in HELIX_SOIL_LAYERS.items():
        d = above if name.startswith("below") else above - t
        selections[name] = annulus & (d > lo * span) & (d < hi * span)
    selections["outside_rim"] = (
        (r > g.helix_radius) & (r < g.helix_radius + 0.5 * span) & (above > 0.0) & (above < t)
    )
    out = {}
    for name, sel in selections.items():
        sums = comm.allreduce(
            np.array(
                [
                    sel.sum(),
                    u[sel, 2].sum(),
                    turn[sel].sum(),
                    pressure[sel].sum(),
                    p.eps_p[sel].sum(),
                ]
            ),
            op=MPI.SUM,
        )
        n = max(sums[0], 1.0)
        out[name] = {
            "particles": int(sums[0]),
            "advance_fraction": float(-sums[1] / n / advance) if advance > 0 else None,
            "turn_fraction": float(sums[2] / n / turned) if turned > 0 else None,
            "pressure": float(sums[3] / n),
            "eps_p": float(sums[4] / n),
        }
    return out


def axial_slab(p: ParticleSet, comm: MPI.Comm, half_width: float) -> dict[str, list]:
    """Particles within ``half_width`` of the plane y = 0: x, z, eps_p (on rank 0).

    For a section picture; collective.
    """
    sel = np.abs(p.x[:, 1]) < half_width
    rows = np.concatenate([p.x[sel][:, [0, 2]], p.eps_p[sel, None]], axis=1)
    gathered = comm.gather(rows, root=0)
    if comm.rank != 0:
        return {}
    rows = np.concatenate(gathered)
    return {"x": rows[:, 0].tolist(), "z": rows[:, 1].tolist(), "eps_p": rows[:, 2].tolist()}


def figures(folder: Path, rec: dict, section: dict, geometry: PileGeometry) -> dict[str, str]:
    """``forces.png`` and ``section.png`` of an installation (on rank 0; matplotlib).

    Args:
        folder: Where to write.
        rec: The run's record (``rotation``, ``depth``, ``torque``, ``vertical_force``,
            their estimates and parts).
        section: :func:`axial_slab` at the end.
        geometry: The pile.

    Returns:
        The files written, by kind (none if matplotlib is missing or nothing converged).
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return {}
    if not rec["rotation"]:
        return {}
    out = {}
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharey="row")
    for row, (key, label) in enumerate((("torque", "torque"), ("vertical_force", "push"))):
        for col, (xkey, xlabel) in enumerate(
            (("depth", "tip depth"), ("rotation", "rotation (rad)"))
        ):
            ax = axes[row, col]
            ax.plot(rec[xkey], rec[key], "k-", lw=2, label="total")
            ax.plot(rec[xkey], rec[f"{key}_estimate"], "k--", label="estimate")
            for name, values in rec[f"{key}_parts"].items():
                ax.plot(rec[xkey], values, lw=1, label=name)
            ax.axhline(0.0, color="grey", lw=0.5)
            ax.set_xlabel(xlabel)
            if col == 0:
                ax.set_ylabel(label)
    axes[0, 1].legend(fontsize=8)
    fig.suptitle("screw-pile installation: driving torque and downward force")
    fig.tight_layout()
    fig.savefig(Path(folder) / "forces.png", dpi=120)
    plt.close(fig)
    out["forces"] = "forces.png"
    if section:
        fig, ax = plt.subplots(figsize=(6, 6))
        sc = ax.scatter(section["x"], section["z"], c=section["eps_p"], s=2, cmap="viridis")
        fig.colorbar(sc, ax=ax, label="eps_p")
        ax.axhline(0.0, color="grey", lw=0.5)
        ax.set_aspect("equal")
        ax.set_xlim(-2.5 * geometry.helix_radius, 2.5 * geometry.helix_radius)
        ax.set_xlabel("x")
        ax.set_ylabel("z")
        ax.set_title(f"particles near y = 0 at tip depth {rec['depth'][-1]:.3g}")
        fig.tight_layout()
        fig.savefig(Path(folder) / "section.png", dpi=120)
        plt.close(fig)
        out["section"] = "section.png"
    return out
