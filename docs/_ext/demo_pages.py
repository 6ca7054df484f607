"""Sphinx extension: the demo gallery, built from the jupytext percent scripts in ``demos/``.

At ``builder-inited`` every ``demos/demo_*.py`` and the tutorial (``demos/tutorial_*.py``,
listed in the index's toctree) is read with jupytext and written as a notebook without
outputs to ``docs/demos/generated/``; myst-nb renders it with execution
off, so the docs never run a demo. A last cell shows the demo's committed figures
(``demos/*.png``, copied beside the notebook) with how and when they were made: the
command is in :data:`FIGURES`, the date is the figure's last commit. ``demos/README.md``
``demos/VANE.md`` and ``demos/SCREW_PILE.md`` (the results, the vane investigation and the
screw-pile study) are copied beside them.

To add a demo to the gallery: commit ``demos/demo_<scene>.py`` (the gallery's toctree picks
up every ``demo_*`` page) and its figures, and list the figures in :data:`FIGURES`.
"""

import shutil
import subprocess
from pathlib import Path

import jupytext
import nbformat

ROOT = Path(__file__).resolve().parents[2]
DEMOS = ROOT / "demos"
OUT = ROOT / "docs" / "demos" / "generated"

FIGURES: dict[str, list[tuple[str, str, str]]] = {
    "tutorial_footing": [
        (
            "tutorial_footing.png",
            "Bearing pressure against settlement, h = 0.1 b (1 122 parents), with Prandtl's "
            "(2 + π) c_u",
            "`python demos/tutorial_footing.py` (its defaults), one process",
        ),
    ],
    "demo_tbar": [
        (
            "tbar_N.png",
            "Resistance factor N = F/(c_u D L) of the rough T-bar against travel on the default "
            "mesh (h = 0.1 D at the cylinder), with 11.94 ± 3 % and 9.14, and the particles' "
            "plastic strain around the cylinder after 2 D",
            "`mpiexec -n 2 python demos/demo_tbar.py --no-xdmf`",
        ),
    ],
    "demo_screw_pile": [
        (
            "screw_pile_forces.png",
            "Torque and downward force of the one-helix pile against tip depth and rotation, "
            "by part, with the analytical estimate (small mesh, AR = 1, to 0.2 rad)",
            "`mpiexec -n 2 python demos/demo_screw_pile.py --rotation 0.2 --no-xdmf`",
        ),
        (
            "screw_pile_convergence.png",
            "A disc turned in place, the pitch-matched helix and a plain shaft at 45°, each "
            "against its exact answer on three meshes halving the size at the pile",
            "`python bench/screw_pile_study.py --group convergence` (2 ranks per run)",
        ),
        (
            "screw_pile_study.png",
            "Torque and downward force against depth and rotation for AR = 0.5, 1, 1.5, "
            "pitches 0.1 and 0.2, α = 0.5, and the helix turned in place",
            "`python bench/screw_pile_study.py --group study` (2 ranks per run)",
        ),
        (
            "screw_pile_history.png",
            "The pitch-matched force after a start turned in place or advanced at AR = 2, "
            "against the pile pitch-matched from the start: every start reaches one force",
            "`python bench/screw_pile_study.py --group history` (2 ranks per run)",
        ),
        (
            "screw_pile_steady.png",
            "The pitch-matched force in a container twice as wide and deeper, with the helix "
            "raised above the tip, and at ν = 0.3: the thrust is none of these",
            "`python bench/screw_pile_study.py --group steady` (2 ranks per run)",
        ),
        (
            "screw_pile_turns.png",
            "Torque, downward force and the work per radian over a turn on a coarse mesh "
            "(3 375 parents), with the small mesh's quarter turn: the force holds at 2.8–2.9 "
            "times the decomposition through the turn",
            "`python bench/screw_pile_study.py --group turns` (2 ranks per run)",
        ),
        (
            "screw_pile_turn_section.png",
            "Particles near the plane y = 0 after 1.11 turns on the coarse mesh, coloured by "
            "plastic strain",
            "`python bench/screw_pile_study.py --group turns` (the second run's section.png)",
        ),
    ],
    "demo_uniaxial_stretch": [
        (
            "stretch_tau22.png",
            "τ₂₂ over the particles against the stretch, F and F̄, the paper's 11 points "
            "assigned to one child each (``--rule paper11``), with the analytical curve",
            "`python demos/demo_uniaxial_stretch.py --paper --rule paper11`",
        ),
    ],
    "demo_vane_shear": [
        (
            "vane_torque_paper.png",
            "Torque against rotation on the paper-scale layered mesh (11 424 parents), F and F̄",
            "`mpiexec -n 2 python demos/demo_vane_shear.py --paper --no-xdmf`",
        ),
        (
            "vane_torque_isotropic.png",
            "Torque against rotation on the isotropic gmsh mesh of the paper's size",
            "`mpiexec -n 2 python demos/demo_vane_shear.py --mesh paper --steps 40 "
            "--late-after 20 --dtheta-late 1e-4 --no-xdmf`",
        ),
        (
            "vane_torque_default.png",
            "Torque and the radial profile of the plastic strain on the coarse mesh",
            "the demo's default run of the time: the coarse mesh to 3e-4 rad "
            "(`--mesh coarse`; demos/VANE.md §3)",
        ),
        (
            "vane_soil_Fbar_coarse.png",
            "Plastic strain on the mid-height section, F̄, coarse mesh (white: r = r_v)",
            "the same run as the figure above",
        ),
        (
            "vane_torque_fine.png",
            "Torque against rotation on a finer cruciform mesh (45 647 parents, F̄)",
            "a run on a mesh of `create_vane_mesh(size_factor=0.805, tip_size=0.07)`, 2 ranks "
            "(demos/VANE.md §5)",
        ),
        (
            "vane_mesh_layered.png",
            "The bottom face of the layered vane mesh, whole and near a tip",
            "`python meshes/vane.py --size layered --png demos/vane_mesh_layered.png`",
        ),
    ],
    "demo_vane_large_rotation": [
        (
            "vane_large_torque.png",
            "Torque and particles crossed against rotation, the vane turned to 0.5 rad",
            "`mpiexec -n 2 python demos/demo_vane_large_rotation.py --no-xdmf`",
        ),
        (
            "vane_large_section_Fbar.png",
            "Particles of the mid-height slab coloured by plastic strain at 0.01, 0.1, 0.25 "
            "and 0.5 rad (F̄)",
            "`mpiexec -n 2 python demos/demo_vane_large_rotation.py --no-xdmf`",
        ),
        (
            "vane_large_long_torque.png",
            "The same run continued to 0.875 rad",
            "`mpiexec -n 2 python demos/demo_vane_large_rotation.py --formulation Fbar "
            "--target 1.5708 --restart <the 0.5 rad run> --checkpoint-every 20`",
        ),
        (
            "vane_large_paper_torque.png",
            "Paper scale (91 392 particles, one per child) to 0.5 rad: 370 steps, 57 min",
            "`mpiexec -n 2 python demos/demo_vane_large_rotation.py --paper --formulation Fbar "
            "--no-xdmf --probe-after 4 --checkpoint-every 50`",
        ),
    ],
}
"""Committed figures of each demo: ``(file in demos/, caption, the command that made it)``."""

