# %% [markdown]
# # Installing a screw pile: torque and vertical force against depth
#
# A screw pile (a closed shaft with helical plates, `fenicsx_mpm.pile_mesh`) wished in place
# in undrained clay is turned clockwise (seen from above) and advanced downwards at once.
# The whole mesh turns with the pile, and the zoned moving mesh advances the slab holding
# the helices and the tip with it, compressing the soil below and extending the air above
# the ground (`fenicsx_mpm.motion.ZonedGrid`); the pile is rough (its surface nodes move
# with it). The motion is given as a rotation per step and the **advancement ratio** AR =
# advance per revolution / pitch (1 pitch-matched, < 1 over-flighting, > 1
# under-flighting), or an advance per revolution for a pile without a helix; the pile may
# first turn by `--first-rotation` at `--first-advance-ratio` (0: turned in place), then
# go on at `--advance-ratio`. The soil is von Mises clay with `c_u = c_u0 + k z`,
# optionally with weight (geostatic stress set before the pile moves) and a weaker
# interface layer (α c_u in the cells touching the pile). Steps are chosen by the solver
# (`fenicsx_mpm.step_control.AdaptiveSteps`), at most `--dtheta` each.
#
# ```
# python demos/demo_screw_pile.py                      # the committed small mesh, AR = 1
# mpiexec -n 2 python demos/demo_screw_pile.py         # the same on two ranks
# python demos/demo_screw_pile.py --pitch 0 --advance-ratio 0   # a disc turned in place
# python demos/demo_screw_pile.py --helices 0 --advance-per-rev 0.63   # a plain shaft, 45°
# python demos/demo_screw_pile.py --paper              # the paper mesh (meshed with gmsh)
# python demos/demo_screw_pile.py --grid follow --rotation 0.05   # updated-Lagrangian FE check
# python demos/demo_screw_pile.py --first-rotation 0.05 --first-advance-ratio 0 --rotation 0.2
#                                                      # turned in place first, then advanced
# ```
#
# Outputs in `--out`: `summary.json`; `forces.png` (torque and vertical force against
# depth and rotation, with the analytical estimates); `section.png` (particles near the
# plane y = 0 coloured by eps_p); `mesh_pile.xdmf`, `particles_pile.xdmf` and the same as
# `.vtkhdf`. Keys (per step, from the start of the installation): `rotation` (rad),
# `depth` (advance of the tip), `torque` and `vertical_force` (driving torque, downward
# force: negative when the pile pulls itself in), `torque_parts` and
# `vertical_force_parts` (shaft, helix_<k>, tip), `torque_faces` and
# `vertical_force_faces` (each helix's part on its bottom and top faces, its rim and its
# leading and trailing end faces), `helix_face_tractions` (each helix's part split into
# `shear_torque` and `shear_force`, `pressure_torque` and `pressure_force` (normal to the
# plate: no work when pitch-matched) and `bearing_torque` (normal to its end faces)),
# `torque_estimate` and
# `vertical_force_estimate` (with `estimate_parts`, `N_tip`, `N_edge`), `work_per_radian`
# and `work_per_radian_estimate` (T + F v/ω, the work done on the soil per radian turned,
# with v/ω the advance per radian of the step's stage),
# `particles_crossed`, `lost_particles`, `volume_change`, `newton_solves`, `cuts`,
# `step_size`, `step_reason`, `step_time`, `run_time`; the parameters; `steady`
# (the mean of the last quarter of the run against the estimate); `helix_soil` (at the
# end: how far the soil just below, just above and outside the lowest helix went down
# and turned with the pile, and its pressure); `error`. A failed run
# exits with status 1 and one line on stderr and still writes summary.json.

# %%
import argparse
import time
from dataclasses import asdict
from pathlib import Path

from mpi4py import MPI

import numpy as np

