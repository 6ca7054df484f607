# %% [markdown]
# # The vane turned through a large angle: particles streaming through the rotating mesh
#
# The vane of `demo_vane_shear.py` (`fenicsx_mpm.scenes.vane`) turned far beyond the
# paper's $2 \cdot 10^{-3}$ rad. The mesh turns with the blade and the soil outside the
# failure cylinder stays put, so from about $4 \cdot 10^{-3}$ rad on the particles stream
# through the mesh. A perfectly plastic soil keeps the torque at $T_\text{lim} = 2 \pi r_v^2
# H c_u$ however far the vane turns; the run measures how far the torque drifts from it as
# particles cross cells. Steps (`--steps adaptive`, the default) are chosen by the solver
# (`fenicsx_mpm.step_control.AdaptiveSteps`): the first turns `--dtheta`, and each next one
# grows by up to `--growth` while Newton converges in fewer than `--target-solves` solves and
# the children's strain per step stays under `--max-strain`, shrinks when not, and stays
# within `--dtheta-min` and `--dtheta-max`; F, run after F̄, takes F̄'s steps again, so the
# two are compared at the same rotations. `--steps schedule` is the hand-built schedule:
# `--rise-steps` of `--dtheta`, `--plateau-steps` of twice that, then each `--growth` times
# the last, up to `--dtheta-max` (2e-3 rad). With standard
# integration (`--integration particles`) emptied and doubled children break the
# equilibrium of the band and the torque falls away; `--integration filled` (the default;
# the soil fills the mesh) integrates every child over its own volume (`demos/VANE.md` §7);
# `--integration mixed` does so in the parents the soil fills and keeps the particles'
# volumes where it does not (the same as `filled` here, where the soil fills the mesh).
# One particle per child (`child-centroid`) is enough: the parents the streaming empties are
# integrated with the state of the particles around them (`demos/VANE.md` §7);
# `--rule children-degree-2` puts four in each.
#
# ```
# python demos/demo_vane_large_rotation.py                  # small layered mesh to 0.5 rad
# mpiexec -n 2 python demos/demo_vane_large_rotation.py     # the same on two ranks
# python demos/demo_vane_large_rotation.py --paper          # paper-scale layered mesh
# ```
#
# Outputs in `--out`: `summary.json`; `torque.png` (T / T_lim against rotation, the ±5 %
# band, particles crossed per step); `section_<F|Fbar>.png` (particles of the mid-height
# slab coloured by eps_p at the `--snapshots` rotations); `mesh_*.xdmf`, `particles_*.xdmf`
# and the same as `mesh_*.vtkhdf`, `particles_*.vtkhdf` (ParaView's own VTKHDF reader),
# every `--write-every` steps; `checkpoint_<F|Fbar>/` with `--checkpoint-every K` (`--restart
# OUT` continues a run, e.g. to a larger `--target`: the steps of a shorter run are those of
# a longer one). summary.json and the plots are rewritten every `--report-every` steps, so a
# long run keeps what it computed. Keys, `{F|Fbar: ...}` where marked †:
# `rotation` (rad after each step, from 0), `torque`† (N m, from 0),
# `torque_limit_analytical`, `c_u`, `torque_ratio`† (T / T_lim per step), `plateau`†
# (`from_rotation`, `min`, `max` of T / T_lim from `--plateau-from` to the end, `within_5pct`),
# `particles_crossed`† (particles that changed cell, per step), `particles_crossed_total`†
# (cumulative), `lost_particles`† (lost so far, per step; must stay 0), `empty_children`†
# (soil children without a particle, per step), `volume_change`† and `mass_change`†
# (relative change of the total particle volume and mass, per step), `newton_solves`† and
# `step_time`† (per step), `cuts`†, `run_time`†, `pictures`†, `particles`†, `failed`†,
# `error`, the parameters (`mesh`, `parents`, `rule`, `integration`, `solver`, `ranks`,
# `target`, `dtheta`, `dtheta_max`, `growth`, `steps` (the steps taken), `step_control`,
# `dtheta_min`, `target_solves`, `max_solves`, `max_strain`, `probe_after`), `step_size`† and
# `step_reason`† (each step's rotation and why it has it: `initial`, `grow`, `keep`,
# `probe`, `newton`, `strain`, `cut`, `max`, `min`, `finish`, `target`, or `schedule`),
# `restarted_from`† and `checkpoints`†. A failed run exits with status 1 and one line on
# stderr, and still writes summary.json with the steps that converged.

