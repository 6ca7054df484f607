# %% [markdown]
# # Uniaxial stretch of a cube: F and F̄ (paper Figs. 3–4)
#
# The first example of Wang, Cortis, Coombs, Augarde et al. (MPM 2019): a cube of
# edge 2 made of five 10-node tetrahedra (five F̄ patches, 40 linear children), an
# elasto-plastic Hencky–von Mises material with E = 1e3, ν = 0 and ρ_y = 400,
# rollers on the faces x = 0, y = 0 and z = 0, and the top face y = 2 pulled up by
# Δu = 0.4 per load step. The mesh follows the body (it is "simply stretched").
#
# With ν = 0 the exact answer is uniaxial. The stretch is λ = 1 + u/2 and the
# Kirchhoff stress
#
# $$ \tau_{22} = E \ln\lambda \quad\text{until}\quad E\ln\lambda = \sqrt{3/2}\,\rho_y
#    = 489.898\ (\lambda_y = 1.63215),\qquad \tau_{22} = 489.898 \text{ after.} $$
#
# After yield the material flows at constant volume, so the Cauchy stress stays
# at τ_y/J_y while the cross-section shrinks: the force on the top face *falls*
# as the cube is pulled. The homogeneous solution of perfect plasticity in
# tension at finite strain is therefore unstable (geometric softening); any
# imperfection of the discrete problem can grow into a localised band.
#
# **Particles are the quadrature.** The displacement is linear on each child,
# so its gradient is constant there and the particle sums are exact per child.
# For a homogeneous field the discrete internal force balances if and only if
# the particle volumes integrate the gradients of the P1-iso-P2 basis exactly,
# i.e. each child carries its own volume (or a distribution symmetric enough,
# see below). One particle at each child centroid (``--rule child-centroid``)
# does this, and every particle matches the analytical curve to Newton
# tolerance, for F and F̄.
#
# **The paper's 11 particles per parent.** ``"paper11"`` is the equal-weight
# symmetric 11-point rule of degree 3 (1 + 4 + 6 points). Its 4 corner points
# sit inside the 4 corner children, but the centroid and the 6 points
# (b, b, c, c) lie on the diagonals of the inner octahedron, i.e. on faces and
# the edge shared by the inner children. Which child each of them belongs to
# is a tie-break (``locate_child`` gives ties to the lowest-numbered child), so
# the inner children receive an arbitrary share of the 7 points and the
# homogeneous state is no longer an equilibrium of the discrete problem.
# ``--rule paper11-split`` keeps the paper's positions but splits every tied
# particle into equal-volume copies, one in each child it touches (each copy
# nudged by 1e-8 of the way to its child's centroid, so that the solver, which
# re-derives the child from the reference coordinates after each step, keeps
# it there); the inner children then carry equal volumes.
# The demo runs a comparison of rules (``--compare``) to show this; the
# measured numbers are in ``demos/README.md``.
#
# Run: ``python demos/demo_uniaxial_stretch.py`` (10 steps), ``--paper`` (20
# steps, as the paper's Fig. 3 shows step 17), under MPI with
# ``mpiexec -n 2 python demos/demo_uniaxial_stretch.py``.
#
# Output in ``--out`` (default ``out/uniaxial_stretch``):
#
# * ``summary.json``: ``parameters``; ``children_occupancy`` (particles of the
#   main rule in each of the 8 children of a parent); ``formulations.<F|Fbar>``
#   with ``steps`` (one dict per converged load step: ``step``, ``stretch``,
#   ``tau22_mean``, ``tau22_min``, ``tau22_max``, ``tau22_q25``, ``tau22_q75``,
#   ``tau22_weighted`` (Σ V₀ τ₂₂ / Σ V₀ = reaction × height / initial volume,
#   exact discrete equilibrium), ``tau22_analytical``, ``reaction_top``,
#   ``newton_iterations``, ``cuts``, ``residuals``), ``max_rel_error_mean``
#   (over all steps), ``max_rel_error_mean_plastic``, ``spread`` (max − min per
#   step), ``converged_steps``, ``failed_at_step`` (``null`` if all converged),
#   ``failure`` (why it failed, or ``null``);
#   ``paper_claim`` (F̄'s spread below F's at every plastic step, and each mean
#   within 1 % of analytical: ``fbar_spread_smaller``, ``mean_within_1pct``);
#   ``rule_comparison.<rule>.<F|Fbar>`` with ``max_rel_error_mean``,
#   ``max_spread``, ``final_mean``, ``converged_steps``; ``error``: why the demo
#   failed (a refused argument, or the first failure of a main run), ``null`` if it
#   did not. A failed demo exits with status 1 and that reason on one line of stderr;
#   ``restarted_from`` (``{formulation: step of the checkpoint or null}``) and
#   ``checkpoints`` (``{formulation: checkpoint folder or null}``).
# * ``checkpoint_<F|Fbar>/`` with ``--checkpoint-every K``: the last checkpoint of each
#   main run (``manifest.json`` and one ``.npz`` per rank; ``--restart OUT`` continues).
# * ``particles_<F|Fbar>.xdmf`` (particle time series, with ``tau22``) and
#   ``mesh_<F|Fbar>.xdmf`` (the grid displacement ``u`` on the initial grid of
#   children: use ParaView's *Warp By Vector*).
# * ``tau22.png`` (Fig. 4: mean, range, quartiles, analytical line, both
#   formulations) and ``mesh_particles.png`` (Fig. 3: the grid of 40 children and
#   the particles coloured by τ₂₂ at the start and at the last step; needs pyvista).

