# %% [markdown]
# # Vane shear test (paper Fig. 5; Griffiths & Lane 1990 set-up)
#
# A cruciform vane of radius $r_v = 0.05$ m and height $H = r_v$ (blade thickness
# $0.1 r_v$) turns in a cylinder of undrained clay of radius $3 r_v$. The clay is
# Hencky elastic ($E = 10^8$ Pa, $\nu = 0.3$) with von Mises perfect plasticity,
# $\rho_y = \sqrt{3} \cdot 10^4$ Pa, i.e. shear strength $c_u = \rho_y / \sqrt{2}$.
#
# * the outer surface $r = 3 r_v$ is fixed, top and bottom are rollers ($u_z = 0$:
#   smooth ends, no shear traction);
# * the blade surfaces turn rigidly by $\Delta\theta$ per load step about the $z$ axis;
# * the background mesh turns with the vane (`RigidRotation`), so the blade walls stay
#   mesh-aligned and the soil near the outer boundary moves through the mesh.
#
# With smooth ends the torque is carried by the shear stress $\tau_{r\theta}$ on every
# cylinder $r = \text{const}$ around the blade; at failure $|\tau_{r\theta}| = c_u$ on the
# cylinder swept by the blade tips, so the limit torque is
#
# $$T_\text{lim} = 2 \pi r_v^2 H c_u = 9.62\ \text{N m}.$$
#
# A rigid cylinder of radius $r_v$ in an elastic annulus $r_v \le r \le R$ with fixed
# outer boundary has $u_\theta = A r + B / r$, $\tau_{r\theta} = -2 \mu B / r^2$ and a
# torque stiffness
#
# $$\frac{T}{\theta} = \frac{4 \pi \mu H}{1 / r_v^2 - 1 / R^2},$$
#
# so it reaches $T_\text{lim}$ at $\theta \approx 1.4 \cdot 10^{-4}$ rad: the first
# steps must be small. Unmodified $\mathbf{F}$ on linear tetrahedra locks (the soil is
# plastically incompressible): its torque overshoots $T_\text{lim}$ and keeps rising;
# the F̄-patch formulation levels off at $T_\text{lim}$.
#
# Run (from the top of the source tree):
#
# ```
# python demos/demo_vane_shear.py                     # small layered mesh to the plateau, F and F̄
# mpiexec -n 2 python demos/demo_vane_shear.py        # the same on two ranks
# python demos/demo_vane_shear.py --paper             # paper-scale mesh, to the plateau
# ```
#
# Outputs in `--out`: `summary.json`, `torque.png` (torque against rotation, both
# formulations, analytical limit), `soil_<formulation>.png` (pyvista: plastic strain on
# the mid-height section), `mesh_<formulation>.xdmf` and `particles_<formulation>.xdmf`
# (every `--write-every` steps).
#
# summary.json keys:
#
# * `rotation`: blade rotation after each step (rad), starting with 0;
# * `torque`: `{formulation: [torque on the soil from the blade after each step]}` (N m,
#   starting with 0; positive in the sense of the rotation);
# * `torque_limit_analytical` ($2 \pi r_v^2 H c_u$), `c_u`, `torque_ratio_final`
#   (`{formulation: T_final / T_lim}`);
# * `initial_stiffness` (`{formulation: T_1 / Δθ}`) and `stiffness_rigid_cylinder`
#   (the annulus formula above);
# * `torque_check`: `{formulation: {"result", "hand", "rel_diff"}}`, the first step's
#   `result.torques["blade"]` against Σ (x × f)·e_z over the blade nodes;
# * `newton_iterations`, `residuals`, `cuts`, `backtracks` (line-search halvings):
#   `{formulation: [per step]}`;
# * `plastic_profile`: `{"r_over_rv": bin centres, formulation: mean eps_p per bin}` over
#   the soil at the last step, and `failure_radius_over_rv` (`{formulation: r/r_v of the
#   profile's peak}`);
# * `run_time` (`{formulation: seconds}`), `total_time`, `steps`, `dtheta`, `mesh`,
#   `parents`, `particles`, `rule`, `solver`, `ranks`, `failed` (`{formulation: message
#   or null}`), `error` (why the demo failed: a refused argument or mesh, or the first
#   formulation that failed; `null` if none did). A demo that fails exits with status 1
#   and that reason on one line of stderr; an input refused before any work writes a
#   summary.json with the parameters, `torque` (empty), `failed` and `error` only;
# * `restarted_from` (`{formulation: step of the checkpoint or null}`) and `checkpoints`
#   (`{formulation: checkpoint folder or null}`).
#
# With `--checkpoint-every K`, `checkpoint_<formulation>/` holds the last checkpoint of
# each run (`manifest.json` and one `.npz` per rank); `--restart OUT` continues from it.

