"""The pile's first, elastic increment against a plain DOLFINx FE solve of the same problem.

In a soil too strong to yield, one small step of the installation (the zoned grid, the
rough pile's prescribed screw motion, the fixed wall and base, the free ground and the
empty air layer) is linear elasticity. A plain DOLFINx FE solve in the same vector
P1-iso-P2 space, with basix's exact rule at the child centroids (where the particles are)
and the same boundaries, must give the same reactions on every part of the pile: this
checks the moving mesh, the boundary conditions and the reactions split by part
independently of the MPM's own machinery. It also shows that the vertical force of a
pitch-matched helix in elastic soil is real: the bonded soil is dragged down with the
pile (``demos/SCREW_PILE.md``).
"""

import math

from mpi4py import MPI

import numpy as np
import pytest

from fenicsx_mpm import MPMProblem
from fenicsx_mpm.forms import displacement_space
from fenicsx_mpm.pile_mesh import PILE_MESHES, load_pile_mesh
from fenicsx_mpm.scenes import pile
from fenicsx_mpm.scenes.pile_elastic import (
    HELIX_FACES,
    elastic_reactions,
    face_traction_split,
    helix_face_groups,
)

DTHETA = 1e-4
"""The step: small enough that the finite-strain terms stay below 1e-4 of the answer."""


@pytest.mark.parametrize("advance_ratio", [1.0, 0.0])
def test_first_elastic_step_matches_plain_fe(advance_ratio):
    comm = MPI.COMM_WORLD
    g = PILE_MESHES["small"]
    msh, cell_tags, facet_tags = load_pile_mesh(comm, "small")
    soil = pile.Soil(c_u=1e4)  # E/c_u = 0.05: elastic
    installation = pile.Installation(rotation=DTHETA, dtheta=DTHETA, advance_ratio=advance_ratio)
    body = pile.pile_body(g, installation)
    V = displacement_space(msh)
    prob = MPMProblem(
        msh,
        pile.soil_particles(msh, cell_tags, facet_tags, g, soil),
        soil.material(),
        V=V,
        bcs=pile.pile_bcs(V, facet_tags, g, body),
        formulation="F",
        mesh_motion=pile.pile_grid(g, body, 0.5),
        integration="mixed",
    )
    parts = pile.PileParts(prob, facet_tags, g)
    increment = lambda x: body.increment(x, 1.0)  # noqa: E731  (before the step commits it)
    fe = elastic_reactions(msh, cell_tags, facet_tags, g, soil.E, soil.nu, increment)["parts"]
    result = prob.solve_step()
    assert result.cuts == 0
    torques, forces = parts.resultants(prob)
    scale_t = sum(abs(fe[n][0]) for n in fe)
    scale_f = sum(abs(fe[n][1]) for n in fe)
    for name in fe:
        assert torques[name] == pytest.approx(fe[name][0], abs=5e-4 * scale_t), name
        assert forces[name] == pytest.approx(fe[name][1], abs=5e-4 * scale_f), name
    torque, force = pile.pile_resultants(result)
    helix, total = fe["helix_0"][1], sum(v[1] for v in fe.values())
    assert torque == pytest.approx(sum(v[0] for v in fe.values()), rel=5e-4)
    assert force == pytest.approx(total, abs=5e-4 * scale_f)
    if advance_ratio == 1.0:
        # Pitch-matched but bonded: the soil stuck to the faces goes down with the pile, so
        # the helix needs most of the pile's downward push (sliding faces would need little).
        assert helix > 0.5 * total > 0.0
    else:
        # Turned in place the helix pulls itself in: an upward force.
        assert helix < 0.0


def _small_helix_facets(comm):
    """The small mesh's pile and the vertices of its helix's owned facets."""
    import dolfinx.mesh

    g = PILE_MESHES["small"]
    msh, _, facet_tags = load_pile_mesh(comm, "small")
    facets = facet_tags.find(g.tags()["helix_0"])
    facets = facets[facets < msh.topology.index_map(2).size_local]
    return g, msh.geometry.x[dolfinx.mesh.entities_to_geometry(msh, 2, facets)]