# %%
import argparse
import time
from pathlib import Path
from typing import NoReturn

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.fem

from fenicsx_mpm.boundary import fixed, prescribed_displacement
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
from fenicsx_mpm.meshes import create_five_tet_cube, cube_boundary_facets
from fenicsx_mpm.migration import LostParticlesError
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.problem import ConvergenceError, MPMProblem
from fenicsx_mpm.subdivision import CHILD_NODES

# %%
parser = argparse.ArgumentParser(
    description="Uniaxial stretch of a five-tet cube (paper Figs. 3-4)",
    formatter_class=argparse.ArgumentDefaultsHelpFormatter,
)
parser.add_argument("--E", type=float, default=1.0e3, help="Young's modulus")
parser.add_argument("--nu", type=float, default=0.0, help="Poisson's ratio")
parser.add_argument("--rho-y", type=float, default=400.0, help="yield strength ρ_y = ‖dev τ‖")
parser.add_argument("--edge", type=float, default=2.0, help="cube edge")
parser.add_argument("--du", type=float, default=0.4, help="top displacement per load step")
parser.add_argument("--steps", type=int, default=10, help="load steps")
parser.add_argument("--paper", action="store_true", help="paper-scale run (20 load steps)")
parser.add_argument("--formulation", choices=["F", "Fbar", "both"], default="both")
parser.add_argument(
    "--rule",
    default="paper11",
    help="particle rule: paper11, paper11-split, child-centroid, degree-N, xg-N, gj-N",
)
parser.add_argument(
    "--compare",
    default="child-centroid,paper11-split,degree-6,xg-3,xg-4",
    help="comma-separated rules for the comparison table ('' for none)",
)
parser.add_argument("--rtol", type=float, default=1e-9, help="Newton tolerance")
parser.add_argument("--no-progress", action="store_true", help="no progress bar")
parser.add_argument(
    "--checkpoint-every",
    type=int,
    default=0,
    metavar="K",
    help="checkpoint the main runs every K steps and at the last, in OUT/checkpoint_<F|Fbar> "
    "(0: never)",
)
parser.add_argument(
    "--restart",
    type=Path,
    default=None,
    metavar="PATH",
    help="continue the main runs from the checkpoints in PATH (a previous OUT, or one "
    "checkpoint folder) up to --steps in all; a formulation without one starts afresh",
)
parser.add_argument("--out", type=Path, default=Path("out/uniaxial_stretch"))
args = parser.parse_args()
if args.paper:
    args.steps = 20
comm = MPI.COMM_WORLD
formulations = ["F", "Fbar"] if args.formulation == "both" else [args.formulation]
compare_rules = [r.strip() for r in args.compare.split(",") if r.strip()]

# %% [markdown]
# ## Refusing bad input, reporting failure
#
# Every argument is checked before any work; a refused argument, or a run that fails
# (a load step that does not converge even after its cuts), ends the demo with exit
# status 1, one line on stderr saying why, and a ``summary.json`` that records the
# failure (``error``) and the steps that did converge.


