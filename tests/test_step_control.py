"""Step sizes chosen by the solver, against the exact homogeneous stretch.

The cube on rollers stretched along y with Hencky elasticity (ν = 0) and the grid following
the body is homogeneous at every size of step: F = diag(1, λ, 1) with λ = 1 + u / L, the
spectral norm of a step's ΔF − I is Δλ / λ. So the final state is known whatever steps the
controller takes, and the strain bound can be checked step by step.
"""

import numpy as np
import pytest
from cube_stretch import cube_stretch_setup

from fenicsx_mpm import (
    HenckyElastic,
    MPMProblem,
    create_particles,
)
from fenicsx_mpm.step_control import AdaptiveSteps, FixedSteps, StepChoice, solve_to

L, DU = 2.0, 0.2  # the nominal step stretches the cube by 10 %


def _stretch_problem():
    msh, V, bcs = cube_stretch_setup(L, DU)
    p = create_particles(msh, "child-centroid")
    return MPMProblem(msh, p, HenckyElastic(E=100.0, nu=0.0), V=V, bcs=bcs, mesh_motion="follow")


def test_adaptive_steps_reach_the_target_and_keep_the_strain_bound():
    prob = _stretch_problem()
    controller = AdaptiveSteps(initial=0.25, max_strain=0.06, target_solves=3)
    results = solve_to(prob, 6.0, controller, progress=False)
    sizes = np.array([r.size for r in results])
    assert sizes.sum() == pytest.approx(6.0, rel=1e-12)
    assert results[-1].choice.reason in ("target", "strain", "grow", "keep")
    assert {r.choice.reason for r in results} >= {"initial", "strain"}
    lam = 1.0 + np.cumsum(sizes) * DU / L
    # Each step's strain is Δλ/λ of the step start; the controller keeps it under the bound
    # from the second step on (the first is the user's).
    dlam = np.diff(np.r_[1.0, lam])
    np.testing.assert_allclose([r.strain_increment for r in results], dlam / (lam - dlam), 1e-9)
    assert max(r.strain_increment for r in results[1:]) <= 0.06
    np.testing.assert_allclose(prob.particles.F[:, 1, 1], lam[-1], rtol=1e-9)
    np.testing.assert_allclose(prob.particles.F[:, 1, 1], 1.0 + 6.0 * DU / L, rtol=1e-9)


@pytest.mark.parametrize(
    ("solves", "size", "reason"),
    [
        (3, 1.5, "grow"),
        (4, 1.0, "keep"),
        (8, 1.0, "keep"),
        (10, 0.5, "newton"),
        (16, 0.5, "newton"),
    ],
)
def test_a_band_of_newton_solves_keeps_the_step(solves, size, reason):
    """Between target_solves and max_solves the step is kept; above, it shrinks by
    target_solves / n, at most by the shrink factor (the documented rule)."""
    from types import SimpleNamespace

    controller = AdaptiveSteps(initial=1.0, target_solves=4, max_solves=8, shrink=0.5)
    controller.accept(SimpleNamespace(size=1.0, cuts=0, iterations=solves, strain_increment=0.0))
    choice = controller.propose()
    assert (choice.size, choice.reason) == (pytest.approx(size), reason)
    if solves == 10:  # 4 / 10 = 0.4 is below the shrink factor 0.5
        assert choice.size == 0.5
    # Without max_solves the band is empty: one solve above the target shrinks the step.
    alone = AdaptiveSteps(initial=1.0, target_solves=4)
    alone.accept(SimpleNamespace(size=1.0, cuts=0, iterations=5, strain_increment=0.0))
    assert alone.propose() == (StepChoice(0.8, "newton"))


def test_probes_grow_a_kept_step_and_back_off_when_they_cost_solves():
    """With probe_after = 3, three kept steps in a row are followed by a step growth times
    larger; a probe that needs too many solves shrinks and doubles the wait, one that stays
    in the band resets it (the documented rule, step by step)."""
    from types import SimpleNamespace

    controller = AdaptiveSteps(initial=1.0, target_solves=4, max_solves=8, probe_after=3)

    def step(solves):
        choice = controller.propose()
        result = SimpleNamespace(size=choice.size, cuts=0, iterations=solves,
                                 strain_increment=0.0, choice=choice)  # fmt: skip
        controller.accept(result)
        return controller.propose()

    assert [step(6) for _ in range(3)] == [StepChoice(1.0, "keep")] * 2 + [StepChoice(1.5, "probe")]
    assert step(10) == StepChoice(0.75, "newton")  # the probe cost solves: shrink, wait 6
    kept = [step(6).reason for _ in range(6)]
    assert kept == ["keep"] * 5 + ["probe"]
    saved = controller.state()
    assert step(7) == StepChoice(1.125, "keep")  # the probe held: the wait is 3 again
    assert [step(7).reason for _ in range(3)] == ["keep", "keep", "probe"]
    # A restarted controller continues the same way.
    again = AdaptiveSteps(initial=1.0, target_solves=4, max_solves=8, probe_after=3)
    again.set_state(saved)
    assert again.propose() == StepChoice(1.125, "probe")
    with pytest.raises(ValueError, match="probe_after must be ≥ 1"):
        AdaptiveSteps(probe_after=0)


