"""The speed–accuracy trade: error against cost for each setting, on problems with known answers.

Every point is one run of one problem with one set of settings, in a child process of its
own: a demo's command line (``--out`` a temporary folder), ``bench/tradeoff.py --point``
for the problems without a demo (the thick cylinder, the plain FE solve, the vane meshes)
or ``bench/scaling.py --one`` for the scaling rows. From the child the study records

* ``wall_s``: the analysis' own time as the demo measures it (``run_time`` or
  ``run_time_s`` in its summary.json: set-up of the problems and the load steps, without
  imports, mesh reading and plots), and ``process_wall_s``, the child's wall time;
* ``cpu_s`` and ``peak_rss_mb``: ``os.wait4`` of the child. Under ``mpiexec`` they cover
  the whole process tree: ``cpu_s`` is the sum over the ranks (and mpiexec), and
  ``peak_rss_mb`` the largest peak of any one process in it, i.e. of one rank (Linux's
  ``ru_maxrss`` of a tree is a maximum, not a sum);
* ``dofs`` (3 × the P1-iso-P2 nodes = 3 × (vertices + edges) of the mesh of parents),
  ``particles``, ``newton_solves`` (linear solves of the converged attempts, the
  predictor included), ``converged``, the command line and the load average before the
  point.

    python bench/tradeoff.py --quick --out out/tradeoff_quick.json   # about 2 minutes
    python bench/tradeoff.py --full --out bench/results/tradeoff_full.json
    python bench/report.py bench/results/tradeoff_full.json          # REPORT.md, figures
    # only the points a new plan adds, the others copied from an earlier full run:
    python bench/tradeoff.py --full --reuse bench/results/tradeoff_full.json --out new.json

The machine may be shared: wall-clock times scatter (the load average is recorded per
point); CPU times are steadier.
"""

import argparse
import datetime
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEMOS = ROOT / "demos"
BENCH = ROOT / "bench"
POINT_TIMEOUT_S = 1800.0

PROBLEMS: dict[str, dict[str, str]] = {
    "column": {
        "title": "Column under self-weight",
        "known_answer": "σ_yy(Y) = −ρ₀ g (l₀ − Y) at every strain (ν = 0, lateral rollers)",
        "error": "relative particle L² error of σ_yy at the end of the load "
        "(demos/demo_column_self_weight.py: error of the finest mesh)",
    },
    "stretch": {
        "title": "Uniaxial stretch of the five-tet cube",
        "known_answer": "τ₂₂ = E ln λ up to √(3/2) ρ_y = 489.898, then constant",
        "error": "largest relative error of the mean τ₂₂ over the load steps "
        "(max_rel_error_mean); the spread (max − min) is recorded beside it",
    },
    "vane": {
        "title": "Vane shear test",
        "known_answer": "T_lim = 2π r_v² H c_u = 9.6191 N m",
        "error": "|T_end / T_lim − 1| with T_end the torque of the last step (at 1e-3 rad in "
        "the full study); theta_99 = rotation where the torque first reaches 0.99 T_end",
    },
    "vane_large": {
        "title": "Vane turned through a large angle (particles streaming)",
        "known_answer": "T_lim = 2π r_v² H c_u = 9.6191 N m at every rotation past the rise",
        "error": "largest |T / T_lim − 1| from 1e-3 rad to the target (the plateau); the "
        "plateau's least and largest T / T_lim are recorded beside it",
    },
    "locking": {
        "title": "Thick cylinder, near incompressibility (locking)",
        "known_answer": "Lamé's plane-strain inner pressure for u_r(a) = δ, σ_rr(b) = 0",
        "error": "|p / p_Lamé − 1|, p the radial resultant of the inner nodes' forces "
        "over the inner area",
    },
    "fe_comparison": {
        "title": "Small strain against plain FE",
        "known_answer": "DOLFINx FE on the same P1-iso-P2 space with the exact per-child rule",
        "error": "‖Δu_MPM − u_FE‖ / ‖u_FE‖ over all DOFs",
    },
}
"""The problems of the study with their known answers and error definitions."""

REQUIRED_KEYS: dict[str, type | tuple[type, ...]] = {
    "problem": str,
    "settings": dict,
    "error": (float, int),
    "wall_s": (float, int),
    "cpu_s": (float, int),
    "peak_rss_mb": (float, int),
    "dofs": int,
    "particles": int,
    "newton_solves": int,
}
"""Keys every point has, with their types (``error`` is ``None`` only if not converged)."""

VANE_LARGE_TARGET = 0.1
"""Rotation of the large-rotation points (rad): far past the 0.021 rad at which standard
integration leaves the ±5 % band, with the demo's default schedule (about 60 steps)."""

