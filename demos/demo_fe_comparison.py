# %% [markdown]
# # MPM against plain finite elements at small strain
#
# A cantilever block [0, L] × [0, 1] × [0, 1], fixed at x = 0, loaded by gravity
# and by a prescribed vertical displacement of its end x = L, with small-strain
# linear elasticity. One load step of the MPM (grid reset, formulation F) is
# compared with DOLFINx's own finite-element solution on the same mesh and the
# same space: the vector P1-iso-P2 space (10 nodes per parent, linear on each of
# its 8 children) with the exact per-child quadrature rule.
#
# **Why they can agree to round-off.** In the MPM the particles *are* the
# quadrature: the stiffness is Σ_p V_p Gᵀ C G over the particles, with G the
# (constant) gradient of the child holding the particle. A rule with one point
# at each child centroid and the child's volume as weight is exact for the
# piecewise-constant integrand, and it is the rule the FE solve uses. The body
# force Σ_p m_p N(x_p) g is exact too: N is linear on each child and the
# centroid rule integrates linear functions exactly.
#
# **Why other particle rules depart.** Any other placement integrates the
# stiffness and the load with an error: a child gets the total volume of the
# particles that happen to lie in it, not its own volume (some children may be
# empty), and the load integrates N with the particles' positions. The same
# happens when particles have moved away from the centroids, as they do in a
# real MPM analysis with a reset grid. The demo measures that departure for a
# few rules and for centroid particles moved by a smooth field (amplitude a
# fraction ``--shift`` of the cell size, zero on the boundary), relocated with
# the walking search and keeping their volumes.
#
# Run: ``python demos/demo_fe_comparison.py`` (also under ``mpiexec -n 2``).
#
# Output in ``--out`` (default ``out/fe_comparison``):
#
# * ``summary.json``: ``parameters``; ``max_rel_difference`` (child-centroid
#   MPM vs FE, ‖Δu_MPM − u_FE‖ / ‖u_FE‖ over all DOFs); ``differences``: the same
#   norm for every other case (``rule:<name>``, ``moved:<shift>``), ``null`` for a
#   case whose solve failed; ``max_displacement_fe`` (largest nodal |u| of the FE
#   solution); ``max_displacement`` per case; ``num_particles`` per case; ``num_lost`` per
#   case (particles closer to the boundary than the step's displacement leave the
#   mesh when the positions are updated; they are dropped, after the solve).
# * ``differences.png``: bar plot of the relative differences (log scale).
# * ``displacements.xdmf``: ``u_fe``, ``u_mpm`` (child centroids) and one
#   ``u_<case>`` per other case, on the mesh of children.
# * ``error`` in summary.json: why the demo failed (a refused argument, or the
#   child-centroid step failing), ``null`` if it did not; a failed demo exits with
#   status 1 and that reason on one line of stderr.

# %%
import argparse
import time
import warnings
from pathlib import Path
from typing import NoReturn

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import ufl

from fenicsx_mpm.boundary import fixed, prescribed_displacement
from fenicsx_mpm.forms import iso_element
from fenicsx_mpm.generation import create_particles, particle_rule
from fenicsx_mpm.io import MeshWriter, check_writable_folder, exit_failed, write_json
from fenicsx_mpm.materials import LinearElastic
from fenicsx_mpm.migration import migrate_particles
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.problem import ConvergenceError, MPMProblem
from fenicsx_mpm.search import create_search
from fenicsx_mpm.subdivision import child_quadrature, locate_child

# %%
parser = argparse.ArgumentParser(
    description="Small-strain MPM step against DOLFINx FE",
    formatter_class=argparse.ArgumentDefaultsHelpFormatter,
)
parser.add_argument("--length", type=float, default=4.0, help="block length L (x)")
parser.add_argument("--n", type=int, nargs=3, default=[8, 2, 2], help="cells per direction")
parser.add_argument("--E", type=float, default=1.0e5, help="Young's modulus")
parser.add_argument("--nu", type=float, default=0.3, help="Poisson's ratio")
parser.add_argument("--rho", type=float, default=1.0, help="density")
parser.add_argument("--g", type=float, nargs=3, default=[0.0, -9.81, 0.0], help="gravity")
parser.add_argument("--tip", type=float, default=-0.01, help="prescribed u_y at x = L")
parser.add_argument(
    "--rules",
    default="paper11,degree-2,xg-3,degree-6",
    help="comma-separated particle rules compared with FE besides child-centroid",
)
parser.add_argument(
    "--shifts",
    default="0.05,0.2",
    help="comma-separated amplitudes (fraction of the cell size) of moved centroid particles",
)
parser.add_argument("--paper", action="store_true", help="finer mesh (16 × 4 × 4)")
parser.add_argument("--out", type=Path, default=Path("out/fe_comparison"))
args = parser.parse_args()
if args.paper:
    args.n = [16, 4, 4]