# %%
import argparse
import time
from pathlib import Path
from typing import NoReturn

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.fem

from fenicsx_mpm.boundary import fixed, prescribed_rotation
from fenicsx_mpm.checkpoint import CheckpointError, find_checkpoint, read_manifest
from fenicsx_mpm.generation import create_particles, particle_rule
from fenicsx_mpm.io import (
    MeshWriter,
    ParticleWriter,
    check_writable_folder,
    exit_failed,
    offscreen_pyvista,
    write_json,
)
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.meshes import VANE_TAGS, load_vane_mesh
from fenicsx_mpm.migration import LostParticlesError
from fenicsx_mpm.motion import RigidRotation
from fenicsx_mpm.problem import ConvergenceError, MPMProblem
from fenicsx_mpm.projection import project_dg0, project_p1

R_V = 0.05  # vane radius (m), the unit of the committed meshes
HEIGHT = R_V
R_OUT = 3.0 * R_V
AXIS = np.array([0.0, 0.0, 1.0])
CENTRE = np.zeros(3)

SOLVERS = {
    "direct": None,  # MUMPS LU, the problem's default
    # SuperLU_dist LU: on several ranks, unlike MUMPS, bit-reproducible from run to run, so
    # a parallel restart can be compared with an uninterrupted run to round-off.
    "superlu_dist": {
        "ksp_type": "preonly",
        "pc_type": "lu",
        "pc_factor_mat_solver_type": "superlu_dist",
    },
    "iterative": {
        "ksp_type": "gmres",
        "ksp_rtol": 1e-10,
        "ksp_max_it": 2000,
        "ksp_gmres_restart": 200,
        "pc_type": "gamg",
        "pc_gamg_threshold": 0.01,
        "mg_levels_ksp_type": "chebyshev",
        "mg_levels_pc_type": "jacobi",
    },
}