from fenicsx_mpm.boundary import fixed
from fenicsx_mpm.checkpoint import CheckpointError
from fenicsx_mpm.demo_cli import ArgumentErrors, DemoRun, add_checkpoint_arguments
from fenicsx_mpm.forms import displacement_space
from fenicsx_mpm.io import write_json
from fenicsx_mpm.linear_solver import NAMED_SOLVERS
from fenicsx_mpm.migration import LostParticlesError
from fenicsx_mpm.motion import FollowBody
from fenicsx_mpm.pile_mesh import (
    PILE_MESHES,
    create_pile_mesh,
    load_pile_mesh,
    mesh_file_geometry,
)
from fenicsx_mpm.problem import INTEGRATIONS, ConvergenceError, MPMProblem
from fenicsx_mpm.scenes import pile
from fenicsx_mpm.step_control import AdaptiveSteps, solve_to

# %%
parser = argparse.ArgumentParser(description="Screw-pile installation in undrained clay.")
add = parser.add_argument
base = PILE_MESHES["small"]
# The geometry's options default to the mesh's own: a named mesh's, or, for an XDMF file,
# the geometry recorded beside it by meshes/pile.py.
add("--shaft-radius", type=float, help=f"default {base.shaft_radius}")
add("--helix-radius", type=float, help=f"default {base.helix_radius}")
add("--helix-thickness", type=float, help=f"default {base.plate_thickness}")
add("--pitch", type=float, help=f"0: a flat disc (default {base.pitch})")
add(
    "--helices",
    type=int,
    help=f"0: a plain shaft, with --advance-per-rev (default {base.num_helices})",
)
add("--helix-spacing", type=float, help=f"default {base.helix_spacing}")
add("--embedment", type=float, help=f"depth of the tip (default {base.embedment})")
add("--tip", choices=["flat", "cone"], help=f"default {base.tip}")
add("--advance-ratio", type=float, default=1.0, help="advance per revolution / pitch")
add("--advance-per-rev", type=float, default=None, help="advance per revolution (overrides AR)")
add("--rotation", type=float, default=0.03, help="total rotation (rad)")
add("--first-rotation", type=float, default=0.0,
    help="turn first by this much (rad, part of --rotation) at --first-advance-ratio")  # fmt: skip
add("--first-advance-ratio", type=float, default=0.0,
    help="the first stage's advance per revolution / pitch (0: turned in place)")  # fmt: skip
add("--dtheta", type=float, default=0.006, help="largest rotation per step (rad)")
add("--c-u", type=float, default=1.0, help="undrained strength at the ground")
add("--cu-gradient", type=float, default=0.0, help="increase of c_u per unit depth")
add("--E", type=float, default=500.0, help="Young's modulus")
add("--nu", type=float, default=0.49)
add("--unit-weight", type=float, default=0.0)
add("--K0", type=float, default=1.0, help="earth pressure coefficient at rest")
add("--alpha", type=float, default=1.0, help="adhesion factor of the interface layer")
add(
    "--mesh",
    default="small",
    help="small, fine, finer, paper, or an XDMF file (its geometry from the JSON meshes/pile.py "
    "wrote)",
)
add("--formulation", choices=["F", "Fbar"], default="Fbar")
add("--integration", choices=INTEGRATIONS, default="mixed", help="mixed: the ground is free")
add("--rule", default="child-centroid")
add("--solver", choices=sorted(NAMED_SOLVERS), default="direct",
    help="direct: MUMPS, a step's factors kept for its later iterates; direct_each: a "
    "factorisation per Newton solve; superlu_dist; iterative: GMRES + GAMG")  # fmt: skip
