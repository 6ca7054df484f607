# %% [markdown]
# # Tutorial: a strip footing on undrained clay
#
# A new problem from nothing: a rigid strip footing of width B pressed into weightless
# undrained clay. Von Mises with c_u = ρ_y/√2 is Tresca in plane strain, so the limit
# pressure is Prandtl's q_u = (2 + π) c_u = 5.14 c_u, for a smooth footing as for a rough
# one. The footing here is **smooth**: only u_y is prescribed under it.
#
# * Plane strain: a slab one element thick with rollers u_z = 0 on both faces.
# * Half model: x = 0 is the footing's centre line (u_x = 0); the footing covers
#   0 ≤ x ≤ b = B/2 of the surface y = 0; the base is fixed, the far side a roller.
# * The box is graded towards the footing's edge (x = b, y = 0), where the stress is
#   singular; ν = 0.49 with F̄ against locking; the grid follows the body (small settlement).
#
# Run: `python demos/tutorial_footing.py` (`--help` for the options). It writes
# `summary.json` (`q_over_cu` per step, `bearing_factor` = the last one) and
# `load_settlement.png` to `--out`.

# %%
import argparse
import json
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx

import fenicsx_mpm as mpm

parser = argparse.ArgumentParser(description="Strip footing on undrained clay (Prandtl)")
parser.add_argument("--h", type=float, default=0.1, help="cell size at the footing's edge / b")
parser.add_argument("--growth", type=float, default=1.25, help="ratio of neighbouring cells")
parser.add_argument("--steps", type=int, default=10, help="load steps")
parser.add_argument("--settlement", type=float, default=0.02, help="final settlement / b")
parser.add_argument("--stiffness", type=float, default=5000.0, help="E / c_u")
parser.add_argument("--out", type=Path, default=Path("out/tutorial_footing"))
args = parser.parse_args()
comm = MPI.COMM_WORLD
b, W, D, c_u = 1.0, 5.0, 4.0, 1.0  # half-width, box width and depth, shear strength

# %% [markdown]
# ## The mesh: a graded box
#
# `dolfinx.mesh.create_box` makes a box of tetrahedra on the unit cube; its vertices are
# then moved onto graded lines: cells of size h at the footing's edge x = b and at the
# surface, each next one 25 % larger. Each cell is a P2 parent, split into 8 children by
# the displacement space.


# %%
def graded(length: float, h: float, ratio: float = 1.25) -> np.ndarray:
    """Points from 0 to ``length``: the first cell about ``h``, each next ``ratio`` times larger."""
    n = max(1, int(np.ceil(np.log(1 + length * (ratio - 1) / h) / np.log(ratio))))
    w = ratio ** np.arange(n)
    return np.concatenate([[0.0], np.cumsum(w) * length / w.sum()])


h = args.h * b
r = args.growth
xs = np.concatenate([b - graded(b, h, r)[::-1], b + graded(W - b, h, r)[1:]])
ys = -graded(D, h, r)[::-1]
t = h  # the slab's thickness
msh = dolfinx.mesh.create_box(
    comm, [[0, 0, 0], [1, 1, 1]], [len(xs) - 1, len(ys) - 1, 1], dolfinx.mesh.CellType.tetrahedron
)
x = msh.geometry.x
x[:, 0] = np.interp(x[:, 0], np.linspace(0, 1, len(xs)), xs)
x[:, 1] = np.interp(x[:, 1], np.linspace(0, 1, len(ys)), ys)
x[:, 2] *= t

# %% [markdown]
# ## Space, boundary conditions, problem
#
# The conditions are built on the displacement space, as in DOLFINx. The footing is a
# prescribed settlement increment per load step on the facets under it; its reaction is
# read from `StepResult.reactions["footing"]`.

# %%
V = mpm.displacement_space(msh)


def facets(where):
    return dolfinx.mesh.locate_entities_boundary(msh, 2, where)


