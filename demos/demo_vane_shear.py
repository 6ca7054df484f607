# %% [markdown]
# # Vane shear test (paper Fig. 5; Griffiths & Lane 1990 set-up)
#
# A cruciform vane of radius $r_v = 0.05$ m and height $H = r_v$ (blade thickness
# $0.1 r_v$) turns in a cylinder of undrained clay of radius $3 r_v$: Hencky elastic
# ($E = 10^8$ Pa, $\nu = 0.3$), von Mises perfectly plastic with $\rho_y = \sqrt{3} \cdot
# 10^4$ Pa, i.e. shear strength $c_u = \rho_y / \sqrt{2}$. The outer surface is fixed, top
# and bottom are rollers (smooth ends), the blade turns rigidly by $\Delta\theta$ per step
# about $z$, and the mesh turns with it (`RigidRotation`), so the blade walls stay
# mesh-aligned. With smooth ends the torque is carried by $\tau_{r\theta}$ on the cylinder
# swept by the tips, at failure $|\tau_{r\theta}| = c_u$:
#
# $$T_\text{lim} = 2 \pi r_v^2 H c_u = 9.62\ \text{N m}.$$
#
# A rigid cylinder $r_v$ in the elastic annulus $r_v \le r \le R$ has the stiffness
# $T/\theta = 4 \pi \mu H / (1/r_v^2 - 1/R^2)$: $T_\text{lim}$ comes at $\theta \approx 1.4
# \cdot 10^{-4}$ rad, so the first steps are small. Unmodified $\mathbf{F}$ on linear
# tetrahedra locks (the soil flows at constant volume): its torque keeps rising. F̄ levels
# off at $T_\text{lim}$. The scene is `fenicsx_mpm.scenes.vane`, the command-line contract
# `fenicsx_mpm.demo_cli`.
#
# ```
# python demos/demo_vane_shear.py                 # small layered mesh to the plateau, F and F̄
# mpiexec -n 2 python demos/demo_vane_shear.py    # the same on two ranks
# python demos/demo_vane_shear.py --paper         # paper-scale mesh, to the plateau
# python demos/demo_vane_shear.py --step-control adaptive   # steps chosen by the solver
# ```
#
# Outputs in `--out`: `summary.json`, `torque.png` (torque against rotation; plastic
# profile), `soil_<F|Fbar>.png` (eps_p at $z = H/2$), `mesh_<F|Fbar>.xdmf`,
# `particles_<F|Fbar>.xdmf` (every `--write-every` steps), `checkpoint_<F|Fbar>/` (with
# `--checkpoint-every K`; `--restart OUT` continues). summary.json keys, per formulation
# `{F|Fbar: ...}` where so marked (†): `rotation` (rad, after each step, from 0), `torque`†
# (N m, from 0, positive with the rotation), `torque_limit_analytical`, `c_u`, `r_v`, `H`,
# `torque_ratio_final`† (T_final / T_lim), `initial_stiffness`† (T_1 / Δθ),
# `stiffness_rigid_cylinder`, `torque_check`† (`result`, `hand`, `rel_diff`: step 1's torque
# against Σ (x × f)·e_z over the blade nodes), `newton_iterations`†, `residuals`†, `cuts`†,
# `backtracks`†, `step_size`† (rad), `step_reason`† (per step), `plastic_profile`
# (`r_over_rv` bin centres, † mean eps_p per bin at the end), `failure_radius_over_rv`†
# (r/r_v of its peak), `pictures`†, `run_time`†,
# `total_time`, `mesh`, `rule`, `integration`, `solver`, `ranks`, `steps`, `dtheta`,
# `dtheta_late`, `late_after`, `step_control`, `target_solves`, `max_solves`, `max_strain`,
# `E`, `nu`, `rho_y`, `parents`, `particles`†, `failed`†
# (message or null), `error` (a refused input or the first failure, else null: the demo
# then exits with status 1 and that line on stderr; a refusal before any work writes the
# parameters, `torque: {}`, `failed` and `error` only), `restarted_from`† and
# `checkpoints`† (step, folder or null).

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
from fenicsx_mpm.io import write_json
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.meshes import load_vane_mesh
from fenicsx_mpm.migration import LostParticlesError
from fenicsx_mpm.motion import RigidRotation
from fenicsx_mpm.problem import INTEGRATIONS, ConvergenceError, MPMProblem
from fenicsx_mpm.scenes import vane
from fenicsx_mpm.step_control import FixedSteps, solve_to

