"""The demos as tests: each runs in a subprocess with small arguments and its summary.json is
checked against the analytical or plain-FE reference.

The tests launch their own processes, so they run only when pytest itself runs on one rank.
"""

from pathlib import Path

import numpy as np
import pytest
from demo_runs import ROOT, error_line, run_demo, write_tiny_vane_mesh


def _run(demo: str, out: Path, *args: str, ranks: int = 1) -> dict:
    """Run a demo that must succeed (without a VTK X-server warning); its summary."""
    return run_demo(demo, out, *args, ranks=ranks)[1]


@pytest.mark.serial
def test_uniaxial_stretch_child_centroid_is_exact(tmp_path):
    s = _run(
        "demo_uniaxial_stretch.py",
        tmp_path,
        "--rule",
        "child-centroid",
        "--steps",
        "6",
        "--compare",
        "paper11-split",
        "--no-progress",
    )
    E, tau_y = 1.0e3, np.sqrt(1.5) * 400.0
    for form in ("F", "Fbar"):
        steps = s["formulations"][form]["steps"]
        assert len(steps) == 6
        for k, st in enumerate(steps, start=1):
            lam = 1.0 + 0.4 * k / 2.0
            exact = min(E * np.log(lam), tau_y)  # independent of the demo's own formula
            assert st["stretch"] == pytest.approx(lam, rel=1e-14)
            for key in ("tau22_mean", "tau22_min", "tau22_max", "tau22_q25", "tau22_q75"):
                assert abs(st[key] - exact) <= 1e-8 * exact, (form, k, key, st[key], exact)
            # Reaction: Cauchy stress × current area 4 J / λ, J = λ elastic, exp(τ_y/E) plastic.
            J = lam if E * np.log(lam) < tau_y else np.exp(tau_y / E)
            assert st["reaction_top"] == pytest.approx(exact / J * 4.0 * J / lam, rel=1e-8)
        assert s["formulations"][form]["max_rel_error_mean"] < 1e-8
        # The paper's 11 positions with tied particles split between children: exact too.
        assert s["rule_comparison"]["paper11-split"][form]["max_rel_error_mean"] < 1e-8
    assert s["children_occupancy"] == [1] * 8
    assert (tmp_path / "tau22.png").stat().st_size > 0
    # pyvista's picture, rendered off-screen on this headless run without an X warning.
    assert (tmp_path / "mesh_particles.png").stat().st_size > 0
    assert (tmp_path / "particles_F.xdmf").exists() and (tmp_path / "mesh_Fbar.xdmf").exists()


@pytest.mark.serial
def test_uniaxial_stretch_with_steps_chosen_by_the_solver_is_exact(tmp_path):
    # The homogeneous stretch is exact at any step, so the steps the controller chooses
    # (from 0.1 of --du, growing while Newton needs few solves, never above --du) land on
    # the exact stress at each stretch they reach; F̄ takes F's steps.
    args = ("--rule", "child-centroid", "--steps", "4", "--compare", "paper11-split")
    s = _run("demo_uniaxial_stretch.py", tmp_path, *args, "--step-control", "adaptive")
    E, tau_y = 1.0e3, np.sqrt(1.5) * 400.0
    assert s["parameters"]["step_control"] == "adaptive"
    sizes = {}
    for form in ("F", "Fbar"):
        steps = s["formulations"][form]["steps"]
        sizes[form] = [st["size"] for st in steps]
        assert sizes[form][0] == pytest.approx(0.1) and max(sizes[form]) <= 1.0 + 1e-12
        assert steps[0]["reason"] == ("initial" if form == "F" else "schedule")
        assert sum(sizes[form]) == pytest.approx(4.0, rel=1e-12) and len(steps) > 4
        lam = 1.0 + 0.4 * np.cumsum(sizes[form]) / 2.0
        for st, lk in zip(steps, lam, strict=True):
            exact = min(E * np.log(lk), tau_y)
            assert st["stretch"] == pytest.approx(lk, rel=1e-13)
            assert abs(st["tau22_mean"] - exact) <= 1e-8 * exact
            assert abs(st["tau22_max"] - st["tau22_min"]) <= 1e-8 * exact
        assert s["rule_comparison"]["paper11-split"][form]["converged_steps"] == len(steps)
        assert s["rule_comparison"]["paper11-split"][form]["max_rel_error_mean"] < 1e-8
    assert sizes["F"] == sizes["Fbar"]
    assert (tmp_path / "tau22.png").stat().st_size > 0