eps = 1e-8
bcs = [
    mpm.fixed(V, facets(lambda x: np.isclose(x[1], -D)), name="base"),
    mpm.fixed(V, facets(lambda x: np.isclose(x[0], W)), components=[0], name="far"),
    mpm.fixed(V, facets(lambda x: np.isclose(x[0], 0.0)), components=[0], name="centre"),
    mpm.fixed(V, facets(lambda x: np.isclose(x[2], 0) | np.isclose(x[2], t)), components=[2]),
    mpm.prescribed_displacement(
        V,
        facets(lambda x: np.isclose(x[1], 0.0) & (x[0] <= b + eps)),
        [0.0, -args.settlement * b / args.steps, 0.0],
        components=[1],
        name="footing",
    ),
]
clay = mpm.HenckyVonMises(E=args.stiffness * c_u, nu=0.49, rho_y=np.sqrt(2.0) * c_u)
particles = mpm.create_particles(msh, "child-centroid")  # one per child, exact volumes
problem = mpm.MPMProblem(msh, particles, clay, V=V, bcs=bcs, mesh_motion="follow")

# %% [markdown]
# ## Load steps
#
# The bearing pressure is the footing's reaction over its (half) area b t.

# %%
settlement, q = [0.0], [0.0]
for _ in range(args.steps):
    r = problem.solve_step()  # Newton, halving the step if it fails
    settlement.append(settlement[-1] + args.settlement / args.steps)
    q.append(-r.reactions["footing"][1] / (b * t * c_u))  # the soil pushes up
    if comm.rank == 0:
        print(f"step {r.step:3d}: settlement {settlement[-1]:.4f} b, q/c_u {q[-1]:.3f}")

# %% [markdown]
# ## Result against Prandtl, and the load–settlement curve

# %%
if comm.rank == 0:
    args.out.mkdir(parents=True, exist_ok=True)
    summary = {
        "h": args.h,
        "growth": args.growth,
        "parents": msh.topology.index_map(3).size_global,
        "settlement_over_b": settlement,
        "q_over_cu": q,
        "bearing_factor": q[-1],
        "prandtl": 2 + np.pi,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1))
    print(f"q/c_u = {q[-1]:.3f} against 2 + π = {2 + np.pi:.3f}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    ax.plot(settlement, q, "o-", ms=3, label=f"MPM, {summary['parents']} parents")
    ax.axhline(2 + np.pi, color="k", ls="--", label="Prandtl (2 + π) c_u")
    ax.set(xlabel="settlement / (B/2)", ylabel="q / c_u")
    ax.legend()
    fig.tight_layout()
    fig.savefig(args.out / "load_settlement.png", dpi=130)

# %% [markdown]
# ## Refinement, and what the test asserts
#
# The bearing factor at a settlement of 0.02 b (E = 5000 c_u: the limit is reached at a
# settlement of a few thousandths of b, so the grid that follows the body barely moves),
# each run on one process of the shared 2-core machine while other runs loaded it (the
# times are wall times under that load):
#
# | h / b at the edge | growth | parents | q / c_u | against 5.14 | time | arguments |
# | --- | --- | --- | --- | --- | --- | --- |
# | 0.2 | 1.25 | 702 | 5.496 | +6.9 % | 71 s | `--h 0.2` |
# | 0.1 | 1.25 | 1 122 | 5.454 | +6.1 % | 117 s | (the defaults) |
# | 0.05 | 1.25 | 1 932 | 5.436 | +5.7 % | 411 s | `--h 0.05` |
# | 0.2 | 1.1 | 1 224 | 5.492 | +6.8 % | 76 s | `--h 0.2 --growth 1.1` |
#
# (`python demos/tutorial_footing.py` with the arguments given.)
#
# A displacement-based solution on coarse tetrahedra is too stiff, so q lies above
# Prandtl's value and falls as the cells at the footing's edge shrink: by 0.042 from
# h = 0.2 b to 0.1 b, by 0.018 from 0.1 b to 0.05 b. Those differences shrink by a
# factor 0.43 per halving, which extrapolates to about 5.42 for ever finer edge cells:
# the edge is not where the remaining 5 % comes from. Nor are the cells away from it:
# growing them by 10 % instead of 25 % (1 224 parents instead of 702) changes q by 0.1 %.
# What holds it above Prandtl's value is not established here; the one diagonal pattern
# of `create_box`'s tetrahedra, which meets the slip lines of Prandtl's mechanism at
# different angles on the two sides of the fan, is a candidate (an unstructured gmsh mesh
# of the same sizes would tell). The curve also keeps a slight rise at the end, 0.3 % over
# the last step.
#
# `tests/test_tutorial.py` runs the h = 0.2 b mesh and accepts 5.14 < q/c_u < 1.10 × 5.14:
# above Prandtl, and within the measured 6.9 % plus a margin.