VANE_SCHEDULE = {"dtheta": 5e-5, "late_after": 4, "dtheta_late": 1e-4, "steps": 12}  # to 1e-3
VANE_SMALL = {"growth": 1.4, "n_arc": 5, "n_z": 1, "inner_size": 0.5, "outer_size": 1.2}
VANE_RINGS = {  # first ring / r_v and rings, the band ending near 1.13–1.18 r_v
    "ring-0.03": {**VANE_SMALL, "first_layer": 0.03, "layers": 3},
    "ring-0.0075": {**VANE_SMALL, "first_layer": 0.0075, "layers": 7},
    "ring-0.015-nz2": {**VANE_SMALL, "first_layer": 0.015, "layers": 5, "n_z": 2},
}


# --------------------------------------------------------------------------- the plan
def _column(n, load, form="F", rule="child-centroid", steps=4, integration="particles"):
    return {"problem": "column", "settings": {
        "N": n, "h": 1.0 / n, "load": load, "formulation": form, "rule": rule, "steps": steps,
        "integration": integration,
        "deformation": "small" if load <= 0.01 else "large"}}  # fmt: skip


def _stretch(rule, form, du=0.4):
    steps = round(4.0 / du)  # the same final stretch, λ = 3
    return {"problem": "stretch", "settings": {
        "rule": rule, "formulation": form, "du": du, "steps": steps}}  # fmt: skip


def _vane(mesh, form="Fbar", *, rule="child-centroid", solver="direct", ranks=1,
          integration="particles", **schedule):  # fmt: skip
    sched = {**VANE_SCHEDULE, **schedule}
    return {"problem": "vane", "ranks": ranks, "settings": {
        "mesh": mesh, "formulation": form, "rule": rule, "solver": solver, "ranks": ranks,
        "integration": integration,
        **sched, "theta_end": sched["dtheta"] * min(sched["late_after"], sched["steps"])
        + sched["dtheta_late"] * max(sched["steps"] - sched["late_after"], 0)}}  # fmt: skip


def _vane_large(integration, rule="children-degree-2", target=VANE_LARGE_TARGET, ranks=1,
                steps="schedule"):  # fmt: skip
    # Standard integration cuts steps past 0.02 rad (about a minute a step): a shorter run.
    target = min(target, 0.03) if integration == "particles" else target
    return {"problem": "vane_large", "ranks": ranks, "settings": {
        "mesh": "layered-small", "formulation": "Fbar", "rule": rule,
        "integration": integration, "ranks": ranks, "target": target,
        "step_control": steps}}  # fmt: skip


def _locking(nu, form, n=4):
    return {"problem": "locking", "settings": {"nu": nu, "formulation": form, "n": n,
            "rule": "child-centroid", "rtol": 1e-7}}  # fmt: skip


def _fe(cells, case):
    return {"problem": "fe_comparison", "settings": {"cells": list(cells), "case": case,
            "mesh": "x".join(map(str, cells))}}  # fmt: skip


def plan(mode: str) -> dict:
    """The points, the plain FE references and the scaling sizes of a mode.

    Args:
        mode: ``"quick"`` (a couple of points per problem, about 2 minutes) or ``"full"``.

    Returns:
        ``{"points": [...], "fe_references": [cells, ...], "scaling_sizes": [n, ...],
        "vane_meshes": {name: create_layered_vane_mesh parameters}}``.

    Raises:
        ValueError: If the mode is unknown.
    """
    if mode == "quick":
        points = [
            _column(2, 0.3), _column(4, 0.3), _column(4, 0.01, "Fbar"),
            _stretch("child-centroid", "F"), _stretch("paper11", "Fbar"),
            _vane("layered-small", steps=4), _locking(0.3, "F", 2), _locking(0.4999, "F", 2),
            _locking(0.4999, "Fbar", 2), _fe((8, 2, 2), "child-centroid"),
            _fe((8, 2, 2), "rule:paper11"), _vane_large("mixed", "child-centroid", 0.006),
        ]  # fmt: skip
        return {"points": points, "fe_references": [(8, 2, 2)], "scaling_sizes": [6, 8],
                "vane_meshes": {}}  # fmt: skip
    if mode != "full":
        raise ValueError(f"plan: mode must be 'quick' or 'full', got {mode!r}")
    points = []
    for load in (0.01, 0.3):
        for form in ("F", "Fbar"):
            points += [_column(n, load, form) for n in (2, 4, 8, 16)]
        points += [_column(8, load, "F", rule) for rule in ("paper11", "degree-6")]
    points += [_column(8, 0.3, "F", steps=s) for s in (1, 2, 8, 16)]
    # Mixed integration (added after the first full run, so the ids above keep their rows).
    for form in ("F", "Fbar"):
        points += [_column(n, 0.3, form, integration="mixed") for n in (2, 4, 8, 16)]
    points += [_column(16, 0.01, form, integration="mixed") for form in ("F", "Fbar")]
    rules = ("paper11", "paper11-split", "child-centroid", "degree-6", "xg-3", "xg-4")
    points += [_stretch(rule, form) for rule in rules for form in ("F", "Fbar")]
    points += [_stretch("paper11", form, du) for form in ("F", "Fbar") for du in (0.2, 0.8)]
    points += [_stretch("child-centroid", "F", du) for du in (0.2, 0.8)]
    points += [
        _vane("layered-small"),
        _vane("layered-small", "F"),
        _vane("layered-small", rule="paper11"),
        _vane("layered-small", dtheta=1e-4, late_after=2, dtheta_late=2e-4, steps=6),
        _vane("layered-small", dtheta=1e-4, late_after=10, dtheta_late=1e-4, steps=10),
        _vane("layered-small", dtheta=2.5e-5, late_after=8, dtheta_late=5e-5, steps=24),
        _vane("layered-small", solver="iterative"),
        _vane("layered-small", ranks=2),
        _vane("layered-small", solver="iterative", ranks=2),
        _vane("coarse"),
        _vane("coarse", "F"),
        *(_vane(name) for name in VANE_RINGS),
        _vane("ring-0.03", "F"),
        _vane("paper", ranks=2),
        _vane("layered", ranks=2),
        _vane("layered-small", integration="mixed"),
        _vane("layered-small", "F", integration="mixed"),
    ]
    points += [
        _vane_large("particles"),
        _vane_large("filled"),
        _vane_large("mixed"),
        _vane_large("filled", "child-centroid"),
        _vane_large("mixed", "child-centroid"),
        # The steps chosen by the solver (the demo's default since 2026-12-19).
        _vane_large("filled", steps="adaptive"),
        _vane_large("filled", "child-centroid", steps="adaptive"),
        _vane_large("mixed", "child-centroid", steps="adaptive"),
    ]
    for n in (2, 4, 8):
        points += [
            _locking(nu, f, n) for nu in (0.3, 0.45, 0.49, 0.499, 0.4999) for f in ("F", "Fbar")
        ]
    points += [_locking(nu, f, 16) for nu in (0.3, 0.4999) for f in ("F", "Fbar")]
    cases = ["child-centroid", "rule:paper11", "rule:degree-2", "rule:xg-3", "rule:degree-6",
             "moved:0.05", "moved:0.2"]  # fmt: skip
    for cells in ((8, 2, 2), (16, 4, 4)):
        points += [_fe(cells, case) for case in cases]
    points += [
        _fe((32, 8, 8), case) for case in ("child-centroid", "rule:paper11", "rule:degree-6")
    ]
    return {
        "points": points,
        "fe_references": [(8, 2, 2), (16, 4, 4), (32, 8, 8)],
        "scaling_sizes": [6, 9, 12, 18, 27],
        "vane_meshes": VANE_RINGS,
    }