def test_a_schedule_and_a_step_size():
    prob = _stretch_problem()
    results = solve_to(prob, 1.0, FixedSteps([0.5, 0.25]), progress=False)
    assert [r.size for r in results] == [0.5, 0.25, 0.25]
    assert [r.choice.reason for r in results] == ["schedule", "schedule", "target"]
    np.testing.assert_allclose(prob.particles.F[:, 1, 1], 1.0 + DU / L, rtol=1e-10)
    with pytest.raises(ValueError, match="size must be finite and > 0"):
        prob.solve_step(0.0)
    assert prob.step_index == 3


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"initial": 0.0}, "initial must be finite and > 0"),
        ({"min_size": 2.0, "max_size": 1.0}, "max_size must be ≥ min_size"),
        ({"growth": 1.0}, "growth must be > 1"),
        ({"shrink": 1.0}, r"shrink must be in \(0, 1\)"),
        ({"target_solves": 0}, "target_solves must be ≥ 1"),
        ({"max_strain": -1.0}, "max_strain must be > 0"),
        ({"target_solves": 4, "max_solves": 3}, "max_solves must be ≥ target_solves"),
    ],
)
def test_bad_controller_settings_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AdaptiveSteps(**kwargs)


def test_a_step_trimmed_to_the_target_leaves_the_proposal():
    """The last step of a run is trimmed to land on the target; the controller keeps what it
    proposed, so that a run continued to a further target (a restart) goes on with the
    steps of a run made in one go. Too many solves even in the trimmed step still shrink."""
    from types import SimpleNamespace

    def trimmed(size, solves):
        return SimpleNamespace(size=size, cuts=0, iterations=solves, strain_increment=0.0,
                               choice=StepChoice(size, "target"))  # fmt: skip

    controller = AdaptiveSteps(initial=1.0, target_solves=4, max_solves=8)
    controller.accept(trimmed(0.1, 3))
    assert controller.propose() == StepChoice(1.0, "initial")
    controller.accept(trimmed(0.1, 12))
    assert controller.propose() == StepChoice(pytest.approx(0.05), "newton")
    # On the exact stretch: to 1.3 and on to 6, the sizes of one run straight to 6.
    straight = solve_to(_stretch_problem(), 6.0, AdaptiveSteps(initial=0.25), progress=False)
    prob, again = _stretch_problem(), AdaptiveSteps(initial=0.25)
    first = solve_to(prob, 1.3, again, progress=False)
    assert first[-1].choice.reason == "target"
    rest = solve_to(prob, 6.0, again, start=1.3, progress=False)
    sizes = [r.size for r in straight]
    # The straight run's step at 1.3, shortened in the first run (to share the rest with
    # the last one, or trimmed).
    cut = next(i for i, r in enumerate(first) if r.choice.reason in ("finish", "target"))
    assert [r.size for r in first[:cut]] == pytest.approx(sizes[:cut], rel=1e-12)
    assert first[-1].size < sizes[cut]
    # The continued run goes on with the straight run's size there, not the trimmed one.
    assert (rest[0].size, rest[0].choice.reason) == (pytest.approx(sizes[cut]), "grow")


def test_the_last_two_steps_share_a_rest_shorter_than_two_steps():
    """A proposal that would leave less than itself for the last step is halved with it
    (no sliver at the end); a schedule keeps its sizes and trims the last."""
    prob = _stretch_problem()
    results = solve_to(prob, 2.5, AdaptiveSteps(initial=1.0, max_size=1.0), progress=False)
    assert [r.size for r in results] == pytest.approx([1.0, 0.75, 0.75], rel=1e-12)
    assert [r.choice.reason for r in results] == ["initial", "finish", "target"]
    np.testing.assert_allclose(prob.particles.F[:, 1, 1], 1.0 + 2.5 * DU / L, rtol=1e-10)
    schedule = solve_to(_stretch_problem(), 2.5, FixedSteps([1.0]), progress=False)
    assert [r.size for r in schedule] == pytest.approx([1.0, 1.0, 0.5], rel=1e-12)