@pytest.mark.serial
def test_uniaxial_stretch_paper11_reports_the_claim(tmp_path):
    s = _run(
        "demo_uniaxial_stretch.py",
        tmp_path,
        "--steps",
        "5",
        "--compare",
        "",
        "--no-progress",
    )
    assert sum(s["children_occupancy"]) == 11
    claim = s["paper_claim"]
    assert claim["plastic_steps"] == [4, 5]  # yield at u = 1.2643, i.e. during step 4
    for form in ("F", "Fbar"):
        steps = s["formulations"][form]["steps"]
        # Σ V₀ τ₂₂ / Σ V₀ equals reaction × current height / initial volume (discrete
        # equilibrium with the virtual displacement (0, y, 0)), whatever the rule.
        for st in steps:
            height = 2.0 * st["stretch"]
            assert st["tau22_weighted"] == pytest.approx(
                st["reaction_top"] * height / 8.0, rel=1e-7
            )
        mean_ok = all(
            abs(st["tau22_mean"] - st["tau22_analytical"]) <= 0.01 * st["tau22_analytical"]
            for st in steps
            if st["step"] in claim["plastic_steps"]
        )
        assert claim["mean_within_1pct"][form] == mean_ok


@pytest.mark.serial
def test_fe_comparison_child_centroid_equals_fe(tmp_path):
    s = _run(
        "demo_fe_comparison.py",
        tmp_path,
        "--rules",
        "paper11",
        "--shifts",
        "0.1",
    )
    assert s["max_rel_difference"] < 1e-10
    # Any other quadrature departs from FE by far more than round-off.
    assert s["differences"]["rule:paper11"] > 1e-4
    assert s["differences"]["moved:0.1"] > 1e-6
    assert (tmp_path / "differences.png").exists()


@pytest.mark.serial
def test_fe_comparison_on_two_ranks(tmp_path):
    s = _run("demo_fe_comparison.py", tmp_path, "--rules", "degree-2", "--shifts", "0.1", ranks=2)
    assert s["parameters"]["ranks"] == 2
    assert s["max_rel_difference"] < 1e-10


@pytest.mark.serial
def test_column_self_weight_converges_without_cell_crossing(tmp_path):
    s = _run(
        "demo_column_self_weight.py",
        tmp_path,
        "--refinements",
        "2",
        "4",
        "8",
        "--steps",
        "2",
        "--no-progress",
    )
    small = s["small_load_study"]
    for form in ("F", "Fbar"):
        r = small[form]
        assert max(r["crossed"]) == 0.0
        assert np.all(np.diff(r["error"]) < 0), r["error"]
        # Piecewise-constant stress against a linear field: first order in L².
        assert 0.8 < r["rate"] < 1.3, r["rate"]
        # Top displacement against ∫ (λ − 1) dY on the finest mesh.
        assert r["top_displacement"][-1] == pytest.approx(small["top_displacement_exact"], rel=2e-2)
        # At the large load particles cross cells; the demo reports it.
        assert s[form]["crossed"][-1] > 0.5


@pytest.mark.serial
def test_column_self_weight_with_mixed_integration_converges_with_crossing(tmp_path):
    """``--integration mixed`` is recorded, and the error at the large load falls under
    refinement where standard integration's grows (σ_yy = −ρ₀ g (l₀ − Y) exactly)."""
    args = ("--refinements", "2", "4", "--small-load", "0", "--formulation", "F")
    s = _run("demo_column_self_weight.py", tmp_path, *args, "--integration", "mixed")
    assert s["parameters"]["integration"] == "mixed" and s["error"] is None
    r = s["F"]
    assert r["crossed"][-1] > 0.5  # the premise: particles crossed cells
    assert r["rate"] > 1.0, r["error"]
    assert r["error"][-1] < 0.05, r["error"]


# ---------------------------------------------------------------------------------------
# Failures: exit status 1, one line on stderr naming the problem, summary.json recording it.

STRETCH = "demo_uniaxial_stretch.py"
VANE = "demo_vane_shear.py"
QUICK_STRETCH = ("--compare", "", "--no-progress", "--steps", "2")


@pytest.mark.serial
@pytest.mark.parametrize(
    ("flag", "value"),
    [("--rtol", "0"), ("--du", "nan"), ("--steps", "0"), ("--E", "-1"), ("--rule", "nope")],
)
def test_stretch_refuses_bad_arguments(tmp_path, flag, value):
    proc, s = run_demo(STRETCH, tmp_path, *QUICK_STRETCH, flag, value, status=1)
    line = error_line(proc, STRETCH)
    assert flag in line and value in line, line
    assert flag in s["error"]
    assert s["formulations"] == {}  # refused before any work
    assert not list(tmp_path.glob("*.xdmf"))