# --------------------------------------------------------------------------- child processes
def _python() -> list[str]:
    return [sys.executable]


def _mpiexec() -> str:
    beside = Path(sys.executable).parent / "mpiexec"
    return str(beside) if beside.exists() else (shutil.which("mpiexec") or "mpiexec")


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), *filter(None, [env.get("PYTHONPATH")])])
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def run_child(cmd: list[str], workdir: Path, timeout: float = POINT_TIMEOUT_S) -> dict:
    """Run a command and measure it with ``os.wait4``.

    Args:
        cmd: The command line.
        workdir: Folder for its stdout and stderr files.
        timeout: Seconds after which the process group is killed.

    Returns:
        ``returncode``, ``process_wall_s``, ``cpu_s`` (user + system of the process tree),
        ``peak_rss_mb`` (largest peak of a process in it), ``stdout``, ``stderr`` (tails).
    """
    out, err = workdir / "stdout.txt", workdir / "stderr.txt"
    with out.open("w") as fo, err.open("w") as fe:
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            cmd, stdout=fo, stderr=fe, env=_env(), cwd=ROOT, start_new_session=True
        )
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() - t0 > timeout:
                os.killpg(proc.pid, signal.SIGKILL)
            time.sleep(0.05)
        wall = time.perf_counter() - t0
    proc.returncode = os.waitstatus_to_exitcode(status)  # reaped by wait4, not by Popen
    return {
        "returncode": proc.returncode,
        "process_wall_s": wall,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_rss_mb": usage.ru_maxrss / 1024.0,
        "stdout": out.read_text()[-3000:],
        "stderr": err.read_text()[-3000:],
    }


def _launch(script: list[str], ranks: int) -> list[str]:
    if ranks == 1:
        return _python() + script
    return [_mpiexec(), "-n", str(ranks), *_python(), *script]


