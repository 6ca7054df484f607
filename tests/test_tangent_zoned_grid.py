"""The consistent tangent on a zoned moving grid, against finite differences of the residual.

A cylinder (radius 1, height 1, four vertex layers in z) full of particles; an inner blade
(the facets on y = 0, |x| ≤ 0.5, in the slab 0.25 ≤ z ≤ 0.75) turns about z and advances
along it with a :class:`~fenicsx_mpm.motion.RigidBodyMotion`, and the grid is a
:class:`~fenicsx_mpm.motion.ZonedGrid` with that slab as its structure zone: after two load
steps the zone below is extended to 1.4 and the one above compressed to 0.6 of its length,
and the whole grid has turned by 0.2 rad, so the start-of-step grid map is a non-uniform
affine map per parent (Fg = R times a stretch along z that differs from zone to zone). The
tangent is then checked, for F and F̄, by the Taylor test of ``test_tangent_moving_grid``:
the remainder |r(Δu₀ + h d) − r(Δu₀) − h K d| falls as h² (rate > 1.9) with a good share
of the particles plastic, none crossing the yield surface between the perturbations, and
the assembled force equal to the particle sum rebuilt independently from the node values.
"""

from mpi4py import MPI

import numpy as np
import pytest
from test_tangent_moving_grid import STEPS, _bend, _check, _node_field, _taylor

import dolfinx

from fenicsx_mpm.boundary import fixed, prescribed_motion
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.motion import RigidBodyMotion, ZonedGrid
from fenicsx_mpm.problem import MPMProblem


def _cylinder(n, layers):
    """A cylinder of radius 1 and height 1 about z: a box mapped onto it, ``layers`` in z."""
    msh = dolfinx.mesh.create_box(
        MPI.COMM_WORLD, [[-1, -1, 0], [1, 1, 1]], [n, n, layers], dolfinx.mesh.CellType.tetrahedron
    )
    x = msh.geometry.x
    s, t = x[:, 0].copy(), x[:, 1].copy()
    x[:, 0] = s * np.sqrt(1.0 - 0.5 * t**2)
    x[:, 1] = t * np.sqrt(1.0 - 0.5 * s**2)
    return msh


def zoned_case(formulation, *, dtheta=0.1, advance=0.05, steps=2):
    msh = _cylinder(4, 4)
    p = create_particles(msh, "degree-2")
    mat = HenckyVonMises(E=1e3, nu=0.3, rho_y=20.0)
    body = RigidBodyMotion(
        (0.0, 0.0, 1.0),
        (0.0, 0.0, 0.0),
        angle_per_step=dtheta,
        translation_per_step=(0, 0, advance),
    )
    grid = ZonedGrid(body, (0.25, 0.75), max_compression=0.5)
    prob = MPMProblem(msh, p, mat, formulation=formulation, mesh_motion=grid)
    V = prob.V
    tdim = msh.topology.dim
    blade = dolfinx.mesh.locate_entities(
        msh,
        tdim - 1,
        lambda x: (
            np.isclose(x[1], 0.0)
            & (np.abs(x[0]) < 0.5 + 1e-9)
            & (x[2] > 0.25 - 1e-9)
            & (x[2] < 0.75 + 1e-9)
        ),
    )
    outer = dolfinx.mesh.locate_entities_boundary(
        msh, tdim - 1, lambda x: np.isclose(x[0] ** 2 + x[1] ** 2, 1.0)
    )
    ends = dolfinx.mesh.locate_entities_boundary(
        msh, tdim - 1, lambda x: np.isclose(x[2], 0.0) | np.isclose(x[2], 1.0)
    )
    prob.set_bcs(
        [
            fixed(V, outer, name="outer"),
            fixed(V, ends, components=[2], name="ends"),
            prescribed_motion(V, blade, body, name="blade"),
        ]
    )
    for _ in range(steps):
        prob.solve_step()

    def u0(x):
        g = 0.1 * (1.0 - x[:, 0] ** 2 - x[:, 1] ** 2)
        return np.stack([-g * x[:, 1] + 0.002 * x[:, 2], g * x[:, 0], 0.05 * g], 1)

    Ug = prob.forms.Ug
    steps_h = [0.1 * h for h in STEPS]
    return prob, mat, _node_field(V, u0, Ug), _node_field(V, _bend, Ug), steps_h


@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_taylor_tangent_zoned_grid_plastic(formulation):
    prob, mat, du0, dirn, steps = zoned_case(formulation)
    grid = prob.motion
    assert grid.stretches() == pytest.approx((1.4, 0.6))  # extended below, compressed above
    assert prob.motion.body.angle == pytest.approx(0.2)
    taylor = _taylor(prob, mat, du0, dirn, steps)
    if MPI.COMM_WORLD.rank == 0:
        print(
            f"{formulation}: rates {taylor['rates']}, plastic {taylor['plastic']}/{taylor['total']}"
        )
    _check(prob, mat, taylor, min_ug=0.1)