@pytest.mark.serial
def test_stretch_failure_is_reported(tmp_path):
    # rtol below round-off: valid input, but no load step can converge.
    proc, s = run_demo(
        STRETCH, tmp_path, *QUICK_STRETCH, "--formulation", "F", "--rtol", "1e-17", status=1
    )
    line = error_line(proc, STRETCH)
    assert "load step 1 did not converge" in line
    r = s["formulations"]["F"]
    assert (r["converged_steps"], r["failed_at_step"], r["steps"]) == (0, 1, [])
    assert r["max_rel_error_mean"] is None
    assert "load step 1 did not converge" in r["failure"] and s["error"] == r["failure"]
    assert (tmp_path / "tau22.png").exists()  # the report is complete


@pytest.mark.serial
def test_demo_refuses_an_output_folder_it_cannot_write(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    proc, s = run_demo(STRETCH, blocker / "out", *QUICK_STRETCH, status=1)
    line = error_line(proc, STRETCH)
    assert "--out" in line and "cannot be written" in line and str(blocker / "out") in line
    assert s is None


@pytest.mark.serial
def test_vane_refuses_a_file_that_is_not_a_mesh(tmp_path):
    proc, s = run_demo(VANE, tmp_path, "--mesh", str(ROOT / "README.md"), status=1)
    line = error_line(proc, VANE)
    assert "--mesh" in line and "README.md" in line
    assert "not a mesh written by write_mesh_with_tags" in line and "XDMF" in line
    assert "README.h5" not in line  # not DOLFINx's own error
    assert s["error"] == line.split("error: ", 1)[1]
    assert s["torque"] == {}


@pytest.mark.serial
def test_vane_failure_keeps_the_converged_steps(tmp_path):
    mesh = write_tiny_vane_mesh(tmp_path / "tiny.xdmf")
    common = ("--mesh", str(mesh), "--formulation", "Fbar", "--no-xdmf")
    # Two Newton iterations per attempt: the elastic first step converges (2 solves),
    # the second (plastic, 5 solves uncut) does not even after 5 cuts.
    proc, s = run_demo(
        VANE, tmp_path / "fail", *common, "--steps", "4", "--max-iterations", "2", status=1
    )
    line = error_line(proc, VANE)
    assert "load step 2 did not converge" in line
    assert "load step 2 did not converge" in s["failed"]["Fbar"]
    assert len(s["torque"]["Fbar"]) == 2 and len(s["newton_iterations"]["Fbar"]) == 1
    # The converged step is the step of a run that stops there by itself.
    _, ref = run_demo(VANE, tmp_path / "ref", *common, "--steps", "1")
    assert ref["error"] is None and ref["failed"]["Fbar"] is None
    assert s["torque"]["Fbar"][1] == pytest.approx(ref["torque"]["Fbar"][1], rel=1e-12)


@pytest.mark.serial
def test_vane_with_steps_chosen_by_the_solver(tmp_path):
    # The small-rotation vane to the rotation of its schedule, in steps chosen by the
    # solver; F takes F̄'s steps, so the two are compared at the same rotations, and the
    # initial stiffness is the first step's torque over its own rotation.
    mesh = write_tiny_vane_mesh(tmp_path / "tiny.xdmf")
    args = ("--mesh", str(mesh), "--no-xdmf", "--steps", "4", "--late-after", "2")
    _, s = run_demo(VANE, tmp_path / "ad", *args, "--step-control", "adaptive")
    _, ref = run_demo(VANE, tmp_path / "ref", *args, "--formulation", "Fbar")
    assert s["error"] is None and s["step_control"] == "adaptive"
    sizes = s["step_size"]["Fbar"]
    assert s["step_size"]["F"] == pytest.approx(sizes, rel=1e-12)
    assert set(s["step_reason"]["F"]) <= {"schedule", "target"}
    assert sum(sizes) == pytest.approx(3e-4, rel=1e-12) and max(sizes) <= 1e-4 * (1 + 1e-12)
    assert s["rotation"] == pytest.approx(np.r_[0.0, np.cumsum(sizes)].tolist(), rel=1e-12)
    assert s["step_reason"]["Fbar"][0] == "initial" and s["step_reason"]["Fbar"][-1] == "target"
    for f in ("F", "Fbar"):
        assert s["initial_stiffness"][f] == pytest.approx(s["torque"][f][1] / sizes[0])
    # The same elastic first step as the schedule's; the end within the step error.
    assert s["torque"]["Fbar"][1] == pytest.approx(ref["torque"]["Fbar"][1], rel=1e-12)
    assert s["torque"]["Fbar"][-1] == pytest.approx(ref["torque"]["Fbar"][-1], rel=0.02)
