"""Screw-pile runs: the study of installation and the known answers on refined meshes.

    python bench/screw_pile_study.py --group study         # AR, pitch and α (~50 min)
    python bench/screw_pile_study.py --group convergence   # disc, helix, shaft on 3 meshes
    python bench/screw_pile_study.py --group diagnostics   # the helix's vertical force (20 min)
    python bench/screw_pile_study.py --group history       # the steady force (80 min)
    python bench/screw_pile_study.py --group steady        # what it depends on (35 min)
    python bench/screw_pile_study.py --group disc_edges    # the disc's limit on one mesh
    python bench/screw_pile_study.py --group helix_edges   # the helix's torque, 2 meshes
    python bench/screw_pile_study.py --group pile_edges    # the pile's torque, 3 meshes
    python bench/screw_pile_study.py --group shaft_slip    # the plain shaft, longer, finer
    python bench/screw_pile_study.py --group turns         # a turn, coarse mesh (62 min)
    python bench/screw_pile_study.py --group tractions     # shear and pressure (40 min)
    python bench/screw_pile_study.py --group study --ranks 2 --runs out/screw_pile_study

Each run is ``demos/demo_screw_pile.py`` under ``mpiexec -n RANKS`` (2 by default) into
``RUNS/<name>``; a run whose ``summary.json`` is already there is read, not run again
(``--rerun`` runs it anyway). The refined meshes are made by ``meshes/pile.py`` into
``RUNS/meshes``. Writes ``bench/results/screw_pile_<group>.json`` (per run: the command,
the mesh's parents and particles, the run time, the Newton solves, and the torque and
downward force, total and by part, at a few rotations and at the end; for the convergence
and pile_edges groups, each family's Richardson extrapolation of its three meshes against
its exact answer) and the figure ``bench/figures/screw_pile_<group>.png``.
"""

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PYTHON = Path(sys.executable)
MPIEXEC = PYTHON.parent / "mpiexec"
DEMO = ROOT / "demos" / "demo_screw_pile.py"
SHAFT_45 = ["--helices", "0", "--advance-per-rev", f"{2 * math.pi * 0.1:.10f}"]
"""A plain shaft (r_s = 0.1) advanced one circumference per turn: a helix angle of 45°."""

# Refined meshes: (name, meshes/pile.py settings).
MESHES = {
    "disc_fine": ["pitch=0", "size_helix=0.0125", "size_shaft=0.035"],
    "disc_finer": ["pitch=0", "size_helix=0.00625", "size_shaft=0.0175"],
    "helix_fine": ["size_helix=0.0125", "size_shaft=0.035"],
    "helix_finer": ["size_helix=0.00625", "size_shaft=0.0175"],
    "shaft_fine": ["num_helices=0", "size_shaft=0.035"],
    "shaft_finer": ["num_helices=0", "size_shaft=0.0175"],
    "helix_high": ["helix_offset=0.45", "embedment=0.9"],
    "disc_faces": ["pitch=0", "size_faces=0.025"],
    "disc_faces_finer": ["pitch=0", "size_helix=0.00625", "size_faces=0.00625"],
    "helix_faces_0.025": ["size_faces=0.025"],
    "helix_faces_0.0125": ["size_faces=0.0125"],
    "disc_edges_0.003": ["pitch=0", "size_helix=0.003", "size_faces=0.00625"],
    "disc_edges_0.003_shaft_0.00875": [
        "pitch=0",
        "size_helix=0.003",
        "size_faces=0.00625",
        "size_shaft=0.00875",
    ],
    "helix_edges_0.006": ["size_helix=0.006", "size_faces=0.0125"],
    "helix_edges_0.003": ["size_helix=0.003", "size_faces=0.00625"],
    "pile_edges_0.012": ["size_helix=0.012", "size_faces=0.025", "size_shaft=0.035"],
    "pile_edges_0.006": ["size_helix=0.006", "size_faces=0.0125", "size_shaft=0.0175"],
    "pile_edges_0.003": ["size_helix=0.003", "size_faces=0.00625", "size_shaft=0.00875"],
    "shaft_0.00875": ["num_helices=0", "size_shaft=0.00875"],
    "coarse": ["size_helix=0.05", "size_shaft=0.14"],
    "soil_wide": ["soil_radius=2"],
    "soil_wide_deep": ["soil_radius=2", "soil_depth=1.5"],
}