# %%
def argument_errors() -> list[str]:
    """What is wrong with the arguments, one message per argument naming it."""
    errors = []

    def need(ok: bool, flag: str, what: str, value) -> None:
        if not ok:
            errors.append(f"{flag} must be {what}, got {value!r}")

    need(np.isfinite(args.E) and args.E > 0.0, "--E", "finite and > 0", args.E)
    need(-1.0 < args.nu < 0.5, "--nu", "in (-1, 0.5)", args.nu)
    need(args.rho_y > 0.0, "--rho-y", "> 0", args.rho_y)
    need(np.isfinite(args.edge) and args.edge > 0.0, "--edge", "finite and > 0", args.edge)
    need(np.isfinite(args.du) and args.du > 0.0, "--du", "finite and > 0", args.du)
    need(args.steps >= 1, "--steps", "≥ 1", args.steps)
    need(np.isfinite(args.rtol) and args.rtol > 0.0, "--rtol", "finite and > 0", args.rtol)
    need(args.checkpoint_every >= 0, "--checkpoint-every", "≥ 0", args.checkpoint_every)
    if args.restart is not None and not args.restart.is_dir():
        errors.append(f"--restart must be a folder of checkpoints, got {str(args.restart)!r}")
    for flag, rules in (("--rule", [args.rule]), ("--compare", compare_rules)):
        for rule in rules:
            try:
                particle_rule(rule)
            except ValueError as err:
                errors.append(f"{flag}: {err}")
    return errors


def fail(reason: str, summary: dict | None = None) -> NoReturn:
    """End the demo on every rank: summary.json (if given), one line on stderr, status 1."""
    exit_failed(comm, reason, summary=summary, summary_path=args.out / "summary.json", indent=2)


def parameters() -> dict:
    """The run's parameters as recorded in summary.json."""
    tau_y = float(np.sqrt(1.5) * args.rho_y)
    return {
        "E": args.E,
        "nu": args.nu,
        "rho_y": args.rho_y,
        "tau_y": tau_y,
        "stretch_yield": float(np.exp(tau_y / args.E)) if args.E > 0 else None,
        "edge": args.edge,
        "du": args.du,
        "steps": args.steps,
        "rule": args.rule,
        "ranks": comm.size,
    }


try:
    check_writable_folder(comm, args.out, "--out")
except ValueError as err:
    fail(str(err))  # no summary.json: there is nowhere to write it
if errors := argument_errors():
    fail(
        "; ".join(errors),
        {
            "parameters": parameters(),
            "children_occupancy": None,
            "formulations": {},
            "paper_claim": None,
            "rule_comparison": {},
            "run_time_s": 0.0,
        },
    )
material = HenckyVonMises(E=args.E, nu=args.nu, rho_y=args.rho_y)
tau_y = material.tau_y  # √(3/2) ρ_y

# %% [markdown]
# ## Checkpoints and restart
#
# With ``--checkpoint-every K`` each main run writes its full state (particles, grid,
# step counter, Newton predictor, settings) and its step history to
# ``OUT/checkpoint_<F|Fbar>`` every K steps and after the last, replacing the previous
# checkpoint atomically (``MPMProblem.checkpoint``). ``--restart PATH`` continues each
# formulation from its checkpoint in PATH up to ``--steps`` in all; the summary then holds
# the whole history from step 1, as an uninterrupted run's does (bit for bit on the same
# number of ranks). The XDMF series of a restarted run start at the restart step.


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
    fail(f"--restart: {err}")
if args.restart is not None and not restarts:
    fail(f"--restart: no checkpoint of {' or '.join(formulations)} in {str(args.restart)!r}")
if beyond := {f: k for f, k in restarts.items() if k > args.steps}:
    fail(f"--restart: the checkpoints are at steps {beyond}, beyond --steps {args.steps}")

# %% [markdown]
# ## The analytical curve
#
# With ν = 0 the lateral stresses vanish and τ₂₂ = E ln λ until yield; the
# yield stretch is λ_y = exp(τ_y / E).


# %%
def analytical_tau22(stretch: np.ndarray) -> np.ndarray:
    """τ₂₂ of the homogeneous uniaxial stretch (ν = 0), ``shape`` of ``stretch``."""
    return np.minimum(args.E * np.log(stretch), tau_y)


stretch_yield = float(np.exp(tau_y / args.E))