# %%
parser = argparse.ArgumentParser(
    description="Vane shear test (paper Fig. 5): torque against rotation for F and F-bar."
)
parser.add_argument(
    "--mesh",
    default="layered-small",
    help="'layered-small', 'coarse', 'paper', 'layered' or an XDMF file",
)
parser.add_argument("--dtheta", type=float, default=5e-5, help="rotation per step (rad)")
parser.add_argument("--steps", type=int, default=8, help="load steps")
parser.add_argument(
    "--dtheta-late",
    type=float,
    default=1e-4,
    help="rotation per step after --late-after steps (the torque has levelled off by then)",
)
parser.add_argument("--late-after", type=int, default=4, help="steps taken with --dtheta")
parser.add_argument("--E", type=float, default=1e8, help="Young's modulus (Pa)")
parser.add_argument("--nu", type=float, default=0.3, help="Poisson's ratio")
parser.add_argument("--rho-y", type=float, default=np.sqrt(3.0) * 1e4, help="ρ_y (Pa)")
parser.add_argument("--formulation", choices=["F", "Fbar", "both"], default="both")
parser.add_argument("--solver", choices=sorted(SOLVERS), default="direct")
parser.add_argument(
    "--rule",
    default="child-centroid",
    help="particle rule (default: one particle at each child centroid; e.g. 'paper11')",
)
parser.add_argument(
    "--max-iterations", type=int, default=40, help="Newton iterations per attempt before a cut"
)
parser.add_argument("--write-every", type=int, default=0, help="XDMF every k steps (0: last)")
parser.add_argument("--no-xdmf", action="store_true", help="write no XDMF files")
parser.add_argument("--out", type=Path, default=Path("out/vane"))
parser.add_argument(
    "--paper",
    action="store_true",
    help="paper-scale run: the layered paper-scale mesh and enough steps to plateau "
    "(overrides --mesh/--steps)",
)
parser.add_argument("--paper-steps", type=int, default=24, help="steps of the --paper run")
parser.add_argument(
    "--checkpoint-every",
    type=int,
    default=0,
    metavar="K",
    help="checkpoint every K steps and at the last, in OUT/checkpoint_<F|Fbar> (0: never)",
)
parser.add_argument(
    "--restart",
    type=Path,
    default=None,
    metavar="PATH",
    help="continue from the checkpoints in PATH (a previous OUT, or one checkpoint folder) "
    "up to --steps in all; a formulation without one starts afresh",
)
args = parser.parse_args()
if args.paper:
    args.mesh, args.steps = "layered", args.paper_steps
    args.late_after = 6  # 6 steps of 5e-5 past the limit, then 1e-4 (to 2.1e-3 rad)

comm = MPI.COMM_WORLD
rank0 = comm.rank == 0
formulations = ["Fbar", "F"] if args.formulation == "both" else [args.formulation]


def log(*a) -> None:
    """Print on rank 0 only, at once."""
    if rank0:
        print(*a, flush=True)


# %% [markdown]
# ## Refusing bad input, reporting failure
#
# Every argument (and the mesh file) is checked before any work. A refused input, or a
# formulation whose run fails (a step that does not converge after its cuts, particles
# leaving the mesh), ends the demo with exit status 1 and one line on stderr saying why;
# ``summary.json`` is still written and records the failure (``error``, ``failed``) and
# every step that converged.


# %%
def argument_errors() -> list[str]:
    """What is wrong with the arguments, one message per argument naming it."""
    errors = []

    def need(ok: bool, flag: str, what: str, value) -> None:
        if not ok:
            errors.append(f"{flag} must be {what}, got {value!r}")

    finite_positive = "finite and > 0"
    need(np.isfinite(args.dtheta) and args.dtheta > 0.0, "--dtheta", finite_positive, args.dtheta)
    need(
        np.isfinite(args.dtheta_late) and args.dtheta_late > 0.0,
        "--dtheta-late",
        finite_positive,
        args.dtheta_late,
    )
    need(args.steps >= 1, "--steps", "≥ 1", args.steps)
    need(args.late_after >= 0, "--late-after", "≥ 0", args.late_after)
    need(np.isfinite(args.E) and args.E > 0.0, "--E", finite_positive, args.E)
    need(-1.0 < args.nu < 0.5, "--nu", "in (-1, 0.5)", args.nu)
    need(args.rho_y > 0.0, "--rho-y", "> 0", args.rho_y)
    need(args.max_iterations >= 1, "--max-iterations", "≥ 1", args.max_iterations)
    need(args.write_every >= 0, "--write-every", "≥ 0", args.write_every)
    need(args.checkpoint_every >= 0, "--checkpoint-every", "≥ 0", args.checkpoint_every)
    if args.restart is not None and not args.restart.is_dir():
        errors.append(f"--restart must be a folder of checkpoints, got {str(args.restart)!r}")
    try:
        particle_rule(args.rule)
    except ValueError as err:
        errors.append(f"--rule: {err}")
    return errors


def fail(reason: str, summary: dict | None = None) -> NoReturn:
    """End the demo on every rank: summary.json (if given), one line on stderr, status 1."""
    exit_failed(comm, reason, summary=summary, summary_path=args.out / "summary.json")