def test_helix_face_groups_cover_the_plate_by_its_exact_areas():
    comm = MPI.COMM_WORLD
    g, x = _small_helix_facets(comm)
    area = 0.5 * np.linalg.norm(np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0]), axis=1)
    groups = helix_face_groups(x.mean(axis=1), g)
    found = comm.allreduce(np.bincount(groups, weights=area, minlength=5), op=MPI.SUM)
    rs, R, t, c = g.shaft_radius, g.helix_radius, g.plate_thickness, g.pitch / (2 * math.pi)

    def primitive(r):  # of sqrt(r² + c²): the helicoid's area element over dr dθ
        q = math.hypot(r, c)
        return 0.5 * (r * q + c**2 * math.log(r + q))

    face = 2 * math.pi * (primitive(R) - primitive(rs))
    exact = [face, face, 2 * math.pi * R * t, t * (R - rs), t * (R - rs)]
    for name, a, b in zip(HELIX_FACES, found, exact, strict=True):
        assert a == pytest.approx(b, rel=1e-2), name


def test_face_traction_split_prices_shear_by_the_decomposition_and_pressure_by_no_work():
    """Tractions on the small mesh's helix, with answers exact for the helicoid.

    A shear ``τ`` on both faces along the pile's screw motion gives the decomposition's
    faces' terms exactly, ``2 (2π/3) τ (R³ − r_s³)`` and ``2 τ p (R − r_s)``; a pressure
    ``P_b`` under the plate and ``P_t`` over it gives ``(P_b − P_t) π (R² − r_s²)`` down
    and, as it does no work in that motion, ``−p / 2π`` times that of torque; a pressure
    ``P_e`` on the leading end face gives the torque ``P_e t (R² − r_s²) / 2`` and no force.
    Each facet's traction is lumped at its centroid; the normals are the facets' own, not
    the formulas the split uses.
    """
    comm = MPI.COMM_WORLD
    g, x = _small_helix_facets(comm)
    centroid = x.mean(axis=1)
    groups = helix_face_groups(centroid, g)
    rs, R, p, t = g.shaft_radius, g.helix_radius, g.pitch, g.plate_thickness
    c = p / (2 * math.pi)
    # Each facet's area vector, pointing up on the faces (out of the top, into the bottom)
    # and clockwise (−e_θ, the way the pile turns) on the end faces.
    area = 0.5 * np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    r = np.hypot(centroid[:, 0], centroid[:, 1])
    e_theta = np.column_stack([-centroid[:, 1], centroid[:, 0], np.zeros(len(r))]) / r[:, None]
    on_ends = groups >= HELIX_FACES.index("leading_end")
    up = np.where(on_ends, -np.sum(area * e_theta, axis=1), area[:, 2])
    area *= np.sign(up)[:, None]
    a = np.linalg.norm(area, axis=1)
    faces = (groups <= 1)[:, None]
    # The pile turns clockwise from above and goes down: its faces' points move along
    # −(r e_θ + c e_z); a rough face drags the soil that way.
    motion = -(r[:, None] * e_theta + c * np.array([0.0, 0.0, 1.0]))
    motion /= np.linalg.norm(motion, axis=1)[:, None]
    tau, p_bottom, p_top, p_end = 0.7, 2.0, 0.5, 9.0
    shear = np.where(faces, tau * a[:, None] * motion, 0.0)
    pressure = np.where(faces, np.where(groups[:, None] == 0, -p_bottom, p_top) * area, 0.0)
    bearing = np.where((groups == HELIX_FACES.index("leading_end"))[:, None], p_end * area, 0.0)
    centre = np.zeros(3)

    def split(f):
        out = face_traction_split(centroid, f, groups, centre, MPI.COMM_SELF, p)
        return {k: comm.allreduce(np.array(v), op=MPI.SUM) for k, v in out.items()}

    on_shear, on_pressure, on_bearing = split(shear), split(pressure), split(bearing)
    faces_torque = 2 * (2 * math.pi / 3) * tau * (R**3 - rs**3)
    faces_force = 2 * tau * p * (R - rs)
    assert on_shear["shear"][0] == pytest.approx(faces_torque, rel=1e-2)
    assert on_shear["shear"][1] == pytest.approx(faces_force, rel=1e-2)
    assert np.abs([on_shear["pressure"], on_shear["bearing"]]).max() < 1e-2 * faces_force
    thrust = (p_bottom - p_top) * math.pi * (R**2 - rs**2)
    assert on_pressure["pressure"][1] == pytest.approx(thrust, rel=1e-2)
    assert on_pressure["pressure"][0] == pytest.approx(-c * thrust, rel=1e-2)
    assert np.abs([on_pressure["shear"], on_pressure["bearing"]]).max() < 1e-2 * c * thrust
    edge = p_end * t * (R**2 - rs**2) / 2
    assert on_bearing["bearing"][0] == pytest.approx(edge, rel=1e-2)
    assert np.abs([on_bearing["shear"], on_bearing["pressure"]]).max() < 1e-6 * edge
    assert abs(on_bearing["bearing"][1]) < 1e-12