def _point_cmd(spec: dict, out: Path, meshes: dict) -> list[str]:
    s, problem = spec["settings"], spec["problem"]
    if problem == "column":
        script = [str(DEMOS / "demo_column_self_weight.py"),
                  "--refinements", "1", str(s["N"]), "--small-load", "0",
                  "--load", repr(s["load"]), "--formulation", s["formulation"],
                  "--rule", s["rule"], "--steps", str(s["steps"]),
                  "--integration", s.get("integration", "particles")]  # fmt: skip
        script += ["--no-progress"]
    elif problem == "stretch":
        script = [str(DEMOS / "demo_uniaxial_stretch.py"), "--rule", s["rule"],
                  "--formulation", s["formulation"], "--du", repr(s["du"]),
                  "--steps", str(s["steps"]), "--compare", "", "--no-progress"]  # fmt: skip
    elif problem == "vane":
        mesh = meshes.get(s["mesh"], {}).get("path", s["mesh"])
        script = [str(DEMOS / "demo_vane_shear.py"), "--mesh", str(mesh),
                  "--formulation", s["formulation"], "--rule", s["rule"],
                  "--solver", s["solver"], "--dtheta", repr(s["dtheta"]),
                  "--late-after", str(s["late_after"]), "--dtheta-late", repr(s["dtheta_late"]),
                  "--steps", str(s["steps"]), "--no-xdmf",
                  "--integration", s.get("integration", "particles")]  # fmt: skip
    elif problem == "vane_large":
        script = [str(DEMOS / "demo_vane_large_rotation.py"), "--mesh", s["mesh"],
                  "--formulation", s["formulation"], "--rule", s["rule"],
                  "--integration", s["integration"], "--target", repr(s["target"]),
                  "--steps", s.get("step_control", "schedule"),
                  "--no-xdmf", "--snapshots", ""]  # fmt: skip
    elif problem == "locking":
        job = {"kind": "locking", **{k: s[k] for k in ("nu", "formulation", "n", "rule", "rtol")}}
        script = [str(Path(__file__).resolve()), "--point", json.dumps(job)]
    elif problem == "fe_comparison":
        case = s["case"]
        rules = case.split(":", 1)[1] if case.startswith("rule:") else ""
        shifts = case.split(":", 1)[1] if case.startswith("moved:") else ""
        script = [str(DEMOS / "demo_fe_comparison.py"), "--n", *map(str, s["cells"]),
                  "--rules", rules, "--shifts", shifts]  # fmt: skip
    else:
        raise ValueError(f"unknown problem {problem!r}")
    return _launch([*script, "--out", str(out)], spec.get("ranks", 1))


def _p2_box_dofs(cells) -> int:
    # Vertices + edges of create_box's 6-tetrahedra cubes = the (2n+1)³ lattice: each
    # face and each cube has exactly one diagonal, whose midpoint is that lattice point.
    nx, ny, nz = cells
    return 3 * (2 * nx + 1) * (2 * ny + 1) * (2 * nz + 1)


def _rule_size(rule: str) -> int:
    from fenicsx_mpm.generation import particle_rule

    return len(particle_rule(rule)[1])


def _theta_99(rotation: list[float], torque: list[float]) -> float | None:
    """First rotation at which the torque reaches 0.99 of its last value (interpolated)."""
    target = 0.99 * torque[-1]
    for k in range(1, len(torque)):
        if torque[k] >= target:
            t0, t1 = torque[k - 1], torque[k]
            frac = (target - t0) / (t1 - t0) if t1 != t0 else 1.0
            return rotation[k - 1] + frac * (rotation[k] - rotation[k - 1])
    return None