comm = MPI.COMM_WORLD


# %% [markdown]
# Every argument is checked before any work. A refused argument, or a failed
# child-centroid step (the comparison itself), ends the demo with exit status 1 and one
# line on stderr saying why; ``summary.json`` records it (``error``).


# %%
def parse_list(text: str, kind) -> list:
    """Comma-separated items of ``text`` converted by ``kind`` (blanks skipped)."""
    return [kind(item.strip()) for item in text.split(",") if item.strip()]


def argument_errors() -> list[str]:
    """What is wrong with the arguments, one message per argument naming it."""
    errors = []

    def need(ok: bool, flag: str, what: str, value) -> None:
        if not ok:
            errors.append(f"{flag} must be {what}, got {value!r}")

    need(np.isfinite(args.length) and args.length > 0.0, "--length", "finite and > 0", args.length)
    need(min(args.n) >= 1, "--n", "three counts ≥ 1", args.n)
    need(np.isfinite(args.E) and args.E > 0.0, "--E", "finite and > 0", args.E)
    need(-1.0 < args.nu < 0.5, "--nu", "in (-1, 0.5)", args.nu)
    need(np.isfinite(args.rho) and args.rho > 0.0, "--rho", "finite and > 0", args.rho)
    need(bool(np.all(np.isfinite(args.g))), "--g", "finite", args.g)
    need(bool(np.isfinite(args.tip)), "--tip", "finite", args.tip)
    for rule in parse_list(args.rules, str):
        try:
            particle_rule(rule)
        except ValueError as err:
            errors.append(f"--rules: {err}")
    try:
        shifts = parse_list(args.shifts, float)
        need(all(np.isfinite(shifts)), "--shifts", "finite numbers", args.shifts)
    except ValueError:
        errors.append(f"--shifts must be comma-separated numbers, got {args.shifts!r}")
    return errors


def fail(reason: str, summary: dict | None = None) -> NoReturn:
    """End the demo on every rank: summary.json (if given), one line on stderr, status 1."""
    exit_failed(comm, reason, summary=summary, summary_path=args.out / "summary.json", indent=2)


def parameters() -> dict:
    """The run's parameters as recorded in summary.json."""
    return {
        "length": args.length,
        "cells": args.n,
        "E": args.E,
        "nu": args.nu,
        "rho": args.rho,
        "g": list(args.g),
        "tip": args.tip,
        "ranks": comm.size,
    }


try:
    check_writable_folder(comm, args.out, "--out")
except ValueError as err:
    fail(str(err))  # no summary.json: there is nowhere to write it
if errors := argument_errors():
    fail("; ".join(errors), {"parameters": parameters()})
L = args.length
msh = dolfinx.mesh.create_box(
    comm, [[0.0, 0.0, 0.0], [L, 1.0, 1.0]], args.n, dolfinx.mesh.CellType.tetrahedron
)
fdim = msh.topology.dim - 1
left = dolfinx.mesh.locate_entities_boundary(msh, fdim, lambda x: np.isclose(x[0], 0.0))
right = dolfinx.mesh.locate_entities_boundary(msh, fdim, lambda x: np.isclose(x[0], L))
mat = LinearElastic(E=args.E, nu=args.nu)
g = np.asarray(args.g, dtype=np.float64)

# %% [markdown]
# ## Plain FE in UFL
#
# The iso element with basix's exact rule for it: one point at each child
# centroid, weight 1/48 (``child_quadrature``). Without an explicit rule FFCx
# would use a single point per parent for this element, which is wrong for a
# piecewise-linear basis.

