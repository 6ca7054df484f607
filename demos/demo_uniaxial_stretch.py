# %% [markdown]
# # Uniaxial stretch of a cube: F and F̄ (paper Figs. 3–4)
#
# The first example of Wang, Cortis, Coombs, Augarde et al. (MPM 2019): a cube of edge 2
# made of five 10-node tetrahedra (five F̄ patches, 40 linear children), Hencky–von Mises
# with E = 1e3, ν = 0, ρ_y = 400, rollers on x = 0, y = 0, z = 0, and the top face y = 2
# pulled up by Δu = 0.4 per load step; the mesh follows the body. With ν = 0 the answer is
# uniaxial: with the stretch λ = 1 + u/2,
#
# $$ \tau_{22} = E \ln\lambda \quad\text{until}\quad E\ln\lambda = \sqrt{3/2}\,\rho_y
#    = 489.898\ (\lambda_y = 1.63215),\qquad \tau_{22} = 489.898 \text{ after.} $$
#
# After yield the cube flows at constant volume and the force on the top face falls as it
# is pulled: the homogeneous state is unstable, and any imperfection of the discrete problem
# can grow into a band. **The particles are the quadrature**: the displacement is linear on
# each child, and the homogeneous state is a discrete equilibrium if and only if the
# particle volumes integrate the children exactly. One particle per child centroid
# (``child-centroid``) does; the paper's 11-point rule (``paper11``) puts 7 points on faces
# shared by the inner children, which a tie-break hands to one of them, so the inner
# children carry unequal volumes. ``paper11-split`` shares each tied point out equally.
# The rules other than ``--rule`` (``--compare``) and the paper's statements on Fig. 4 are
# computed by ``fenicsx_mpm.scenes.stretch``; the measured numbers are in the report.
#
# Run: ``python demos/demo_uniaxial_stretch.py`` (10 steps), ``--paper`` (20 steps), under
# MPI with ``mpiexec -n 2``. Output in ``--out`` (default ``out/uniaxial_stretch``):
#
# * ``summary.json``: ``parameters``; ``children_occupancy`` (particles of ``--rule`` in each
#   child of a parent); ``formulations.<F|Fbar>``: ``steps`` (per converged step: ``step``,
#   ``load`` (u / Δu), ``size``, ``reason`` (why the step has its size), ``stretch``,
#   ``tau22_mean``, ``tau22_min``, ``tau22_max``, ``tau22_q25``, ``tau22_q75``,
#   ``tau22_weighted`` (Σ V₀ τ₂₂ / Σ V₀ = reaction × height / initial volume),
#   ``tau22_analytical``, ``reaction_top``, ``newton_iterations``, ``cuts``, ``residuals``),
#   ``max_rel_error_mean``, ``max_rel_error_mean_plastic``, ``spread`` (max − min per step),
#   ``converged_steps``, ``failed_at_step``, ``failure``, ``num_particles``; ``paper_claim``
#   (``plastic_steps``, ``fbar_spread_smaller``, ``fbar_spread_smaller_steps``,
#   ``mean_within_1pct``); ``rule_comparison.<rule>.<F|Fbar>`` (``max_rel_error_mean``,
#   ``max_spread``, ``final_mean``, ``converged_steps``); ``run_time_s``; ``error`` (a
#   refused argument or the first failure of a main run, else ``null``: the demo then exits
#   with status 1 and that line on stderr); ``restarted_from`` and ``checkpoints``
#   (``{formulation: step / folder or null}``).
# * ``checkpoint_<F|Fbar>/`` with ``--checkpoint-every K`` (``--restart OUT`` continues);
#   ``particles_<F|Fbar>.xdmf`` (with ``tau22``), ``mesh_<F|Fbar>.xdmf`` (grid displacement
#   ``u``); ``tau22.png`` (Fig. 4) and ``mesh_particles.png`` (Fig. 3, needs pyvista).

# %%
import argparse
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx.fem

from fenicsx_mpm.checkpoint import CheckpointError
from fenicsx_mpm.demo_cli import (
    ArgumentErrors,
    DemoRun,
    adaptive_steps,
    add_checkpoint_arguments,
    add_step_control_arguments,
    check_step_control,
)
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.io import MeshWriter, ParticleWriter, write_json
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.meshes import create_five_tet_cube
from fenicsx_mpm.scenes import stretch
from fenicsx_mpm.step_control import FixedSteps

