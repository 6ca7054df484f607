"""Write ``bench/REPORT.md`` and ``bench/figures/*.png`` from a ``bench/tradeoff.py`` JSON file.

Per problem: a Pareto plot (error against the analysis' wall time, log–log, each point
labelled by its settings, the Pareto front drawn per group of points with the same known
answer) and the table of its points; the scaling plot, table and log–log slopes; the
machine, command, commit, date and duration of the run.

    python bench/report.py bench/results/tradeoff_full.json
    python bench/report.py FILE.json --report OTHER.md --figures OTHER_FOLDER
"""

import argparse
import json
import math
from pathlib import Path

import numpy as np

BENCH = Path(__file__).resolve().parent

GROUPS = {"column": "deformation", "locking": "nu", "fe_comparison": "mesh"}
"""Settings that change the problem itself: a Pareto front per value."""

HIDDEN = {"h", "rtol", "cells", "theta_end"}
"""Settings left out of labels (implied by another, or constant)."""

EXTRA_COLUMNS = {
    "column": [("crossed", "crossed", "{:.0%}")],
    "stretch": [("max_spread_over_tau_y", "spread / τ_y", "{:.2g}")],
    "vane": [
        ("torque_ratio_end", "T_end / T_lim", "{:.4f}"),
        ("theta_99", "θ₉₉ (rad)", "{:.2e}"),
        ("theta_end", "θ_end (rad)", "{:.1e}"),
    ],
    "vane_large": [
        ("plateau_min", "T/T_lim min", "{:.4f}"),
        ("plateau_max", "T/T_lim max", "{:.4f}"),
        ("theta_end", "θ_end (rad)", "{:.3f}"),
        ("steps", "steps", "{:d}"),
        ("solves_per_step", "solves / step", "{:.1f}"),
        ("cuts", "cuts", "{:d}"),
        ("lost", "lost", "{:d}"),
    ],
    "locking": [("pressure", "p", "{:.4g}"), ("pressure_lame", "p_Lamé", "{:.4g}")],
    "fe_comparison": [("num_lost", "lost", "{:d}")],
}


def pareto_front(points: list[dict]) -> set[str]:
    """Ids of the points no other point beats in both wall time and error."""
    ok = sorted(
        (p for p in points if p["error"] is not None and p["converged"]),
        key=lambda p: (p["wall_s"], p["error"]),
    )
    front, best = set(), math.inf
    for p in ok:
        if p["error"] < best:
            front.add(p["id"])
            best = p["error"]
    return front


def _varying(points: list[dict]) -> list[str]:
    keys = []
    for p in points:
        keys += [k for k in p["settings"] if k not in keys]
    return [
        k
        for k in keys
        if k not in HIDDEN and len({json.dumps(p["settings"].get(k)) for p in points}) > 1
    ]


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


SCHEDULE = ("dtheta", "late_after", "dtheta_late", "steps")


def label(p: dict, keys: list[str], base: dict | None = None) -> str:
    """Short label of a point: the settings in ``keys`` that differ from ``base``'s.

    Args:
        p: The point.
        keys: Settings worth naming (those that vary within the problem).
        base: Settings of the reference point (``None``: name every key).

    Returns:
        E.g. ``"F N=8"`` or, for the vane's load schedule, ``"Δθ 1e-04×2+2e-04×4"``.
    """
    s = p["settings"]
    parts = []
    schedule = "dtheta" in s
    if (
        schedule
        and any(k in keys for k in SCHEDULE)
        and (base is None or any(s.get(k) != base.get(k) for k in SCHEDULE))
    ):
        early = min(s["late_after"], s["steps"])
        text = f"Δθ {s['dtheta']:g}×{early}"
        if s["steps"] > early:
            text += f"+{s['dtheta_late']:g}×{s['steps'] - early}"
        parts.append(text)
    for k in keys:
        v = s.get(k)
        if (schedule and k in SCHEDULE) or (base is not None and v == base.get(k)):
            continue
        if k == "formulation":
            parts.append(v)  # "Fbar": the plots' font has no combining macron
        elif k in ("mesh", "case", "solver", "rule"):
            parts.append(str(v))
        else:
            parts.append(f"{k}={_fmt(v)}")
    return " ".join(parts) or "base"