def _extract(spec: dict, summary: dict, meshes: dict) -> dict:
    """error, wall_s, dofs, particles, newton_solves, converged and extras of a summary."""
    s, problem = spec["settings"], spec["problem"]
    if problem == "column":
        res = summary[s["formulation"]]
        cells = (max(1, round(0.25 * s["N"])), s["N"] + 2, max(1, round(0.25 * s["N"])))
        failed = res["failed_at_step"][-1]
        parents_below = 6 * cells[0] * cells[2] * s["N"]
        return {
            "error": res["error"][-1],
            "wall_s": summary["run_time_s"],
            "wall_s_source": "run_time_s (both meshes of the demo's --refinements 1 N)",
            "dofs": _p2_box_dofs(cells),
            "particles": parents_below * _rule_size(s["rule"]),
            "newton_solves": int(sum(res["newton_iterations"][-1])),
            "converged": failed is None and summary.get("error") is None,
            "extra": {"crossed": res["crossed"][-1], "max_abs_error": res["max_abs_error"][-1],
                      "rate_vs_N1": res["rate"], "top_displacement": res["top_displacement"][-1],
                      "top_displacement_exact": summary.get("top_displacement_exact")},
        }  # fmt: skip
    if problem == "stretch":
        res = summary["formulations"][s["formulation"]]
        spreads = res["spread"]
        return {
            "error": res["max_rel_error_mean"],
            "wall_s": summary["run_time_s"],
            "wall_s_source": "run_time_s",
            "dofs": 78,  # five-tet cube: 8 vertices + 18 edges
            # five parents, each with the main rule's particles per child
            "particles": int(res.get("num_particles", 5 * sum(summary["children_occupancy"]))),
            "newton_solves": int(sum(st["newton_iterations"] for st in res["steps"])),
            "converged": res["failed_at_step"] is None,
            "extra": {"max_spread": max(spreads) if spreads else None,
                      "max_spread_over_tau_y": max(spreads) / 489.898 if spreads else None,
                      "max_rel_error_mean_plastic": res.get("max_rel_error_mean_plastic"),
                      "converged_steps": res["converged_steps"],
                      **{key: [st[key] for st in res["steps"]] for key in (
                          "stretch", "tau22_mean", "tau22_min", "tau22_max", "reaction_top")}},
        }  # fmt: skip
    if problem == "vane":
        f = s["formulation"]
        torque, rotation = summary["torque"][f], summary["rotation"]
        t_lim = summary["torque_limit_analytical"]
        rotation = rotation[: len(torque)]
        return {
            "error": abs(torque[-1] / t_lim - 1.0),
            "wall_s": summary["run_time"][f],
            "wall_s_source": "run_time[formulation]",
            "dofs": meshes[s["mesh"]]["dofs"],
            "particles": int(summary["particles"][f]),
            "newton_solves": int(sum(summary["newton_iterations"][f])),
            "converged": summary["failed"][f] is None and len(torque) == s["steps"] + 1,
            "extra": {"torque_ratio_end": torque[-1] / t_lim, "theta_end": rotation[-1],
                      "theta_99": _theta_99(rotation, torque), "torque_limit": t_lim,
                      "parents": summary["parents"], "cuts": sum(summary["cuts"][f]),
                      "line_search_halvings": sum(summary["backtracks"][f]),
                      "torque_over_limit": [t / t_lim for t in torque], "rotation": rotation},
        }  # fmt: skip
    if problem == "vane_large":
        f = s["formulation"]
        ratio, plateau = summary["torque_ratio"][f], summary["plateau"][f]
        rotation = summary["rotation"][: len(ratio)]
        reached = summary["failed"][f] is None and rotation[-1] >= s["target"] * (1 - 1e-9)
        lo, hi = plateau["min"], plateau["max"]
        return {
            "error": max(abs(lo - 1.0), abs(hi - 1.0)) if lo is not None else None,
            "wall_s": summary["run_time"][f],
            "wall_s_source": "run_time[formulation]",
            "dofs": meshes[s["mesh"]]["dofs"] if s["mesh"] in meshes else 0,
            "particles": int(summary["particles"][f]),
            "newton_solves": int(sum(summary["newton_solves"][f])),
            "converged": reached,
            "extra": {"plateau_min": lo, "plateau_max": hi, "theta_end": rotation[-1],
                      "steps": len(ratio) - 1, "cuts": sum(summary["cuts"][f]),
                      "crossed_total": summary["particles_crossed_total"][f][-1],
                      "lost": summary["lost_particles"][f][-1],
                      "solves_per_step": sum(summary["newton_solves"][f]) / max(len(ratio) - 1, 1),
                      "torque_over_limit": ratio, "rotation": rotation,
                      "failed": summary["failed"][f]},
        }  # fmt: skip
    if problem == "locking":
        return {
            "error": summary["error"] if summary["converged"] else None,
            "wall_s": summary["run_time"],
            "wall_s_source": "run_time (problem set-up and the step)",
            "dofs": summary["dofs"],
            "particles": summary["particles"],
            "newton_solves": summary["newton_solves"],
            "converged": summary["converged"],
            "extra": {k: summary[k] for k in ("pressure", "pressure_lame", "parents", "failure")},
        }
    case = s["case"]
    diff = (
        summary["max_rel_difference"] if case == "child-centroid" else summary["differences"][case]
    )
    return {
        "error": diff,
        "wall_s": summary["run_time_s"],
        "wall_s_source": "run_time_s (the child-centroid MPM step and this case's step)",
        "dofs": _p2_box_dofs(s["cells"]),
        "particles": int(summary["num_particles"][case]),
        "newton_solves": 1 if case == "child-centroid" else 2,
        "converged": diff is not None,
        "extra": {"num_lost": summary["num_lost"][case]},
    }


def run_point(spec: dict, meshes: dict, tmp: Path) -> dict:
    """Run one point and return its record (``converged`` False if it failed)."""
    folder = Path(tempfile.mkdtemp(dir=tmp))
    out = folder / "out"
    cmd = _point_cmd(spec, out, meshes)
    load = os.getloadavg()[0]
    child = run_child(cmd, folder)
    record = {
        "problem": spec["problem"],
        "settings": spec["settings"],
        "ranks": spec.get("ranks", 1),
        "known_answer": PROBLEMS[spec["problem"]]["known_answer"],
        "error_definition": PROBLEMS[spec["problem"]]["error"],
        "command": " ".join(repr(c) if c == "" else c for c in cmd),
        "load_average_1min": load,
        "returncode": child["returncode"],
        "process_wall_s": child["process_wall_s"],
        "cpu_s": child["cpu_s"],
        "peak_rss_mb": child["peak_rss_mb"],
    }
    summary_path = out / "summary.json"
    try:
        summary = json.loads(summary_path.read_text())
        record.update(_extract(spec, summary, meshes))
    except (OSError, KeyError, TypeError, IndexError, ValueError) as err:
        record.update({"error": None, "wall_s": child["process_wall_s"], "dofs": 0,
                       "particles": 0, "newton_solves": 0, "converged": False,
                       "failure": f"{type(err).__name__}: {err}",
                       "stderr": child["stderr"][-1500:]})  # fmt: skip
    if child["returncode"] != 0:
        record["converged"] = False
        record.setdefault("stderr", child["stderr"][-1500:])
    shutil.rmtree(folder, ignore_errors=True)
    return record


