"""Particles streaming through moved grids across partition boundaries: parallel = serial.

Two scenes, each run on all ranks and on one rank, compared particle by particle (matched
by initial position: global ids depend on the partition) after a few steps: positions,
Kirchhoff stress and plastic strain to 1e-9.

* screw: the yielded cylinder of ``test_screw_objectivity`` carried by one screw through a
  grid moving by another (:class:`RigidGrid`), so the particles turn through the grid by
  0.4 rad per step;
* zoned: the blade scene of ``test_checkpoint_motions`` with a :class:`ZonedGrid` whose
  slab advances 0.03 per step (0.24 of a child's height) while the soil stays, so the
  particles cross cells along the axis as well as around it.

On several ranks particles change rank in both (checked), so the search in the moved grid,
the migration with the grid's inverse map and the step after it are all exercised.
"""

from mpi4py import MPI

import numpy as np
import pytest
from test_checkpoint_motions import blade_scene_facets
from test_large_rotation import by_gid, cylinder_mesh

import dolfinx

from fenicsx_mpm.boundary import fixed, prescribed, prescribed_motion, prescribed_rotation
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.motion import RigidBodyMotion, RigidGrid, ZonedGrid
from fenicsx_mpm.problem import MPMProblem

AXIS, CENTRE = np.array([0.0, 0.0, 1.0]), np.zeros(3)


def _screw(comm: MPI.Comm, steps: int = 2) -> MPMProblem:
    msh, facets = cylinder_mesh(comm)
    grid_body = RigidBodyMotion(AXIS, CENTRE)
    prob = MPMProblem(
        msh,
        create_particles(msh, "child-centroid"),
        HenckyVonMises(E=1e3, nu=0.3, rho_y=0.5),
        mesh_motion=RigidGrid(grid_body),
        integration="filled",
        petsc_options_prefix="par_screw_",
    )
    a, s = (1 + 2e-3) ** -0.5, 1 + 2e-3
    stretch = np.diag([a, a, s]) - np.eye(3)
    prob.set_bcs([prescribed(prob.V, facets, lambda x, f: f * x @ stretch.T, name="stretch")])
    prob.solve_step()
    block = RigidBodyMotion(AXIS, CENTRE, angle_per_step=0.3, translation_per_step=0.05 * AXIS)
    grid_body.angle_per_step, grid_body.translation_per_step = -0.1, 0.05 * AXIS
    prob.set_bcs([prescribed_motion(prob.V, facets, block, name="block")])
    return prob, steps


def _zoned(comm: MPI.Comm, steps: int = 3) -> MPMProblem:
    msh = dolfinx.mesh.create_box(
        comm, [[-1, -1, 0], [1, 1, 1]], [4, 4, 4], dolfinx.mesh.CellType.tetrahedron
    )
    x = msh.geometry.x
    u, v = x[:, 0].copy(), x[:, 1].copy()
    x[:, 0], x[:, 1] = u * np.sqrt(1 - 0.5 * v**2), v * np.sqrt(1 - 0.5 * u**2)
    body = RigidBodyMotion(AXIS, CENTRE, angle_per_step=0.1, translation_per_step=0.03 * AXIS)
    grid_body = RigidBodyMotion(AXIS, CENTRE, angle_per_step=0.05, translation_per_step=0.03 * AXIS)
    prob = MPMProblem(
        msh,
        create_particles(msh, "child-centroid"),
        HenckyVonMises(E=1e3, nu=0.3, rho_y=20.0),
        mesh_motion=ZonedGrid(grid_body, (0.25, 0.75)),
        petsc_options_prefix="par_zoned_",
    )
    blade, outer, ends = blade_scene_facets(msh)
    prob.set_bcs(
        [
            prescribed_rotation(
                prob.V, outer, axis=AXIS, centre=CENTRE, angle_per_step=0.05, name="outer"
            ),
            fixed(prob.V, ends, components=[2], name="ends"),
            prescribed_motion(prob.V, blade, body, name="blade"),
        ]
    )
    return prob, steps


def _run(scene, comm: MPI.Comm):
    """The particles after the scene's steps, ordered by initial position (gids depend on
    the partition), and how many changed rank."""
    prob, steps = scene(comm)
    p = prob.particles
    rank0, x0 = by_gid(comm, p, np.full(len(p), comm.rank), p.x)
    crossed = 0
    for _ in range(steps):
        crossed += prob.solve_step().particles_crossed
    p = prob.particles
    assert prob.lost_gids == []
    rank, x, tau, eps = by_gid(comm, p, np.full(len(p), comm.rank), p.x, p.tau, p.eps_p)
    order = np.lexsort(np.round(x0, 8).T)
    out = {"x0": x0[order], "x": x[order], "tau": tau[order], "eps_p": eps[order]}
    return out, int(np.count_nonzero(rank != rank0)), crossed


@pytest.mark.parametrize("scene", [_screw, _zoned], ids=["screw", "zoned"])
def test_parallel_run_in_a_moved_grid_equals_the_serial_run(scene):
    comm = MPI.COMM_WORLD
    par, moved, crossed = _run(scene, comm)
    n = len(par["x"])
    assert crossed > 0.1 * n, crossed  # the particles streamed through the grid
    if comm.size > 1:
        assert moved > 0, moved  # and changed rank
    if comm.rank == 0:
        ser, _, _ = _run(scene, MPI.COMM_SELF)
        assert np.abs(par["x0"] - ser["x0"]).max() < 1e-12  # the same particles, matched
        for name in ("x", "tau", "eps_p"):
            scale = max(float(np.abs(ser[name]).max()), 1.0)
            err = float(np.abs(par[name] - ser[name]).max()) / scale
            print(f"{scene.__name__} {name}: {err:.2e} ({moved} particles changed rank)")
            assert err < 1e-9, (name, err)
    comm.Barrier()