def parameters() -> dict:
    """The run's parameters as recorded in summary.json."""
    return {
        "mesh": str(args.mesh),
        "rule": args.rule,
        "solver": args.solver,
        "ranks": comm.size,
        "steps": args.steps,
        "dtheta": args.dtheta,
        "dtheta_late": args.dtheta_late,
        "late_after": args.late_after,
        "E": args.E,
        "nu": args.nu,
        "rho_y": args.rho_y,
    }


def input_summary(reason: str) -> dict:
    """summary.json of a run refused before any work: its parameters and the failure."""
    return {**parameters(), "torque": {}, "failed": {f: reason for f in formulations}}


try:
    check_writable_folder(comm, args.out, "--out")
except ValueError as err:
    fail(str(err))  # no summary.json: there is nowhere to write it
if errors := argument_errors():
    fail("; ".join(errors), input_summary("; ".join(errors)))
# Rotation increment of each step.
increments = np.full(args.steps, args.dtheta)
increments[args.late_after :] = args.dtheta_late

# %% [markdown]
# ## Checkpoints and restart
#
# With ``--checkpoint-every K`` each formulation's run writes its full state and its step
# history to ``OUT/checkpoint_<F|Fbar>`` every K steps and after the last
# (``MPMProblem.checkpoint``, replacing the previous checkpoint atomically). ``--restart
# PATH`` continues each formulation from its checkpoint in PATH up to ``--steps`` in all:
# the boundary conditions of the checkpoint's step are set, the state restored
# (``MPMProblem.restore`` checks mesh, settings and boundary conditions), and the summary
# holds the whole history from step 1. On the same number of ranks the continuation is
# bit for bit that of an uninterrupted run (with MUMPS on more than one rank, whose
# parallel factorisation is not reproducible, to ~1e-11; ``--solver superlu_dist`` is).
# The XDMF series of a restarted run start at the restart step.


# %%
def restart_folder(formulation: str) -> Path | None:
    """The checkpoint in ``--restart`` of a formulation, or ``None``."""
    return None if args.restart is None else find_checkpoint(args.restart, formulation, comm)


restarts: dict[str, int] = {}  # the step each formulation restarts from
try:
    for form in formulations:
        if (folder := restart_folder(form)) is not None:
            restarts[form] = read_manifest(folder, comm)["step"]
except CheckpointError as err:
    fail(f"--restart: {err}", input_summary(f"--restart: {err}"))
if args.restart is not None and not restarts:
    reason = f"--restart: no checkpoint of {' or '.join(formulations)} in {str(args.restart)!r}"
    fail(reason, input_summary(reason))
if beyond := {f: k for f, k in restarts.items() if k > args.steps}:
    reason = f"--restart: the checkpoints are at steps {beyond}, beyond --steps {args.steps}"
    fail(reason, input_summary(reason))


# %% [markdown]
# ## Mesh, material and the analytical references

# %%
try:
    msh, cell_tags, facet_tags = load_vane_mesh(comm, args.mesh)
except ValueError as err:
    fail(f"--mesh: {err}", input_summary(f"--mesh: {err}"))
num_parents = msh.topology.index_map(3).size_global
material = HenckyVonMises(E=args.E, nu=args.nu, rho_y=args.rho_y)
c_u = material.c_u
T_lim = 2.0 * np.pi * R_V**2 * HEIGHT * c_u
stiffness_cylinder = 4.0 * np.pi * material.mu * HEIGHT / (1.0 / R_V**2 - 1.0 / R_OUT**2)
log(
    f"mesh {args.mesh}: {num_parents} parents ({8 * num_parents} children), "
    f"c_u = {c_u:.1f} Pa, T_lim = {T_lim:.4f} N m, "
    f"rigid-cylinder stiffness {stiffness_cylinder:.4e} N m/rad "
    f"(T_lim at {T_lim / stiffness_cylinder:.3e} rad)"
)