def run_helper(job: dict, tmp: Path) -> tuple[dict, dict]:
    """Run ``tradeoff.py --point job`` serially; its JSON result and its measurements."""
    folder = Path(tempfile.mkdtemp(dir=tmp))
    child = run_child(
        [*_python(), str(Path(__file__).resolve()), "--point", json.dumps(job), "--out",
         str(folder / "out")], folder)  # fmt: skip
    try:
        result = json.loads((folder / "out" / "summary.json").read_text())
    except (OSError, ValueError) as err:
        raise RuntimeError(f"helper {job['kind']} failed: {child['stderr'][-2000:]}") from err
    shutil.rmtree(folder, ignore_errors=True) if job["kind"] != "vane_meshes" else None
    return result, child


def run_scaling(n: int, tmp: Path) -> dict:
    """One size of ``bench/scaling.py`` (``--one n``, GMRES + GAMG) in its own process."""
    folder = Path(tempfile.mkdtemp(dir=tmp))
    load = os.getloadavg()[0]
    cmd = [*_python(), str(BENCH / "scaling.py"), "--one", str(n), "--solver", "iterative"]
    child = run_child(cmd, folder)
    line = [ln for ln in child["stdout"].splitlines() if ln.startswith("RESULT ")]
    if child["returncode"] != 0 or not line:
        raise RuntimeError(f"scaling size {n} failed: {child['stderr'][-2000:]}")
    row = json.loads(line[0][len("RESULT ") :])
    row.update({"command": " ".join(cmd), "process_wall_s": child["process_wall_s"],
                "cpu_s": child["cpu_s"], "process_peak_rss_mb": child["peak_rss_mb"],
                "load_average_1min": load})  # fmt: skip
    shutil.rmtree(folder, ignore_errors=True)
    return row


# --------------------------------------------------------------------------- helpers (--point)
def _mesh_dofs(msh) -> tuple[int, int]:
    """(3 × P1-iso-P2 nodes, parents) of a mesh of parents."""
    msh.topology.create_entities(1)
    nodes = msh.topology.index_map(0).size_global + msh.topology.index_map(1).size_global
    return 3 * nodes, msh.topology.index_map(3).size_global


def _helper_vane_meshes(job: dict, out: Path) -> dict:
    """Write the generated vane meshes to XDMF; DOFs and parents of every vane mesh used."""
    from mpi4py import MPI

    from fenicsx_mpm.meshes import create_layered_vane_mesh, load_vane_mesh, write_mesh_with_tags

    info = {}
    for name, params in job["generate"].items():
        path = out / f"vane_{name}.xdmf"
        mesh_and_tags = create_layered_vane_mesh(MPI.COMM_WORLD, **params)
        write_mesh_with_tags(path, *mesh_and_tags)
        dofs, parents = _mesh_dofs(mesh_and_tags[0])
        info[name] = {"path": str(path), "dofs": dofs, "parents": parents, "parameters": params}
    for name in job["named"]:
        dofs, parents = _mesh_dofs(load_vane_mesh(MPI.COMM_WORLD, name)[0])
        info[name] = {"path": name, "dofs": dofs, "parents": parents}
    return info


def _helper_fe_solve(job: dict) -> dict:
    """The cantilever of demo_fe_comparison.py as one plain DOLFINx FE solve, timed."""
    from mpi4py import MPI

    import numpy as np

    import dolfinx
    import dolfinx.fem.petsc
    import ufl

    from fenicsx_mpm.forms import iso_element
    from fenicsx_mpm.materials import LinearElastic
    from fenicsx_mpm.subdivision import child_quadrature

    comm, cells, length = MPI.COMM_WORLD, job["cells"], 4.0
    msh = dolfinx.mesh.create_box(
        comm, [[0.0, 0.0, 0.0], [length, 1.0, 1.0]], cells, dolfinx.mesh.CellType.tetrahedron
    )
    mat = LinearElastic(E=1e5, nu=0.3)
    pts, wts = child_quadrature()
    dx = ufl.dx(
        metadata={"quadrature_rule": "custom", "quadrature_points": pts, "quadrature_weights": wts}
    )
    times = []
    for _ in range(3):  # the first pays for form compilation (cached on disk) and set-up
        t0 = time.perf_counter()
        V = dolfinx.fem.functionspace(msh, iso_element())
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)
        eps = ufl.sym(ufl.grad(u))
        sig = mat.lmbda * ufl.tr(eps) * ufl.Identity(3) + 2.0 * mat.mu * eps
        a = ufl.inner(sig, ufl.sym(ufl.grad(v))) * dx
        rhs = ufl.inner(dolfinx.fem.Constant(msh, np.array([0.0, -9.81, 0.0])), v) * dx
        fdim = 2
        left = dolfinx.mesh.locate_entities_boundary(msh, fdim, lambda x: np.isclose(x[0], 0.0))
        right = dolfinx.mesh.locate_entities_boundary(msh, fdim, lambda x: np.isclose(x[0], length))
        Vy = V.sub(1)
        bcs = [
            dolfinx.fem.dirichletbc(
                np.zeros(3), dolfinx.fem.locate_dofs_topological(V, 2, left), V
            ),
            dolfinx.fem.dirichletbc(-0.01, dolfinx.fem.locate_dofs_topological(Vy, 2, right), Vy),
        ]
        problem = dolfinx.fem.petsc.LinearProblem(
            a, rhs, bcs=bcs, petsc_options_prefix="fe_ref_",
            petsc_options={"ksp_type": "preonly", "pc_type": "lu",
                           "pc_factor_mat_solver_type": "mumps"})  # fmt: skip
        problem.solve()
        times.append(time.perf_counter() - t0)
    dofs, parents = _mesh_dofs(msh)
    return {"cells": cells, "dofs": dofs, "parents": parents, "first_s": times[0],
            "best_s": min(times[1:]), "times_s": times, "ranks": comm.size}  # fmt: skip