# %%
import argparse
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from fenicsx_mpm.checkpoint import CheckpointError
from fenicsx_mpm.demo_cli import ArgumentErrors, DemoRun, add_checkpoint_arguments
from fenicsx_mpm.io import write_json
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.meshes import load_vane_mesh
from fenicsx_mpm.motion import RigidRotation
from fenicsx_mpm.problem import INTEGRATIONS, ConvergenceError, MPMProblem
from fenicsx_mpm.scenes import vane
from fenicsx_mpm.step_control import AdaptiveSteps, FixedSteps, StepController, solve_to

# Step control by default (demos/VANE.md §7). Past the elastic rise Newton takes 5–7 solves
# per step whatever the step (particles cross at every one), so the step is kept from 6 to 10
# solves and shrinks only above; the cap keeps the torque's step error small (steps of 4e-3
# rad lower it by 2 % at 0.05 rad, 2e-3 rad by 0.25 %); no bound on the strain per step.
DTHETA_MAX = 2e-3
TARGET_SOLVES, MAX_SOLVES = 6, 10
MAX_STRAIN = 0.0

# %%
parser = argparse.ArgumentParser(description="Vane turned through a large angle, F and F-bar.")
add = parser.add_argument
add("--mesh", default="layered-small", help="layered-small, coarse, paper, layered or XDMF")
add("--target", type=float, default=0.5, help="rotation to reach (rad; by the last step)")
add("--steps", choices=["adaptive", "schedule"], default="adaptive",
    help="adaptive: the solver chooses each step; schedule: the steps of --rise-steps, "
    "--plateau-steps and --growth")  # fmt: skip
add("--dtheta", type=float, default=5e-5, help="rotation of the first step(s) (rad)")
add("--rise-steps", type=int, default=4, help="schedule: steps of --dtheta (the elastic rise)")
add("--plateau-steps", type=int, default=4, help="schedule: then steps of 2 --dtheta")
add("--growth", type=float, default=1.5, help="largest growth of a step over the last")
add("--dtheta-max", type=float, default=DTHETA_MAX, help="largest rotation per step (rad)")
add("--dtheta-min", type=float, default=1e-5, help="adaptive: smallest rotation per step")
add("--target-solves", type=int, default=TARGET_SOLVES, help="adaptive: Newton solves aimed at")
add("--max-solves", type=int, default=MAX_SOLVES, help="adaptive: more solves shrink the step")
add(
    "--probe-after",
    type=int,
    default=0,
    help="adaptive: try a larger step after this many kept steps in a row (0: never)",
)
add("--max-strain", type=float, default=MAX_STRAIN,
    help="adaptive: bound on the children's strain per step (0: none)")  # fmt: skip
add("--plateau-from", type=float, default=1e-3, help="rotation the plateau is judged from")
add("--formulation", choices=["F", "Fbar", "both"], default="both")
add("--integration", choices=INTEGRATIONS, default="filled", help="how children are integrated")
add("--rule", default="child-centroid", help="particle rule (1 per child)")
add("--solver", choices=sorted(vane.SOLVERS), default="direct")
add("--max-iterations", type=int, default=40, help="Newton iterations per attempt before a cut")
add("--snapshots", default="0.01,0.1,0.25,0.5", help="rotations of the section pictures")
add("--write-every", type=int, default=0, help="XDMF/VTKHDF every k steps (0: snapshots)")
add("--no-xdmf", action="store_true", help="write no XDMF or VTKHDF files")
add("--out", type=Path, default=Path("out/vane_large"))
add("--paper", action="store_true", help="the layered paper-scale mesh (overrides --mesh)")
add("--report-every", type=int, default=10, help="summary.json and plots every k steps")
add_checkpoint_arguments(parser)
args = parser.parse_args()
if args.paper:
    args.mesh = "layered"