# %%
parser = argparse.ArgumentParser(
    description="Uniaxial stretch of a five-tet cube (paper Figs. 3-4)",
    formatter_class=argparse.ArgumentDefaultsHelpFormatter,
)
add = parser.add_argument
add("--E", type=float, default=1.0e3, help="Young's modulus")
add("--nu", type=float, default=0.0, help="Poisson's ratio")
add("--rho-y", type=float, default=400.0, help="yield strength ρ_y = ‖dev τ‖")
add("--edge", type=float, default=2.0, help="cube edge")
add("--du", type=float, default=0.4, help="top displacement per load step")
add("--steps", type=int, default=10, help="load steps (adaptive: the load, in steps of --du)")
add_step_control_arguments(
    parser, schedule="--steps steps of --du (the largest step with adaptive)", target_solves=4
)
add("--paper", action="store_true", help="paper-scale run (20 load steps)")
add("--formulation", choices=["F", "Fbar", "both"], default="both")
add("--rule", default="paper11", help="particle rule: paper11, paper11-split, child-centroid, …")
add(
    "--compare",
    default="child-centroid,paper11-split,degree-6,xg-3,xg-4",
    help="comma-separated rules for the comparison table ('' for none)",
)
add("--rtol", type=float, default=1e-9, help="Newton tolerance")
add("--no-progress", action="store_true", help="no progress bar")
add_checkpoint_arguments(parser, "main runs")
add("--out", type=Path, default=Path("out/uniaxial_stretch"))
args = parser.parse_args()
if args.paper:
    args.steps = 20
comm = MPI.COMM_WORLD
run = DemoRun(comm, args.out, indent=2)
formulations = ["F", "Fbar"] if args.formulation == "both" else [args.formulation]
compare_rules = [r.strip() for r in args.compare.split(",") if r.strip()]

# %% [markdown]
# Every argument is checked before any work; a refused one ends the demo with status 1, one
# line on stderr and a ``summary.json`` recording it.

# %%
tau_y = float(np.sqrt(1.5) * args.rho_y)
parameters = {"E": args.E, "nu": args.nu, "rho_y": args.rho_y, "tau_y": tau_y}
parameters["stretch_yield"] = float(np.exp(tau_y / args.E)) if args.E > 0 else None
parameters |= {"edge": args.edge, "du": args.du, "steps": args.steps, "rule": args.rule}
parameters |= {k: getattr(args, k) for k in ("step_control", "target_solves", "max_solves")}
parameters |= {"max_strain": args.max_strain, "ranks": comm.size}
errors = ArgumentErrors()
errors.positive("--E", args.E)
errors.need(-1.0 < args.nu < 0.5, "--nu", "in (-1, 0.5)", args.nu)
errors.need(args.rho_y > 0.0, "--rho-y", "> 0", args.rho_y)
for flag in ("--edge", "--du"):
    errors.positive(flag, getattr(args, flag[2:]))
errors.at_least("--steps", args.steps, 1)
errors.positive("--rtol", args.rtol)
check_step_control(errors, args)
errors.at_least("--checkpoint-every", args.checkpoint_every, 0)
errors.restart_folder(args.restart)
for flag, rules in (("--rule", [args.rule]), ("--compare", compare_rules)):
    for rule in rules:
        errors.rule(flag, rule)
refused = {"parameters": parameters, "children_occupancy": None, "formulations": {}}
refused |= {"paper_claim": None, "rule_comparison": {}, "run_time_s": 0.0}
run.check_input(errors, lambda reason: refused)
material = HenckyVonMises(E=args.E, nu=args.nu, rho_y=args.rho_y)
adaptive = args.step_control == "adaptive"
restarts = run.find_restarts(
    args.restart,
    formulations,
    10**9 if adaptive else args.steps,  # adaptive: as many as the solver takes
    checkpoint_every=args.checkpoint_every,
)

# %% [markdown]
# ## One analysis per formulation
#
# ``StretchRun`` builds the cube, the particles of the rule, the problem
# (``mesh_motion="follow"``: the grid moves with the body, the top face stays a face of the
# grid) and the rollers and top displacement, and records the statistics of τ₂₂ over the
# particles after every step. The demo adds the output: XDMF series of the particles and
# the grid displacement, and a checkpoint every ``--checkpoint-every`` steps. With
# ``--step-control adaptive`` the first formulation's steps are chosen by the solver (from a
# tenth of ``--du``, never larger than ``--du``) and the second takes the same steps, so that
# the two are compared at the same stretches.

# %%
t0 = time.perf_counter()
cube = create_five_tet_cube(comm, edge=args.edge)
occ = stretch.occupancy(create_particles(cube, args.rule), comm)
runs, results = {}, {}
scene = {"edge": args.edge, "du": args.du, "rtol": args.rtol}


def step_controller(sizes_of_first: list[float] | None):
    """Steps of ``--du``; chosen by the solver; or the first formulation's steps again."""
    if not adaptive:
        return FixedSteps([1.0])
    if sizes_of_first:
        return FixedSteps(sizes_of_first)
    return adaptive_steps(args, initial=0.1, min_size=1e-3, max_size=1.0)