def helper(job: dict, out: Path) -> None:
    """Run a ``--point`` job and write its ``summary.json`` in ``out`` (on rank 0)."""
    out.mkdir(parents=True, exist_ok=True)
    kind = job.get("kind")
    if kind == "locking":
        sys.path.insert(0, str(BENCH))
        from thick_cylinder import run

        result = run(**{k: job[k] for k in ("nu", "formulation", "n", "rule", "rtol")})
    elif kind == "vane_meshes":
        result = _helper_vane_meshes(job, out)
    elif kind == "fe_solve":
        result = _helper_fe_solve(job)
    else:
        raise ValueError(f"--point: unknown kind {kind!r} (locking, vane_meshes, fe_solve)")
    from mpi4py import MPI

    if MPI.COMM_WORLD.rank == 0:
        text = json.dumps(result, indent=1, default=float)
        (out / "summary.json").write_text(text.replace("NaN", "null"))


# --------------------------------------------------------------------------- the study
def _machine() -> dict:
    info = {"cpu_count": os.cpu_count()}
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in lscpu.splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("Model name", "CPU(s)", "Thread(s) per core", "CPU max MHz"):
                info[key.strip()] = value.strip()
    except OSError:
        pass
    try:
        mem = Path("/proc/meminfo").read_text().splitlines()[0].split()
        info["ram_gb"] = round(int(mem[1]) / 1024**2, 1)
    except (OSError, IndexError, ValueError):
        pass
    return info


def _commit() -> dict:
    def git(*args):
        proc = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)
        return proc.stdout.strip()

    return {"commit": git("rev-parse", "HEAD"), "dirty": bool(git("status", "--porcelain", "--",
            "fenicsx_mpm", "demos", "bench/tradeoff.py", "bench/thick_cylinder.py",
            "bench/scaling.py"))}  # fmt: skip


def _slope(x, y) -> float:
    import numpy as np

    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def _same_settings(problem: str, old: dict, new: dict) -> bool:
    # Points recorded before integration was a setting used the standard one.
    defaults = {"integration": "particles"} if problem in ("column", "vane") else {}
    if problem == "vane_large":  # and before the solver chose the steps, the schedule
        defaults = {"step_control": "schedule"}
    return {**defaults, **old} == new