comm = MPI.COMM_WORLD
run = DemoRun(comm, args.out)
formulations = ["Fbar", "F"] if args.formulation == "both" else [args.formulation]

# %% [markdown]
# ## Input, and the rotation of each step

# %%
errors = ArgumentErrors()
for flag in ("--target", "--dtheta", "--dtheta-max", "--dtheta-min", "--plateau-from"):
    errors.positive(flag, getattr(args, flag[2:].replace("-", "_")))
errors.need(args.growth >= 1.0, "--growth", "≥ 1", args.growth)
adaptive_growth = args.steps == "schedule" or args.growth != 1.0  # < 1 is refused above
errors.need(adaptive_growth, "--growth", "> 1 with --steps adaptive", args.growth)
errors.need(args.dtheta_min <= args.dtheta_max, "--dtheta-min", "≤ --dtheta-max", args.dtheta_min)
errors.need(args.max_strain >= 0.0, "--max-strain", "≥ 0", args.max_strain)
errors.at_least("--target-solves", args.target_solves, 1)
errors.at_least("--max-solves", args.max_solves, args.target_solves)
errors.at_least("--probe-after", args.probe_after, 0)
errors.at_least("--rise-steps", args.rise_steps, 0)
errors.at_least("--plateau-steps", args.plateau_steps, 0)
errors.at_least("--max-iterations", args.max_iterations, 1)
for flag in ("--write-every", "--checkpoint-every", "--report-every"):
    errors.at_least(flag, getattr(args, flag[2:].replace("-", "_")), 0)
errors.restart_folder(args.restart)
errors.rule("--rule", args.rule)
try:
    snapshots = sorted(float(s) for s in args.snapshots.split(",") if s.strip())
except ValueError:
    errors.append(f"--snapshots must be rotations separated by commas, got {args.snapshots!r}")
# Sizes are in units of --dtheta (the nominal step: MPMProblem.solve_step(size) scales it).
if args.steps == "schedule":
    increments = [args.dtheta] * args.rise_steps + [2 * args.dtheta] * args.plateau_steps
    while sum(increments) < args.target * (1 - 1e-12) and not errors:
        last = increments[-1] if increments else args.dtheta
        increments.append(min(last * args.growth, args.dtheta_max))  # a longer run shares its steps
    total = float(np.sum(increments)) if increments else args.target
else:
    increments, total = [], args.target
keys = ("rule", "integration", "solver", "target", "dtheta", "dtheta_max", "growth")
keys += ("steps", "dtheta_min", "target_solves", "max_solves", "max_strain", "probe_after")
parameters = {"mesh": str(args.mesh), "ranks": comm.size, **{k: getattr(args, k) for k in keys}}
parameters["step_control"] = parameters.pop("steps")
parameters["steps"] = len(increments) if increments else None  # adaptive: the steps taken


def refused(reason: str) -> dict:
    return {**parameters, "torque": {}, "failed": {f: reason for f in formulations}}


def controller(steps_of_first: list[float] | None) -> StepController:
    """The step sizes of a run: the schedule, F̄'s steps again for F (so the two are
    compared at the same rotations), or chosen by the solver."""
    if increments:
        return FixedSteps([d / args.dtheta for d in increments])
    if steps_of_first:
        return FixedSteps([d / args.dtheta for d in steps_of_first])
    return AdaptiveSteps(
        initial=1.0,
        min_size=args.dtheta_min / args.dtheta,
        max_size=args.dtheta_max / args.dtheta,
        target_solves=args.target_solves,
        max_solves=args.max_solves,
        max_strain=args.max_strain or None,
        growth=args.growth,
        probe_after=args.probe_after or None,
    )


run.check_input(errors, refused)
restarts = run.find_restarts(
    args.restart,
    formulations,
    len(increments) if increments else 10**9,
    refused,
    checkpoint_every=args.checkpoint_every,
)
try:
    msh, cell_tags, facet_tags = load_vane_mesh(comm, args.mesh)
