# %% [markdown]
# # T-bar: a rough cylinder dragged through undrained clay (Randolph & Houlsby 1984)
#
# A rigid cylinder of diameter $D$ is dragged sideways, by several diameters, through a
# weightless slab of undrained clay in plane strain: one element layer of thickness $L$,
# rollers $u_z = 0$ on its front and back faces, the outer sides fixed. The soil is Hencky
# elastic ($E$, $\nu$ nearly incompressible) and von Mises perfectly plastic with
# $\rho_y = \sqrt 2\, c_u$: in plane strain that is Tresca with shear strength $c_u$, for
# which the limit force on a deeply embedded rough cylinder is known exactly (lower and
# upper bounds coincide):
#
# $$F = N c_u D L, \qquad N = 2\pi + 4\sqrt 2 = 11.94 \quad (9.14 \text{ smooth}).$$
#
# The cylinder's surface nodes follow its translation exactly (rough: no slip). The mesh
# moves with a zoned grid along the drag direction (`ZonedGrid`): the slab
# $|x - x_c| \le w$ holding the cylinder moves with it, so the cylinder stays where the
# mesh is fine, the zone ahead is compressed and the one behind extended; the soil streams
# through the mesh and its particles are found again after every step. The soil fills the
# slab (no free surface), so every child of the soil is integrated over its whole volume
# (`integration="filled"`), and so are the parents the streaming empties (where the flow
# divides ahead of the cylinder and closes again in its wake), with the state of the
# particles around them: left out, they would be holes in the soil, and Newton stalls
# when particles enter them again. The scene is `fenicsx_mpm.scenes.tbar`, the mesh
# `fenicsx_mpm.tbar_mesh`, the command-line contract `fenicsx_mpm.demo_cli`.
#
# ```
# python demos/demo_tbar.py                      # default mesh, 2 D of travel
# mpiexec -n 2 python demos/demo_tbar.py         # the same on two ranks
# python demos/demo_tbar.py --paper              # the finer mesh, steps of 0.01 D
# python demos/demo_tbar.py --step-control adaptive   # steps chosen by the solver
# ```
#
# Outputs in `--out`: `summary.json`, `tbar_N.png` (N against travel; eps_p around the
# cylinder at the end), `mesh.xdmf` and `particles.xdmf` (every `--write-every` steps),
# `checkpoint_<formulation>/` (with `--checkpoint-every K`; `--restart OUT` continues).
# summary.json keys (written after every step): `displacement` (travel after each step,
# in D, from 0), `N` (from 0), `N_exact` (11.94), `N_smooth`, `force` (drag force on the
# cylinder's condition, from 0), `plateau_from` (in D), `plateau_min`, `plateau_max`,
# `plateau_mean` (N from `plateau_from` on), `within_3pct`, `lost_particles`,
# `particles_crossed` (per step), `volume_change` (total particle volume / initial − 1, per
# step), `newton_solves`, `cuts`, `step_size` (advance of each step, in D), `step_reason`
# (why the step has its size: `schedule`, `target`, or the controller's reasons),
# `step_time` (s, per step), `run_time`, `mesh`, `parents`,
# `particles`, `ranks`, `diameter`, `c_u`, `E`, `nu`, `thickness`, `slab_half_width`,
# `travel`, `step`, `early_step`, `early_travel`, `formulation`, `integration`, `rule`,
# `step_control`, `target_solves`, `max_solves`, `max_strain`, `min_step`,
# `zone_stretch` (lengths of the zones behind and ahead, current / initial, at the end),
# `failed` (why the run stopped, or null; the demo then exits with status 1),
# `restarted_from`, `checkpoints`.

# %%
import argparse
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from fenicsx_mpm.checkpoint import CheckpointError
from fenicsx_mpm.demo_cli import (
    ArgumentErrors,
    DemoRun,
    adaptive_steps,
    add_checkpoint_arguments,
    add_step_control_arguments,
    check_step_control,
)
from fenicsx_mpm.forms import displacement_space
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.io import write_json
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.migration import LostParticlesError
from fenicsx_mpm.motion import ZonedGrid
from fenicsx_mpm.problem import INTEGRATIONS, ConvergenceError, MPMProblem
from fenicsx_mpm.scenes import tbar
from fenicsx_mpm.step_control import FixedSteps, solve_to
from fenicsx_mpm.tbar_mesh import TBAR_DEFAULTS, TBAR_MESHES, TBAR_TAGS, load_tbar_mesh

