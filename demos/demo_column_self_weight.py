# %% [markdown]
# # Elastic column under its own weight: finite strain, standard MPM, refinement
#
# A column of height l₀ and square cross-section w × w, Hencky elasticity with ν = 0,
# rollers on its four sides (u_x = 0 on the x faces, u_z = 0 on the z faces), the base
# y = 0 held and gravity −g along y, applied in ``--steps`` equal increments (or, with
# ``--step-control adaptive``, in steps the solver chooses, none larger). The grid is
# reset after every load step (standard MPM, ``mesh_motion="reset"``), so the particles
# move through a fixed mesh and cross cells as the column shortens. The mesh reaches above
# the column's top: only the cells holding particles take part.
#
# **The exact solution.** With ν = 0 and no lateral strain the problem is one dimensional.
# A slice at initial height Y carries the weight of everything above it, ρ₀ g (l₀ − Y) per
# unit *reference* area; the lateral stretches are 1, so the current area is the reference
# area, and the Cauchy stress is
#
# $$ \sigma_{yy}(Y) = -\rho_0 g\,(l_0 - Y), $$
#
# exactly, at any strain and for any material. The stretch follows from Hencky's law,
# τ_yy = λ σ_yy = E ln λ, and the top's displacement from integrating λ − 1 over Y.
#
# **Error and refinement.** e = (Σ_p V₀_p (σ_p − σ(Y_p))²)^{1/2} / (Σ_p V₀_p σ(Y_p)²)^{1/2}
# over the particles at their initial heights. The stress is constant on each child, so the
# best a piecewise-constant field does against a linear one is O(h). Particles that have
# crossed cells integrate the children inexactly (the cell-crossing error of MPM), which can
# spoil the rate: the demo runs the meshes N = l₀ / h of ``--refinements`` at ``--load``
# (particles cross) and at ``--small-load`` (no particle leaves its child, so the MPM is the
# finite-element method). The scene and the study are ``fenicsx_mpm.scenes.column``; the
# measured numbers are in the report.
#
# Run: ``python demos/demo_column_self_weight.py`` (N = 2, 4, 8), ``--paper``
# (N = 2, 4, 8, 16), under MPI with ``mpiexec -n 2``. Output in ``--out`` (default
# ``out/column_self_weight``):
#
# **Integration.** ``--integration`` (``MPMProblem(integration=...)``): ``particles``
# (standard MPM, the default), ``filled`` (every child of a parent holding particles over
# its whole volume) or ``mixed`` (filled where the material fills the parent, the
# particles' volumes at the free surface). With ``mixed`` the error at ``--load`` falls at
# first order again (the measured numbers are in ``bench/README.md``).
#
# * ``summary.json``: ``parameters`` (the arguments, ``integration`` among them); per
#   formulation (``F``, ``Fbar``) at ``--load``: ``h`` (list), ``error`` (list, the norm
#   above), ``rate`` (least-squares slope of log e against log h), ``rates`` (between
#   successive meshes), ``max_abs_error`` (largest |σ_p − σ(Y_p)| / ρ₀ g l₀ per mesh),
#   ``crossed`` (fraction of particles not in their initial cell at the end),
#   ``top_displacement`` (mean final u_y of the top layer of
#   children; exact: ``top_displacement_exact``), ``newton_iterations`` (per mesh, per
#   step), ``step_sizes`` (per mesh, per step, in steps of g / ``--steps``), ``step_reasons``,
#   ``failed_at_step`` (per mesh, ``null`` if every step converged); ``g``;
#   ``small_load_study`` (the same keys at ``--small-load``, ``null`` if 0); ``run_time_s``;
#   ``error``: why the demo failed (a refused argument or the first run that stopped),
#   ``null`` if it did not; a failed demo exits with status 1 and that reason on stderr.
# * ``column_<F|Fbar>_particles.xdmf``: particles of the finest mesh per load step.
# * ``sigma_yy.png`` (σ_yy against Y on the finest mesh, particles and exact line) and
#   ``convergence.png`` (e against h, with the slope-1 guide).

# %%
import argparse
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from fenicsx_mpm.demo_cli import (
    ArgumentErrors,
    DemoRun,
    adaptive_steps,
    add_step_control_arguments,
    check_step_control,
)
from fenicsx_mpm.io import write_json
from fenicsx_mpm.problem import INTEGRATIONS
from fenicsx_mpm.scenes.column import Column, refinement_study

# %%
parser = argparse.ArgumentParser(
    description="Elastic column under self-weight: MPM refinement study",
    formatter_class=argparse.ArgumentDefaultsHelpFormatter,
)
add = parser.add_argument
add("--height", type=float, default=1.0, help="column height l₀")
add("--width", type=float, default=0.25, help="column width w")
add("--E", type=float, default=1.0e3, help="Young's modulus")
add("--rho", type=float, default=1.0, help="initial density ρ₀")
add("--load", type=float, default=0.3, help="ρ₀ g l₀ / E: the base strain measure; sets g")
add(
    "--small-load",
    type=float,
    default=0.01,
    help="ρ₀ g l₀ / E of the second study, small enough that no particle crosses (0: skip)",
)
add("--steps", type=int, default=4, help="load steps (gravity ramped by g / steps in each)")
add_step_control_arguments(
    parser, schedule="--steps steps (the largest step with adaptive)", target_solves=4
)
add("--refinements", type=int, nargs="+", default=[2, 4, 8], help="N = l₀ / h")
add("--rule", default="child-centroid", help="particle rule")
add("--formulation", choices=["F", "Fbar", "both"], default="both")
add(
    "--integration",
    choices=INTEGRATIONS,
    default="particles",
    help="how the children are integrated (MPMProblem(integration=...))",
)
add("--paper", action="store_true", help="N = 2, 4, 8, 16")
add("--no-progress", action="store_true", help="no progress bar")
add("--out", type=Path, default=Path("out/column_self_weight"))
args = parser.parse_args()
if args.paper:
    args.refinements = [2, 4, 8, 16]
