"""The zoned moving mesh (:class:`~fenicsx_mpm.motion.ZonedGrid`) without a solve.

A box ``[0, 1]² × [0, 2]`` of 2 × 2 × 8 hexes (vertex layers every 0.25 in z), the
structure zone ``0.75 ≤ z ≤ 1.25`` moving with a body that turns about the vertical axis
through ``(0.5, 0.5, 0)`` and advances along it. Checked against formulas written here:

* the inverse map takes the current grid back to the initial mesh to round-off;
* every parent is mapped affinely: its 10 iso nodes (and random points inside it) land
  where the affine map of its 4 mapped vertices puts them;
* in the zones between the structure and the fixed ends the axial displacement is the
  advance times the distance from the fixed end over the zone's length (the zone below
  extended, the one above compressed), the structure zone moves by the advance, and every
  node turns by the body's angle;
* a zone plane between vertex layers is refused, naming the plane;
* a step that would compress a zone beyond ``max_compression`` raises ``ValueError``
  before any work, leaving the problem's state as it was.
"""

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx

from fenicsx_mpm.forms import displacement_space
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.motion import RigidBodyMotion, ZonedGrid
from fenicsx_mpm.problem import MPMProblem

AXIS, CENTRE = np.array([0.0, 0.0, 1.0]), np.array([0.5, 0.5, 0.0])
STRUCTURE, ENDS = (0.75, 1.25), (0.0, 2.0)


def _box(comm=MPI.COMM_WORLD):
    return dolfinx.mesh.create_box(
        comm, [[0, 0, 0], [1, 1, 2]], [2, 2, 8], dolfinx.mesh.CellType.tetrahedron
    )