# Runs: name -> (demo arguments, mesh of MESHES or None for the demo's own).
GROUPS = {
    "study": {
        "p0.1_AR0.5": (["--advance-ratio", "0.5", "--rotation", "0.2"], None),
        "p0.1_AR1": (["--advance-ratio", "1", "--rotation", "0.2"], None),
        "p0.1_AR1.5": (["--advance-ratio", "1.5", "--rotation", "0.2"], None),
        "p0.2_AR0.5": (["--pitch", "0.2", "--advance-ratio", "0.5", "--rotation", "0.2"], None),
        "p0.2_AR1": (["--pitch", "0.2", "--advance-ratio", "1", "--rotation", "0.2"], None),
        "p0.2_AR1.5": (["--pitch", "0.2", "--advance-ratio", "1.5", "--rotation", "0.2"], None),
        "p0.1_AR1_alpha0.5": (["--alpha", "0.5", "--rotation", "0.2"], None),
        "p0.1_AR0_turned": (["--advance-ratio", "0", "--rotation", "0.03"], None),
    },
    "convergence": {
        "disc_small": (["--pitch", "0", "--advance-ratio", "0", "--rotation", "0.03"], None),
        "disc_fine": (["--pitch", "0", "--advance-ratio", "0", "--rotation", "0.03"], "disc_fine"),
        "disc_finer": (
            ["--pitch", "0", "--advance-ratio", "0", "--rotation", "0.03"],
            "disc_finer",
        ),
        "helix_small": (["--rotation", "0.03"], None),
        "helix_fine": (["--rotation", "0.03"], "helix_fine"),
        "helix_finer": (["--rotation", "0.02"], "helix_finer"),
        "shaft_small": ([*SHAFT_45, "--rotation", "0.03"], None),
        "shaft_fine": ([*SHAFT_45, "--rotation", "0.03"], "shaft_fine"),
        "shaft_finer": ([*SHAFT_45, "--rotation", "0.03"], "shaft_finer"),
    },
}
GROUPS["diagnostics"] = {
    "helix_high_AR1": (["--rotation", "0.03"], "helix_high"),
    "helix_high_AR0": (["--advance-ratio", "0", "--rotation", "0.03"], "helix_high"),
    "nu0.3_AR1": (["--nu", "0.3", "--rotation", "0.03"], None),
    "nu0.3_AR0": (["--nu", "0.3", "--advance-ratio", "0", "--rotation", "0.03"], None),
    "disc_faces": (["--pitch", "0", "--advance-ratio", "0", "--rotation", "0.03"], "disc_faces"),
    "disc_faces_finer": (
        ["--pitch", "0", "--advance-ratio", "0", "--rotation", "0.03"],
        "disc_faces_finer",
    ),
    "p0.1_AR1_to_1rad": (["--rotation", "1.0", "--max-strain", "0.2"], None),
    "elastic_AR1": (["--c-u", "1000", "--rotation", "0.01"], None),
    "elastic_AR0": (["--c-u", "1000", "--advance-ratio", "0", "--rotation", "0.01"], None),
    # Where the force acts, and how the soil moves: the faces refined (size_faces).
    "small_AR1_0.05": (["--rotation", "0.05"], None),
    "faces_0.025_AR1": (["--rotation", "0.05"], "helix_faces_0.025"),
    "faces_0.0125_AR1": (["--rotation", "0.05"], "helix_faces_0.0125"),
    # The grid following the soil: an updated-Lagrangian FE, no particle crossing.
    "follow_AR1_0.05": (["--grid", "follow", "--rotation", "0.05"], None),
}
"""What the helix's vertical force is not: the helix far above the tip, a compressible soil;
the disc with its faces refined too; the default installation to 1 rad (15 min); and the
soil kept elastic (c_u = 1000)."""
# Does the pitch-matched helix's vertical force depend on how the installation started?
# The pile turned in place first, or advanced faster first, then pitch-matched; on the
# small mesh, on it with the helix's faces refined five-fold, and on the fine mesh (twice
# as fine at the helix's edges and the shaft). About 80 minutes on 2 ranks.
LONG = ["--max-strain", "0.2"]