# %%
pts, wts = child_quadrature()
dx = ufl.dx(
    metadata={"quadrature_rule": "custom", "quadrature_points": pts, "quadrature_weights": wts}
)
V = dolfinx.fem.functionspace(msh, iso_element())
u, v = ufl.TrialFunction(V), ufl.TestFunction(V)


def eps(w):
    return ufl.sym(ufl.grad(w))


def sigma(w):
    return mat.lmbda * ufl.tr(eps(w)) * ufl.Identity(3) + 2.0 * mat.mu * eps(w)


a = ufl.inner(sigma(u), eps(v)) * dx
L_form = ufl.inner(dolfinx.fem.Constant(msh, args.rho * g), v) * dx
Vy = V.sub(1)
bcs = [
    dolfinx.fem.dirichletbc(np.zeros(3), dolfinx.fem.locate_dofs_topological(V, fdim, left), V),
    dolfinx.fem.dirichletbc(args.tip, dolfinx.fem.locate_dofs_topological(Vy, fdim, right), Vy),
]
fe = dolfinx.fem.petsc.LinearProblem(
    a,
    L_form,
    bcs=bcs,
    petsc_options_prefix="fe_",
    petsc_options={"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"},
)
u_fe = fe.solve()
u_fe.name = "u_fe"
owned = V.dofmap.index_map.size_local * 3

# %% [markdown]
# ## The same problem as one MPM load step
#
# ``LinearElastic`` makes the solver use linearised kinematics; with the grid
# reset (``mesh_motion="reset"``) one step from the unstressed state is the
# linear problem above, solved by Newton (one solve: the predictor lifts the
# prescribed end displacement, after which the residual is at round-off).


# %%
def mpm_step(particles: ParticleSet) -> tuple[np.ndarray | None, int]:
    """Δu of one MPM step (local DOFs, ``None`` if it failed) and the particles lost."""
    prob = MPMProblem(
        msh,
        particles,
        mat,
        formulation="F",
        mesh_motion="reset",
        gravity=g,
        petsc_options_prefix="mpm_fe_",
        on_lost="drop",
    )
    prob.set_bcs(
        [
            fixed(prob.V, left, name="left"),
            prescribed_displacement(
                prob.V, right, [0.0, args.tip, 0.0], components=[1], name="tip"
            ),
        ]
    )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # lost particles are counted below
            prob.solve_step()
    except (ConvergenceError, RuntimeError) as err:
        if comm.rank == 0:
            print(f"MPM step failed: {err}")
        return None, 0
    lost = comm.allreduce(sum(len(g) for g in prob.lost_gids))
    return prob.last_increment.copy(), lost


def rel_difference(du: np.ndarray | None) -> float | None:
    """‖Δu − u_FE‖ / ‖u_FE‖ over the owned DOFs of all ranks."""
    if du is None:
        return None
    d = du[:owned] - u_fe.x.array[:owned]
    sq = comm.allreduce(np.array([d @ d, u_fe.x.array[:owned] @ u_fe.x.array[:owned]]))
    return float(np.sqrt(sq[0] / sq[1]))


def max_displacement(du: np.ndarray | None) -> float | None:
    """Largest nodal displacement magnitude over all ranks."""
    if du is None:
        return None
    m = np.linalg.norm(du[:owned].reshape(-1, 3), axis=1).max(initial=0.0)
    return float(comm.allreduce(m, op=MPI.MAX))


# %% [markdown]
# ## Moved particles
#
# Start from the centroid particles and move them by the smooth field
# s(x) = a h sin(πx/L) sin(πy) sin(πz) (1, 0.7, −0.5), zero on the boundary so
# no particle leaves the block; h is the cell size along x. The walking search
# finds their new cells and reference coordinates (starting from their old
# cells), particles are sent to the ranks owning those cells, and the child of
# each is recomputed. Volumes and masses are kept: the rule now has the same
# weights at other points.


# %%
def moved_particles(shift: float) -> ParticleSet:
    p = create_particles(msh, "child-centroid", density=args.rho)
    h = L / args.n[0]
    x = p.x
    bump = np.sin(np.pi * x[:, 0] / L) * np.sin(np.pi * x[:, 1]) * np.sin(np.pi * x[:, 2])
    p.x = x + shift * h * bump[:, None] * np.array([1.0, 0.7, -0.5])
    result = create_search(msh).locate(p.x, p.cell)
    p = migrate_particles(msh, p, result)
    p.child = locate_child(p.xi).astype(np.int32)
    return p


