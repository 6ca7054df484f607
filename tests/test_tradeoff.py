"""The speed–accuracy study (``bench/tradeoff.py --quick``) against answers computed here.

Runs the quick study once (about a minute) and checks its rows against references this file
computes on its own, not against the study's or the demos' code: the uniaxial stretch
against E ln λ (and the top reaction against the force 4 τ₂₂ / λ it implies), the column's
top displacement against the finite-strain ODE solved with scipy, the thick cylinder
against Lamé's plane-strain pressure written in another form, the small-strain MPM step
against plain FE to round-off, and the vane's limit torque against 2π r_v² H c_u. It also
checks what the report needs from every record. It does not check speed: the times are
measurements, not requirements.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest
from scipy import integrate, optimize

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import tradeoff  # noqa: E402

pytestmark = pytest.mark.skipif(
    MPI.COMM_WORLD.size > 1, reason="the study starts its own processes (serial only)"
)

# The paper's stretch test (DESIGN §4): cube of edge 2, E = 1e3, ν = 0, ρ_y = 400.
STRETCH_EDGE, STRETCH_E, STRETCH_RHO_Y = 2.0, 1.0e3, 400.0
# The vane (Griffiths & Lane 1990): r_v = 0.05 m, H = r_v, ρ_y = √3·10⁴ Pa.
VANE_R, VANE_RHO_Y = 0.05, math.sqrt(3.0) * 1.0e4
# The thick cylinder of bench/thick_cylinder.py: a = 1, b = 2, E = 1e3, δ = 1e-3.
CYL_A, CYL_B, CYL_E, CYL_DELTA = 1.0, 2.0, 1.0e3, 1.0e-3
COLUMN_HEIGHT = 1.0  # the column demo's default l₀


@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    out = tmp_path_factory.mktemp("tradeoff") / "quick.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "tradeoff.py"), "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads(out.read_text())


def _rows(quick, problem, **settings):
    rows = [
        p
        for p in quick["points"]
        if p["problem"] == problem and all(p["settings"][k] == v for k, v in settings.items())
    ]
    assert rows, f"no {problem} row with {settings}"
    return rows


def test_every_problem_is_present_converged_and_complete(quick):
    assert {p["problem"] for p in quick["points"]} == set(tradeoff.PROBLEMS)
    for p in quick["points"]:
        assert p["converged"], f"{p['id']} did not converge: {p.get('failure')}"
        assert math.isfinite(p["error"]) and p["error"] >= 0.0, p["id"]
        assert all(key in p for key in tradeoff.REQUIRED_KEYS), p["id"]
        assert p["dofs"] > 0 and p["particles"] > 0 and p["newton_solves"] >= 1, p["id"]
    for key in ("machine", "date", "command", "commit", "duration_s"):
        assert quick[key], key


def _tau22_exact(stretch):
    """E ln λ up to the uniaxial yield stress √(3/2) ρ_y, then perfectly plastic."""
    return np.minimum(STRETCH_E * np.log(stretch), math.sqrt(1.5) * STRETCH_RHO_Y)


def test_stretch_with_child_centroids_is_E_ln_lambda_at_every_particle(quick):
    (row,) = _rows(quick, "stretch", rule="child-centroid", formulation="F")
    s, x = row["settings"], row["extra"]
    lam = 1.0 + s["du"] * np.arange(1, s["steps"] + 1) / STRETCH_EDGE
    np.testing.assert_allclose(x["stretch"], lam, rtol=1e-14)
    assert lam[-1] > 1.64  # the run goes past yield (λ_y = 1.63215)
    exact = _tau22_exact(lam)
    for key in ("tau22_mean", "tau22_min", "tau22_max"):
        np.testing.assert_allclose(x[key], exact, rtol=1e-8, err_msg=key)
    # Homogeneous, ν = 0: the section is 4 J / λ (elastic J = λ, plastic flow isochoric), so
    # the top force is σ₂₂ · 4 J / λ = 4 τ₂₂ / λ in both regimes.
    np.testing.assert_allclose(np.abs(x["reaction_top"]), 4.0 * exact / lam, rtol=1e-8)
    assert row["error"] < 1e-8


def test_stretch_error_is_the_mean_against_E_ln_lambda(quick):
    for row in _rows(quick, "stretch"):
        x = row["extra"]
        exact = _tau22_exact(np.array(x["stretch"]))
        error = np.max(np.abs(np.array(x["tau22_mean"]) - exact) / exact)
        assert row["error"] == pytest.approx(error, rel=1e-12, abs=1e-15), row["id"]
    # The paper's 11 points do not integrate the children exactly (docs/settings.md: 28–62 % off).
    (paper,) = _rows(quick, "stretch", rule="paper11")
    assert 0.1 < paper["error"] < 1.0


def _lame_pressure(E, nu, a, b, delta):
    """p = E δ (b² − a²) / (a (1 + ν) ((1 − 2ν) a² + b²)), the plane-strain thick cylinder."""
    return E * delta * (b**2 - a**2) / (a * (1.0 + nu) * ((1.0 - 2.0 * nu) * a**2 + b**2))


def test_locking_rows_against_lame(quick):
    for row in _rows(quick, "locking"):
        s, x = row["settings"], row["extra"]
        p_lame = _lame_pressure(CYL_E, s["nu"], CYL_A, CYL_B, CYL_DELTA)
        assert x["pressure_lame"] == pytest.approx(p_lame, rel=1e-12), row["id"]
        assert row["error"] == pytest.approx(abs(x["pressure"] / p_lame - 1.0), rel=1e-12)
    # n = 2 cubes across the wall: a few per cent where nothing locks, F̄ stays there at
    # ν = 0.4999 while F is stiffer by more than an order of magnitude.
    (compressible,) = _rows(quick, "locking", nu=0.3, formulation="F")
    (fbar,) = _rows(quick, "locking", nu=0.4999, formulation="Fbar")
    (f,) = _rows(quick, "locking", nu=0.4999, formulation="F")
    assert compressible["error"] < 0.1 and fbar["error"] < 0.1
    assert f["extra"]["pressure"] > 10.0 * _lame_pressure(CYL_E, 0.4999, CYL_A, CYL_B, CYL_DELTA)


def test_fe_rows_child_centroids_equal_plain_fe_to_round_off(quick):
    (exact,) = _rows(quick, "fe_comparison", case="child-centroid")
    assert exact["error"] < 1e-10
    # Any other rule is a quadrature error: well above round-off, below a few per cent.
    for row in _rows(quick, "fe_comparison"):
        if row["settings"]["case"].startswith("rule:"):
            assert 1e-4 < row["error"] < 0.1, row["id"]


def _column_top(load):
    """Top displacement of the column: l₀ ∫₀¹ (λ(s) − 1) ds, E ln λ = λ σ, σ = −load·E (1 − s)."""

    def lam(s):
        return optimize.brentq(lambda x: math.log(x) + x * load * (1.0 - s), 1e-3, 1.0, xtol=1e-15)

    value, _ = integrate.quad(lambda s: lam(s) - 1.0, 0.0, 1.0, epsabs=1e-14, epsrel=1e-12)
    return COLUMN_HEIGHT * value


def test_column_top_displacement_against_the_finite_strain_solution(quick):
    for row in _rows(quick, "column"):
        x = row["extra"]
        exact = _column_top(row["settings"]["load"])
        assert x["top_displacement_exact"] == pytest.approx(exact, rel=1e-9), row["id"]
        assert x["top_displacement"] == pytest.approx(exact, rel=0.05), row["id"]
    # Small strain, no cell crossing: the σ_yy error is first order in h (4.2 % at N = 4).
    (small,) = _rows(quick, "column", load=0.01)
    assert small["extra"]["crossed"] == 0.0 and small["error"] < 0.1


def test_vane_limit_torque_is_two_pi_r2_h_cu(quick):
    t_lim = 2.0 * math.pi * VANE_R**2 * VANE_R * VANE_RHO_Y / math.sqrt(2.0)
    assert t_lim == pytest.approx(9.6191, rel=1e-4)
    for row in _rows(quick, "vane"):
        x = row["extra"]
        assert x["torque_limit"] == pytest.approx(t_lim, rel=1e-12)
        ratios = np.array(x["torque_over_limit"])
        assert ratios[0] == 0.0 and np.all(np.diff(ratios) > 0.0)  # loading, no softening
        assert row["error"] == pytest.approx(abs(ratios[-1] - 1.0), rel=1e-12)


def test_vane_past_crossing_stays_at_the_limit_torque(quick):
    """The large-rotation row: streaming particles, and the plateau near 2π r_v² H c_u."""
    t_lim = 2.0 * math.pi * VANE_R**2 * VANE_R * VANE_RHO_Y / math.sqrt(2.0)
    (row,) = _rows(quick, "vane_large")
    x = row["extra"]
    assert x["crossed_total"] > 0 and x["lost"] == 0  # particles stream, none lost
    target = row["settings"]["target"]
    assert target <= x["theta_end"] < target + 2e-3  # reached by the last step (≤ 2e-3 rad)
    ratios, rotation = np.array(x["torque_over_limit"]), np.array(x["rotation"])
    plateau = ratios[rotation >= 1e-3 * (1 - 1e-12)]
    assert 1.0 < plateau.min() and plateau.max() < 1.05  # small layered mesh: about 1.024
    assert x["plateau_min"] == pytest.approx(plateau.min(), rel=1e-12)
    assert row["error"] == pytest.approx(np.abs(plateau - 1.0).max(), rel=1e-12)
    assert t_lim == pytest.approx(9.6191, rel=1e-4)


def test_reused_points_are_copied_not_run(quick, tmp_path):
    """``--reuse`` of a study with the same plan copies every point and runs none."""
    first = tmp_path / "first.json"
    first.write_text(json.dumps(quick))
    again = tmp_path / "again.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "bench" / "tradeoff.py"), "--quick", "--reuse", str(first),
         "--out", str(again)],
        capture_output=True, text=True, cwd=ROOT, timeout=300,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-2000:]
    data = json.loads(again.read_text())
    assert [p["id"] for p in data["points"]] == [p["id"] for p in quick["points"]]
    assert data["reused"]["points"] == [p["id"] for p in quick["points"]]
    for old, new in zip(quick["points"], data["points"], strict=True):
        assert new["error"] == old["error"] and new["reused_from"]["date"] == quick["date"]
    assert data["duration_s"] < 60.0  # nothing was run


def test_report_writes_every_table_and_figure(quick, tmp_path):
    import report

    data = tmp_path / "quick.json"
    data.write_text(json.dumps(quick))
    report.main([str(data), "--report", str(tmp_path / "R.md"), "--figures", str(tmp_path / "f")])
    text = (tmp_path / "R.md").read_text()
    for problem in tradeoff.PROBLEMS:
        assert (tmp_path / "f" / f"pareto_{problem}.png").stat().st_size > 0
        assert f"(`{problem}`)" in text
    assert (tmp_path / "f" / "scaling.png").exists() and "Log–log slopes" in text
    assert all(p["id"] in text for p in quick["points"])
    rows = quick["scaling"]["rows"]
    assert len(rows) >= 2 and all(r["particles"] > 0 and r["step_s"] > 0 for r in rows)