def _staged(first: str, ratio: str, total: str) -> list[str]:
    return ["--first-rotation", first, "--first-advance-ratio", ratio, "--rotation", total, *LONG]


GROUPS["history"] = {
    "turned_first": (_staged("0.05", "0", "0.45"), None),
    "AR2_first_0.05": (_staged("0.05", "2", "0.45"), None),
    "AR2_first_0.2": (_staged("0.2", "2", "0.6"), None),
    "faces_0.0125_AR2_first_0.2": (_staged("0.2", "2", "0.6"), "helix_faces_0.0125"),
    "fine_AR2_first_0.2": (_staged("0.2", "2", "0.6"), "helix_fine"),
    # Four times as stiff a soil: is the steady force the soil's stiffness or its strength?
    "E2000_AR1": (["--E", "2000", "--rotation", "0.6", *LONG], None),
    "E2000_AR2_first_0.2": (["--E", "2000", *_staged("0.2", "2", "0.6")], None),
}
# The disc's limit on one mesh: its edges at 0.003 and its faces at 0.00625 (75 000
# parents; with both at 0.00625 the disc is 3.9 % over the limit, the rim carrying most),
# then the shaft refined too (0.00875, 113 000 parents), for the shaft's part.
GROUPS["disc_edges"] = {
    "disc_edges_0.003": (
        ["--pitch", "0", "--advance-ratio", "0", "--rotation", "0.012"],
        "disc_edges_0.003",
    ),
    "disc_edges_0.003_shaft_0.00875": (
        ["--pitch", "0", "--advance-ratio", "0", "--rotation", "0.012"],
        "disc_edges_0.003_shaft_0.00875",
    ),
}
# The pitch-matched helix's torque on two meshes, the second twice as fine at the helix
# (its edges and its faces); the shaft is left at the small mesh's 0.07 in both.
GROUPS["helix_edges"] = {
    "helix_edges_0.006": (["--rotation", "0.02"], "helix_edges_0.006"),
    "helix_edges_0.003": (["--rotation", "0.02"], "helix_edges_0.003"),
}
# What the steady pitch-matched force depends on, each from the start that overshoots (0.2
# rad at AR = 2, then AR = 1 to 0.6 rad): the soil's container (the small mesh's fixed wall
# at r = 4 R moved to 8 R, and its base, 0.6 below the tip, to 1.5 below), the tip's
# displaced soil (the helix 0.35 above the cone's top instead of 0.05) and the soil's
# compressibility (ν = 0.3).
GROUPS["steady"] = {
    "wide_deep_AR2_first_0.2": (_staged("0.2", "2", "0.6"), "soil_wide_deep"),
    "wide_AR2_first_0.2": (_staged("0.2", "2", "0.6"), "soil_wide"),
    "high_AR2_first_0.2": (_staged("0.2", "2", "0.6"), "helix_high"),
    "nu0.3_AR2_first_0.2": (["--nu", "0.3", *_staged("0.2", "2", "0.6")], None),
}
# The whole pile's torque at the demo's default rotation (0.03 rad, AR = 1) on three
# meshes, each twice as fine as the last at the helix's edges and faces and at the shaft
# and tip; the finest is the demo's `--paper` mesh.
GROUPS["pile_edges"] = {
    "pile_edges_0.012": ([], "pile_edges_0.012"),
    "pile_edges_0.006": ([], "pile_edges_0.006"),
    "pile_edges_0.003": ([], "pile_edges_0.003"),
}
# The plain shaft at 45° (the convergence group's shaft family): on the finer mesh turned
# 0.1 rad instead of 0.03 (is its torque's excess the stress not yet turned to the slip?),
# and on a mesh twice as fine again at the shaft.
GROUPS["shaft_slip"] = {
    "shaft_finer_to0.1": ([*SHAFT_45, "--rotation", "0.1"], "shaft_finer"),
    "shaft_0.00875": ([*SHAFT_45, "--rotation", "0.03"], "shaft_0.00875"),
}
# The pitch-matched installation over a turn, for the helix's passage through its own soil,
# on a mesh twice as coarse as the small one at the helix's edges and the shaft: asked for
# two turns, the run stops at 0.97 of a turn (Newton fails after 5 cuts); the second run
# goes on from its last checkpoint (step 2000, 5.88 rad) with a 10 % strain bound to 7 rad.
# About 62 minutes. "{runs}" in an argument is the runs' folder.
TURN = 2 * math.pi
GROUPS["turns"] = {
    "coarse_p0.1_2turns": (
        ["--rotation", f"{2 * TURN:.4f}", *LONG, "--checkpoint-every", "400"],
        "coarse",
    ),
    "coarse_p0.1_on": (
        [
            "--restart",
            "{runs}/coarse_p0.1_2turns",
            "--rotation",
            "7.0",
            "--max-strain",
            "0.1",
            "--checkpoint-every",
            "200",
        ],
        "coarse",
    ),
}
# What carries the steady pitch-matched force: the helix's reactions split into shear,
# pressure on the plate and the end faces' bearing (`helix_face_tractions`), from the start
# that overshoots (the history group's) on the small and the fine mesh, and on the coarse
# mesh a few steps on from the turns group's checkpoint at 5.88 rad. About 40 minutes.
GROUPS["tractions"] = {
    "small_AR2_first_0.2": (_staged("0.2", "2", "0.6"), None),
    "fine_AR2_first_0.2": (_staged("0.2", "2", "0.6"), "helix_fine"),
    "coarse_5.88": (
        ["--restart", "{runs}/coarse_p0.1_2turns", "--rotation", "5.8882", *LONG],
        "coarse",
    ),
}
NO_FIGURE = ("disc_edges", "helix_edges", "pile_edges", "shaft_slip", "tractions")
"""Groups of a few meshes each, recorded by their numbers only (no figure)."""
STRAIGHT = ROOT / "bench" / "results" / "screw_pile_to1.63rad_np2.json"
"""The straight installation to 1.63 rad the history group is compared with."""
ROTATIONS = (0.01, 0.02, 0.03, 0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.6, 3.1416, 6.2832, 9.4248, 12.5664)