# %% [markdown]
# ## Particles
#
# ``create_particles`` places the points of a rule in every parent. The suffix
# ``-split`` (``paper11-split``) shares every point that lies on a face or edge
# shared by children between them (``fenicsx_mpm.generation.split_ties``): a
# point in k children becomes k points with 1/k of its volume and mass, each
# moved 1e-8 of the way into its own child so that its child is unambiguous.


# %%
def make_particles(msh: dolfinx.mesh.Mesh, rule: str) -> ParticleSet:
    """Particles of a named rule (any rule of ``create_particles``, ``-split`` included)."""
    return create_particles(msh, rule)


def occupancy(p: ParticleSet) -> list[int]:
    """Particles in each of the 8 children of one parent (of the first parent held)."""
    counts = np.zeros(8, dtype=int)
    if len(p):
        first = p.cell == p.cell.min()
        counts = np.bincount(p.child[first], minlength=8)
    counts = comm.gather(counts if len(p) else None, root=0)
    if comm.rank == 0:
        return [int(c) for c in next(c for c in counts if c is not None)]
    return []


# %% [markdown]
# ## One analysis
#
# The problem integrates over the cells holding particles; the boundary
# conditions are rollers (one component fixed) on three faces and a prescribed
# increment of u_y on the top face. With ``mesh_motion="follow"`` the grid moves
# with the body, the particles keep their cells and reference coordinates, and
# the top face stays a face of the grid.


# %%
def gather(c: MPI.Comm, a: np.ndarray) -> np.ndarray | None:
    """Concatenate a per-particle array on rank 0 of ``c`` (``None`` elsewhere)."""
    parts = c.gather(np.asarray(a), root=0)
    return np.concatenate(parts) if c.rank == 0 else None


def child_grid(prob: MPMProblem) -> np.ndarray | None:
    """Node positions of every child of every owned parent, on rank 0, ``shape=(m, 4, 3)``."""
    ncells = prob.msh.topology.index_map(3).size_local
    nodes = prob.V.dofmap.list[:ncells][:, CHILD_NODES].reshape(-1, 4)
    x = prob.grid_nodes[nodes]
    return gather(prob.comm, x.reshape(-1, 12))