comm = MPI.COMM_WORLD
run = DemoRun(comm, args.out, indent=2)

# %% [markdown]
# Every argument is checked before any work. A refused argument, or a load step that does
# not converge, ends the demo with exit status 1 and one line on stderr saying why;
# ``summary.json`` records the failure (``error``, ``failed_at_step`` per mesh).

# %%
keys = ("height", "width", "E", "rho", "load", "small_load", "steps", "refinements", "rule")
keys += ("integration", "step_control", "target_solves", "max_solves", "max_strain")
parameters = {**{k: getattr(args, k) for k in keys}, "ranks": comm.size}
errors = ArgumentErrors()
for flag in ("--height", "--width", "--E", "--rho"):
    errors.positive(flag, getattr(args, flag[2:]))
errors.need(
    0.0 < args.load < 1.0 / np.e, "--load", "in (0, 1/e) (no static solution beyond)", args.load
)
errors.need(0.0 <= args.small_load < 1.0 / np.e, "--small-load", "in [0, 1/e)", args.small_load)
errors.at_least("--steps", args.steps, 1)
check_step_control(errors, args)
errors.need(
    min(args.refinements) >= 1 and len(set(args.refinements)) >= 2,
    "--refinements",
    "two or more distinct N ≥ 1",
    args.refinements,
)
errors.rule("--rule", args.rule)
run.check_input(errors, lambda reason: {"parameters": parameters})
column = Column(args.height, args.width, args.E, args.rho, args.rule, args.steps)
formulations = ["F", "Fbar"] if args.formulation == "both" else [args.formulation]


def step_control():
    """Each run's controller with ``--step-control adaptive``: from a whole step, shrunk
    where Newton needs more than ``--max-solves`` solves."""
    return adaptive_steps(args, initial=1.0, min_size=1e-3, max_size=1.0)


chosen = step_control if args.step_control == "adaptive" else None

# %% [markdown]
# ## The two refinement studies
#
# The same meshes twice: at ``--load`` (default 0.3: the base shortens by about 25 % and
# most particles end in another cell), with the particles of the finest mesh written, and at
# ``--small-load`` (default 0.01: no particle leaves its child).

# %%
t0 = time.perf_counter()
results, finest, failures = refinement_study(
    comm,
    column,
    args.load,
    formulations,
    args.refinements,
    particle_file=lambda form: args.out / f"column_{form}_particles.xdmf",
    integration=args.integration,
    step_control=chosen,
)
small = None
if args.small_load > 0:
    small, _, more = refinement_study(
        comm,
        column,
        args.small_load,
        formulations,
        args.refinements,
        integration=args.integration,
        step_control=chosen,
    )
    failures += more
elapsed = time.perf_counter() - t0

# %% [markdown]
# ## Summary and plots

# %%
if comm.rank == 0:
    summary = {
        "parameters": parameters,
        **results,
        "small_load_study": small,
        "run_time_s": elapsed,
        "error": failures[0] if failures else None,
    }
    write_json(args.out / "summary.json", summary, indent=2)
    for name, study in (("load", results), ("small load", small or {})):
        for form in formulations if study else []:
            r = study[form]
            rate = "n/a" if r["rate"] is None else f"{r['rate']:.2f}"
            errors = ", ".join(f"{x:.2e}" for x in r["error"])
            print(f"{name:10s} {form:5s} rate {rate} (errors {errors})")
    print(f"summary: {args.out / 'summary.json'} ({elapsed:.1f} s)")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    Ys = np.linspace(0.0, args.height, 50)
    ax.plot(Ys, column.sigma_exact(Ys, results["g"]), "k-", label="exact −ρ₀ g (l₀ − Y)")
    for i, (form, r) in enumerate(finest.items()):
        ax.plot(r["Y"], r["sigma"], ".", ms=3, color=f"C{i}", alpha=0.6, label=f"particles, {form}")
    ax.set(xlabel="initial height Y", ylabel="Cauchy σ_yy")
    ax.set_title(f"N = {max(args.refinements)}, rule {args.rule}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "sigma_yy.png", dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    for i, form in enumerate(formulations):
        r = results[form]
        ax.loglog(r["h"], r["error"], "o-", color=f"C{i}", label=f"{form}, load {args.load:g}")
        if small is not None:
            r = small[form]
            label = f"{form}, load {args.small_load:g} (rate {r['rate']:.2f})"
            ax.loglog(r["h"], r["error"], "s--", color=f"C{i}", label=label)
    h = np.array(results[formulations[0]]["h"])
    ax.loglog(h, results[formulations[0]]["error"][0] * h / h[0], "k--", lw=0.8, label="slope 1")
    ax.set(xlabel="h", ylabel="relative L² error of σ_yy")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "convergence.png", dpi=130)
    plt.close(fig)

# %%
if failures:
    run.fail(failures[0])