def make_mesh(name: str, folder: Path) -> Path:
    """The refined mesh ``name`` (made once)."""
    path = folder / f"{name}.xdmf"
    if not path.exists():
        folder.mkdir(parents=True, exist_ok=True)
        settings = [arg for s in MESHES[name] for arg in ("--set", s)]
        subprocess.run(
            [str(PYTHON), str(ROOT / "meshes" / "pile.py"), *settings, "--out", str(path)],
            check=True,
            capture_output=True,
        )
    return path


def run(name: str, args: list[str], mesh: str | None, folder: Path, ranks: int, rerun: bool):
    """The summary of one run (run now, its mesh made first, unless it is there)."""
    out = folder / name
    path = folder / "meshes" / f"{mesh}.xdmf" if mesh else None
    args = [a.replace("{runs}", str(folder)) for a in args]
    cmd = [str(MPIEXEC), "-n", str(ranks), str(PYTHON), str(DEMO), *args, "--no-xdmf"]
    if path is not None:
        cmd += ["--mesh", str(path)]
    cmd += ["--out", str(out)]
    if rerun or not (out / "summary.json").exists():
        if mesh:
            make_mesh(mesh, folder / "meshes")
        start = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        print(f"{name}: {time.perf_counter() - start:.0f} s, status {proc.returncode}", flush=True)
    summary = json.loads((out / "summary.json").read_text())
    return summary, cmd