def run(
    formulation: str,
    rule: str,
    *,
    comm: MPI.Comm = comm,
    write: bool = False,
    progress: bool = False,
) -> tuple[dict, dict]:
    """Stretch the cube; per-step statistics of τ₂₂ and (for plots) snapshots on rank 0."""
    msh = create_five_tet_cube(comm, edge=args.edge)
    particles = make_particles(msh, rule)
    prob = MPMProblem(
        msh, particles, material, formulation=formulation, mesh_motion="follow", rtol=args.rtol
    )
    V = prob.V
    faces = cube_boundary_facets(msh, edge=args.edge)
    prob.set_bcs(
        [
            fixed(V, faces["x0"], components=[0], name="x0"),
            fixed(V, faces["y0"], components=[1], name="y0"),
            fixed(V, faces["z0"], components=[2], name="z0"),
            prescribed_displacement(
                V, faces["y1"], [0.0, args.du, 0.0], components=[1], name="top"
            ),
        ]
    )
    snapshots = {
        "start": (
            child_grid(prob),
            gather(comm, prob.particles.x),
            gather(comm, np.zeros(len(particles))),
        )
    }
    steps, failed, failure = [], None, None
    checkpoints = None
    if write and args.checkpoint_every > 0:
        checkpoints = args.out / f"checkpoint_{formulation}"
    if write and formulation in restarts:
        history = prob.restore(restart_folder(formulation))
        steps = history["steps"] if comm.rank == 0 else []

    u = dolfinx.fem.Function(V, name="u")
    pw = mw = None
    if write:
        t = float(prob.step_index)
        pw = ParticleWriter(comm, args.out / f"particles_{formulation}.xdmf")
        mw = MeshWriter(args.out / f"mesh_{formulation}.xdmf", msh)
        pw.write(t, prob.particles, extra={"tau22": prob.particles.tau[:, 1, 1]})
        u.x.array[:] = prob.forms.Ug.x.array
        mw.write(t, [u])

    def record(result):
        p = prob.particles
        tau22 = gather(comm, p.tau[:, 1, 1])
        v0 = gather(comm, p.volume0)
        if pw is not None:
            pw.write(float(result.step), p, extra={"tau22": p.tau[:, 1, 1]})
            u.x.array[:] = prob.forms.Ug.x.array
            mw.write(float(result.step), [u])
        if comm.rank == 0:
            stretch = 1.0 + result.step * args.du / args.edge
            q25, q75 = np.percentile(tau22, [25, 75])
            steps.append(
                {
                    "step": result.step,
                    "stretch": stretch,
                    "tau22_mean": float(tau22.mean()),
                    "tau22_min": float(tau22.min()),
                    "tau22_max": float(tau22.max()),
                    "tau22_q25": float(q25),
                    "tau22_q75": float(q75),
                    "tau22_weighted": float(v0 @ tau22 / v0.sum()),
                    "tau22_analytical": float(analytical_tau22(np.array(stretch))),
                    "reaction_top": float(result.reactions["top"][1]),
                    "newton_iterations": int(result.iterations),
                    "cuts": int(result.cuts),
                    "residuals": [float(r) for r in result.residuals],
                }
            )
        k = args.checkpoint_every
        if checkpoints is not None and (result.step % k == 0 or result.step == args.steps):
            prob.checkpoint(checkpoints, user_data={"steps": steps} if comm.rank == 0 else None)

    try:
        prob.solve(args.steps - prob.step_index, callback=record, progress=progress)
    except (ConvergenceError, LostParticlesError) as err:
        failed = getattr(err, "step", prob.step_index + 1)
        failure = f"{formulation}/{rule}: {err}"
        if comm.rank == 0:
            print(failure, flush=True)
    snapshots["end"] = (
        child_grid(prob),
        gather(comm, prob.particles.x),
        gather(comm, prob.particles.tau[:, 1, 1]),
    )
    for w in (pw, mw):
        if w is not None:
            w.close()
    if comm.rank != 0:
        return {}, {}
    mean = np.array([s["tau22_mean"] for s in steps])
    ref = np.array([s["tau22_analytical"] for s in steps])
    plastic = np.array([s["stretch"] > stretch_yield for s in steps], dtype=bool)
    rel = np.abs(mean - ref) / np.abs(ref) if steps else np.array([])
    stats = {
        "steps": steps,
        "max_rel_error_mean": float(rel.max()) if rel.size else None,
        "max_rel_error_mean_plastic": float(rel[plastic].max()) if plastic.any() else None,
        "spread": [s["tau22_max"] - s["tau22_min"] for s in steps],
        "converged_steps": len(steps),
        "failed_at_step": failed,
        "failure": failure,
        "num_particles": int(snapshots["start"][1].shape[0]),
    }
    return stats, snapshots


# %% [markdown]
# ## The runs
#
# Both formulations with the main rule (with XDMF output and a progress bar),
# then the comparison of rules without output. The comparison runs on rank 0
# alone (``MPI.COMM_SELF``): five cells need no parallelism, and some of these
# rules invert children during Newton, a failure that the solver does not yet
# agree on across ranks.

# %%
t0 = time.perf_counter()
occ = occupancy(make_particles(create_five_tet_cube(comm, edge=args.edge), args.rule))
results, snaps = {}, {}
for form in formulations:
    try:
        results[form], snaps[form] = run(form, args.rule, write=True, progress=not args.no_progress)
    except CheckpointError as err:  # nothing of the checkpoint is changed
        fail(f"--restart: {err}", {"parameters": parameters(), "formulations": results})

comparison = {}
for rule in compare_rules:
    if rule == args.rule or comm.rank != 0:
        continue
    comparison[rule] = {}
    for form in formulations:
        stats, _ = run(form, rule, comm=MPI.COMM_SELF)
        comparison[rule][form] = {
            "max_rel_error_mean": stats["max_rel_error_mean"],
            "max_spread": max(stats["spread"]) if stats["spread"] else None,
            "final_mean": stats["steps"][-1]["tau22_mean"] if stats["steps"] else None,
            "converged_steps": stats["converged_steps"],
        }
elapsed = time.perf_counter() - t0

# %% [markdown]
# ## The paper's claim
#
# Fig. 4 of the paper shows, for both formulations, τ₂₂ at all particles with
# its mean, range and quartiles; the text says the mean agrees with the
# analytical solution and F̄ scatters less. The demo checks both statements at
# every plastic step (stretch beyond λ_y) on the steps both formulations
# completed, and records the outcome as measured.

