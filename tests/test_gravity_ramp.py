"""Gravity ramped on by the load steps (``MPMProblem(gravity_per_step=...)``).

An elastic column with the grid following the body is the updated-Lagrangian
finite-element method, whose F is exact on linear children, and Hencky elasticity is path
independent: whatever steps ramp the gravity on, the final state is the one reached with
all of it in one step (a problem with constant gravity, whose column is checked against
the exact σ_yy = −ρ₀ g (l₀ − Y) in ``test_demos.py``). A cut step takes its share of the
gravity, and a checkpoint carries the gravity reached.
"""

import dataclasses

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx

from fenicsx_mpm import HenckyElastic, MPMProblem, create_particles, fixed
from fenicsx_mpm.scenes.column import Column, run_column
from fenicsx_mpm.step_control import AdaptiveSteps, FixedSteps, solve_to

COMM = MPI.COMM_WORLD


def _small_column(**kw) -> MPMProblem:
    msh = dolfinx.mesh.create_box(
        COMM, [[0, 0, 0], [0.25, 1.5, 0.25]], [1, 3, 1], dolfinx.mesh.CellType.tetrahedron
    )
    p = create_particles(msh, "child-centroid", predicate=lambda x: x[1] < 1.0)
    material = HenckyElastic(E=1e3, nu=0.0)  # F: F̄ averages the increments of J, path dependent
    prob = MPMProblem(msh, p, material, formulation="F", mesh_motion="follow", **kw)

    def facets(where):
        return dolfinx.mesh.locate_entities_boundary(msh, 2, where)

    x_faces = facets(lambda x: np.isclose(x[0], 0) | np.isclose(x[0], 0.25))
    z_faces = facets(lambda x: np.isclose(x[2], 0) | np.isclose(x[2], 0.25))
    prob.set_bcs(
        [
            fixed(prob.V, x_faces, components=[0], name="x"),
            fixed(prob.V, z_faces, components=[2], name="z"),
            fixed(prob.V, facets(lambda x: np.isclose(x[1], 0)), components=[1], name="base"),
        ]
    )
    return prob


def test_any_steps_ramp_gravity_to_the_same_column():
    # All of g in one step against g ramped on in uneven steps and in the controller's.
    g = np.array([0.0, -20.0, 0.0])  # ρ₀ g l₀ / E = 0.02
    ref = _small_column(gravity=g)
    ref.solve_step()
    for controller in (FixedSteps([0.3, 1.2, 0.5, 2.0]), AdaptiveSteps(initial=0.1)):
        prob = _small_column(gravity_per_step=g / 4)
        results = solve_to(prob, 4.0, controller, progress=False)
        assert len(results) >= 4 and sum(r.size for r in results) == pytest.approx(4.0)
        np.testing.assert_allclose(prob.gravity, g, rtol=1e-14)
        np.testing.assert_allclose(prob.particles.tau, ref.particles.tau, rtol=1e-7, atol=1e-7)
        np.testing.assert_allclose(prob.particles.x, ref.particles.x, rtol=0, atol=1e-10)


def test_the_column_scene_records_its_steps():
    column = Column(height=1.0, width=0.25, E=1e3, rho=1.0, rule="child-centroid", steps=4)
    rec, failure = run_column(
        COMM, column, "Fbar", 2, column.gravity(0.01),
        step_control=lambda: FixedSteps([0.5, 1.5, 2.0]),
    )  # fmt: skip
    assert failure is None
    if COMM.rank == 0:
        assert rec["step_sizes"] == pytest.approx([0.5, 1.5, 2.0])
        assert rec["step_reasons"] == ["schedule", "schedule", "target"]
        assert len(rec["newton_iterations"]) == 3


def test_a_cut_step_takes_its_share_of_the_gravity():
    per_step = np.array([0.0, -2.0, 0.0])
    prob = _small_column(gravity_per_step=per_step)
    prob.solve_step(0.5)
    np.testing.assert_allclose(prob.gravity, 0.5 * per_step, rtol=1e-15)
    # Two iterations per attempt cannot converge a whole step: it is halved until they can,
    # each part adding its share; a failure leaves the gravity of the last converged step.
    prob.newton_options = dataclasses.replace(prob.newton_options, max_iterations=2)
    result = prob.solve_step(1.5)
    assert result.cuts > 0
    np.testing.assert_allclose(prob.gravity, 2.0 * per_step, rtol=1e-14)
    ref = _small_column(gravity=2.0 * per_step)
    ref.solve_step()
    np.testing.assert_allclose(prob.particles.tau, ref.particles.tau, rtol=1e-7, atol=1e-9)


def test_a_checkpoint_carries_the_gravity_reached(mpi_tmp_path):
    per_step = [0.0, -2.0, 0.0]
    a = _small_column(gravity_per_step=per_step)
    solve_to(a, 1.5, FixedSteps([0.5]), progress=False)
    a.checkpoint(mpi_tmp_path / "ck")
    b = _small_column(gravity_per_step=per_step)
    assert b.gravity is None
    b.restore(mpi_tmp_path / "ck")
    np.testing.assert_allclose(b.gravity, [0.0, -3.0, 0.0], rtol=1e-15)
    a.solve_step(0.5)
    b.solve_step(0.5)
    np.testing.assert_allclose(b.particles.tau, a.particles.tau, rtol=1e-12, atol=1e-12)
    # A problem whose gravity is not ramped is set up differently: refused.
    c = _small_column(gravity=[0.0, -3.0, 0.0])
    with pytest.raises(Exception, match="gravity"):
        c.restore(mpi_tmp_path / "ck")
