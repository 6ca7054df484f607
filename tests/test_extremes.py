"""The vane at its extremes: near incompressibility and load steps far too large.

On a small layered vane mesh (360 parents; the same mesh for every case, so the plateau
compared is that of the same discretisation):

* **ν → 0.5.** The limit torque 2π r_v² H c_u does not depend on ν, so F̄'s torque after
  1e-3 rad with ν = 0.49, 0.499 and 0.4999 must stay within 2 % of its value with ν = 0.3
  (measured: 0.06 %), while F locks: with ν = 0.4999 its torque is > 10 times F̄'s (27
  times, measured) and still rising. The normalised out-of-balance force has a round-off
  floor ≈ 4e-12 K/μ (2e-9 at ν = 0.499, 2e-8 at ν = 0.4999), so these runs use
  rtol = 1e-7; with the default 1e-9 at ν = 0.499 Newton stalls at the floor and the step
  stops with a ConvergenceError, the state kept.
* **A step ten times too large** (5e-4 rad at once instead of 10 steps of 5e-5) converges
  to the torque of the small steps within 1 % (0.25 %, measured: the difference is the
  path dependence of plasticity integrated in one step); made to fail (3 iterations, one
  cut) it stops with a ConvergenceError naming the step, the state before it intact.
"""

from mpi4py import MPI

import numpy as np
import pytest
from demo_runs import TINY_VANE, long_run

from fenicsx_mpm.meshes import create_layered_vane_mesh
from fenicsx_mpm.problem import ConvergenceError

COMM = MPI.COMM_WORLD
R_V, C_U = 0.05, 1e4 * np.sqrt(1.5)  # c_u = ρ_y / √2 with ρ_y = √3 · 10⁴ Pa
T_LIM = 2 * np.pi * R_V**3 * C_U
# To 1e-3 rad (the tiny mesh's plateau) in 5 steps: the elastic range (1.4e-4 rad) in two.
ROTATIONS = (1e-4, 1e-4, 2e-4, 2e-4, 2e-4)


@pytest.fixture(scope="module")
def mesh():
    return create_layered_vane_mesh(COMM, **TINY_VANE)


class Vane(long_run.Vane):
    """The vane on the small layered mesh; :meth:`turn` gives the torque over T_lim."""

    def __init__(self, mesh, nu: float, formulation: str, **options):
        super().__init__(
            COMM,
            mesh=mesh,
            nu=nu,
            formulation=formulation,
            petsc_options_prefix="extremes_",
            **options,
        )

    def turn(self, dtheta: float) -> float:
        return super().turn(dtheta).torques["blade"] / T_LIM


def _torques(mesh, nu: float, formulation: str) -> np.ndarray:
    vane = Vane(mesh, nu, formulation, rtol=1e-7)
    return np.array([vane.turn(d) for d in ROTATIONS])


def test_fbar_keeps_the_plateau_as_nu_goes_to_one_half_and_f_locks(mesh):
    reference = _torques(mesh, 0.3, "Fbar")
    assert 1.0 < reference[-1] < 1.15  # levelled off above T_lim (the band's width)
    assert reference[-1] - reference[-2] < 0.01 * reference[-1]
    for nu in (0.49, 0.499, 0.4999):
        fbar = _torques(mesh, nu, "Fbar")
        assert fbar[-1] == pytest.approx(reference[-1], rel=0.02), nu
        assert fbar[-1] - fbar[-2] < 0.01 * fbar[-1], nu  # a plateau too
    locked = _torques(mesh, 0.4999, "F")
    assert locked[-1] > 10.0 * reference[-1]
    assert locked[-1] - locked[-2] > 0.1 * locked[-2]  # and still rising


def test_the_default_tolerance_is_below_the_round_off_floor_at_nu_0499(mesh):
    vane = Vane(mesh, 0.499, "Fbar", max_iterations=8, max_cuts=0)
    x0 = vane.prob.particles.x.copy()
    with pytest.raises(ConvergenceError, match="load step 1 did not converge") as err:
        vane.turn(1e-4)
    stalled = [min(h.residuals) for h in err.value.history]
    assert all(1e-9 < r < 1e-7 for r in stalled), stalled  # at the floor, not diverging
    assert vane.prob.step_index == 0 and np.array_equal(vane.prob.particles.x, x0)


def test_a_step_ten_times_too_large_gives_the_small_steps_answer(mesh):
    small = Vane(mesh, 0.3, "Fbar")
    torque_small = [small.turn(5e-5) for _ in range(10)][-1]
    big = Vane(mesh, 0.3, "Fbar")
    torque_big = big.turn(5e-4)
    assert big.prob.motion.angle == pytest.approx(small.prob.motion.angle, rel=1e-12)
    assert torque_big == pytest.approx(torque_small, rel=0.01)


def test_a_step_that_cannot_converge_stops_with_the_state_intact(mesh):
    vane = Vane(mesh, 0.3, "Fbar", max_iterations=3, max_cuts=1)
    vane.turn(5e-5)
    before = vane.prob.particles.copy()
    ug = vane.prob.forms.Ug.x.array.copy()
    with pytest.raises(ConvergenceError, match="load step 2 did not converge after 1 step cuts"):
        vane.turn(5e-3)  # a hundred times the first step
    p = vane.prob
    assert p.step_index == 1 and p.motion.angle == pytest.approx(5e-5, rel=1e-12)
    np.testing.assert_array_equal(p.forms.Ug.x.array, ug)
    for name, value in before.arrays().items():
        np.testing.assert_array_equal(getattr(p.particles, name), value, err_msg=name)