# %%
claim = None
if comm.rank == 0 and len(formulations) == 2:
    sF, sB = results["F"]["steps"], results["Fbar"]["steps"]
    n = min(len(sF), len(sB))
    plastic = [k for k in range(n) if sF[k]["stretch"] > stretch_yield]
    spreadF = np.array([results["F"]["spread"][k] for k in plastic])
    spreadB = np.array([results["Fbar"]["spread"][k] for k in plastic])

    def within(steps):
        return all(
            abs(steps[k]["tau22_mean"] - steps[k]["tau22_analytical"])
            <= 0.01 * steps[k]["tau22_analytical"]
            for k in plastic
        )

    claim = {
        "plastic_steps": [sF[k]["step"] for k in plastic],
        "fbar_spread_smaller": bool(plastic) and bool(np.all(spreadB < spreadF)),
        "fbar_spread_smaller_steps": [
            sF[k]["step"] for k, a, b in zip(plastic, spreadF, spreadB, strict=True) if b < a
        ],
        "mean_within_1pct": {"F": within(sF), "Fbar": within(sB)},
    }

# %% [markdown]
# ## What the numbers say (defaults, measured)
#
# * ``child-centroid``, ``paper11-split`` and ``degree-6``: every particle on the
#   analytical curve to ~2e-10 (the Newton tolerance), for F and F̄, through all
#   steps; the homogeneous state is a discrete equilibrium.
# * ``paper11``: the tie-break puts the 11 points in the children as
#   1, 1, 1, 1 (corners), 5, 1, 1, 0 (inner), so the inner children carry
#   5/11, 1/11, 1/11 and 0 of the parent's volume instead of 1/8 each. The
#   field is inhomogeneous from step 1 (mean τ₂₂ 165 against 182 with F, 9 %
#   low). After yield the inhomogeneity grows into a localised band (the
#   softening described above): some children stretch far more than the
#   average, others unload (at step 20, J between 0.61 and 12.0 with F and
#   between 0.91 and 1.82 with F̄, against 1.63 homogeneous), and the mean
#   of τ₂₂ settles about 42 % (F) and 62–65 % (F̄) below τ_y. Newton still
#   converges (4–6 solves per step, no cuts) as far as it was run (60 steps).
# * The paper's claim: F̄'s spread is smaller than F's at every plastic step
#   (e.g. 591 against 908 at step 10) — holds; "the mean agrees with the
#   analytical solution" (within 1 %) — does not hold for either formulation,
#   and F̄'s mean is further off than F's. The volume-weighted mean
#   (``tau22_weighted``) equals the reaction force times the current height
#   over the initial volume to round-off, so the low mean is the structure's
#   true (softened) response, not an averaging artefact.
# * Other rules with unequal child shares (``xg-3``, ``xg-4``) behave like
#   ``paper11``. So the scatter is decided by how the particle volumes fall
#   into the children — for ``paper11`` by a tie-break on child boundaries —
#   not by the number of particles; the paper's positions with their ties
#   shared out (``paper11-split``) are exact. Numerical experiments with
#   weights on the child centroids show that the homogeneous state is exact
#   when the 4 corner children carry equal volumes and each pair of opposite
#   inner children (the two sharing only the cut diagonal) carry equal volumes,
#   which ``paper11`` (5 and 1, 1 and 0) violates; ``degree-6``
#   (corners 1.24, inner children 0.76 times their own volume) is an example.

# %% [markdown]
# ## Summary and Fig. 4
#
# Fig. 4 of the paper: for each formulation the range (light), the quartiles
# (dark), the mean (line) and the analytical curve (black).


# %%
def fmt(value, spec: str) -> str:
    """``value`` formatted with ``spec``, or "n/a" for a missing value (no converged step)."""
    return "n/a" if value is None else format(value, spec)