# %% [markdown]
# ## Helpers: cylindrical stresses, output fields, the plastic profile
#
# $\sigma_{r\theta} = \mathbf{e}_r \cdot \boldsymbol{\sigma} \mathbf{e}_\theta$ with the
# Cauchy stress $\boldsymbol\sigma = \boldsymbol\tau / J$ at the particle positions.


# %%
def sigma_rtheta(p) -> np.ndarray:
    """Cauchy shear stress σ_rθ at the particles, ``shape=(n,)``."""
    r = np.hypot(p.x[:, 0], p.x[:, 1])
    er = np.zeros_like(p.x)
    er[:, :2] = p.x[:, :2] / np.maximum(r, 1e-300)[:, None]
    et = np.stack([-er[:, 1], er[:, 0], np.zeros(len(p))], axis=1)
    return np.einsum("ni,nij,nj->n", er, p.tau, et) / p.J


def von_mises(p) -> np.ndarray:
    """√(3/2) ‖dev σ‖ at the particles, ``shape=(n,)``."""
    sigma = p.tau / p.J[:, None, None]
    dev = sigma - np.einsum("nii->n", sigma)[:, None, None] / 3.0 * np.eye(3)
    return np.sqrt(1.5 * np.einsum("nij,nij->n", dev, dev))


PROFILE_EDGES = np.linspace(0.5, 2.0, 76) * R_V  # bins of 0.02 r_v


def plastic_profile(p) -> np.ndarray:
    """Volume-weighted mean eps_p of the particles in radial bins (all ranks)."""
    r = np.hypot(p.x[:, 0], p.x[:, 1])
    vol = np.histogram(r, PROFILE_EDGES, weights=p.volume)[0]
    eps = np.histogram(r, PROFILE_EDGES, weights=p.volume * p.eps_p)[0]
    vol, eps = comm.allreduce(vol, op=MPI.SUM), comm.allreduce(eps, op=MPI.SUM)
    return np.divide(eps, vol, out=np.zeros_like(eps), where=vol > 0)


def gather_initial_positions(p) -> np.ndarray:
    """Initial positions of all particles indexed by gid, on every rank."""
    gids = np.concatenate(comm.allgather(p.gid))
    xs = np.concatenate(comm.allgather(p.x))
    X0 = np.empty((gids.size, 3))
    X0[gids] = xs
    return X0


# %% [markdown]
# ## One analysis
#
# Particles: one per child at its centroid (``child-centroid``), carrying the child's
# volume. At the start this integrates every child exactly (the step equals FE on the 8
# children), every child is active, and the F̄ patch average uses all 8 children; the
# soil moves little relative to the mesh (at most $3 r_v \theta$ at the outer boundary,
# $\approx 0.1$ of an element there at $\theta = 3 \cdot 10^{-3}$), so children do not
# empty. The paper's 11 points per parent (``--rule paper11``) put 7 of their points on
# faces shared by the inner children.