# %%
parser = argparse.ArgumentParser(description="Vane shear test (paper Fig. 5), F and F-bar.")
add = parser.add_argument
add("--mesh", default="layered-small", help="layered-small, coarse, paper, layered or XDMF")
add("--dtheta", type=float, default=5e-5, help="rotation per step (rad)")
add("--steps", type=int, default=8, help="load steps")
add("--dtheta-late", type=float, default=1e-4, help="rotation per step after --late-after")
add("--late-after", type=int, default=4, help="steps taken with --dtheta")
add_step_control_arguments(
    parser,
    target_solves=6,
    max_solves=10,
    schedule="--late-after steps of --dtheta, then --dtheta-late up to --steps steps "
    "(adaptive: to the same rotation, from --dtheta, never above --dtheta-late)",
)
add("--E", type=float, default=vane.E, help="Young's modulus (Pa)")
add("--nu", type=float, default=vane.NU, help="Poisson's ratio")
add("--rho-y", type=float, default=vane.RHO_Y, help="ρ_y (Pa)")
add("--formulation", choices=["F", "Fbar", "both"], default="both")
add("--solver", choices=sorted(vane.SOLVERS), default="direct")
add("--rule", default="child-centroid", help="particle rule (e.g. 'paper11')")
add("--integration", choices=INTEGRATIONS, default="particles", help="how children are integrated")
add("--max-iterations", type=int, default=40, help="Newton iterations per attempt before a cut")
add("--write-every", type=int, default=0, help="XDMF every k steps (0: last)")
add("--no-xdmf", action="store_true", help="write no XDMF files")
add("--out", type=Path, default=Path("out/vane"))
add("--paper", action="store_true", help="layered paper-scale mesh, --paper-steps steps")
add("--paper-steps", type=int, default=24, help="steps of the --paper run")
add_checkpoint_arguments(parser)
args = parser.parse_args()
if args.paper:
    args.mesh, args.steps = "layered", args.paper_steps
    args.late_after = 6  # 6 steps of 5e-5 past the limit, then 1e-4 (to 2.1e-3 rad)
comm = MPI.COMM_WORLD
run = DemoRun(comm, args.out)
formulations = ["Fbar", "F"] if args.formulation == "both" else [args.formulation]

# %% [markdown]
# ## Input, refused before any work
#
# A refused argument, mesh or checkpoint ends the demo with status 1, one line on stderr and
# a summary.json with the parameters and the reason.

# %%
keys = ("rule", "integration", "solver", "steps", "dtheta", "dtheta_late", "late_after")
keys += ("E", "nu", "rho_y", "step_control", "target_solves", "max_solves", "max_strain")
parameters = {"mesh": str(args.mesh), "ranks": comm.size, **{k: getattr(args, k) for k in keys}}


def refused(reason: str) -> dict:
    return {**parameters, "torque": {}, "failed": {f: reason for f in formulations}}


errors = ArgumentErrors()
for flag in ("--dtheta", "--dtheta-late", "--E"):
    errors.positive(flag, getattr(args, flag[2:].replace("-", "_")))
errors.at_least("--steps", args.steps, 1)
errors.at_least("--late-after", args.late_after, 0)
check_step_control(errors, args)
errors.need(-1.0 < args.nu < 0.5, "--nu", "in (-1, 0.5)", args.nu)
errors.need(args.rho_y > 0.0, "--rho-y", "> 0", args.rho_y)
errors.at_least("--max-iterations", args.max_iterations, 1)
errors.at_least("--write-every", args.write_every, 0)
errors.at_least("--checkpoint-every", args.checkpoint_every, 0)
errors.restart_folder(args.restart)
errors.rule("--rule", args.rule)
run.check_input(errors, refused)
adaptive = args.step_control == "adaptive"
restarts = run.find_restarts(
    args.restart,
    formulations,
    10**9 if adaptive else args.steps,  # adaptive: as many as the solver takes
    refused,
    checkpoint_every=args.checkpoint_every,
)
increments = vane.increments(args.steps, args.dtheta, args.dtheta_late, args.late_after)
total = float(np.sum(increments))  # the rotation reached, whatever the steps
try:
    msh, cell_tags, facet_tags = load_vane_mesh(comm, args.mesh)
