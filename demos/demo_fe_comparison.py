# %% [markdown]
# # MPM against plain finite elements at small strain
#
# A cantilever block [0, L] × [0, 1] × [0, 1], fixed at x = 0, loaded by gravity and by a
# prescribed vertical displacement of its end x = L, with small-strain linear elasticity.
# One load step of the MPM (grid reset, formulation F) is compared with DOLFINx's own
# finite-element solution on the same mesh and the same space: the vector P1-iso-P2 space
# (10 nodes per parent, linear on each of its 8 children) with the exact per-child
# quadrature rule.
#
# **Why they can agree to round-off.** In the MPM the particles *are* the quadrature: the
# stiffness is Σ_p V_p Gᵀ C G over the particles, with G the (constant) gradient of the
# child holding the particle. One point at each child centroid with the child's volume as
# weight is exact for the piecewise-constant integrand, and it is the rule the FE solve
# uses. The body force Σ_p m_p N(x_p) g is exact too: N is linear on each child and the
# centroid rule integrates linear functions exactly.
#
# **Why other particle rules depart.** Any other placement integrates the stiffness and the
# load with an error: a child gets the total volume of the particles that happen to lie in
# it, not its own volume, and the load integrates N at the particles' positions. The same
# happens once particles have moved away from the centroids, as in a real MPM analysis with
# a reset grid. The demo measures that departure for the rules of ``--rules`` and for
# centroid particles moved by a smooth field (amplitude a fraction ``--shifts`` of the cell
# size, zero on the boundary), relocated with the walking search and keeping their volumes.
# The scene is ``fenicsx_mpm.scenes.fe_comparison``; the measured numbers are in the report.
#
# Run: ``python demos/demo_fe_comparison.py`` (also under ``mpiexec -n 2``). Output in
# ``--out`` (default ``out/fe_comparison``):
#
# * ``summary.json``: ``parameters``; ``max_rel_difference`` (child-centroid MPM vs FE,
#   ‖Δu_MPM − u_FE‖ / ‖u_FE‖ over all DOFs); ``differences``: the same norm for every other
#   case (``rule:<name>``, ``moved:<shift>``), ``null`` for a case whose solve failed;
#   ``max_displacement_fe`` (largest nodal |u| of the FE solution); ``max_displacement``,
#   ``num_particles`` and ``num_lost`` per case (particles closer to the boundary than the
#   step's displacement leave the mesh when the positions are updated and are dropped,
#   after the solve); ``run_time_s``; ``error``: why the demo failed (a refused argument,
#   or the child-centroid step failing), ``null`` if it did not; a failed demo exits with
#   status 1 and that reason on one line of stderr.
# * ``differences.png``: bar plot of the relative differences (log scale).
# * ``displacements.xdmf``: ``u_fe``, ``u_mpm`` (child centroids) and one ``u_<case>`` per
#   other case, on the mesh of children.

# %%
import argparse
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx.fem

from fenicsx_mpm.demo_cli import ArgumentErrors, DemoRun
from fenicsx_mpm.io import MeshWriter, write_json
from fenicsx_mpm.materials import LinearElastic
from fenicsx_mpm.scenes.fe_comparison import Cantilever, compare

# %%
parser = argparse.ArgumentParser(
    description="Small-strain MPM step against DOLFINx FE",
    formatter_class=argparse.ArgumentDefaultsHelpFormatter,
)
add = parser.add_argument
add("--length", type=float, default=4.0, help="block length L (x)")
add("--n", type=int, nargs=3, default=[8, 2, 2], help="cells per direction")
add("--E", type=float, default=1.0e5, help="Young's modulus")
add("--nu", type=float, default=0.3, help="Poisson's ratio")
add("--rho", type=float, default=1.0, help="density")
add("--g", type=float, nargs=3, default=[0.0, -9.81, 0.0], help="gravity")
add("--tip", type=float, default=-0.01, help="prescribed u_y at x = L")
add(
    "--rules",
    default="paper11,degree-2,xg-3,degree-6",
    help="comma-separated particle rules compared with FE besides child-centroid",
)
add(
    "--shifts",
    default="0.05,0.2",
    help="comma-separated amplitudes (fraction of the cell size) of moved centroid particles",
)
add("--paper", action="store_true", help="finer mesh (16 × 4 × 4)")
add("--out", type=Path, default=Path("out/fe_comparison"))
args = parser.parse_args()
if args.paper:
    args.n = [16, 4, 4]