# %%
def run(formulation: str) -> dict:
    """Turn the vane ``args.steps`` times with one formulation; return its records."""
    t0 = time.perf_counter()
    particles = create_particles(msh, args.rule, cell_tags=cell_tags, tags=VANE_TAGS["soil"])
    X0 = gather_initial_positions(particles)
    rotation = RigidRotation(axis=AXIS, centre=CENTRE, angle_per_step=args.dtheta)
    prob = MPMProblem(
        msh,
        particles,
        material,
        formulation=formulation,
        mesh_motion=rotation,
        petsc_options=SOLVERS[args.solver],
        petsc_options_prefix=f"vane_{formulation}_",
        max_iterations=args.max_iterations,
    )
    V = prob.V

    def set_bcs(dtheta: float) -> None:
        rotation.angle_per_step = dtheta  # the mesh turns with the blade
        prob.set_bcs(
            [
                fixed(V, facet_tags.find(VANE_TAGS["outer"]), name="outer"),
                fixed(V, facet_tags.find(VANE_TAGS["top"]), components=[2], name="top"),
                fixed(V, facet_tags.find(VANE_TAGS["bottom"]), components=[2], name="bottom"),
                prescribed_rotation(
                    V,
                    facet_tags.find(VANE_TAGS["blade"]),
                    axis=AXIS,
                    centre=CENTRE,
                    angle_per_step=dtheta,
                    name="blade",
                ),
            ]
        )

    set_bcs(increments[0])
    rec = {
        "torque": [0.0],
        "newton_iterations": [],
        "residuals": [],
        "cuts": [],
        "backtracks": [],
        "failed": None,
    }
    first = 1
    if formulation in restarts:
        first = restarts[formulation] + 1
        if first > 1:  # the conditions of the checkpoint's step, as when it was written
            set_bcs(increments[first - 2])
        rec = prob.restore(restart_folder(formulation))["record"]
        log(f"{formulation}: restarted after step {first - 1}")
    checkpoints = args.out / f"checkpoint_{formulation}" if args.checkpoint_every > 0 else None
    blade = next(bc for bc in prob.bcs if bc.name == "blade")
    blade_owned = blade.nodes[blade.nodes < V.dofmap.index_map.size_local]

    writers = None
    grid_u = dolfinx.fem.Function(V, name="grid_displacement")
    if not args.no_xdmf:
        writers = (
            MeshWriter(args.out / f"mesh_{formulation}.xdmf", msh, moving=True),
            ParticleWriter(comm, args.out / f"particles_{formulation}.xdmf"),
        )

    def write(angle: float) -> None:
        p = prob.particles
        u_p = p.x - X0[p.gid]
        grid_u.x.array[:] = prob.forms.Ug.x.array
        fields = [
            grid_u,
            project_p1(msh, p, u_p, name="u"),
            project_dg0(msh, p, p.eps_p, name="eps_p"),
            project_dg0(msh, p, von_mises(p), name="von_mises"),
            project_dg0(msh, p, sigma_rtheta(p), name="sigma_rtheta"),
        ]
        writers[0].write(angle, fields)
        writers[1].write(angle, p, extra={"u": u_p, "sigma_rtheta": sigma_rtheta(p)})

    if writers:
        write(prob.motion.angle)
    for step in range(first, args.steps + 1):
        if step > 1 and increments[step - 1] != increments[step - 2]:
            set_bcs(increments[step - 1])
        try:
            result = prob.solve_step()
        except (ConvergenceError, LostParticlesError) as err:
            rec["failed"] = str(err)
            log(f"{formulation}: step {step} failed: {err}")
            break
        torque = result.torques["blade"]
        rec["torque"].append(torque)
        rec["newton_iterations"].append(result.iterations)
        rec["residuals"].append(result.residuals)
        rec["cuts"].append(result.cuts)
        rec["backtracks"].append(sum(a.backtracks for a in result.attempts))
        if step == 1:
            # Σ (x × f)·e_z over the blade nodes, from the out-of-balance force.
            x = prob.grid_nodes[blade_owned] - CENTRE
            f = prob.last_out_of_balance.reshape(-1, 3)[blade_owned]
            hand = comm.allreduce(float(np.sum(np.cross(x, f) @ AXIS)), op=MPI.SUM)
            rec["torque_check"] = {
                "result": torque,
                "hand": hand,
                "rel_diff": abs(torque - hand) / max(abs(hand), 1e-300),
            }
        log(
            f"{formulation}: step {step:3d} θ = {prob.motion.angle:.3e} rad, "
            f"T = {torque:8.4f} N m ({torque / T_lim:6.4f} T_lim), "
            f"Newton {result.iterations}, cuts {result.cuts}, "
            f"line-search halvings {rec['backtracks'][-1]}, "
            f"residuals {' '.join(f'{r:.1e}' for r in result.residuals)}"
        )
        for attempt in result.attempts:
            if not attempt.converged:
                log(f"    cut: attempt over {attempt.fraction:g} of the step: {attempt.reason}")
        k = args.write_every
        if writers and ((k > 0 and step % k == 0) or step == args.steps):
            write(prob.motion.angle)
        k = args.checkpoint_every
        if checkpoints is not None and (step % k == 0 or step == args.steps):
            prob.checkpoint(checkpoints, user_data={"record": rec})
    rec["run_time"] = time.perf_counter() - t0
    rec["profile"] = plastic_profile(prob.particles)
    rec["particles"] = comm.allreduce(len(prob.particles), op=MPI.SUM)
    rec["picture"] = soil_section(prob, formulation)
    return rec