def _groups(problem: str, points: list[dict]) -> dict:
    key = GROUPS.get(problem)
    groups: dict = {}
    for p in points:
        groups.setdefault(p["settings"].get(key) if key else None, []).append(p)
    return groups


def pareto_plot(problem: str, title: str, points: list[dict], path: Path) -> dict:
    """Error against wall time, log–log, labelled, fronts drawn; returns the front per group."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = _varying(points)
    key = GROUPS.get(problem)
    fig, ax = plt.subplots(figsize=(9, 6))
    fronts = {}
    for k, (group, members) in enumerate(sorted(_groups(problem, points).items(), key=str)):
        colour = f"C{k % 10}"
        ok = [p for p in members if p["error"] is not None and p["converged"]]
        floor = 1e-16  # errors at round-off are drawn at the floor
        x = [p["wall_s"] for p in ok]
        y = [max(p["error"], floor) for p in ok]
        name = f"{key} = {group}" if key else "points"
        ax.scatter(x, y, s=18, color=colour, label=name, zorder=3)
        base = members[0]["settings"]  # labels name what differs from the group's first
        for j, (p, xi, yi) in enumerate(zip(ok, x, y, strict=True)):
            note = ax.annotate(
                f"{p['id'].split('-')[-1]}: {label(p, [q for q in keys if q != key], base)}",
                (xi, yi),
                fontsize=6,
                xytext=(3, 2 + 6 * (j % 3)),
                textcoords="offset points",
                color=colour,
            )
            note.set_in_layout(False)
        front = pareto_front(members)
        fronts[group] = front
        fp = sorted((p for p in ok if p["id"] in front), key=lambda p: p["wall_s"])
        if fp:
            ax.scatter(
                [p["wall_s"] for p in fp],
                [max(p["error"], floor) for p in fp],
                s=60,
                facecolors="none",
                edgecolors=colour,
                zorder=4,
            )
            ax.step(
                [p["wall_s"] for p in fp],
                [max(p["error"], floor) for p in fp],
                where="post",
                color=colour,
                lw=1.2,
                alpha=0.7,
            )
    if any(fronts.values()):
        ax.set_xscale("log")
        ax.set_yscale("log")
    else:
        ax.text(0.5, 0.5, "no converged point", transform=ax.transAxes, ha="center")
    ax.set_xlabel("wall time of the analysis (s)")
    ax.set_ylabel("error")
    ax.set_title(f"{title}: error against cost (line: Pareto front)")
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return fronts


def locking_plot(points: list[dict], path: Path) -> None:
    """Error of the inner pressure against 1 − 2ν for F and F̄, one line per mesh."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    series: dict = {}
    for p in points:
        if p["converged"] and p["error"] is not None:
            s = p["settings"]
            series.setdefault((s["formulation"], s["n"]), []).append((s["nu"], p["error"]))
    for (form, n), values in sorted(series.items()):
        values.sort()
        nus = np.array([v[0] for v in values])
        ax.plot(
            1.0 - 2.0 * nus,
            [v[1] for v in values],
            "o-" if form == "Fbar" else "s--",
            label=f"{form}, n = {n}",
            color=f"C{[2, 4, 8, 16].index(n) if n in (2, 4, 8, 16) else 5}",
            ms=4,
        )
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.invert_xaxis()
    ax.set_xlabel("1 − 2ν  (→ incompressible)")
    ax.set_ylabel("|p / p_Lamé − 1|")
    ax.set_title("Thick cylinder: F locks, Fbar does not")
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=8, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def vane_plot(points: list[dict], path: Path) -> None:
    """Torque / T_lim against rotation for every vane point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = _varying(points)
    fig, ax = plt.subplots(figsize=(8, 5))
    for k, p in enumerate(points):
        if "rotation" in p.get("extra", {}):
            ax.plot(
                p["extra"]["rotation"],
                p["extra"]["torque_over_limit"],
                "-" if p["settings"]["formulation"] == "Fbar" else "--",
                lw=1,
                color=f"C{k % 10}",
                label=f"{p['id'].split('-')[-1]}: {label(p, keys, points[0]['settings'])}",
            )
    ax.axhline(1.0, color="k", lw=0.8)
    ax.set_xlabel("rotation (rad)")
    ax.set_ylabel("T / T_lim")
    ax.set_ylim(0, None)
    ax.set_title("Vane: torque against rotation, every point")
    ax.grid(alpha=0.25)
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


SCALING_PARTS = {
    "kinematics": "ΔF (kinematics)",
    "constitutive": "return map",
    "child_sums": "child sums",
    "tangent_moduli": "tangent moduli",
    "residual_assembly": "residual assembly",
    "tangent_assembly": "tangent assembly",
    "fbar_condensation": "Fbar condensation",
    "solve": "linear solve (GMRES + GAMG)",
    "particle_update": "particle update (search)",
    "setup": "step set-up",
}


def scaling_plot(scaling: dict, path: Path) -> None:
    """Seconds per Newton solve by part against particles, log–log."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = scaling["rows"]
    slopes = scaling.get("loglog_slopes_against_particles", {})
    x = [r["particles"] for r in rows]
    fig, ax = plt.subplots(figsize=(10.5, 5.5))
    series = [("per_solve", "whole solve", [r["per_solve_s"] for r in rows])]
    series += [("fe_solve", "plain FE solve", [r["fe_solve"]["total"] for r in rows])]
    series += [
        (k, name, [r["per_solve_parts_s"].get(k, 0.0) for r in rows])
        for k, name in SCALING_PARTS.items()
    ]
    colours = plt.get_cmap("tab20").colors
    for k, (key, name, y) in enumerate(series):
        if min(y) <= 0:
            continue
        ax.plot(
            x,
            y,
            "o-" if key != "fe_solve" else ":",
            ms=3,
            color="k" if key == "fe_solve" else colours[(2 * k) % 20 if k < 10 else 2 * k - 19],
            label=f"{name} (slope {slopes.get(key, float('nan')):.2f})",
        )
    ax.plot(x, [1e-6 * xi for xi in x], color="0.6", lw=0.8, label="slope 1 (1 µs per particle)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("particles (one per child)")
    ax.set_ylabel("seconds per Newton solve")
    ax.set_title("Fbar load step against size, by part")
    ax.grid(True, which="both", alpha=0.25)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _cell(value, fmt: str) -> str:
    if value is None:
        return "—"
    try:
        return fmt.format(value)
    except (ValueError, TypeError):
        return str(value)


def problem_table(problem: str, points: list[dict], fronts: dict) -> list[str]:
    """Markdown table of one problem's points (★: on the Pareto front of its group)."""
    keys = _varying(points)
    extras = EXTRA_COLUMNS.get(problem, [])
    head = ["id", *keys, "error", "front", "wall (s)", "process wall (s)", "CPU (s)"]
    head += ["peak RSS (MB)", "DOFs", "particles", "Newton solves", "load"]
    head += [name for _, name, _ in extras]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    on_front = set().union(*fronts.values()) if fronts else set()
    for p in points:
        s = p["settings"]
        err = "failed" if p["error"] is None or not p["converged"] else f"{p['error']:.3e}"
        row = [p["id"], *(_fmt(s.get(k)) for k in keys), err]
        row += ["★" if p["id"] in on_front else ""]
        row += [f"{p['wall_s']:.2f}", f"{p['process_wall_s']:.1f}", f"{p['cpu_s']:.1f}"]
        row += [f"{p['peak_rss_mb']:.0f}", str(p["dofs"]), str(p["particles"])]
        row += [str(p["newton_solves"]), f"{p['load_average_1min']:.1f}"]
        row += [_cell(p.get("extra", {}).get(k), fmt) for k, _, fmt in extras]
        lines.append("| " + " | ".join(row) + " |")
    return lines


def scaling_table(scaling: dict) -> list[str]:
    rows = scaling["rows"]
    parts = [k for k in SCALING_PARTS if k in rows[-1]["per_solve_parts_s"]]
    head = ["particles", "parents", "DOFs", "solves", "step (s)", "per solve (s)"]
    head += [SCALING_PARTS[k] for k in parts]
    head += ["FE solve (s)", "KSP its", "peak RSS (MB)", "load"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---:" for _ in head) + "|"]
    for r in rows:
        cells = [f"{r['particles']:,}", f"{r['parents']:,}", f"{r['dofs']:,}"]
        cells += [str(r["newton_solves"]), f"{r['step_s']:.2f}", f"{r['per_solve_s']:.3f}"]
        cells += [f"{r['per_solve_parts_s'].get(k, 0.0):.4f}" for k in parts]
        cells += [f"{r['fe_solve']['total']:.3f}", f"{r['ksp_iterations_per_solve']:.0f}"]
        cells += [f"{r['peak_rss_mb']:.0f}", f"{r['load_average_1min']:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    slopes = scaling.get("loglog_slopes_against_particles", {})
    names = {"step": "load step", "per_solve": "per solve", "fe_solve": "plain FE solve"}
    lines += ["", "Log–log slopes against particles:", ""]
    lines += ["| part | slope |", "|---|---:|"]
    for k, v in slopes.items():
        lines.append(f"| {names.get(k, SCALING_PARTS.get(k, k))} | {v:.2f} |")
    above = [
        f"{names.get(k, SCALING_PARTS.get(k, k))} ({v:.3f})" for k, v in slopes.items() if v > 1.1
    ]
    x = [r["particles"] for r in rows]
    lines += [
        "",
        f"Over {x[0]:,} to {x[-1]:,} particles, slopes above the target 1.1: "
        + (", ".join(above) if above else "none")
        + ". Every size ran on the shared machine (its load in the table).",
    ]
    return lines


def _loads(values) -> str:
    return "(" + ", ".join(f"{v:.2f}" for v in values) + ")"


def write_report(data: dict, report: Path, figures: Path, source: Path) -> None:
    """Write the report and its figures from the study's dictionary."""
    figures.mkdir(parents=True, exist_ok=True)
    rel = Path(figures.name) if figures.parent == report.parent else figures
    m = data["machine"]
    minutes = data.get("duration_s", 0.0) / 60.0
    lines = [
        "# The speed–accuracy trade, measured",
        "",
        "Error against cost for each setting, on problems with known answers. Generated by "
        "`bench/report.py` from one run of `bench/tradeoff.py`; regenerate both with "
        "`make report`. Every point is one run of one problem in a child process of its own "
        "(see the docstring of `bench/tradeoff.py` for what is measured and how).",
        "",
        "## The run",
        "",
        f"* command: `{data['command']}` ({data['mode']} mode), data: `{source}`",
        f"* date: {data['date']}, duration **{minutes:.1f} min** "
        f"({data.get('duration_s', 0.0):.0f} s)",
        f"* commit: `{data['commit']}`" + (" (with local changes)" if data["dirty"] else ""),
        f"* machine: {m.get('Model name', '?')}, {m.get('CPU(s)', m.get('cpu_count'))} cores "
        f"({m.get('Thread(s) per core', '?')} thread per core), {m.get('ram_gb', '?')} GB RAM",
        f"* load average (1, 5, 15 min) at the start {_loads(data['load_average_start'])}"
        f", at the end {_loads(data.get('load_average_end', []))}; "
        "each point's 1-minute load is in its table (`load`)",
        "",
        "The machine has 2 cores and is shared: wall-clock times scatter (by up to 2× when "
        "other jobs run); CPU times are steadier. **wall** is the analysis' own time as "
        "the demo measures it (`run_time` / `run_time_s` in its summary.json: problem "
        "set-up and load steps, without imports, meshing and plots); **process wall** is "
        "the whole child process. **CPU** and **peak RSS** come from `os.wait4` of the "
        "child: on 2 ranks CPU is the sum over the ranks and peak RSS the largest single "
        "rank's (the total is up to twice that). **DOFs** = 3 × (vertices + edges) of the "
        "mesh of parents. **Newton solves** count the linear solves of the converged "
        "attempts, predictor included. **★** marks a point on the Pareto front of its "
        "group (no other point is both cheaper and more accurate; ringed in the plots). "
        "In the plots a point is labelled by its id number and the settings that differ "
        "from the first point of its group (`base`); errors at round-off are drawn at 1e-16.",
        "",
    ]
    runs: dict[tuple, list[str]] = {}
    for p in data["points"]:
        if "reused_from" in p:
            o = p["reused_from"]
            runs.setdefault((o["date"], o["commit"], o.get("machine", "?")), []).append(p["id"])
    at = next(k for k, line in enumerate(lines) if line.startswith("* load")) + 1
    for date, commit, machine in sorted(runs, reverse=True):
        ids = runs[date, commit, machine]
        lines.insert(
            at,
            f"* {len(ids)} of the {len(data['points'])} points are copied from the run of "
            f"{date} (commit `{commit[:12]}`, {machine}): points with the same settings in "
            f"that run's plan (`bench/tradeoff.py --reuse`), {_id_ranges(ids)}; the others "
            "were run on the date above",
        )
    if runs:
        oldest = min(runs)
        lines.insert(
            at + len(runs),
            f"* the plain FE references and the scaling rows are those of the run of "
            f"{oldest[0]} ({oldest[2]}); compare wall times only within one run",
        )
    for problem, meta in data["problems"].items():
        points = [p for p in data["points"] if p["problem"] == problem]
        if not points:
            continue
        fig = figures / f"pareto_{problem}.png"
        fronts = pareto_plot(problem, meta["title"], points, fig)
        lines += [f"## {meta['title']} (`{problem}`)", ""]
        lines += [f"Known answer: {meta['known_answer']}. Error: {meta['error']}.", ""]
        lines += _notes(problem, data)
        lines += [f"![Pareto plot: {meta['title']}]({rel / fig.name})", ""]
        if problem == "locking":
            locking_plot(points, figures / "locking_nu.png")
            lines += [f"![locking against ν]({rel / 'locking_nu.png'})", ""]
        if problem in ("vane", "vane_large"):
            vane_plot(points, figures / f"{problem}_torque.png")
            lines += [f"![vane torque curves]({rel / f'{problem}_torque.png'})", ""]
        lines += problem_table(problem, points, fronts)
        lines += [""]
        if problem == "fe_comparison" and data.get("fe_references"):
            lines += [
                "Plain DOLFINx FE solve of the same cantilever (`tradeoff.py --point "
                "fe_solve`: space, forms, assembly, MUMPS solve; best of the 2nd and 3rd of 3 "
                "in one process, the 1st includes the set-up of the process):",
                "",
            ]
            lines += ["| mesh | DOFs | FE solve, best (s) | first (s) |", "|---|---:|---:|---:|"]
            for ref in data["fe_references"]:
                lines.append(
                    f"| {'x'.join(map(str, ref['cells']))} | {ref['dofs']} | "
                    f"{ref['best_s']:.3f} | {ref['first_s']:.3f} |"
                )
            lines += [""]
    if data.get("scaling", {}).get("rows"):
        scaling_plot(data["scaling"], figures / "scaling.png")
        lines += ["## Scaling: a load step against size (`scaling`)", ""]
        lines += [
            "`bench/scaling.py --one n --solver iterative` per size, each in its own process: "
            "one F̄ stretch step of the unit cube (6 n³ parents, one particle per child, grid "
            "following the body, GMRES + GAMG) after a warm-up step, split by part "
            "(`MPMProblem.timings`, seconds per Newton solve), beside a plain DOLFINx FE solve "
            "of the same space and solver. With the grid following the body no particle "
            "changes cell, so the particle update's search is the walk's cheapest case "
            "(`bench/search.py` measures the search on its own). The target of the issue is "
            "a slope ≤ 1.1 for every part but the direct solve.",
            "",
            f"![scaling]({rel / 'scaling.png'})",
            "",
        ]
        lines += scaling_table(data["scaling"])
        lines += [""]
    report.write_text("\n".join(lines) + "\n")


def _id_ranges(ids: list[str]) -> str:
    """``column-01 … -24, stretch-01 … -18``: consecutive ids of a problem as one range."""
    groups: dict[str, list[int]] = {}
    for i in ids:
        problem, number = i.rsplit("-", 1)
        groups.setdefault(problem, []).append(int(number))
    parts = []
    for problem, numbers in groups.items():
        start = prev = numbers[0]
        for n in [*numbers[1:], None]:
            if n is not None and n == prev + 1:
                prev = n
                continue
            span = f"`{problem}-{start:02d}`" + (f" … `-{prev:02d}`" if prev != start else "")
            parts.append(span)
            if n is not None:
                start = prev = n
    return ", ".join(parts)


def _notes(problem: str, data: dict) -> list[str]:
    """Problem-specific notes on the settings (what is swept, what is fixed)."""
    if problem == "column":
        return [
            "`demos/demo_column_self_weight.py --refinements 1 N --small-load 0 --load L`: the "
            "demo's command line needs two meshes, so each point also runs N = 1 (18 parents) "
            "and its wall time includes it; the error is the N mesh's. load 0.01: no particle "
            "leaves its cell (small deformation); 0.3: they cross cells (large deformation). "
            "Grid reset after each step, gravity ramped over `steps`.",
            "",
        ]
    if problem == "stretch":
        return [
            "`demos/demo_uniaxial_stretch.py --compare ''`: five P2 parents, grid following "
            "the body, to a top displacement of 4 (λ = 3) in `steps` steps of `du`.",
            "",
        ]
    if problem == "vane":
        meshes = data.get("vane_meshes", {})
        text = ", ".join(
            f"`{k}` {v['parents']} parents / {v['dofs']} DOFs"
            for k, v in meshes.items()
            if isinstance(v, dict)
        )
        return [
            "`demos/demo_vane_shear.py --no-xdmf`, one formulation per run; the schedule is "
            "`dtheta` for `late_after` steps, then `dtheta_late`. Meshes: " + text + ". "
            "`ring-*` are the small layered mesh (`layered-small`'s parameters: growth 1.4, "
            "n_arc 5, n_z 1, inner 0.5, outer 1.2) with the first ring of parents 0.03, "
            "0.015 (n_z 2) or 0.0075 r_v and 3, 5 or 7 rings, written by "
            "`create_layered_vane_mesh` + `write_mesh_with_tags`; `paper` (isotropic) and "
            "`layered` are the paper-scale meshes (the expensive points, on 2 ranks). "
            "Solver `iterative` is GMRES + GAMG.",
            "",
        ]
    if problem == "vane_large":
        return [
            "`demos/demo_vane_large_rotation.py --no-xdmf --target θ --steps S`, F̄, one "
            "rank: `step_control` `schedule` is the hand-built schedule (4 steps of 5e-5 "
            "rad, 4 of 1e-4, then each 1.5 × the last up to 2e-3 rad), `adaptive` the steps "
            "chosen by the solver (the demo's default since 2026-12-19, capped at 2e-3 "
            "rad): from about 4e-3 rad the soil outside the failure "
            "cylinder streams through the rotating mesh. `children-degree-2` is four "
            "particles per child, `child-centroid` one. The soil fills the mesh, so `mixed` "
            "fills every parent the soil fills, as `filled` does.",
            "",
        ]
    if problem == "locking":
        return [
            "`bench/thick_cylinder.py` via `tradeoff.py --point`: quarter cylinder a = 1, "
            "b = 2, H = 0.25, n × 2n × 1 cubes of 6 parents mapped to (r, θ, z), symmetry "
            "rollers, u_z = 0 on the ends, u_r(a) = 1e-3 in one step, Hencky–von Mises with "
            "ρ_y = ∞ (elastic), E = 1e3, one particle per child, Newton rtol 1e-7 (the "
            "residual floor rises as ν → 1/2).",
            "",
        ]
    if problem == "fe_comparison":
        return [
            "`demos/demo_fe_comparison.py --n nx ny nz --rules R --shifts S`: cantilever 4 × 1 "
            "× 1, one small-strain MPM step (grid reset, F) against the FE solution; `moved:a`"
            " = child-centroid particles moved by a smooth field of amplitude a × h. The "
            "demo always runs the child-centroid step too, so the wall time of a case is "
            "that of both steps (subtract the child-centroid point's for the case alone).",
            "",
        ]
    return []


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("data", type=Path, help="JSON file of bench/tradeoff.py")
    parser.add_argument("--report", type=Path, default=BENCH / "REPORT.md")
    parser.add_argument("--figures", type=Path, default=BENCH / "figures")
    args = parser.parse_args(argv)
    try:
        data = json.loads(args.data.read_text())
    except (OSError, ValueError) as err:
        parser.error(f"cannot read {args.data}: {err}")
    if data.get("study") != "tradeoff":
        parser.error(f"{args.data} is not a bench/tradeoff.py result (no 'study': 'tradeoff')")
    try:
        source = args.data.resolve().relative_to(BENCH.parent)
    except ValueError:
        source = args.data
    write_report(data, args.report, args.figures, source)
    print(f"written {args.report} and {args.figures}/")


if __name__ == "__main__":
    main()