add("--max-strain", type=float, default=0.1, help="bound on the children's strain per step")
add(
    "--probe-after",
    type=int,
    default=0,
    help="try a larger step after this many kept steps in a row (0: never)",
)
add("--max-compression", type=float, default=0.5)
add(
    "--grid",
    choices=["zoned", "follow"],
    default="zoned",
    help="follow: the grid moves with the soil, no particle crossing (an updated-Lagrangian "
    "FE on the same mesh, for small rotations: a check of the MPM)",
)
add("--fixed-ground", action="store_true", help="fix the ground surface (a check of depth)")
add("--write-every", type=int, default=0, help="XDMF/VTKHDF every k steps (0: first, last)")
add("--no-xdmf", action="store_true")
add("--out", type=Path, default=Path("out/screw_pile"))
add("--paper", action="store_true",
    help="the paper mesh (helix edges at 0.003, faces at 0.00625, shaft at 0.00875)")  # fmt: skip
add_checkpoint_arguments(parser)
args = parser.parse_args()
if args.paper:
    args.mesh = "paper"
comm = MPI.COMM_WORLD
run = DemoRun(comm, args.out)

# %% [markdown]
# ## Input, checked before any meshing or solving

# %%
errors = ArgumentErrors()
named = args.mesh in PILE_MESHES
geometry = soil = installation = None
flags = {
    "shaft_radius": ("--shaft-radius", args.shaft_radius),
    "helix_radius": ("--helix-radius", args.helix_radius),
    "plate_thickness": ("--helix-thickness", args.helix_thickness),
    "pitch": ("--pitch", args.pitch),
    "num_helices": ("--helices", args.helices),
    "helix_spacing": ("--helix-spacing", args.helix_spacing),
    "embedment": ("--embedment", args.embedment),
    "tip": ("--tip", args.tip),
}
changes = {name: value for name, (_, value) in flags.items() if value is not None}
mesh_geometry = None  # the geometry a mesh file records, if it does
if not named:
    try:
        mesh_geometry = mesh_file_geometry(args.mesh)
    except ValueError as err:
        errors.append(f"--mesh: {err}")
if mesh_geometry is not None:
    # The mesh is made: an option may repeat its geometry but not contradict it.
    for name, value in changes.items():
        if value != getattr(mesh_geometry, name):
            errors.append(f"{flags[name][0]}: {value!r}, but the mesh {args.mesh} was made "
                          f"with {name} = {getattr(mesh_geometry, name)!r}")  # fmt: skip
try:
    start_from = mesh_geometry or (PILE_MESHES[args.mesh] if named else base)
    geometry = start_from.replace(**changes)
except ValueError as err:
    name = str(err).split(":")[1].split("=")[0].strip() if ":" in str(err) else ""
    errors.append(f"{flags.get(name, (name,))[0]}: {err}")
try:
    soil = pile.Soil(args.c_u, args.cu_gradient, args.E, args.nu, args.unit_weight, args.K0,
                     args.alpha)  # fmt: skip
except ValueError as err:
    errors.append(str(err))
try:
    installation = pile.Installation(args.rotation, args.dtheta, args.advance_ratio,
                                     args.advance_per_rev, args.first_rotation,
                                     args.first_advance_ratio)  # fmt: skip
except ValueError as err:  # "Installation: NAME must ...": named by its option
    name = str(err).split(":")[1].split()[0]
    errors.append(f"--{name.replace('_', '-')}: {err}")
if geometry is not None and geometry.num_helices == 0 and args.advance_per_rev is None:
    errors.append("--advance-per-rev: a plain shaft (--helices 0) has no pitch for "
                  "--advance-ratio; give its advance per revolution")  # fmt: skip
if geometry is not None and geometry.num_helices == 0 and args.first_advance_ratio > 0.0:
    errors.append("--first-advance-ratio: a plain shaft (--helices 0) has no pitch; "
                  "turn it in place first (0) or give no first stage")  # fmt: skip
if geometry is not None and soil is not None and installation is not None:
    try:
        pile.check_installation(geometry, soil, installation, args.max_compression)
    except ValueError as err:
        errors.append(f"--advance-ratio/--rotation: {err}")
errors.rule("--rule", args.rule)
errors.need(0.0 < args.max_compression < 1.0, "--max-compression", "in (0, 1)",
            args.max_compression)  # fmt: skip