def main_run(form: str, sizes_of_first: list[float] | None) -> stretch.StretchRun:
    """Stretch the cube with ``--rule`` and one formulation, with XDMF output and checkpoints."""
    r = stretch.StretchRun(comm, material, form, args.rule, **scene)
    controller = step_controller(sizes_of_first)
    if form in restarts:
        data = r.restore(run.restart_folder(form)) or {}
        controller.set_state(data.get("controller", {"taken": r.prob.step_index}))
    pw = ParticleWriter(comm, args.out / f"particles_{form}.xdmf")
    mw = MeshWriter(args.out / f"mesh_{form}.xdmf", r.prob.msh)
    u = dolfinx.fem.Function(r.prob.V, name="u")

    def write(t: float) -> None:
        pw.write(t, r.prob.particles, extra={"tau22": r.prob.particles.tau[:, 1, 1]})
        u.x.array[:] = r.prob.forms.Ug.x.array
        mw.write(t, [u])

    def after_step(result) -> None:
        write(r.load)
        last = r.load >= args.steps * (1 - 1e-9)
        if run.checkpoint_due(result.step, result.step if last else -1):
            data = {"steps": r.steps, "load": r.load, "controller": controller.state()}
            r.prob.checkpoint(run.checkpoint_folder(form), user_data=data)  # rank 0's is kept

    write(r.load)
    r.solve(args.steps, callback=after_step, progress=not args.no_progress, controller=controller)
    pw.close()
    mw.close()
    return r


for form in formulations:
    first = results[formulations[0]]["steps"] if results and comm.rank == 0 else None
    sizes = comm.bcast([d["size"] for d in first] if first else None, root=0)
    try:
        runs[form] = main_run(form, sizes)
    except CheckpointError as err:  # nothing of the checkpoint is changed
        run.fail(f"--restart: {err}", {"parameters": parameters, "formulations": results})
    results[form] = runs[form].statistics()

# %% [markdown]
# ## The other rules and the paper's claim
#
# The same stretch with each rule of ``--compare`` (without output), and the paper's
# statements on Fig. 4 (F̄ scatters less than F, the mean within 1 % of analytical) checked
# at every plastic step.

# %%
others = [rule for rule in compare_rules if rule != args.rule]
sizes = comm.bcast(
    [d["size"] for d in results[formulations[0]]["steps"]] if comm.rank == 0 else None, root=0
)
kw = {"steps": sizes if adaptive else args.steps, **scene}
comparison = stretch.rule_comparison(material, others, formulations, **kw)
claim = stretch.paper_claim(results, material) if comm.rank == 0 else None
elapsed = time.perf_counter() - t0

# %% [markdown]
# ## Summary and Fig. 4
#
# For each formulation the range (light), the quartiles (dark), the mean (line) and the
# analytical curve (black).

# %%
failures = comm.bcast(
    [r["failure"] for r in results.values() if r["failure"]] if comm.rank == 0 else None, root=0
)
if comm.rank == 0:
    lam_y = stretch.stretch_yield(material)
    summary = {
        "parameters": {**parameters, "tau_y": material.tau_y, "stretch_yield": lam_y},
        "children_occupancy": occ,
        "formulations": results,
        "paper_claim": claim,
        "rule_comparison": comparison,
        "run_time_s": elapsed,
        "error": failures[0] if failures else None,
        **run.restart_record(formulations, restarts),
    }
    write_json(args.out / "summary.json", summary, indent=2)
    for form, r in results.items():
        e = r["max_rel_error_mean"]
        e = "n/a" if e is None else f"{e:.3e}"
        print(f"{form:5s} {args.rule}: {r['converged_steps']} steps, max rel. error {e}")
    print(f"paper claim: {claim}\nsummary: {args.out / 'summary.json'} ({elapsed:.1f} s)")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 4.2), squeeze=False)
    ustep = np.linspace(0.0, args.steps, 400)
    for ax, (form, r) in zip(axes[0], results.items(), strict=True):
        k = np.array([0] + [d["load"] for d in r["steps"]])
        keys = ("tau22_min", "tau22_max", "tau22_q25", "tau22_q75", "tau22_mean")
        lo, hi, q25, q75, mean = (np.array([0.0] + [d[c] for d in r["steps"]]) for c in keys)
        ax.fill_between(k, lo, hi, color="C0", alpha=0.2, label="range")
        ax.fill_between(k, q25, q75, color="C0", alpha=0.45, label="quartiles")
        ax.plot(k, mean, "o-", color="C0", ms=3, label="mean")
        exact = stretch.analytical_tau22(1.0 + ustep * args.du / args.edge, material)
        ax.plot(ustep, exact, "k--", label="analytical")
        ax.set_title(f"{'F̄-patch' if form == 'Fbar' else 'F (unmodified)'}, rule {args.rule}")
        ax.set(xlabel="u / Δu (load steps of --du)", ylabel="τ₂₂")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "tau22.png", dpi=130)
    plt.close(fig)

    # Fig. 3: the 40 children and the particles coloured by τ₂₂, at the start and the end.
    panels = [("start", runs[formulations[0]].snapshots["start"])]
    for f in formulations:
        panels.append((f"step {results[f]['converged_steps']}, {f}", runs[f].snapshots["end"]))
    stretch.mesh_particles_picture(args.out / "mesh_particles.png", panels)

# %%
if failures:
    run.fail(failures[0])