except ValueError as err:
    run.refuse(f"--mesh: {err}", refused)
num_parents = msh.topology.index_map(3).size_global
material = HenckyVonMises(E=args.E, nu=args.nu, rho_y=args.rho_y)
T_lim, k_cyl = vane.torque_limit(material), vane.rigid_cylinder_stiffness(material)
run.log(
    f"mesh {args.mesh}: {num_parents} parents, c_u = {material.c_u:.1f} Pa, "
    f"T_lim = {T_lim:.4f} N m, rigid cylinder {k_cyl:.4e} N m/rad"
)

# %% [markdown]
# ## One analysis
#
# One particle per child at its centroid (`child-centroid`) integrates every child exactly
# at the start. Each step turns blade and mesh by its increment; the torque is the reaction
# moment of the blade, checked at step 1 against the nodal forces.


# %%
def step_controller(steps_of_first: list[float] | None):
    """The steps of a run, in units of ``--dtheta``.

    The schedule; chosen by the solver; or the first formulation's steps again, so that F
    and F̄ are compared at the same rotations.
    """
    if not adaptive:
        return FixedSteps(increments / args.dtheta)
    if steps_of_first:
        return FixedSteps([d / args.dtheta for d in steps_of_first])
    return adaptive_steps(
        args, initial=1.0, min_size=1e-2, max_size=max(1.0, args.dtheta_late / args.dtheta)
    )


def analysis(formulation: str, steps_of_first: list[float] | None) -> dict:
    """Turn the vane to the rotation of the steps with one formulation; return its records."""
    t0 = time.perf_counter()
    particles = vane.soil_particles(msh, cell_tags, args.rule)
    prob = MPMProblem(
        msh,
        particles,
        material,
        formulation=formulation,
        mesh_motion=RigidRotation(axis=vane.AXIS, centre=vane.CENTRE, angle_per_step=0.0),
        petsc_options=vane.SOLVERS[args.solver],
        petsc_options_prefix=f"vane_{formulation}_",
        max_iterations=args.max_iterations,
        integration=args.integration,
    )
    vane.set_rotation(prob, facet_tags, args.dtheta)  # the nominal step; sizes scale it
    rec = vane.empty_record() | {"rotation": [0.0], "step_size": [], "step_reason": []}
    controller = step_controller(steps_of_first)
    if formulation in restarts:  # the checkpoint's state, its record and its controller
        data = prob.restore(run.restart_folder(formulation))
        rec = data["record"]
        done = increments[: len(rec["newton_iterations"])]  # a checkpoint without them
        rec.setdefault("rotation", [0.0, *np.cumsum(done).tolist()])
        rec.setdefault("step_size", done.tolist())
        rec.setdefault("step_reason", ["schedule"] * len(done))
        controller.set_state(data.get("controller", {"taken": len(done)}))
        run.log(f"{formulation}: restarted after step {len(done)}")
    writer = None
    if not args.no_xdmf:
        files = (args.out / f"{kind}_{formulation}.xdmf" for kind in ("mesh", "particles"))
        writer = vane.VaneWriter(*files, msh, particles)
        writer.write(prob)

    def step_done(result, choice) -> None:
        """Record a converged step; check, write and checkpoint as due."""
        step = len(rec["newton_iterations"]) + 1
        torque = vane.append_step(rec, result)
        rec["rotation"].append(rec["rotation"][-1] + result.size * args.dtheta)
        rec["step_size"].append(result.size * args.dtheta)
        rec["step_reason"].append(choice.reason)
        if step == 1:
            hand = vane.hand_torque(prob)
            rel = abs(torque - hand) / max(abs(hand), 1e-300)
            rec["torque_check"] = {"result": torque, "hand": hand, "rel_diff": rel}
        run.log(
            f"{formulation}: step {step:3d} θ = {prob.motion.angle:.3e} rad, T = {torque:8.4f} "
            f"N m ({torque / T_lim:6.4f} T_lim), Newton {result.iterations}, cuts "
            f"{result.cuts}, residuals {' '.join(f'{r:.1e}' for r in result.residuals)}"
        )
        last = rec["rotation"][-1] >= total * (1 - 1e-9)
        k = args.write_every
        if writer and ((k > 0 and step % k == 0) or last):
            writer.write(prob)
        if run.checkpoint_due(step, step if last else -1):
            prob.checkpoint(
                run.checkpoint_folder(formulation),
                user_data={"record": rec, "controller": controller.state()},
            )

    try:
        solve_to(
            prob,
            total / args.dtheta,
            controller,
            start=rec["rotation"][-1] / args.dtheta,
            callback=step_done,
            progress=False,  # each step is logged
        )
    except (ConvergenceError, LostParticlesError) as err:
        rec["failed"] = str(err)
        run.log(f"{formulation}: step {len(rec['newton_iterations']) + 1} failed: {err}")
    rec["run_time"] = time.perf_counter() - t0
    rec["profile"] = vane.plastic_profile(prob.particles, comm)
    rec["particles"] = comm.allreduce(len(prob.particles), op=MPI.SUM)
    eps = vane.cell_values(msh, prob.particles, prob.particles.eps_p)
    png = args.out / f"soil_{formulation}.png"
    title = f"{formulation}: eps_p at z = H/2, circle r = r_v"
    rec["pictures"] = vane.section_picture(msh, eps, png, title, rotation=prob.motion.R)
    rec["pictures"] = rec["pictures"] and png.name
    return rec