def study(mode: str, out: Path, *, only: set[str] | None = None, reuse: Path | None = None) -> dict:
    """Run every point of a mode and write the JSON file.

    Args:
        mode: ``"quick"`` or ``"full"``.
        out: The JSON file to write (rewritten after every point, so a long run can be
            followed and a stopped one keeps what it measured).
        only: Problems to run (and ``"scaling"``); ``None``: all.
        reuse: An earlier study's JSON file: its points with the same problem and settings
            are copied rather than run again (marked ``reused_from``), with its plain FE
            references and scaling rows unless those are run; the new points are run.

    Returns:
        The study's dictionary (as written).
    """
    spec = plan(mode)
    earlier = json.loads(reuse.read_text()) if reuse is not None else None
    started = time.perf_counter()
    result = {
        "study": "tradeoff",
        "mode": mode,
        "command": " ".join([Path(sys.executable).name, *sys.argv]),
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "machine": _machine(),
        "load_average_start": os.getloadavg(),
        **_commit(),
        "problems": PROBLEMS,
        "points": [],
        "fe_references": [],
        "vane_meshes": {},
        "scaling": {},
    }
    out.parent.mkdir(parents=True, exist_ok=True)

    def save():
        result["duration_s"] = time.perf_counter() - started
        out.write_text(json.dumps(result, indent=1, default=float).replace("NaN", "null"))

    points = [p for p in spec["points"] if only is None or p["problem"] in only]
    kept: dict[int, dict] = {}
    if earlier is not None:
        origin = {"file": str(reuse), "date": earlier["date"], "commit": earlier["commit"],
                  "machine": earlier["machine"].get("Model name", "?")}  # fmt: skip
        result["reused"] = {**origin, "points": []}
        for k, p in enumerate(points):
            for old in earlier["points"]:
                if old["problem"] == p["problem"] and _same_settings(
                    p["problem"], old["settings"], p["settings"]
                ):
                    first = old.get("reused_from", origin)  # the run that measured it
                    kept[k] = {**old, "settings": p["settings"], "reused_from": first}
                    break
        result["fe_references"] = earlier.get("fe_references", [])
        result["scaling"] = earlier.get("scaling", {})
        result["vane_meshes"] = earlier.get("vane_meshes", {})
    with tempfile.TemporaryDirectory(prefix="tradeoff_") as tmpname:
        tmp = Path(tmpname)
        run_now = [p for k, p in enumerate(points) if k not in kept]
        used = {p["settings"]["mesh"] for p in run_now if p["problem"] in ("vane", "vane_large")}
        if used:
            job = {"kind": "vane_meshes",
                   "generate": {k: v for k, v in spec["vane_meshes"].items() if k in used},
                   "named": sorted(used - set(spec["vane_meshes"]))}  # fmt: skip
            meshes, child = run_helper(job, tmp)
            result["vane_meshes"] = {
                **result["vane_meshes"],
                **meshes,
                "_generation_s": child["process_wall_s"],
            }
        for k, p in enumerate(points):
            record = kept.get(k) or run_point(p, result["vane_meshes"], tmp)
            record["id"] = (
                f"{p['problem']}-{sum(q['problem'] == p['problem'] for q in points[:k]) + 1:02d}"
            )
            result["points"].append(record)
            if k in kept:
                result["reused"]["points"].append(record["id"])
                continue
            err = record["error"]
            print(f"[{time.perf_counter() - started:7.1f} s] {record['id']:18s} "
                  f"{json.dumps(p['settings'])[:90]:90s} error "
                  f"{'failed' if err is None else f'{err:.3e}'} wall {record['wall_s']:.2f} s",
                  flush=True)  # fmt: skip
            save()
        if (only is None or "fe_comparison" in only) and earlier is None:
            for cells in spec["fe_references"]:
                ref, child = run_helper({"kind": "fe_solve", "cells": list(cells)}, tmp)
                ref.update({"process_wall_s": child["process_wall_s"], "cpu_s": child["cpu_s"],
                            "peak_rss_mb": child["peak_rss_mb"]})  # fmt: skip
                result["fe_references"].append(ref)
            save()
        if (only is None or "scaling" in only) and earlier is None:
            rows = []
            for n in spec["scaling_sizes"]:
                rows.append(run_scaling(n, tmp))
                r = rows[-1]
                elapsed = time.perf_counter() - started
                print(f"[{elapsed:7.1f} s] scaling n={n} particles {r['particles']} "
                      f"step {r['step_s']:.2f} s", flush=True)  # fmt: skip
                result["scaling"] = {"rows": rows}
                save()
            slopes = {}
            if len(rows) > 1:
                x = [r["particles"] for r in rows]
                slopes["step"] = _slope(x, [r["step_s"] for r in rows])
                slopes["per_solve"] = _slope(x, [r["per_solve_s"] for r in rows])
                slopes["fe_solve"] = _slope(x, [r["fe_solve"]["total"] for r in rows])
                for part in rows[-1]["per_solve_parts_s"]:
                    values = [r["per_solve_parts_s"].get(part, 0.0) for r in rows]
                    if min(values) > 0:
                        slopes[part] = _slope(x, values)
            result["scaling"] = {"rows": rows, "loglog_slopes_against_particles": slopes,
                                 "solver": "iterative (GMRES + GAMG)"}  # fmt: skip
    result["load_average_end"] = os.getloadavg()
    save()
    return result


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    mode = parser.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="a few points per problem (~2 min)")
    mode.add_argument("--full", action="store_true", help="the whole study (~40 min)")
    mode.add_argument("--point", help=argparse.SUPPRESS)  # a helper job (JSON), see helper()
    parser.add_argument("--only", nargs="*", help="problems to run (and 'scaling')")
    parser.add_argument("--out", type=Path, required=True, help="JSON file (folder for --point)")
    parser.add_argument(
        "--reuse", type=Path, help="earlier study JSON: copy its points, run only the new ones"
    )
    args = parser.parse_args(argv)
    if args.point is not None:
        helper(json.loads(args.point), args.out)
        return
    if args.only:
        unknown = set(args.only) - set(PROBLEMS) - {"scaling"}
        if unknown:
            parser.error(f"--only: unknown problems {sorted(unknown)}; known: {sorted(PROBLEMS)}")
    result = study(
        "full" if args.full else "quick",
        args.out,
        only=set(args.only or []) or None,
        reuse=args.reuse,
    )
    bad = [p["id"] for p in result["points"] if not p["converged"]]
    print(
        f"{len(result['points'])} points in {result['duration_s']:.0f} s; "
        f"not converged: {bad or 'none'}; written {args.out}"
    )
    if any(not math.isfinite(p["wall_s"]) for p in result["points"]):
        raise SystemExit("a point has no wall time")


if __name__ == "__main__":
    main()