# %%
parser = argparse.ArgumentParser(description="T-bar: a rough cylinder dragged through clay.")
add = parser.add_argument
add("--mesh", default="default", help=f"one of {sorted(TBAR_MESHES)} or an XDMF file")
add("--diameter", type=float, default=1.0, help="cylinder diameter D")
add("--c-u", type=float, default=1.0, help="undrained shear strength c_u = ρ_y / √2")
add("--E", type=float, default=500.0, help="Young's modulus as a multiple of c_u")
add("--nu", type=float, default=0.49, help="Poisson's ratio")
add("--travel", type=float, default=2.0, help="distance dragged, in D")
add("--step", type=float, help="advance per load step, in D (0.02; 0.01 with --paper)")
add("--early-step", type=float, help="step up to --early-travel (0.02; 0.005 with --paper)")
add("--early-travel", type=float, help="travel in early steps, in D (0.1; 0.05 with --paper)")
add("--min-step", type=float, default=1e-3, help="adaptive: smallest advance per step, in D")
add_step_control_arguments(
    parser,
    target_solves=6,
    max_solves=10,
    schedule="--early-step up to --early-travel, then --step (the largest step)",
)
add("--slab", type=float, default=TBAR_DEFAULTS["half_width"], help="w: |x - x_c| ≤ w moves")
add("--plateau-from", type=float, default=0.5, help="travel from which N is judged, in D")
add("--formulation", choices=["F", "Fbar"], default="Fbar")
add("--integration", choices=INTEGRATIONS, default="filled")
add("--rule", default="child-centroid", help="particle rule")
add("--max-iterations", type=int, default=25, help="Newton iterations per attempt")
add("--write-every", type=int, default=0, help="XDMF every k steps (0: first and last)")
add("--no-xdmf", action="store_true", help="write no XDMF files")
add("--out", type=Path, default=Path("out/tbar"))
add("--paper", action="store_true", help="the finer mesh ('paper') and steps of 0.01 D")
add_checkpoint_arguments(parser, "run")
args = parser.parse_args()
if args.paper:
    args.mesh = "paper"
# Steps: the paper mesh's first layer of children is half as thick, so it takes half the step
# (a step shearing that layer by about 0.7 lowers N by a step error of its own; see README).
STEPS = {"step": (0.02, 0.01), "early_step": (0.02, 0.005), "early_travel": (0.1, 0.05)}
for key, (default, paper) in STEPS.items():
    if getattr(args, key) is None:
        setattr(args, key, paper if args.paper else default)
comm = MPI.COMM_WORLD
run = DemoRun(comm, args.out)
form = args.formulation

# %% [markdown]
# ## Input, refused before any work

# %%
keys = ("diameter", "c_u", "E", "nu", "travel", "step", "early_step", "early_travel")
keys += ("formulation", "integration", "rule", "step_control", "target_solves", "max_solves")
keys += ("max_strain", "min_step")
parameters = {"mesh": str(args.mesh), "ranks": comm.size, **{k: getattr(args, k) for k in keys}}
parameters["slab_half_width"] = args.slab
parameters["N_exact"], parameters["N_smooth"] = tbar.N_ROUGH, tbar.N_SMOOTH


def refused(reason: str) -> dict:
    return {**parameters, "N": [], "failed": reason}


errors = ArgumentErrors()
for flag in ("--diameter", "--c-u", "--E", "--travel", "--step", "--early-step", "--slab"):
    errors.positive(flag, getattr(args, flag[2:].replace("-", "_")))
errors.need(args.early_travel >= 0.0, "--early-travel", "≥ 0", args.early_travel)
errors.need(-1.0 < args.nu < 0.5, "--nu", "in (-1, 0.5)", args.nu)
errors.positive("--min-step", args.min_step)
errors.need(args.min_step <= args.step, "--min-step", "≤ --step", args.min_step)
check_step_control(errors, args)
errors.at_least("--max-iterations", args.max_iterations, 1)
errors.at_least("--write-every", args.write_every, 0)
errors.at_least("--checkpoint-every", args.checkpoint_every, 0)
errors.restart_folder(args.restart)
errors.rule("--rule", args.rule)
run.check_input(errors, refused)
advances = tbar.increments(args.travel, args.step, args.early_step, args.early_travel)
adaptive = args.step_control == "adaptive"
steps = None if adaptive else len(advances)  # adaptive: as many as the solver takes
restarts = run.find_restarts(
    args.restart, [form], steps or 10**9, refused, checkpoint_every=args.checkpoint_every
)
try:
    msh, cell_tags, facet_tags = load_tbar_mesh(comm, args.mesh, diameter=args.diameter)