errors.at_least("--write-every", args.write_every, 0)
errors.at_least("--probe-after", args.probe_after, 0)
errors.positive("--max-strain", args.max_strain)
errors.restart_folder(args.restart)
parameters = {
    "mesh": str(args.mesh),
    "ranks": comm.size,
    "formulation": args.formulation,
    "integration": args.integration,
    "rule": args.rule,
    "geometry": None if geometry is None else asdict(geometry),
    "geometry_source": "mesh" if named or mesh_geometry is not None else "command line",
    "soil": None if soil is None else asdict(soil),
    "advance_ratio": args.advance_ratio,
    "advance_per_rev": args.advance_per_rev,
    "rotation_total": args.rotation,
    "first_rotation": args.first_rotation,
    "first_advance_ratio": args.first_advance_ratio,
    "dtheta": args.dtheta,
    "fixed_ground": args.fixed_ground,
    "probe_after": args.probe_after,
    "max_strain": args.max_strain,
    "grid": args.grid,
    "solver": args.solver,
}


def refused(reason: str) -> dict:
    return {**parameters, "rotation": [], "torque": [], "error": reason}


run.check_input(errors, refused)
restarts = run.find_restarts(args.restart, ["pile"], 10**9, refused,
                             checkpoint_every=args.checkpoint_every)  # fmt: skip

# %% [markdown]
# ## Mesh, soil and the pile's motion
#
# The committed `small` mesh is read; another geometry is meshed with gmsh.

# %%
t_mesh = time.perf_counter()
try:
    if named and geometry == PILE_MESHES[args.mesh]:
        msh, cell_tags, facet_tags = load_pile_mesh(comm, args.mesh, generate=True)
    elif named:
        msh, cell_tags, facet_tags = create_pile_mesh(comm, geometry)
    else:
        msh, cell_tags, facet_tags = load_pile_mesh(comm, Path(args.mesh))
except (ValueError, RuntimeError) as err:
    run.refuse(f"--mesh: {err}", refused)
run.log(f"mesh {args.mesh}: {msh.topology.index_map(3).size_global} parents "
        f"({time.perf_counter() - t_mesh:.1f} s)")  # fmt: skip

body = pile.pile_body(geometry, installation)
V = displacement_space(msh)
bcs = pile.pile_bcs(V, facet_tags, geometry, body)
if args.fixed_ground:
    bcs.append(fixed(V, facet_tags.find(geometry.tags()["ground"]), name="ground"))
particles = pile.soil_particles(msh, cell_tags, facet_tags, geometry, soil, args.rule)
x0 = pile.initial_positions(particles, comm)  # by global id: a restart's particles share them
prob = MPMProblem(
    msh,
    particles,
    soil.material(),
    V=V,
    bcs=bcs,
    formulation=args.formulation,
    mesh_motion=(
        FollowBody()
        if args.grid == "follow"
        else pile.pile_grid(geometry, body, args.max_compression)
    ),
    gravity=pile.gravity(soil),
    integration=args.integration,
    petsc_options=NAMED_SOLVERS[args.solver],
    petsc_options_prefix="pile_",
    on_lost="drop",  # counted and reported
    max_iterations=30,
)
parts = pile.PileParts(prob, facet_tags, geometry)
totals0 = comm.allreduce(np.array([prob.particles.volume.sum(), len(prob.particles)]))

# %% [markdown]
# ## The installation
#
# With weight, one step with the pile held still first brings the geostatic state into
# the discrete equilibrium. Then the solver chooses each step's size (`AdaptiveSteps`: it
# grows while Newton converges in a few solves and the children's strain per step stays
# below `--max-strain`, 10 %, the largest being at the corners of the helix's end faces, up
# to `--dtheta`), and every step records the torque and vertical force, total and by part,
# beside the analytical estimate at the current depth. On the small mesh the torque levels
# off from about 0.012 rad on, 21 % above the estimate (a coarse band at the helix faces;
# 0.9 % on the `--paper` mesh). With mixed integration (the default) the run goes on to
# 0.2 rad in 4 Newton solves per step (5.4 min on 2 ranks), and to 1 rad, where the
# downward force levels off near 1.0, 2.8 times the estimate (demos/SCREW_PILE.md); with
# standard integration Newton stalled at 0.039 rad. The default stops at 0.03 rad.

