"""Checkpoint and restart under every grid motion, against the uninterrupted run.

One scene (a cylinder full of particles, an inner blade turning about z and advancing along
it, the ends on rollers, the wall turning with the grid so that no particle leaves the
polygonal wall), run with each grid motion: ``"reset"`` (the wall fixed), ``"follow"``,
:class:`RigidRotation`, :class:`RigidGrid` (a screw) and :class:`ZonedGrid` (its slab
0.25 ≤ z ≤ 0.75 advancing); the grid's motion is a body of its own, half the blade's turn.
Two steps, a checkpoint, two more steps; a fresh problem restored from the checkpoint holds
exactly the checkpointed state (particles, grid, step, the blade's angle and translation)
and its two steps equal the uninterrupted run's bit for bit (serially; on several ranks to
1e-10, the reproducibility of SuperLU_dist there).
"""

from mpi4py import MPI

import numpy as np
import pytest
from test_checkpoint import SUPERLU, _state, assert_same_particles
from test_tangent_zoned_grid import _cylinder

import dolfinx

from fenicsx_mpm.boundary import fixed, prescribed_motion, prescribed_rotation
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.motion import RigidBodyMotion, RigidGrid, RigidRotation, ZonedGrid
from fenicsx_mpm.problem import MPMProblem

COMM = MPI.COMM_WORLD
RTOL = 0.0 if COMM.size == 1 else 1e-10
MOTIONS = ("reset", "follow", "rotation", "screw", "zoned")
DTHETA, ADVANCE = 0.05, 0.005  # 4 steps keep the grid's ends within the particles


def blade_scene_facets(msh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Facets of the blade scene: the blade (y = 0, |x| < 0.5, 0.25 < z < 0.75), the outer
    wall r = 1 and the ends z = 0, 1."""
    fdim = msh.topology.dim - 1
    blade = dolfinx.mesh.locate_entities(
        msh,
        fdim,
        lambda x: (
            np.isclose(x[1], 0.0)
            & (np.abs(x[0]) < 0.5 + 1e-9)
            & (x[2] > 0.25 - 1e-9)
            & (x[2] < 0.75 + 1e-9)
        ),
    )
    outer = dolfinx.mesh.locate_entities_boundary(
        msh, fdim, lambda x: np.isclose(x[0] ** 2 + x[1] ** 2, 1.0)
    )
    ends = dolfinx.mesh.locate_entities_boundary(
        msh, fdim, lambda x: np.isclose(x[2], 0.0) | np.isclose(x[2], 1.0)
    )
    return blade, outer, ends


def _scene(kind: str) -> tuple[MPMProblem, RigidBodyMotion]:
    msh = _cylinder(4, 4)
    axis, centre = (0.0, 0.0, 1.0), (0.0, 0.0, 0.0)
    body = RigidBodyMotion(
        axis, centre, angle_per_step=2 * DTHETA, translation_per_step=(0, 0, ADVANCE)
    )
    grid_body = RigidBodyMotion(
        axis, centre, angle_per_step=DTHETA, translation_per_step=(0, 0, ADVANCE)
    )
    grid = {
        "reset": lambda: "reset",
        "follow": lambda: "follow",
        "rotation": lambda: RigidRotation(axis, centre, DTHETA),
        "screw": lambda: RigidGrid(grid_body),
        "zoned": lambda: ZonedGrid(grid_body, (0.25, 0.75)),
    }[kind]()
    wall_turn = 0.0 if kind == "reset" else DTHETA
    prob = MPMProblem(
        msh,
        create_particles(msh, "child-centroid"),
        HenckyVonMises(E=1e3, nu=0.3, rho_y=20.0),
        mesh_motion=grid,
        petsc_options=SUPERLU if COMM.size > 1 else None,
        petsc_options_prefix=f"ckpt_motion_{kind}_",
    )
    blade, outer, ends = blade_scene_facets(msh)
    prob.set_bcs(
        [
            prescribed_rotation(
                prob.V, outer, axis=axis, centre=centre, angle_per_step=wall_turn, name="outer"
            ),
            fixed(prob.V, ends, components=[2], name="ends"),
            prescribed_motion(prob.V, blade, body, name="blade"),
        ]
    )
    return prob, body


def _bodies(prob: MPMProblem) -> list[dict]:
    return [b.state() for b in prob.bodies()]


@pytest.mark.parametrize("kind", MOTIONS)
def test_restart_under_every_grid_motion_continues_exactly(mpi_tmp_path, kind):
    a, body_a = _scene(kind)
    a.solve(2, progress=False)
    folder = mpi_tmp_path / f"ck_{kind}"
    a.checkpoint(folder)
    snapshot = {
        "particles": _state(a),
        "Ug": a.forms.Ug.x.array.copy(),
        "bodies": _bodies(a),
        "motion": a.motion.state(),
        "step": a.step_index,
    }
    assert body_a.angle == pytest.approx(4 * DTHETA)
    ra = a.solve(2, progress=False)

    b, _ = _scene(kind)
    b.restore(folder)
    assert assert_same_particles(snapshot["particles"], _state(b), rtol=0.0) == 0.0
    np.testing.assert_array_equal(b.forms.Ug.x.array, snapshot["Ug"])
    assert b.step_index == snapshot["step"] == 2
    assert _bodies(b) == snapshot["bodies"]  # angle and translation, exactly
    assert b.motion.state() == snapshot["motion"]
    if kind != "reset":
        assert np.abs(snapshot["Ug"]).max() > 0.02  # the grid had moved
    rb = b.solve(2, progress=False)

    assert_same_particles(_state(a), _state(b), rtol=RTOL)
    np.testing.assert_allclose(b.forms.Ug.x.array, a.forms.Ug.x.array, rtol=0, atol=RTOL)
    assert _bodies(b) == _bodies(a)
    for x, y in zip(ra, rb, strict=True):
        np.testing.assert_allclose(y.torques["blade"], x.torques["blade"], rtol=RTOL)
        np.testing.assert_allclose(y.reactions["blade"], x.reactions["blade"], rtol=RTOL)
        assert y.iterations == x.iterations