# %% [markdown]
# ## Summary and plot: torque against rotation, and where the soil yielded


# %%
def report(records: dict, total_time: float) -> None:
    """Write summary.json and torque.png on rank 0 (after each formulation)."""
    if not run.rank0:
        return
    rotation = max((r["rotation"] for r in records.values()), key=len)
    each = ("particles", "torque", "torque_check", "newton_iterations", "residuals", "cuts")
    each += ("backtracks", "pictures", "run_time", "failed", "step_size", "step_reason")
    profiles = {f: r["profile"] for f, r in records.items()}
    summary = {
        **parameters,
        **{k: {f: r.get(k) for f, r in records.items()} for k in each},
        "parents": int(num_parents),
        **{"c_u": material.c_u, "r_v": vane.R_V, "H": vane.HEIGHT, "rotation": rotation},
        "torque_limit_analytical": T_lim,
        "torque_ratio_final": {f: r["torque"][-1] / T_lim for f, r in records.items()},
        "initial_stiffness": {
            f: r["torque"][1] / r["step_size"][0]
            for f, r in records.items()
            if len(r["torque"]) > 1
        },
        "stiffness_rigid_cylinder": k_cyl,
        "plastic_profile": {
            "r_over_rv": vane.profile_centres().tolist(),
            **{f: p.tolist() for f, p in profiles.items()},
        },
        "failure_radius_over_rv": {f: vane.failure_radius(p) for f, p in profiles.items()},
        "total_time": total_time,
        **run.restart_record(records, restarts),
        "error": next((f"{f}: {r['failed']}" for f, r in records.items() if r["failed"]), None),
    }
    write_json(args.out / "summary.json", summary)
    for f in records:
        print(f"{f}: T_final/T_lim = {summary['torque_ratio_final'][f]:.4f}", flush=True)
    title = f"vane shear, mesh {args.mesh} ({num_parents} parents)"
    vane.torque_figure(args.out / "torque.png", rotation, records, material, title)


# %%
t_start = time.perf_counter()
records = {}
for formulation in formulations:
    try:
        first = records.get(formulations[0])
        records[formulation] = analysis(formulation, first["step_size"] if first else None)
    except CheckpointError as err:  # a refused restart: nothing of the checkpoint is changed
        run.refuse(f"--restart: {err}", refused)
    report(records, time.perf_counter() - t_start)
if failed := [f"{f}: {r['failed']}" for f, r in records.items() if r["failed"]]:
    run.fail(failed[0])