except ValueError as err:
    run.refuse(f"--mesh: {err}", refused)
material = HenckyVonMises(E=vane.E, nu=vane.NU, rho_y=vane.RHO_Y)
T_lim = vane.torque_limit(material)
how = f"{len(increments)} steps" if increments else "steps chosen by the solver"
run.log(f"mesh {args.mesh}: {how} to {total:.3f} rad, T_lim {T_lim:.4f}")

# %% [markdown]
# ## One analysis
#
# Besides the torque, each step records how many particles changed cell, how many soil
# children were left without a particle, and the total volume and mass of the particles
# (the container is closed and the plastic flow isochoric: the volume changes only by the
# small elastic dilatation; no particle may leave).


# %%
soil_cells = cell_tags.find(vane.VANE_TAGS["soil"])


def analysis(formulation: str, records: dict) -> None:
    """Turn the vane to ``--target`` with one formulation, into ``records[formulation]``."""
    t0 = time.perf_counter()
    particles = vane.soil_particles(msh, cell_tags, args.rule)
    prob = MPMProblem(
        msh,
        particles,
        material,
        formulation=formulation,
        mesh_motion=RigidRotation(axis=vane.AXIS, centre=vane.CENTRE, angle_per_step=0.0),
        petsc_options=vane.SOLVERS[args.solver],
        petsc_options_prefix=f"vane_large_{formulation}_",
        max_iterations=args.max_iterations,
        integration=args.integration,
        on_lost="drop",  # counted and reported rather than ending the run
    )
    vane.set_rotation(prob, facet_tags, args.dtheta)  # the nominal step; sizes scale it
    start = vane.soil_totals(prob.particles, msh, soil_cells)
    keys = ("newton_solves", "step_time", "cuts", "particles_crossed", "lost_particles")
    keys += ("step_size", "step_reason")
    rec = {"rotation": [0.0], "torque": [0.0], **{k: [] for k in keys}}
    rec.update(failed=None, start=start.tolist())
    rec.update(empty_children=[int(start[2])], volume_change=[0.0], mass_change=[0.0])
    first = next((r for f, r in records.items() if f != formulation), None)
    steps = controller(first["step_size"] if first else None)
    if formulation in restarts:  # the checkpoint's state, its record and its controller
        data = prob.restore(run.restart_folder(formulation))
        rec = data["record"]
        done = increments[: len(rec["torque"]) - 1]  # a checkpoint from a schedule run
        rec.setdefault("rotation", [0.0, *np.cumsum(done).tolist()])
        rec.setdefault("step_size", done)
        rec.setdefault("step_reason", ["schedule"] * len(done))
        if "controller" in data:
            steps.set_state(data["controller"])
        elif increments:
            steps.set_state({"taken": len(done)})
        start = np.array(rec["start"])
        run.log(f"{formulation}: restarted after step {restarts[formulation]}")
    records[formulation] = rec
    before = rec.get("run_time", 0.0)  # of the run up to the checkpoint
    rec.update(snapshots=[], particles=comm.allreduce(len(particles)))  # not checkpointed
    writer = None
    if not args.no_xdmf:
        files = (args.out / f"{kind}_{formulation}.xdmf" for kind in ("mesh", "particles"))
        writer = vane.VaneWriter(*files, msh, particles, vtkhdf=True)  # and .vtkhdf
        writer.write(prob)
    pending = [t for t in snapshots if t > rec["rotation"][-1] * (1 + 1e-9)]
    nominal_total = total / args.dtheta

    def step_done(result, choice) -> None:
        """Record a converged step; snapshot, write, checkpoint and report as due."""
        theta = rec["rotation"][-1] + result.size * args.dtheta
        rec["rotation"].append(theta)
        rec["step_size"].append(result.size * args.dtheta)
        rec["step_reason"].append(choice.reason)
        now = vane.soil_totals(prob.particles, msh, soil_cells)
        vane.append_large_rotation_step(rec, result, prob, now, start)
        step = len(rec["torque"]) - 1
        run.log(
            f"{formulation}: step {step:3d} θ = {theta:.4f} rad, T = "
            f"{result.torques['blade'] / T_lim:.4f} T_lim, Newton {result.iterations}, cuts "
            f"{result.cuts}, dθ {result.size * args.dtheta:.2e} ({choice.reason}), strain "
            f"{result.strain_increment:.3f}, crossed "
            f"{result.particles_crossed}, empty children {int(now[2])}, ΔV/V "
            f"{rec['volume_change'][-1]:.1e}, {result.wall_time:.1f} s"
        )
        last = theta >= total * (1 - 1e-9)
        snap = bool(pending) and theta >= pending[0] * (1 - 1e-9)
        while pending and theta >= pending[0] * (1 - 1e-9):
            pending.pop(0)
        if snap:
            rec["snapshots"].append((theta, vane.mid_height_slab(prob.particles)))
        k = args.write_every
        if writer and ((k > 0 and step % k == 0) or (k == 0 and snap) or last):
            writer.write(prob)
        rec["run_time"] = before + time.perf_counter() - t0
        rec["particles"] = comm.allreduce(len(prob.particles), op=MPI.SUM)
        if run.checkpoint_due(step, step if last else -1):
            kept = {k: v for k, v in rec.items() if k != "snapshots"}
            prob.checkpoint(
                run.checkpoint_folder(formulation),
                user_data={"record": kept, "controller": steps.state()},
            )
        if args.report_every and step % args.report_every == 0:
            report(records)  # a long run keeps what it has computed

    try:
        solve_to(
            prob,
            nominal_total,
            steps,
            start=rec["rotation"][-1] / args.dtheta,
            callback=step_done,
            progress=False,  # each step is logged
        )
    except ConvergenceError as err:
        rec["failed"] = str(err)
        run.log(f"{formulation}: step {len(rec['torque'])} failed: {err}")