# %% [markdown]
# ## The runs

# %%
t0 = time.perf_counter()
cases: dict[str, ParticleSet] = {
    "child-centroid": create_particles(msh, "child-centroid", density=args.rho)
}
for rule in parse_list(args.rules, str):
    cases[f"rule:{rule}"] = create_particles(msh, rule, density=args.rho)
for s in parse_list(args.shifts, float):
    cases[f"moved:{s:g}"] = moved_particles(s)

increments, differences, tips, counts, lost = {}, {}, {}, {}, {}
for name, particles in cases.items():
    counts[name] = comm.allreduce(len(particles))
    increments[name], lost[name] = mpm_step(particles)
    differences[name] = rel_difference(increments[name])
    tips[name] = max_displacement(increments[name])
elapsed = time.perf_counter() - t0

# %% [markdown]
# ## What the numbers say (defaults, measured)
#
# Child centroids: 1.6e-13 from FE (the same serially and on 2 ranks). The
# other rules: 3.8e-2 (``paper11``: the tie-break leaves one inner child of each
# parent empty and gives another 5/11 of the parent), 9.4e-3 (``degree-2``:
# only the 4 corner children hold points, the inner octahedron has no
# stiffness of its own), 5.9e-3 (``xg-3``), 5.0e-3 (``degree-6``: all children
# filled, with 1.24 and 0.76 times their volume). Centroid particles moved by
# 5 % and 20 % of a cell: 7.3e-4 and 3.6e-3 — small moves, small errors, but
# never round-off. On the 16 × 4 × 4 mesh (``--paper``) the rule errors roughly
# halve: they are quadrature errors of the stiffness, which shrink with h.

# %% [markdown]
# ## Output
#
# The displacements on the mesh of children (the iso space is written exactly),
# the summary and a bar plot.

# %%
functions = [u_fe]
for name, du in increments.items():
    if du is None:
        continue
    f = dolfinx.fem.Function(V, name="u_mpm" if name == "child-centroid" else f"u_{name}")
    f.x.array[:] = du
    functions.append(f)
with MeshWriter(args.out / "displacements.xdmf", msh) as writer:
    writer.write(0.0, functions)

max_rel = differences.pop("child-centroid")
max_fe = max_displacement(u_fe.x.array)
if comm.rank == 0:
    summary = {
        "parameters": parameters(),
        "max_rel_difference": max_rel,
        "differences": differences,
        "max_displacement_fe": max_fe,
        "max_displacement": tips,
        "num_particles": counts,
        "num_lost": lost,
        "run_time_s": elapsed,
        "error": None if max_rel is not None else "the child-centroid MPM step failed",
    }
    write_json(args.out / "summary.json", summary, indent=2)
    print(
        "child-centroid MPM vs FE: max rel. difference "
        f"{'failed' if max_rel is None else f'{max_rel:.3e}'}"
    )
    for name, d in differences.items():
        print(f"{name:18s} vs FE: {'failed' if d is None else f'{d:.3e}'}")
    print(f"summary: {args.out / 'summary.json'} ({elapsed:.1f} s)")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ["child-centroid", *differences]
    values = [max_rel, *differences.values()]
    fig, ax = plt.subplots(figsize=(7, 3.8))
    bars = [1e-17 if d is None else max(d, 1e-17) for d in values]
    ax.bar(range(len(names)), bars, color=["C2"] + ["C0"] * (len(names) - 1))
    for k, d in enumerate(values):
        ax.text(k, bars[k] * 1.5, "failed" if d is None else f"{d:.1e}", ha="center", fontsize=8)
    ax.set_yscale("log")
    ax.set_xticks(range(len(names)), names, rotation=25, ha="right")
    ax.set_ylabel("‖Δu_MPM − u_FE‖ / ‖u_FE‖")
    ax.set_title("One small-strain MPM step against DOLFINx FE")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out / "differences.png", dpi=130)
    plt.close(fig)

# %%
if max_rel is None:
    fail("the child-centroid MPM step failed (see the output above)")
