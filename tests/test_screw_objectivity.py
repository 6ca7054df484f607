"""A yielded, pre-stressed block carried by one screw motion through a grid moving by another.

The cylinder of ``test_large_rotation`` (radius 1, height 0.4, about z) is first stretched
past yield; then every boundary node follows a :class:`RigidBodyMotion` (the block's
screw: ``THETA`` and ``ADVANCE`` per step, :func:`prescribed_motion`), while the grid
moves rigidly by another screw (:class:`RigidGrid`: ``MESH_THETA`` per step, the same
advance, so the block stays in the grid while turning through it by ``THETA −
MESH_THETA`` per step and crossing several cells). The exact solution of each step is the
rigid motion: ``τ_k = R_k τ₁ R_kᵀ`` with ``R_k`` the block's accumulated turn, positions
``x_k = R_k x₁ + k t``, plastic strain, J and volumes unchanged. Checked for F and F̄ with
``integration="filled"`` (the block fills the grid), serially and on several ranks.
"""

from mpi4py import MPI

import numpy as np
import pytest
from test_large_rotation import by_gid, cylinder_mesh

from fenicsx_mpm.boundary import prescribed, prescribed_motion
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.motion import RigidBodyMotion, RigidGrid
from fenicsx_mpm.problem import MPMProblem

THETA, MESH_THETA, ADVANCE, STEPS = 0.3, -0.1, 0.05, 3
STRETCH = 1.0 + 2e-3  # isochoric, along z; yield at about 1 + 5e-4
AXIS, CENTRE = np.array([0.0, 0.0, 1.0]), np.zeros(3)


def _rotation(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_prestressed_block_in_a_screw_moving_grid_turns_its_stress(formulation):
    comm = MPI.COMM_WORLD
    msh, facets = cylinder_mesh(comm)
    particles = create_particles(msh, "child-centroid")
    n = comm.allreduce(len(particles), op=MPI.SUM)
    grid_body = RigidBodyMotion(AXIS, CENTRE)  # at rest during the stretch
    prob = MPMProblem(
        msh,
        particles,
        HenckyVonMises(E=1e3, nu=0.3, rho_y=0.5),
        formulation=formulation,
        mesh_motion=RigidGrid(grid_body),
        integration="filled",
        petsc_options_prefix=f"screw_objectivity_{formulation}_",
    )
    a = STRETCH**-0.5
    stretch = np.diag([a, a, STRETCH]) - np.eye(3)
    prob.set_bcs([prescribed(prob.V, facets, lambda x, f: f * x @ stretch.T, name="stretch")])
    prob.solve_step()
    p = prob.particles
    tau1, x1, eps1, J1, vol1 = by_gid(comm, p, p.tau, p.x, p.eps_p, p.J, p.volume)
    assert eps1.min() > 0.0  # every particle yielded

    block = RigidBodyMotion(AXIS, CENTRE, angle_per_step=THETA, translation_per_step=ADVANCE * AXIS)
    grid_body.angle_per_step = MESH_THETA
    grid_body.translation_per_step = ADVANCE * AXIS
    prob.set_bcs([prescribed_motion(prob.V, facets, block, name="block")])
    worst = {"tau": 0.0, "x": 0.0, "eps_p": 0.0, "J": 0.0, "volume": 0.0}
    crossed = []
    for k in range(1, STEPS + 1):
        result = prob.solve_step()
        crossed.append(result.particles_crossed)
        p = prob.particles
        tau, x, eps, J, vol = by_gid(comm, p, p.tau, p.x, p.eps_p, p.J, p.volume)
        assert len(tau) == n and prob.lost_gids == []
        R = _rotation(k * THETA)
        assert np.allclose(_rotation(block.angle), R, atol=1e-14)
        worst["tau"] = max(worst["tau"], np.abs(tau - R @ tau1 @ R.T).max() / np.abs(tau1).max())
        worst["x"] = max(worst["x"], np.abs(x - x1 @ R.T - k * ADVANCE * AXIS).max())
        worst["eps_p"] = max(worst["eps_p"], np.abs(eps - eps1).max() / eps1.max())
        worst["J"] = max(worst["J"], np.abs(J - J1).max())
        worst["volume"] = max(worst["volume"], abs(vol.sum() / vol1.sum() - 1.0))
        # The grid's pose is its own screw, not the block's.
        np.testing.assert_allclose(
            prob.grid_nodes,
            prob._X_nodes @ _rotation(k * MESH_THETA).T + k * ADVANCE * AXIS,
            atol=1e-12,
        )
    if comm.rank == 0:
        print(f"{formulation}: worst deviations from the rigid motion {worst}")
    assert worst["tau"] <= 1e-8, worst
    assert worst["x"] <= 1e-10 and worst["eps_p"] <= 1e-9, worst
    assert worst["J"] <= 1e-12 and worst["volume"] <= 1e-12, worst
    # 0.4 rad per step relative to the grid: most particles crossed a cell every step.
    assert min(crossed) > 0.5 * n, crossed
