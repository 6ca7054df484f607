# %% [markdown]
# # The vane turned through a large angle: particles streaming through the rotating mesh
#
# The vane of `demo_vane_shear.py` (`fenicsx_mpm.scenes.vane`) turned far beyond the
# paper's $2 \cdot 10^{-3}$ rad. The mesh turns with the blade and the soil outside the
# failure cylinder stays put, so from about $4 \cdot 10^{-3}$ rad on the particles stream
# through the mesh. A perfectly plastic soil keeps the torque at $T_\text{lim} = 2 \pi r_v^2
# H c_u$ however far the vane turns; the run measures how far the torque drifts from it as
# particles cross cells. Steps: `--rise-steps` of `--dtheta`, `--plateau-steps` of twice
# that, then each `--growth` times the last, up to `--dtheta-max`. With standard
# integration (`--integration particles`) emptied and doubled children break the
# equilibrium of the band and the torque falls away; `--integration filled` (the default;
# the soil fills the mesh) integrates every child over its own volume (`demos/VANE.md` §7);
# `--integration mixed` does so in the parents the soil fills and keeps the particles'
# volumes where it does not (the same as `filled` here, where the soil fills the mesh).
# Four particles per child (`children-degree-2`) leave few children empty as they stream.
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
# `target`, `dtheta`, `dtheta_max`, `growth`, `steps`), `restarted_from`† and
# `checkpoints`†. A failed run exits with status 1 and one line on stderr, and still writes
# summary.json with the steps that converged.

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

# %%
parser = argparse.ArgumentParser(description="Vane turned through a large angle, F and F-bar.")
add = parser.add_argument
add("--mesh", default="layered-small", help="layered-small, coarse, paper, layered or XDMF")
add("--target", type=float, default=0.5, help="rotation to reach (rad; by the last step)")
add("--dtheta", type=float, default=5e-5, help="rotation of the first --rise-steps steps")
add("--rise-steps", type=int, default=4, help="steps of --dtheta (the elastic rise)")
add("--plateau-steps", type=int, default=4, help="then steps of 2 --dtheta")
add("--growth", type=float, default=1.5, help="then each step this many times the last")
add("--dtheta-max", type=float, default=2e-3, help="largest rotation per step (rad)")
add("--plateau-from", type=float, default=1e-3, help="rotation the plateau is judged from")
add("--formulation", choices=["F", "Fbar", "both"], default="both")
add("--integration", choices=INTEGRATIONS, default="filled", help="how children are integrated")
add("--rule", default="children-degree-2", help="particle rule (4 per child)")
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
for flag in ("--target", "--dtheta", "--dtheta-max", "--plateau-from"):
    errors.positive(flag, getattr(args, flag[2:].replace("-", "_")))
errors.need(args.growth >= 1.0, "--growth", "≥ 1", args.growth)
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
increments = [args.dtheta] * args.rise_steps + [2 * args.dtheta] * args.plateau_steps
while sum(increments) < args.target * (1 - 1e-12) and not errors:
    last = increments[-1] if increments else args.dtheta
    increments.append(min(last * args.growth, args.dtheta_max))  # a longer run shares its steps
rotation = np.concatenate([[0.0], np.cumsum(increments)])
keys = ("rule", "integration", "solver", "target", "dtheta", "dtheta_max", "growth")
parameters = {"mesh": str(args.mesh), "ranks": comm.size, **{k: getattr(args, k) for k in keys}}
parameters["steps"] = len(increments)


def refused(reason: str) -> dict:
    return {**parameters, "torque": {}, "failed": {f: reason for f in formulations}}


run.check_input(errors, refused)
restarts = run.find_restarts(
    args.restart, formulations, len(increments), refused, checkpoint_every=args.checkpoint_every
)
try:
    msh, cell_tags, facet_tags = load_vane_mesh(comm, args.mesh)
except ValueError as err:
    run.refuse(f"--mesh: {err}", refused)