except ValueError as err:
    run.refuse(f"--mesh: {err}", refused)
D = args.diameter
x_nodes = msh.geometry.x
thickness = comm.allreduce(float(np.ptp(x_nodes[:, 2])) if len(x_nodes) else 0.0, op=MPI.MAX)
num_parents = msh.topology.index_map(3).size_global
material = HenckyVonMises(E=args.E * args.c_u, nu=args.nu, rho_y=np.sqrt(2.0) * args.c_u)
run.log(
    f"mesh {args.mesh}: {num_parents} parents, L = {thickness:.4g}, c_u = {material.c_u:.4g}, "
    f"{steps or 'adaptive'} steps to {args.travel} D, N_exact = {tbar.N_ROUGH:.4f}"
)

# %% [markdown]
# ## The problem
#
# The cylinder's motion is one `RigidBodyMotion` (a translation along $x$, which is also
# the axis of the zoned grid); it drives both the rough boundary condition on the
# cylinder's facets and the grid. One particle per child at its centroid
# (`child-centroid`). The drag force is the `x` component of the cylinder condition's
# reaction.

# %%
t0 = time.perf_counter()
V = displacement_space(msh)
body = tbar.cylinder_body()
tbar.set_advance(body, args.step * D)  # the nominal step: a step of size s advances s --step
particles = create_particles(msh, args.rule, cell_tags=cell_tags, tags=TBAR_TAGS["soil"])
try:
    grid = ZonedGrid(body, (-args.slab * D, args.slab * D))
    prob = MPMProblem(
        msh,
        particles,
        material,
        V=V,
        bcs=tbar.tbar_bcs(V, facet_tags, body),
        formulation=form,
        mesh_motion=grid,
        integration=args.integration,
        max_iterations=args.max_iterations,
        on_lost="drop",
        petsc_options_prefix=f"tbar_{form}_",
    )
except ValueError as err:  # e.g. a zone plane x = ±w not on mesh facets
    run.refuse(f"--slab: {err}", refused)
start = tbar.soil_totals(prob.particles, comm)
scale = material.c_u * D * thickness
rec = {
    "displacement": [0.0],
    "N": [0.0],
    "force": [0.0],
    "particles_crossed": [],
    "volume_change": [0.0],
    "lost_particles": [0],
    "newton_solves": [],
    "cuts": [],
    "step_size": [],
    "step_reason": [],
    "failed": None,
}
if adaptive:
    controller = adaptive_steps(
        args, initial=args.early_step / args.step, min_size=args.min_step / args.step, max_size=1.0
    )
else:
    controller = FixedSteps(advances / args.step)
if form in restarts:  # the checkpoint's state, its record and its controller
    data = prob.restore(run.restart_folder(form))
    rec = data["record"]
    done = len(rec["newton_solves"])
    rec.setdefault("step_size", advances[:done].tolist())  # a checkpoint of a schedule run
    rec.setdefault("step_reason", ["schedule"] * done)
    controller.set_state(data.get("controller", {"taken": done}))
    run.log(f"{form}: restarted after step {done}")
first = len(rec["newton_solves"]) + 1
writer = None
if not args.no_xdmf:
    writer = tbar.TbarWriter(args.out / "mesh.xdmf", args.out / "particles.xdmf", msh, particles)
    if first == 1:
        writer.write(prob, 0.0)

# %% [markdown]
# ## Dragging the cylinder
#
# The cylinder advances by `--early-step` up to `--early-travel`, then by `--step` per load
# step (both 0.02 D by default: the soil reaches its limit within 0.02–0.04 D, and with
# steps of 0.05 D Newton stalls: the first layer of children at the cylinder, 0.025–0.07 D
# thick, would be sheared by more than its own thickness in one step). With
# `--step-control adaptive` the solver chooses each advance instead, from `--early-step`,
# growing while Newton needs fewer than `--target-solves` solves, never above `--step`
# (`fenicsx_mpm.step_control`). After each step the resistance factor is
# $N = F / (c_u D L)$.