def _rotation(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _zoned(msh, *, angle=0.2, advance=0.1, steps=2, **kwargs):
    """A bound ZonedGrid whose body has taken ``steps`` steps of its motion."""
    body = RigidBodyMotion(AXIS, CENTRE, angle_per_step=angle, translation_per_step=advance * AXIS)
    grid = ZonedGrid(body, STRUCTURE, **kwargs)
    grid.bind(msh, displacement_space(msh).tabulate_dof_coordinates())
    for _ in range(steps):
        body.commit(1.0)
    return grid


def _expected(X, angle, d):
    """The zoned map written out: turn about the axis, then the axial shift ``s(z)``."""
    z = X[:, 2]
    (zmin, zmax), (lo, hi) = ENDS, STRUCTURE
    s = np.where(z < lo, d * (z - zmin) / (lo - zmin), d)
    s = np.where(z > hi, d * (zmax - z) / (zmax - hi), s)
    x = CENTRE + (X - CENTRE) @ _rotation(angle).T
    x[:, 2] += s
    return x


@pytest.mark.parametrize("fraction", [0.0, 0.5, 1.0])
def test_inverse_map_returns_to_the_initial_mesh(fraction):
    msh = _box()
    grid = _zoned(msh)
    rng = np.random.default_rng(3)
    X = rng.uniform([0, 0, 0], [1, 1, 2], (500, 3))
    X = np.vstack([X, msh.geometry.x])  # zone planes and ends included
    x = grid.map_to_current(X, fraction)
    assert np.abs(x - X).max() > 0.1  # moved
    np.testing.assert_allclose(grid.map_to_mesh(x, fraction), X, rtol=0, atol=1e-14)


def test_every_parent_is_mapped_affinely():
    msh = _box()
    grid = _zoned(msh, steps=3)  # advance 0.3: the zone above at 0.6 of its length
    V = displacement_space(msh)
    ncells = msh.topology.index_map(3).size_local
    v0 = msh.geometry.x[msh.geometry.dofmaps[0][:ncells]]  # (n, 4, 3)
    nodes0 = V.tabulate_dof_coordinates()[V.dofmap.list[:ncells]]  # (n, 10, 3)
    rng = np.random.default_rng(5)
    lam = rng.dirichlet(np.ones(4), (ncells, 6))  # random points inside each parent
    points0 = np.concatenate([nodes0, np.einsum("cpk,cki->cpi", lam, v0)], axis=1)
    # Barycentric coordinates of the points in their parent's initial vertices ...
    jac = np.swapaxes(v0[:, 1:] - v0[:, :1], 1, 2)
    xi = np.einsum("cij,cpj->cpi", np.linalg.inv(jac), points0 - v0[:, :1])
    bary = np.concatenate([1.0 - xi.sum(axis=2, keepdims=True), xi], axis=2)
    # ... give their current positions from the mapped vertices alone.
    v = grid.map_to_current(v0.reshape(-1, 3)).reshape(v0.shape)
    mapped = grid.map_to_current(points0.reshape(-1, 3)).reshape(points0.shape)
    np.testing.assert_allclose(mapped, np.einsum("cpk,cki->cpi", bary, v), atol=1e-14)
    assert grid.stretches() == pytest.approx(((0.75 + 0.3) / 0.75, (0.75 - 0.3) / 0.75))


def test_zone_displacement_is_proportional_to_the_distance_from_the_fixed_end():
    msh = _box()
    angle, d = 0.2, 0.1
    grid = _zoned(msh, angle=angle, advance=d, steps=2)
    X = displacement_space(msh).tabulate_dof_coordinates()
    x = grid.map_to_current(X)
    np.testing.assert_allclose(x, _expected(X, 2 * angle, 2 * d), atol=1e-14)
    # Half-way through the next step: the rates taken in proportion.
    np.testing.assert_allclose(
        grid.map_to_current(X, 0.5), _expected(X, 2.5 * angle, 2.5 * d), atol=1e-14
    )
    # The axial displacement in the compressing zone above the structure, on its own.
    above = X[:, 2] > STRUCTURE[1]
    w = x[above, 2] - X[above, 2]
    np.testing.assert_allclose(w, 2 * d * (ENDS[1] - X[above, 2]) / 0.75, atol=1e-14)


@pytest.mark.parametrize("plane, label", [((0.8, 1.25), "ζ_lo = 0.8"), ((0.75, 1.1), "ζ_hi = 1.1")])
def test_zone_plane_between_vertex_layers_is_refused(plane, label):
    msh = _box()
    body = RigidBodyMotion(AXIS, CENTRE, translation_per_step=0.1 * AXIS)
    X = displacement_space(msh).tabulate_dof_coordinates()
    ZonedGrid(body, STRUCTURE).bind(msh, X)  # on facets: accepted
    with pytest.raises(ValueError, match=label + r" .*does not lie on mesh facets"):
        ZonedGrid(body, plane).bind(msh, X)
    with pytest.raises(ValueError, match=r"ζ_min = 0.1 .*does not lie on mesh facets"):
        ZonedGrid(body, STRUCTURE, ends=(0.1, 2.0)).bind(msh, X)


def test_step_compressing_a_zone_too_far_is_refused_before_any_work(monkeypatch):
    msh = _box()
    particles = create_particles(msh, "child-centroid")
    # 0.4 in one step would leave the zone above (0.75 long) at 0.47 of its length.
    body = RigidBodyMotion(AXIS, CENTRE, angle_per_step=0.1, translation_per_step=0.4 * AXIS)
    grid = ZonedGrid(body, STRUCTURE, max_compression=0.5)
    prob = MPMProblem(msh, particles, HenckyVonMises(E=1e3, nu=0.3, rho_y=1.0), mesh_motion=grid)
    before = prob.particles.copy()

    def no_work(*args, **kwargs):
        raise AssertionError("the step was started")

    monkeypatch.setattr(prob, "_advance", no_work)
    with pytest.raises(ValueError, match=r"above ζ_hi to 0.467 .*max_compression = 0.5"):
        prob.solve_step()
    assert prob.step_index == 0
    assert body.angle == 0.0 and np.array_equal(body.translation, np.zeros(3))
    assert np.array_equal(prob.forms.Ug.x.array, np.zeros_like(prob.forms.Ug.x.array))
    for name in ("x", "tau", "be", "F", "volume", "cell", "gid"):
        assert np.array_equal(getattr(prob.particles, name), getattr(before, name)), name
    assert prob.last_increment is None
    # A step within the limit passes the check (0.3: the zone at 0.6 of its length).
    body.translation_per_step = 0.3 * AXIS
    grid.check_step(1.0)