# %% [markdown]
# ## A picture of the failure cylinder
#
# The plastic strain at the last step, projected onto the parents (DG0), on the section
# $z = H/2$ of the mesh in its current (rotated) position, with the circle $r = r_v$.


# %%
def soil_section(prob: MPMProblem, formulation: str) -> str | None:
    """pyvista PNG of eps_p on the mid-height section; returns its file name or ``None``."""
    eps = project_dg0(msh, prob.particles, prob.particles.eps_p)
    ncells = msh.topology.index_map(3).size_local
    x = msh.geometry.x[msh.geometry.dofmaps[0][:ncells]] @ prob.motion.R.T
    values = eps.x.array[eps.function_space.dofmap.list[:ncells, 0]]
    xs, vs = comm.gather(x, root=0), comm.gather(values, root=0)
    if not rank0:
        return None
    try:
        pv = offscreen_pyvista()
        points = np.concatenate(xs).reshape(-1, 3)
        cells = np.arange(points.shape[0]).reshape(-1, 4)
        grid = pv.UnstructuredGrid({pv.CellType.TETRA: cells}, points)
        grid.cell_data["eps_p"] = np.concatenate(vs)
        section = grid.slice(normal="z", origin=(0.0, 0.0, HEIGHT / 2))
        phi = np.linspace(0.0, 2.0 * np.pi, 200)
        circle = pv.lines_from_points(
            np.stack([R_V * np.cos(phi), R_V * np.sin(phi), np.full_like(phi, HEIGHT)], 1)
        )
        plotter = pv.Plotter(off_screen=True, window_size=(900, 800))
        plotter.add_mesh(section, scalars="eps_p", cmap="viridis", show_edges=False)
        plotter.add_mesh(circle, color="white", line_width=2)
        plotter.add_text(f"{formulation}: eps_p at z = H/2, circle r = r_v", font_size=10)
        plotter.view_xy()
        plotter.camera.zoom(1.3)
        name = f"soil_{formulation}.png"
        plotter.screenshot(str(args.out / name))
        plotter.close()
        return name
    except Exception as err:  # a missing display or pyvista never breaks a run
        print(f"pyvista picture skipped: {err}", flush=True)
        return None


# %% [markdown]
# ## Run both formulations, plot, summarise

# %%