def digest(summary: dict, cmd: list[str]) -> dict:
    """What the report quotes of a run."""
    rot = summary["rotation"]
    points = [r for r in ROTATIONS if rot and r <= rot[-1] + 1e-9]
    solves = summary["newton_solves"]
    row = {
        "command": " ".join(Path(c).name if i < 3 else c for i, c in enumerate(cmd)),
        "parents": summary["parents"],
        "particles": summary["particles"],
        "steps": len(rot),
        "run_time_s": round(summary["run_time"], 1),
        "newton_solves_per_step": round(sum(solves) / max(len(solves), 1), 2),
        "cuts": sum(summary["cuts"]),
        "lost_particles": summary["lost_particles"][-1] if rot else None,
        "volume_change": summary["volume_change"][-1] if rot else None,
        "error": summary["error"],
        "steady": summary["steady"],
        "estimate_parts": summary.get("estimate_parts"),
        "at": {},
    }
    for r in points:
        k = min(range(len(rot)), key=lambda i: abs(rot[i] - r))  # the step closest to r
        row["at"][f"{r:g}"] = {
            "rotation": rot[k],
            "depth": summary["depth"][k],
            "torque": summary["torque"][k],
            "vertical_force": summary["vertical_force"][k],
            "torque_parts": {name: v[k] for name, v in summary["torque_parts"].items()},
            "vertical_force_parts": {
                name: v[k] for name, v in summary["vertical_force_parts"].items()
            },
        }
        for key in ("torque_faces", "vertical_force_faces"):  # runs made since faces split
            if key in summary:
                row["at"][f"{r:g}"][key] = {
                    helix: {face: v[k] for face, v in faces.items()}
                    for helix, faces in summary[key].items()
                }
    row["helix_soil"] = summary.get("helix_soil")
    row["series"] = {
        k: summary[k] for k in ("rotation", "depth", "torque", "vertical_force", "torque_estimate")
    }
    row["series"]["helix_force"] = summary["vertical_force_parts"].get("helix_0")
    row["series"]["work_per_radian"] = summary.get("work_per_radian")
    row["series"]["work_per_radian_estimate"] = summary.get("work_per_radian_estimate")
    row["series"]["vertical_force_estimate"] = summary.get("vertical_force_estimate")
    # The helix split into shear, pressure and bearing (runs since it was split; a restart
    # records it from its first step on): the series, and its mean over the last quarter
    # (over every step of a restart of a few steps).
    tractions = summary.get("helix_face_tractions")
    row["helix_face_tractions"] = tractions
    if tractions:
        row["tractions_steady"] = {}
        for helix, series in tractions.items():
            n = len(next(iter(series.values())))
            last = n if n <= 8 else n // 4
            row["tractions_steady"][helix] = {k: sum(v[-last:]) / last for k, v in series.items()}
            row["tractions_steady"][helix]["steps"] = last
            row["tractions_steady"][helix]["from_rotation"] = rot[-last]
    row["first_rotation"] = summary.get("first_rotation", 0.0)
    row["first_advance_ratio"] = summary.get("first_advance_ratio", 0.0)
    return row