# A run of the main rule that failed makes the demo fail (after its summary and plots).
failures = comm.bcast(
    [r["failure"] for r in results.values() if r["failure"]] if comm.rank == 0 else None, root=0
)
if comm.rank == 0:
    summary = {
        "parameters": {**parameters(), "tau_y": tau_y, "stretch_yield": stretch_yield},
        "children_occupancy": occ,
        "formulations": results,
        "paper_claim": claim,
        "rule_comparison": comparison,
        "run_time_s": elapsed,
        "error": failures[0] if failures else None,
        "restarted_from": {f: restarts.get(f) for f in formulations},
        "checkpoints": {
            f: str(args.out / f"checkpoint_{f}") if args.checkpoint_every > 0 else None
            for f in formulations
        },
    }
    write_json(args.out / "summary.json", summary, indent=2)
    for form, r in results.items():
        print(
            f"{form:5s} {args.rule}: {r['converged_steps']} steps, max rel. error of the mean "
            f"{fmt(r['max_rel_error_mean'], '.3e')}, largest spread "
            f"{max(r['spread'] or [0]):.3g}"
        )
    for rule, c in comparison.items():
        for form, v in c.items():
            print(
                f"{form:5s} {rule}: max rel. error of the mean "
                f"{fmt(v['max_rel_error_mean'], '.3e')}, "
                f"largest spread {fmt(v['max_spread'], '.3g')}"
            )
    if claim is not None:
        print(f"paper claim: {claim}")
    print(f"summary: {args.out / 'summary.json'} ({elapsed:.1f} s)")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 4.2), squeeze=False)
    ustep = np.linspace(0.0, args.steps, 400)
    for ax, (form, r) in zip(axes[0], results.items(), strict=True):
        s = r["steps"]
        k = np.array([0] + [d["step"] for d in s])

        def col(key, s=s):
            return np.array([0.0] + [d[key] for d in s])

        ax.fill_between(k, col("tau22_min"), col("tau22_max"), color="C0", alpha=0.2, label="range")
        ax.fill_between(
            k, col("tau22_q25"), col("tau22_q75"), color="C0", alpha=0.45, label="quartiles"
        )
        ax.plot(k, col("tau22_mean"), "o-", color="C0", ms=3, label="mean")
        ax.plot(
            ustep, analytical_tau22(1.0 + ustep * args.du / args.edge), "k--", label="analytical"
        )
        ax.set_title(f"{'F̄-patch' if form == 'Fbar' else 'F (unmodified)'}, rule {args.rule}")
        ax.set_xlabel("load step")
        ax.set_ylabel("τ₂₂")
        ax.grid(alpha=0.3)
        ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "tau22.png", dpi=130)
    plt.close(fig)

# %% [markdown]
# ## Fig. 3: grid and particles
#
# The 40 children drawn as a wireframe (node positions from ``prob.grid_nodes``,
# connectivity from ``prob.V.dofmap.list`` and ``CHILD_NODES``), the particles as
# points coloured by τ₂₂, at the start and at the last converged step.

# %%
if comm.rank == 0:
    try:
        pyvista = offscreen_pyvista()
        panels = [("start", snaps[formulations[0]]["start"])]
        panels += [
            (f"step {results[f]['converged_steps']}, {f}", snaps[f]["end"]) for f in formulations
        ]
        clim = [min(s[2].min() for _, s in panels), max(s[2].max() for _, s in panels)]
        plotter = pyvista.Plotter(
            off_screen=True, shape=(1, len(panels)), window_size=(420 * len(panels), 520)
        )
        for i, (title, (tets, x, tau22)) in enumerate(panels):
            plotter.subplot(0, i)
            pts = tets.reshape(-1, 3)
            cells = np.hstack(
                [np.full((tets.shape[0], 1), 4), np.arange(pts.shape[0]).reshape(-1, 4)]
            )
            grid = pyvista.UnstructuredGrid(
                cells.ravel(), np.full(tets.shape[0], pyvista.CellType.TETRA), pts
            )
            plotter.add_mesh(grid, style="wireframe", color="grey", line_width=1)
            cloud = pyvista.PolyData(x)
            cloud["tau22"] = tau22
            plotter.add_mesh(
                cloud,
                scalars="tau22",
                clim=clim,
                point_size=9,
                render_points_as_spheres=True,
                cmap="viridis",
            )
            plotter.add_text(title, font_size=10)
            plotter.view_vector((1.0, 0.5, 1.6), viewup=(0.0, 1.0, 0.0))
            plotter.reset_camera()
        plotter.screenshot(args.out / "mesh_particles.png")
        plotter.close()
    except Exception as err:  # no pyvista or no rendering: the run itself is complete
        print(f"mesh_particles.png not written ({type(err).__name__}: {err})")

# %%
if failures:
    fail(failures[0])