# %% [markdown]
# ## Plots and summary


# %%
def report(records: dict) -> None:
    """Write summary.json (and the plots) on rank 0, after each formulation."""
    if not run.rank0:
        return
    title = f"mesh {args.mesh}, integration {args.integration}"
    rotation = np.array(max((r["rotation"] for r in records.values()), key=len))
    pictures = vane.large_rotation_figures(args.out, rotation, records, T_lim, title)
    plateau = {
        f: vane.plateau_band(np.array(r["torque"]) / T_lim, r["rotation"], args.plateau_from)
        for f, r in records.items()
    }
    each = ("torque", "particles_crossed", "lost_particles", "empty_children", "volume_change")
    each += ("mass_change", "newton_solves", "step_time", "cuts", "run_time", "particles")
    each += ("step_size", "step_reason", "failed")
    summary = {
        **parameters,
        "steps": parameters["steps"] or len(rotation) - 1,
        "parents": msh.topology.index_map(3).size_global,
        "rotation": rotation.tolist(),
        "torque_limit_analytical": T_lim,
        "c_u": material.c_u,
        **{k: {f: r[k] for f, r in records.items()} for k in each},
        "torque_ratio": {f: (np.array(r["torque"]) / T_lim).tolist() for f, r in records.items()},
        "particles_crossed_total": {
            f: np.cumsum(r["particles_crossed"]).tolist() for f, r in records.items()
        },
        "plateau": plateau,
        **run.restart_record(records, restarts),
        "pictures": {"torque": "torque.png", **pictures},
        "error": next((f"{f}: {r['failed']}" for f, r in records.items() if r["failed"]), None),
    }
    write_json(args.out / "summary.json", summary)
    for f, p in plateau.items():
        print(f"{f}: T/T_lim from {p['from_rotation']} rad in [{p['min']}, {p['max']}]", flush=True)


# %%
records: dict[str, dict] = {}
for formulation in formulations:
    try:
        analysis(formulation, records)
    except CheckpointError as err:  # a refused restart: nothing of the checkpoint is changed
        run.refuse(f"--restart: {err}", refused)
    report(records)
if failed := [f"{f}: {r['failed']}" for f, r in records.items() if r["failed"]]:
    run.fail(failed[0])
