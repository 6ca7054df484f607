"""The structure of the speed–accuracy study's JSON (``bench/tradeoff.py --quick``).

Runs the quick study once (about a minute) and checks what every record holds, that every
problem is present with its known answer, and that the errors are finite and ≥ 0. It does
not check speed: the times are measurements, not requirements.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

from mpi4py import MPI

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

import tradeoff  # noqa: E402

pytestmark = pytest.mark.skipif(
    MPI.COMM_WORLD.size > 1, reason="the study starts its own processes (serial only)"
)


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


def test_every_record_has_the_required_keys_with_their_types(quick):
    assert quick["points"], "no points"
    for p in quick["points"]:
        for key, kind in tradeoff.REQUIRED_KEYS.items():
            assert key in p, f"{p.get('id')}: no {key!r}"
            if key == "error" and not p["converged"]:
                continue  # a failed run has no error, and says so
            assert isinstance(p[key], kind) and not isinstance(p[key], bool), (
                f"{p['id']}: {key} = {p[key]!r} is not {kind}"
            )
        assert p["problem"] in tradeoff.PROBLEMS
        assert p["settings"], f"{p['id']}: empty settings"
        assert p["dofs"] > 0 and p["particles"] > 0 and p["newton_solves"] >= 1
        assert p["wall_s"] > 0 and p["cpu_s"] > 0 and p["peak_rss_mb"] > 0
        assert isinstance(p["command"], str) and isinstance(p["ranks"], int)


def test_every_problem_is_present_and_converged_with_finite_errors(quick):
    present = {p["problem"] for p in quick["points"]}
    assert present == set(tradeoff.PROBLEMS)
    for p in quick["points"]:
        assert p["converged"], f"{p['id']} did not converge: {p.get('failure')}"
        assert math.isfinite(p["error"]) and p["error"] >= 0.0, p["id"]


def test_each_known_answer_is_recorded(quick):
    for p in quick["points"]:
        problem = quick["problems"][p["problem"]]
        assert p["known_answer"] == problem["known_answer"] != ""
        assert p["error_definition"] == problem["error"] != ""
    vane = [p for p in quick["points"] if p["problem"] == "vane"]
    assert all(math.isclose(p["extra"]["torque_limit"], 9.6191, rel_tol=1e-4) for p in vane)
    locking = [p for p in quick["points"] if p["problem"] == "locking"]
    assert all(p["extra"]["pressure_lame"] > 0 for p in locking)


def test_scaling_rows_and_references_are_recorded(quick):
    rows = quick["scaling"]["rows"]
    assert len(rows) >= 2
    for row in rows:
        assert row["particles"] > 0 and row["step_s"] > 0 and row["per_solve_parts_s"]
    slopes = quick["scaling"]["loglog_slopes_against_particles"]
    assert all(math.isfinite(v) for v in slopes.values()) and "per_solve" in slopes
    assert quick["fe_references"] and quick["fe_references"][0]["best_s"] > 0
    for key in ("machine", "date", "command", "commit", "duration_s"):
        assert quick[key], key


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