comm = MPI.COMM_WORLD
run = DemoRun(comm, args.out, indent=2)

# %% [markdown]
# Every argument is checked before any work. A refused argument, or a failed child-centroid
# step (the comparison itself), ends the demo with exit status 1 and one line on stderr
# saying why; ``summary.json`` records it (``error``).


# %%
def parse_list(text: str, kind) -> list:
    """Comma-separated items of ``text`` converted by ``kind`` (blanks skipped)."""
    return [kind(item.strip()) for item in text.split(",") if item.strip()]


parameters = {"length": args.length, "cells": args.n, "E": args.E, "nu": args.nu}
parameters |= {"rho": args.rho, "g": list(args.g), "tip": args.tip, "ranks": comm.size}
errors = ArgumentErrors()
errors.positive("--length", args.length)
errors.need(min(args.n) >= 1, "--n", "three counts ≥ 1", args.n)
errors.positive("--E", args.E)
errors.need(-1.0 < args.nu < 0.5, "--nu", "in (-1, 0.5)", args.nu)
errors.positive("--rho", args.rho)
errors.need(bool(np.all(np.isfinite(args.g))), "--g", "finite", args.g)
errors.need(bool(np.isfinite(args.tip)), "--tip", "finite", args.tip)
for rule in parse_list(args.rules, str):
    errors.rule("--rules", rule)
try:
    errors.need(
        all(np.isfinite(parse_list(args.shifts, float))), "--shifts", "finite numbers", args.shifts
    )
except ValueError:
    errors.append(f"--shifts must be comma-separated numbers, got {args.shifts!r}")
run.check_input(errors, lambda reason: {"parameters": parameters})

# %% [markdown]
# ## The FE solution and one MPM step per case
#
# ``Cantilever`` solves the block with DOLFINx FE (UFL forms in the iso space, the exact
# per-child rule, MUMPS) and as one MPM step with any particles (``LinearElastic``:
# linearised kinematics; one Newton solve from the unstressed state).

# %%
t0 = time.perf_counter()
material = LinearElastic(E=args.E, nu=args.nu)
scene = Cantilever(comm, args.length, args.n, material, args.rho, args.g, args.tip)
cases = compare(scene, parse_list(args.rules, str), parse_list(args.shifts, float))
elapsed = time.perf_counter() - t0

# %% [markdown]
# ## Output
#
# The displacements on the mesh of children (the iso space is written exactly), the summary
# and a bar plot.

# %%
functions = [scene.u_fe]
for name, du in cases["increments"].items():
    if du is not None:
        f = dolfinx.fem.Function(scene.V, name="u_mpm" if name == "child-centroid" else f"u_{name}")
        f.x.array[:] = du
        functions.append(f)
with MeshWriter(args.out / "displacements.xdmf", scene.msh) as writer:
    writer.write(0.0, functions)

differences = cases["differences"]
max_rel = differences.pop("child-centroid")
max_fe = scene.max_displacement(scene.u_fe.x.array)
if comm.rank == 0:
    summary = {
        "parameters": parameters,
        "max_rel_difference": max_rel,
        "differences": differences,
        "max_displacement_fe": max_fe,
        "max_displacement": cases["max_displacement"],
        "num_particles": cases["num_particles"],
        "num_lost": cases["num_lost"],
        "run_time_s": elapsed,
        "error": None if max_rel is not None else "the child-centroid MPM step failed",
    }
    write_json(args.out / "summary.json", summary, indent=2)
    for name, d in {"child-centroid": max_rel, **differences}.items():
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
    ax.set(ylabel="‖Δu_MPM − u_FE‖ / ‖u_FE‖", title="One small-strain MPM step against DOLFINx FE")
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(args.out / "differences.png", dpi=130)
    plt.close(fig)

# %%
if max_rel is None:
    run.fail("the child-centroid MPM step failed (see the output above)")