# %%
keys = ("rotation", "depth", "torque", "vertical_force", "torque_estimate")
keys += ("vertical_force_estimate", "particles_crossed", "lost_particles", "volume_change")
keys += ("work_per_radian", "work_per_radian_estimate")
keys += ("newton_solves", "cuts", "step_size", "step_reason", "step_time")
rec = {k: [] for k in keys} | {"torque_parts": {}, "vertical_force_parts": {}}
rec.update(failed=None, run_time=0.0)
controller = AdaptiveSteps(initial=0.25, min_size=1e-3, max_size=1.0, target_solves=5,
                           max_strain=args.max_strain,
                           probe_after=args.probe_after or None)  # fmt: skip
start = 0.0
if "pile" in restarts:
    data = prob.restore(run.restart_folder("pile"))
    rec, start = data["record"], data["done"]
    controller.set_state(data["controller"])
    run.log(f"restarted at rotation {start * args.dtheta:.4f} rad")
elif soil.unit_weight > 0.0:
    rates = body.angle_per_step, body.translation_per_step
    body.angle_per_step, body.translation_per_step = 0.0, (0.0, 0.0, 0.0)
    prob.solve_step()  # geostatic equilibrium, the pile still
    body.angle_per_step, body.translation_per_step = rates
    prob.step_index = 0
writer = None
if not args.no_xdmf:
    writer = pile.PileWriter(args.out, msh, particles, "pile")
    writer.write(prob, start * args.dtheta)
t0 = time.perf_counter() - rec["run_time"]
done = [start]


def record(result, choice) -> None:
    """Take one converged step into the record (and checkpoint, write, report)."""
    done[0] += result.size
    rotation = done[0] * args.dtheta
    advance = -body.translation[2]  # the pile's pose after the step
    torque, force = pile.pile_resultants(result)
    t_parts, f_parts = parts.resultants(prob)
    est = pile.estimates(geometry, soil, installation, advance, rotation)
    apr = installation.advance_per_revolution(geometry, rotation)
    now = comm.allreduce(np.array([prob.particles.volume.sum(), len(prob.particles)]))
    values = {
        "rotation": rotation,
        "depth": geometry.embedment + advance,
        "torque": torque,
        "vertical_force": force,
        "torque_estimate": est["torque"],
        "vertical_force_estimate": est["vertical_force"],
        "work_per_radian": pile.work_per_radian(torque, force, apr),
        "work_per_radian_estimate": est["work_per_radian"],
        "particles_crossed": result.particles_crossed,
        "lost_particles": int(totals0[1] - now[1]),
        "volume_change": float(now[0] / totals0[0] - 1.0),
        "newton_solves": result.iterations,
        "cuts": result.cuts,
        "step_size": result.size * args.dtheta,
        "step_reason": choice.reason,
        "step_time": result.wall_time,
    }
    for k, v in values.items():
        rec.setdefault(k, []).append(v)  # setdefault: a record from before a key was added
    for name in t_parts:
        rec["torque_parts"].setdefault(name, []).append(t_parts[name])
        rec["vertical_force_parts"].setdefault(name, []).append(f_parts[name])
    faces = parts.face_resultants(prob)
    for key, i in (("torque_faces", 0), ("vertical_force_faces", 1)):
        table = rec.setdefault(key, {})  # absent from a record made before faces were split
        for helix, by_face in faces.items():
            for face, pair in by_face.items():
                table.setdefault(helix, {}).setdefault(face, []).append(pair[i])
    table = rec.setdefault("helix_face_tractions", {})  # absent from older records
    for helix, split in parts.face_tractions(prob).items():
        for key, value in split.items():
            table.setdefault(helix, {}).setdefault(key, []).append(value)
    rec["estimate_parts"] = {k: est[k] for k in ("torque_parts", "vertical_force_parts")}
    rec.update(N_tip=est["N_tip"], N_edge=est["N_edge"], helix_terms=est["helix_terms"])
    rec["run_time"] = time.perf_counter() - t0
    step = len(rec["rotation"])
    run.log(
        f"step {step:3d} θ = {rotation:.4f} rad, depth {values['depth']:.4f}: T = {torque:.4f} "
        f"(est. {est['torque']:.4f}), F = {force:.4f} (est. {est['vertical_force']:.4f}), "
        f"Newton {result.iterations}, size {result.size:.3g} ({choice.reason}), "
        f"crossed {result.particles_crossed}, {result.wall_time:.1f} s"
    )
    k = args.write_every
    if writer and k > 0 and step % k == 0:
        writer.write(prob, rotation)
    if args.checkpoint_every and step % args.checkpoint_every == 0:
        prob.checkpoint(
            run.checkpoint_folder("pile"),
            user_data={"record": rec, "done": done[0], "controller": controller.state()},
        )