def report(records: dict, total_time: float) -> None:
    """Write summary.json and torque.png on rank 0 (called after each formulation)."""
    if not rank0:
        return
    nsteps = max(len(r["torque"]) for r in records.values())
    rotation = [0.0, *np.cumsum(increments)[: nsteps - 1].tolist()]
    centres = 0.5 * (PROFILE_EDGES[1:] + PROFILE_EDGES[:-1]) / R_V
    summary = {
        **parameters(),
        "parents": int(num_parents),
        "particles": {f: r["particles"] for f, r in records.items()},
        "c_u": c_u,
        "r_v": R_V,
        "H": HEIGHT,
        "rotation": rotation,
        "torque": {f: r["torque"] for f, r in records.items()},
        "torque_limit_analytical": T_lim,
        "torque_ratio_final": {f: r["torque"][-1] / T_lim for f, r in records.items()},
        "initial_stiffness": {
            f: r["torque"][1] / increments[0] for f, r in records.items() if len(r["torque"]) > 1
        },
        "stiffness_rigid_cylinder": stiffness_cylinder,
        "torque_check": {f: r.get("torque_check") for f, r in records.items()},
        "newton_iterations": {f: r["newton_iterations"] for f, r in records.items()},
        "residuals": {f: r["residuals"] for f, r in records.items()},
        "cuts": {f: r["cuts"] for f, r in records.items()},
        "backtracks": {f: r["backtracks"] for f, r in records.items()},
        "plastic_profile": {
            "r_over_rv": centres.tolist(),
            **{f: r["profile"].tolist() for f, r in records.items()},
        },
        "failure_radius_over_rv": {
            f: float(centres[np.argmax(r["profile"])]) if r["profile"].max() > 0 else None
            for f, r in records.items()
        },
        "pictures": {f: r["picture"] for f, r in records.items()},
        "run_time": {f: r["run_time"] for f, r in records.items()},
        "total_time": total_time,
        "failed": {f: r["failed"] for f, r in records.items()},
        "restarted_from": {f: restarts.get(f) for f in records},
        "checkpoints": {
            f: str(args.out / f"checkpoint_{f}") if args.checkpoint_every > 0 else None
            for f in records
        },
        "error": next((f"{f}: {r['failed']}" for f, r in records.items() if r["failed"]), None),
    }
    write_json(args.out / "summary.json", summary)
    for f, r in records.items():
        print(
            f"{f}: T_final/T_lim = {summary['torque_ratio_final'][f]:.4f}, "
            f"k0 = {summary['initial_stiffness'].get(f, float('nan')):.4e} N m/rad "
            f"({summary['initial_stiffness'].get(f, float('nan')) / stiffness_cylinder:.3f} "
            f"of the rigid cylinder), failure radius ≈ {summary['failure_radius_over_rv'][f]} r_v, "
            f"{r['run_time']:.1f} s",
            flush=True,
        )

    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
        style = {"F": ("tab:red", "F (unmodified)"), "Fbar": ("tab:blue", "F̄-patch")}
        for f, r in records.items():
            colour, label = style[f]
            ax.plot(
                rotation[: len(r["torque"])], r["torque"], "o-", ms=3, color=colour, label=label
            )
            bx.plot(centres, r["profile"], color=colour, label=label)
        ax.axhline(T_lim, color="k", ls="--", label=f"2π r_v² H c_u = {T_lim:.2f} N m")
        theta = np.array([0.0, T_lim / stiffness_cylinder])
        ax.plot(theta, stiffness_cylinder * theta, color="grey", ls=":", label="rigid cylinder")
        ax.set_xlabel("rotation θ (rad)")
        ax.set_ylabel("torque T (N m)")
        ax.set_title(f"vane shear, mesh {args.mesh} ({num_parents} parents)")
        ax.legend(loc="lower right")
        ax.grid(alpha=0.3)
        bx.axvline(1.0, color="k", ls="--", lw=0.8)
        bx.set_xlabel("r / r_v")
        bx.set_ylabel("mean eps_p (volume-weighted)")
        bx.set_title(f"plastic strain at θ = {rotation[-1]:.2e} rad")
        bx.legend()
        bx.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(args.out / "torque.png", dpi=130)
    except ImportError:
        print("matplotlib missing: no torque.png", flush=True)


t_start = time.perf_counter()
records = {}
for formulation in formulations:
    try:
        records[formulation] = run(formulation)
    except CheckpointError as err:  # a refused restart: nothing of the checkpoint is changed
        fail(f"--restart: {err}", input_summary(f"--restart: {err}"))
    report(records, time.perf_counter() - t_start)
failed = [f"{f}: {r['failed']}" for f, r in records.items() if r["failed"]]
if failed:
    fail(failed[0])