NOTE = (
    "These figures are committed files (`demos/*.png`); the documentation does not run the "
    "demos. Each was written by the demo (or script) run named under it, on the 2-core "
    "development machine, and last changed in the commit of the date given. Running the "
    "command writes the same figure to the run's `--out` folder."
)


def _commit_date(path: Path) -> str:
    """Date (YYYY-MM-DD) of the last commit that changed ``path``, or ``"not committed"``."""
    try:
        out = subprocess.run(
            ["git", "log", "-1", "--format=%cs", "--", str(path)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        ).stdout.strip()
    except OSError:
        out = ""
    return out or "not committed"


def _figure_cell(name: str) -> nbformat.NotebookNode | None:
    figures = FIGURES.get(name, [])
    if not figures:
        return None
    lines = ["## Committed figures", "", NOTE, ""]
    for png, caption, command in figures:
        shutil.copy2(DEMOS / png, OUT / png)
        lines += [
            f"![{caption.replace('`', '')}]({png})",
            "",
            f"*{caption}.* Made by: {command}. Committed {_commit_date(DEMOS / png)}.",
            "",
        ]
    return nbformat.v4.new_markdown_cell("\n".join(lines))


def write_demo_pages() -> list[Path]:
    """Write a notebook for every demo and copy the demos' result pages; return the notebooks."""
    OUT.mkdir(parents=True, exist_ok=True)
    written = []
    for script in sorted([*DEMOS.glob("demo_*.py"), *DEMOS.glob("tutorial_*.py")]):
        nb = jupytext.read(script, fmt="py:percent")
        command = f"python demos/{script.name}"
        nb.cells.insert(
            1,
            nbformat.v4.new_markdown_cell(
                f"Source: `demos/{script.name}`. Run it with `{command} --help` for its "
                "options; the code cells below are the script, shown without running it."
            ),
        )
        cell = _figure_cell(script.stem)
        if cell is not None:
            nb.cells.append(cell)
        nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3"}
        nb.metadata["language_info"] = {"name": "python"}
        target = OUT / f"{script.stem}.ipynb"
        nbformat.write(nb, target)
        written.append(target)
    results = (DEMOS / "README.md").read_text()
    if results.startswith("# Demos\n"):  # the folder's title; here it is the results page
        results = "# Demo results" + results[len("# Demos") :]
    (OUT / "results.md").write_text(results)
    (OUT / "vane.md").write_text((DEMOS / "VANE.md").read_text())
    (OUT / "screw_pile.md").write_text((DEMOS / "SCREW_PILE.md").read_text())
    for png in DEMOS.glob("*.png"):  # figures the result pages show
        shutil.copy2(png, OUT / png.name)
    return written


def _on_builder_inited(app) -> None:
    write_demo_pages()


def setup(app):
    """Register the page generation."""
    app.connect("builder-inited", _on_builder_inited)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