try:
    for stage_end in installation.stage_ends:
        if stage_end - done[0] > 1e-9 * installation.steps:
            pile.set_stage(body, geometry, installation, done[0] * args.dtheta)
            solve_to(prob, stage_end, controller, start=done[0], callback=record,
                     progress=run.rank0)  # fmt: skip
except (ConvergenceError, LostParticlesError) as err:
    rec["failed"] = str(err)
except CheckpointError as err:
    run.refuse(f"--restart: {err}", refused)
if writer:
    writer.write(prob, done[0] * args.dtheta)

# %% [markdown]
# ## Plots and summary


# %%
def steady(values: list[float], estimate: list[float]) -> dict:
    """The mean of the last quarter of the run, against the estimate there."""
    n = max(len(values) // 4, 1)
    mean, est = float(np.mean(values[-n:])), float(np.mean(estimate[-n:]))
    return {"mean": mean, "estimate": est, "ratio": mean / est if est else None}


section = pile.axial_slab(prob.particles, comm, 0.5 * geometry.size_shaft)
# Where the time went, by part of a step (the slowest rank's seconds).
timings = {k: float(comm.allreduce(prob.timings.get(k, 0.0), op=MPI.MAX))
           for k in sorted(set().union(*comm.allgather(set(prob.timings))))}  # fmt: skip
helix_soil = (
    pile.helix_soil(prob.particles, x0, geometry, body, comm) if geometry.num_helices else None
)
if run.rank0:
    summary = {
        **parameters,
        "parents": msh.topology.index_map(3).size_global,
        "particles": int(totals0[1]),
        **rec,
        "steady": {
            "torque": steady(rec["torque"], rec["torque_estimate"]) if rec["torque"] else None,
            "vertical_force": steady(rec["vertical_force"], rec["vertical_force_estimate"])
            if rec["torque"]
            else None,
        },
        "helix_soil": helix_soil,
        "timings": timings,
        **run.restart_record({"pile": rec}, restarts),
        "error": rec["failed"],
    }
    summary["pictures"] = pile.figures(args.out, rec, section, geometry)
    write_json(args.out / "summary.json", summary)
    if rec["torque"]:
        s = summary["steady"]
        print(f"steady torque {s['torque']['mean']:.4f} (estimate {s['torque']['estimate']:.4f}), "
              f"vertical force {s['vertical_force']['mean']:.4f} "
              f"(estimate {s['vertical_force']['estimate']:.4f})", flush=True)  # fmt: skip
if rec["failed"]:
    run.fail(rec["failed"])