# %%
def write_summary(run_time: float) -> dict | None:
    """Write summary.json on rank 0 (after every step, so a stopped run keeps its record)."""
    if not run.rank0:
        return None
    check = tbar.plateau(np.array(rec["N"]), np.array(rec["displacement"]), args.plateau_from)
    behind, ahead = grid.stretches()
    summary = {
        **parameters,
        **rec,
        **check,
        "lost_particles": rec["lost_particles"][-1],
        "lost_particles_per_step": rec["lost_particles"],
        "thickness": thickness,
        "parents": int(num_parents),
        "particles": int(start[2]),
        "zone_stretch": {"behind": behind, "ahead": ahead},
        "run_time": run_time,
        **run.restart_record([form], restarts),
    }
    write_json(args.out / "summary.json", summary)
    return summary


def step_done(result, choice) -> None:
    """Record a converged step; write, checkpoint and report as due."""
    k = len(rec["newton_solves"]) + 1
    force = float(result.axial_forces["cylinder"])
    now = tbar.soil_totals(prob.particles, comm)
    travel = float(body.translation @ tbar.DIRECTION) / D
    rec["displacement"].append(travel)
    rec["force"].append(force)
    rec["N"].append(force / scale)
    rec["particles_crossed"].append(result.particles_crossed)
    rec["volume_change"].append(float(now[0] / start[0] - 1.0))
    rec["lost_particles"].append(int(start[2] - now[2]))
    rec["newton_solves"].append(result.iterations)
    rec["cuts"].append(result.cuts)
    rec["step_size"].append(result.size * args.step)
    rec["step_reason"].append(choice.reason)
    rec.setdefault("step_time", []).append(result.wall_time)
    write_summary(time.perf_counter() - t0)
    run.log(
        f"step {k:3d} travel {travel:6.3f} D: N = {force / scale:7.4f} "
        f"({force / scale / tbar.N_ROUGH:6.4f} N_exact), Newton {result.iterations}, cuts "
        f"{result.cuts}, step {result.size * args.step:.3g} D ({choice.reason}), crossed "
        f"{result.particles_crossed}, lost {int(start[2] - now[2])}"
    )
    last = travel >= args.travel * (1.0 - 1e-9)
    m = args.write_every
    if writer and ((m > 0 and k % m == 0) or last):
        writer.write(prob, travel)
    if run.checkpoint_due(k, k if last else -1):
        prob.checkpoint(
            run.checkpoint_folder(form),
            user_data={"record": rec, "controller": controller.state()},
        )


try:
    solve_to(
        prob,
        args.travel / args.step,
        controller,
        start=rec["displacement"][-1] / args.step,
        callback=step_done,
        progress=False,  # each step is logged
    )
except (ConvergenceError, LostParticlesError, ValueError, CheckpointError) as err:
    # (a ValueError: squeezed past max_compression, refused before the step's work)
    what = "checkpoint after step" if isinstance(err, CheckpointError) else "step"
    k = len(rec["newton_solves"]) + (0 if isinstance(err, CheckpointError) else 1)
    rec["failed"] = f"{what} {k}: {err}"
    run.log(rec["failed"])
run_time = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
slab = tbar.section_slab(prob.particles, comm)

# %% [markdown]
# ## Summary and plot: N against travel

# %%
summary = write_summary(run_time)
if run.rank0:
    check = summary
    print(
        f"N from {args.plateau_from} D on: {check['plateau_min']} .. {check['plateau_max']} "
        f"(exact {tbar.N_ROUGH:.4f}), within 3 %: {check['within_3pct']}, "
        f"run {run_time:.1f} s",
        flush=True,
    )
    title = f"T-bar, {form}, mesh {args.mesh} ({num_parents} parents)"
    centre = float(body.translation[0])
    tbar.n_figure(
        args.out / "tbar_N.png", rec["displacement"], {form: rec["N"]}, title, slab=slab,
        centre=centre, diameter=D,
    )  # fmt: skip
if rec["failed"]:
    run.fail(rec["failed"])