material = HenckyVonMises(E=vane.E, nu=vane.NU, rho_y=vane.RHO_Y)
T_lim = vane.torque_limit(material)
run.log(f"mesh {args.mesh}: {len(increments)} steps to {rotation[-1]:.3f} rad, T_lim {T_lim:.4f}")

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
    start = vane.soil_totals(prob.particles, msh, soil_cells)
    keys = ("newton_solves", "step_time", "cuts", "particles_crossed", "lost_particles")
    rec = {"torque": [0.0], **{k: [] for k in keys}, "failed": None, "start": start.tolist()}
    rec.update(empty_children=[int(start[2])], volume_change=[0.0], mass_change=[0.0])
    first = restarts.get(formulation, 0) + 1
    if formulation in restarts:  # the conditions of the checkpoint's step, then its state
        vane.set_rotation(prob, facet_tags, increments[max(first - 2, 0)])
        rec = prob.restore(run.restart_folder(formulation))["record"]
        start = np.array(rec["start"])
        run.log(f"{formulation}: restarted after step {first - 1}")
    records[formulation] = rec
    before = rec.get("run_time", 0.0)  # of the run up to the checkpoint
    rec.update(snapshots=[], particles=comm.allreduce(len(particles)))  # not checkpointed
    writer = None
    if not args.no_xdmf:
        files = (args.out / f"{kind}_{formulation}.xdmf" for kind in ("mesh", "particles"))
        writer = vane.VaneWriter(*files, msh, particles, vtkhdf=True)  # and .vtkhdf
        writer.write(prob)
    pending = [t for t in snapshots if t > rotation[first - 1] * (1 + 1e-9)]
    for step in range(first, len(increments) + 1):
        vane.set_rotation(prob, facet_tags, increments[step - 1])
        try:
            result = prob.solve_step()
        except ConvergenceError as err:
            rec["failed"] = str(err)
            run.log(f"{formulation}: step {step} failed: {err}")
            break
        torque, now = result.torques["blade"], vane.soil_totals(prob.particles, msh, soil_cells)
        vane.append_large_rotation_step(rec, result, prob, now, start)
        run.log(
            f"{formulation}: step {step:3d} θ = {rotation[step]:.4f} rad, T = {torque / T_lim:.4f}"
            f" T_lim, Newton {result.iterations}, cuts {result.cuts}, crossed "
            f"{result.particles_crossed}, empty children {int(now[2])}, ΔV/V "
            f"{rec['volume_change'][-1]:.1e}, {result.wall_time:.1f} s"
        )
        snap = bool(pending) and rotation[step] >= pending[0] * (1 - 1e-9)
        while pending and rotation[step] >= pending[0] * (1 - 1e-9):
            pending.pop(0)
        if snap:
            rec["snapshots"].append((rotation[step], vane.mid_height_slab(prob.particles)))
        k = args.write_every
        if writer and ((k > 0 and step % k == 0) or (k == 0 and snap) or step == len(increments)):
            writer.write(prob)
        rec["run_time"] = before + time.perf_counter() - t0
        rec["particles"] = comm.allreduce(len(prob.particles), op=MPI.SUM)
        if run.checkpoint_due(step, len(increments)):
            kept = {k: v for k, v in rec.items() if k != "snapshots"}
            prob.checkpoint(run.checkpoint_folder(formulation), user_data={"record": kept})
        if args.report_every and step % args.report_every == 0:
            report(records)  # a long run keeps what it has computed


# %% [markdown]
# ## Plots and summary


# %%
def report(records: dict) -> None:
    """Write summary.json (and the plots) on rank 0, after each formulation."""
    if not run.rank0:
        return
    title = f"mesh {args.mesh}, integration {args.integration}"
    pictures = vane.large_rotation_figures(args.out, rotation, records, T_lim, title)
    plateau = {
        f: vane.plateau_band(np.array(r["torque"]) / T_lim, rotation, args.plateau_from)
        for f, r in records.items()
    }
    each = ("torque", "particles_crossed", "lost_particles", "empty_children", "volume_change")
    each += ("mass_change", "newton_solves", "step_time", "cuts", "run_time", "particles")
    each += ("failed",)
    summary = {
        **parameters,
        "parents": msh.topology.index_map(3).size_global,
        "rotation": rotation[: max(len(r["torque"]) for r in records.values())].tolist(),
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
