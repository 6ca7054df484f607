"""A rough rigid shaft turned and advanced through undrained clay: the limit T and F.

A shaft of radius ``a`` through a soil annulus ``a ≤ r ≤ b = 3a`` of height ``H = a``
(weightless, von Mises with ``c_u = ρ_y/√2``, ``E/c_u = 500``, ν = 0.3, F̄), outer wall
fixed, soil top and bottom held in x and y with z free. The shaft's nodes follow a
:class:`~fenicsx_mpm.motion.RigidBodyMotion` exactly (:func:`prescribed_motion`): per load
step a turn ω about z and an advance v along z; the grid moves rigidly with it
(:class:`~fenicsx_mpm.motion.RigidGrid`, a screw motion). At the steady state the soil
slips at ``r = a`` along the helix of the motion, so (lower and upper bounds coincide)

    T = 2π a² H c_u cos β,   F = 2π a H c_u sin β,   tan β = v / (ω a);

checked to 2 % for β = 0° (pure rotation), 45° (screw) and 90° (pure pull, ω = 0), with
the signs of the motion: the reactions are the forces the shaft exerts on the soil.

The discrete set-up, and why:

* a structured annulus (``tests/annulus_mesh.py``), radial layers graded from 0.01 a at
  the shaft so that the slip band (the first layer) lies within 1 % of ``r = a``;
* 36 sectors: the shaft is a polygon, and turning a polygon in a grid that turns with it
  squeezes the band at the faces' ends; with 24 sectors the torque plateau is 3.5 % high,
  with 36 it is within 1 % (measured);
* top and bottom are held in x and y except on the shaft and on the first layer's ring
  ``r ≤ a + 0.01 a``: those nodes would otherwise pin the band's mid-nodes at the corner
  and lock the slip (with only the shaft's nodes released the torque passes 1.2 T and
  keeps rising). The limit is unchanged: in the exact solution the soil away from
  ``r = a`` does not move;
* ``integration="filled"``: the soil fills the grid, and the particles of the band stream
  through it (standard MPM integration then shows the cell-crossing error);
* associated flow turns the stress towards the slip direction only as the soil outside the
  band settles into its final elastic state, over a slip of a few ``c_u a / G``; 15 steps
  of 0.002 a reach the plateau (T and F change by < 1 % over the last 3 steps, checked).

Runs serially and on several ranks (the band's particles migrate between ranks).
"""

from mpi4py import MPI

import numpy as np
import pytest
from annulus_mesh import BOTTOM, INNER, OUTER, TOP, create_annulus, graded_radii

from fenicsx_mpm.boundary import fixed, prescribed_motion
from fenicsx_mpm.forms import displacement_space
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.motion import RigidBodyMotion, RigidGrid
from fenicsx_mpm.problem import MPMProblem

A, B, H, CU = 1.0, 3.0, 1.0, 1.0
E, NU = 500.0 * CU, 0.3
MESH = {"n_r": 5, "n_theta": 36, "n_z": 1, "first": 0.01 * A}
SLIP, STEPS = 0.002 * A, 15  # shaft motion per step (along the helix), steps


def screw_shaft(beta_deg: float, steps: int = STEPS):
    """Turn and advance the shaft along a helix of angle β; T and F of every step."""
    comm = MPI.COMM_WORLD
    msh, tags = create_annulus(comm, a=A, b=B, height=H, **MESH)
    beta = np.deg2rad(beta_deg)
    omega, v = SLIP * np.cos(beta) / A, SLIP * np.sin(beta)
    body = RigidBodyMotion((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    V = displacement_space(msh)
    shaft = prescribed_motion(V, tags.find(INNER), body, name="shaft")
    wall = fixed(V, tags.find(OUTER), name="wall")
    ends = fixed(V, np.concatenate([tags.find(TOP), tags.find(BOTTOM)]), components=(0, 1))
    x = V.tabulate_dof_coordinates()
    r1 = graded_radii(A, B, MESH["n_r"], MESH["first"])[1]  # the first layer's outer radius
    ring = np.flatnonzero(np.hypot(x[:, 0], x[:, 1]) < r1 + 1e-9)
    ends = ends.on_nodes(np.setdiff1d(ends.nodes, np.union1d(shaft.nodes, ring)))
    prob = MPMProblem(
        msh,
        create_particles(msh, "child-centroid"),
        HenckyVonMises(E=E, nu=NU, rho_y=np.sqrt(2.0) * CU),
        V=V,
        bcs=[shaft, wall, ends],
        formulation="Fbar",
        mesh_motion=RigidGrid(body),
        integration="filled",
        max_iterations=50,
        petsc_options_prefix=f"shaft_{int(beta_deg)}_",
    )
    T, F = [], []
    for k in range(steps):
        scale = 0.5 if k == 0 else 1.0  # a half step to the onset of yield
        body.angle_per_step = scale * omega
        body.translation_per_step = (0.0, 0.0, scale * v)
        r = prob.solve_step()
        T.append(r.torques["shaft"])
        F.append(r.axial_forces["shaft"])
    assert body.angle == pytest.approx((steps - 0.5) * omega)
    assert body.translation[2] == pytest.approx((steps - 0.5) * v)
    return np.array(T), np.array(F), prob


# Serial only: 45 load steps in all (about 4 minutes); the moving grids under MPI are checked
# by tests/test_motion_parallel.py, and this run gives the same numbers on 2 ranks.
@pytest.mark.serial
@pytest.mark.parametrize("beta_deg", [0.0, 45.0, 90.0])
def test_screw_shaft_reaches_the_limit_torque_and_axial_force(beta_deg):
    T, F, prob = screw_shaft(beta_deg)
    beta = np.deg2rad(beta_deg)
    T_lim, F_lim = 2 * np.pi * A**2 * H * CU, 2 * np.pi * A * H * CU
    T0, F0 = T_lim * np.cos(beta), F_lim * np.sin(beta)
    if MPI.COMM_WORLD.rank == 0:
        print(f"β = {beta_deg:g}°: T/T_lim = {T[-1] / T_lim:.4f}, F/F_lim = {F[-1] / F_lim:.4f}")
    # The signs of the motion, and the plateau values.
    if beta_deg < 90.0:
        assert T[-1] > 0.0
        assert T[-1] / T0 == pytest.approx(1.0, abs=0.02), T / T0
        assert abs(T[-1] - T[-4]) < 1e-2 * T0, T / T0  # steady
    else:
        assert abs(T[-1]) < 0.02 * T_lim, T
    if beta_deg > 0.0:
        assert F[-1] > 0.0
        assert F[-1] / F0 == pytest.approx(1.0, abs=0.02), F / F0
        assert abs(F[-1] - F[-4]) < 1e-2 * F0, F / F0
    else:
        assert abs(F[-1]) < 0.02 * F_lim, F
    assert prob.lost_gids == []
