"""The demos as tests: each runs in a subprocess with small arguments and its summary.json is
checked against the analytical or plain-FE reference.

The tests launch their own processes, so they run only when pytest itself runs on one rank.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

DEMOS = Path(__file__).resolve().parent.parent / "demos"
MPIEXEC = Path(sys.executable).parent / "mpiexec"


def _run(demo: str, out: Path, *args: str, ranks: int = 1) -> dict:
    cmd = [sys.executable, str(DEMOS / demo), "--out", str(out), *args]
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks), *cmd]
    env = dict(os.environ, MPLBACKEND="Agg")
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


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
    assert (tmp_path / "particles_F.xdmf").exists() and (tmp_path / "mesh_Fbar.xdmf").exists()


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