def steady_part(summary: dict, key: str, part: str | None) -> float:
    """The mean of the last quarter of the run of a total (``part`` None) or a part."""
    values = summary[key] if part is None else summary[f"{key}_parts"][part]
    n = max(len(values) // 4, 1)
    return sum(values[-n:]) / n


def richardson(coarse: float, medium: float, fine: float) -> dict:
    """The observed order and the extrapolated value of three meshes halving h."""
    if (medium - fine) == 0.0 or (coarse - medium) / (medium - fine) <= 0.0:
        return {"values": [coarse, medium, fine], "order": None, "extrapolated": None}
    order = math.log2((coarse - medium) / (medium - fine))
    return {
        "values": [coarse, medium, fine],
        "order": order,
        "extrapolated": fine + (fine - medium) / (2.0**order - 1.0),
    }


# Each family of three meshes halving the sizes, and its quantities with their exact answer.
_SIZES = ("small", "fine", "finer")
FAMILIES = {
    "disc": (
        [f"disc_{m}" for m in _SIZES],
        [("torque", "helix_0", "disc_limit"), ("torque", "shaft", "shaft_bound")],
    ),
    "helix": (
        [f"helix_{m}" for m in _SIZES],
        [("torque", "helix_0", "helix_estimate"), ("torque", None, "total_estimate")],
    ),
    "shaft": (
        [f"shaft_{m}" for m in _SIZES],
        [("torque", "shaft", "shaft_torque"), ("vertical_force", "shaft", "shaft_force")],
    ),
    "pile_edges": (
        [f"pile_edges_{h}" for h in ("0.012", "0.006", "0.003")],
        [
            ("torque", None, "total_estimate"),
            ("torque", "helix_0", "helix_estimate"),
            ("torque", "shaft", "shaft_torque"),
        ],
    ),
}
EXTRAPOLATED = ("convergence", "pile_edges")
"""Groups whose JSON holds the Richardson extrapolation of their families."""


def extrapolations(summaries: dict) -> dict:
    """Richardson extrapolation of each family whose three runs are there, against its answer."""
    out = {}
    for family, (names, quantities) in FAMILIES.items():
        if not all(n in summaries for n in names):
            continue
        est = summaries[names[-1]]["estimate_parts"]
        exact = {
            "disc_limit": est["torque_parts"].get("helix_0"),
            "shaft_bound": est["torque_parts"]["shaft"],
            "helix_estimate": est["torque_parts"].get("helix_0"),
            "total_estimate": sum(est["torque_parts"].values()),
            "shaft_torque": est["torque_parts"]["shaft"],
            "shaft_force": est["vertical_force_parts"]["shaft"],
        }
        for key, part, answer in quantities:
            r = richardson(*(steady_part(summaries[n], key, part) for n in names))
            r["answer"] = exact[answer]
            r["answer_is"] = answer
            r["ratios"] = [v / exact[answer] for v in r["values"]]
            if r["extrapolated"] is not None:
                r["extrapolated_ratio"] = r["extrapolated"] / exact[answer]
            out[f"{family}:{key}:{part or 'total'}"] = r
    return out


def convergence_figure(summaries: dict, path: Path) -> None:
    """Each family's part against its exact answer, per mesh, against rotation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (
        ("disc", "torque", "helix_0", "disc torque / exact limit"),
        ("helix", "torque", "helix_0", "helix torque / its term"),
        ("shaft", "torque", "shaft", "shaft torque / exact split"),
        ("shaft", "vertical_force", "shaft", "shaft axial force / exact split"),
    )
    fig, axes = plt.subplots(1, 4, figsize=(16, 4))
    for ax, (family, key, part, label) in zip(axes, panels, strict=True):
        for mesh in ("small", "fine", "finer"):
            s = summaries.get(f"{family}_{mesh}")
            if s is None:
                continue
            answer = s["estimate_parts"][f"{key}_parts"][part]
            values = [v / answer for v in s[f"{key}_parts"][part]]
            ax.plot(s["rotation"], values, label=f"{mesh} ({s['parents']} parents)")
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xlabel("rotation (rad)")
        ax.set_ylabel(label)
        ax.set_ylim(0.8, 2.0)
        ax.legend(fontsize=7)
    fig.suptitle("screw pile on three meshes halving the size at the pile (2 ranks)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def figure(group: str, rows: dict, path: Path) -> None:
    """Torque and downward force against the tip's depth, and against rotation."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    if group == "history":  # the straight installation, as far as the runs go
        last = max(row["series"]["rotation"][-1] for row in rows.values())
        straight = json.loads(STRAIGHT.read_text())
        k = sum(r <= last + 1e-9 for r in straight["rotation"])
        series = {key: straight[key][:k] for key in ("rotation", "depth", "torque")}
        series["vertical_force"] = straight["vertical_force"][:k]
        series["helix_force"] = straight["vertical_force_parts"]["helix_0"][:k]
        rows = {"AR = 1 from the start (to 1.63 rad)": {"series": series}, **rows}
        for ax, key in ((axes[0, 1], "vertical_force"), (axes[1, 0], "vertical_force")):
            ax.axhline(straight[key][-1], color="k", ls=":", lw=1)  # where it is at 1.63 rad
        axes[1, 1].axhline(straight["vertical_force_parts"]["helix_0"][-1], color="k", ls=":")
    advance = group == "steady"  # against the advance: the raised helix's pile starts deeper
    if group == "steady":  # the same start in the small mesh's container
        history = json.loads((ROOT / "bench" / "results" / "screw_pile_history.json").read_text())
        rows = {
            "small mesh (wall r = 1, base 0.6 below the tip)": history["runs"]["AR2_first_0.2"],
            **rows,
        }
    for name, row in rows.items():
        s = row["series"]
        style = "k-" if "from the start" in name else "--" if "p0.2" in name else "-"
        depth = [d - s["depth"][0] for d in s["depth"]] if advance else s["depth"]
        axes[0, 0].plot(depth, s["torque"], style, label=name)
        axes[0, 1].plot(depth, s["vertical_force"], style, label=name)
        axes[1, 0].plot(s["rotation"], s["vertical_force"], style, label=name)
        if s["helix_force"] is not None:
            axes[1, 1].plot(s["rotation"], s["helix_force"], style, label=name)
    depth_label = "advance of the tip" if advance else "tip depth"
    labels = (
        (depth_label, "driving torque"),
        (depth_label, "downward force (total)"),
        ("rotation (rad)", "downward force (total)"),
        ("rotation (rad)", "downward force on the helix"),
    )
    for ax, (xlabel, ylabel) in zip(axes.ravel(), labels, strict=True):
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.axhline(0.0, color="grey", lw=0.5)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(
        f"screw pile, {group}: c_u = 1, E = 500 (unless named), ν = 0.49, F̄, mixed integration"
        + ("; dotted: the straight run at 1.63 rad" if group == "history" else "")
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def turns_figure(rows: dict, path: Path) -> None:
    """The installation over turns: torque, downward force and the work per radian."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    straight = json.loads(STRAIGHT.read_text())  # the small mesh, to a quarter of a turn
    per_radian = 0.1 / (2 * math.pi)  # its advance per radian (p = 0.1, AR = 1)
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    turns = [r / (2 * math.pi) for r in straight["rotation"]]
    pairs = zip(straight["torque"], straight["vertical_force"], strict=True)
    work = [t + f * per_radian for t, f in pairs]
    small = "small mesh, p = 0.1"
    axes[0, 0].plot(turns, straight["torque"], "k-", lw=2, label=small)
    axes[0, 1].plot(turns, straight["vertical_force"], "k-", lw=2, label=small)
    axes[1, 0].plot(turns, straight["vertical_force_parts"]["helix_0"], "k-", lw=2, label=small)
    axes[1, 1].plot(turns, work, "k-", lw=2, label=small)
    for name, row in rows.items():
        s = row["series"]
        turns = [r / (2 * math.pi) for r in s["rotation"]]
        (line,) = axes[0, 0].plot(turns, s["torque"], label=name)
        colour = line.get_color()
        axes[0, 0].plot(turns, s["torque_estimate"], "--", color=colour, lw=1)
        axes[0, 1].plot(turns, s["vertical_force"], color=colour, label=name)
        axes[0, 1].plot(turns, s["vertical_force_estimate"], "--", color=colour, lw=1)
        axes[1, 0].plot(turns, s["helix_force"], color=colour, label=name)
        axes[1, 1].plot(turns, s["work_per_radian"], color=colour, label=name)
        axes[1, 1].plot(turns, s["work_per_radian_estimate"], "--", color=colour, lw=1)
    labels = (
        "driving torque",
        "downward force (total)",
        "downward force on the helix",
        "work per radian, T + F v/ω",
    )
    for ax, ylabel in zip(axes.ravel(), labels, strict=True):
        ax.set_xlabel("turns")
        ax.set_ylabel(ylabel)
        ax.axhline(0.0, color="grey", lw=0.5)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(
        "screw pile over turns, AR = 1: c_u = 1, E = 500, ν = 0.49, F̄, mixed integration; "
        "dashed: the decomposition"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--group", choices=sorted(GROUPS), required=True)
    parser.add_argument("--ranks", type=int, default=2)
    parser.add_argument("--runs", type=Path, default=ROOT / "out" / "screw_pile_study")
    parser.add_argument("--only", default="", help="comma-separated run names")
    parser.add_argument("--rerun", action="store_true", help="run again runs that are there")
    parser.add_argument("--out", type=Path, default=None, help="JSON (default bench/results)")
    args = parser.parse_args()
    only = {s for s in args.only.split(",") if s}
    rows, summaries = {}, {}
    for name, (demo_args, mesh) in GROUPS[args.group].items():
        if only and name not in only:
            continue
        summary, cmd = run(name, demo_args, mesh, args.runs, args.ranks, args.rerun)
        rows[name], summaries[name] = digest(summary, cmd), summary
    out = args.out or ROOT / "bench" / "results" / f"screw_pile_{args.group}.json"
    record = {
        "group": args.group,
        "ranks": args.ranks,
        "date": time.strftime("%Y-%m-%d"),
        "meshes": {k: MESHES[k] for k in MESHES},
        "runs": rows,
        "extrapolations": extrapolations(summaries) if args.group in EXTRAPOLATED else {},
    }
    out.write_text(json.dumps(record, indent=1) + "\n")
    picture = ROOT / "bench" / "figures" / f"screw_pile_{args.group}.png"
    if args.group == "convergence":
        convergence_figure(summaries, picture)
    elif args.group == "turns":
        turns_figure(rows, picture)
    elif args.group not in NO_FIGURE:
        figure(args.group, rows, picture)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
