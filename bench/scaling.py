"""Cost of an F̄ load step against problem size, beside a plain DOLFINx FE solve.

One F̄ stretch step (unit cube of n³ × 6 P2 parents, one particle at each child centroid,
rollers on x = 0, y = 0, z = 0, the top moved by 1 % of the edge, the grid following the
body; Hencky–von Mises with E = 1e3, ν = 0.3, ρ_y = 400, elastic) per size. In the same
process, the natural baseline: a plain DOLFINx FE solve of small-strain elasticity on the
same vector P1-iso-P2 space and mesh, with the same per-child rule and the same solver
(matrix and vector assembly, KSP set-up and solve). Each size runs in a subprocess of its
own, so its peak RSS is its own. Reported per size: time per Newton solve and its split
(``prob.timings``), KSP iterations, the FE solve's time and the ratio of the two, peak
RSS; over the sizes, the log–log slope of each against the number of particles.

Wall-clock times on a shared machine: read the ratios and slopes, measured side by side.

    python bench/scaling.py --quick --out out/scaling_quick.json            # 10 k – 83 k
    python bench/scaling.py --out out/scaling.json                          # 10 k – 1 M
    python bench/scaling.py --solver direct --sizes 6 9 12 --out out/scaling_direct.json
"""

import argparse
import datetime
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

import dolfinx
import dolfinx.fem.petsc
import ufl

from fenicsx_mpm import HenckyVonMises, MPMProblem, create_particles, fixed, prescribed_displacement
from fenicsx_mpm.forms import iso_element
from fenicsx_mpm.linear_solver import DEFAULT_PETSC_OPTIONS, ITERATIVE_PETSC_OPTIONS
from fenicsx_mpm.subdivision import child_quadrature

SOLVERS = {"direct": DEFAULT_PETSC_OPTIONS, "iterative": ITERATIVE_PETSC_OPTIONS}
E, NU, RHO_Y = 1e3, 0.3, 400.0


def _facets(msh, where):
    return dolfinx.mesh.locate_entities_boundary(msh, 2, where)


def _rigid_body_modes(V):
    x = V.tabulate_dof_coordinates()[:, :3]
    imap = V.dofmap.index_map
    n = imap.size_local
    modes = []
    basis = np.zeros((6, n, 3))
    for k in range(3):
        basis[k, :, k] = 1.0
    basis[3, :, 1], basis[3, :, 2] = -x[:n, 2], x[:n, 1]
    basis[4, :, 2], basis[4, :, 0] = -x[:n, 0], x[:n, 2]
    basis[5, :, 0], basis[5, :, 1] = -x[:n, 1], x[:n, 0]
    for b in basis:
        v = dolfinx.la.vector(imap, 3)
        v.array[: 3 * n] = b.ravel()
        modes.append(v)
    dolfinx.la.orthonormalize(modes)
    return PETSc.NullSpace().create(vectors=[dolfinx.la.petsc.create_vector_wrap(v) for v in modes])


def plain_fe_solve(msh, options: dict, top_displacement: float) -> dict:
    """Assemble and solve small-strain elasticity on the iso space; seconds by part."""
    V = dolfinx.fem.functionspace(msh, iso_element())
    pts, wts = child_quadrature()
    dx = ufl.dx(
        metadata={"quadrature_rule": "custom", "quadrature_points": pts, "quadrature_weights": wts}
    )
    mu, lmbda = E / (2 * (1 + NU)), E * NU / ((1 + NU) * (1 - 2 * NU))
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)

    def eps(w):
        return ufl.sym(ufl.grad(w))

    a = dolfinx.fem.form(
        ufl.inner(2 * mu * eps(u) + lmbda * ufl.tr(eps(u)) * ufl.Identity(3), eps(v)) * dx
    )
    zero = dolfinx.fem.Constant(msh, np.zeros(3))
    L = dolfinx.fem.form(ufl.inner(zero, v) * dx)
    bcs = []
    for c, where in enumerate(
        [
            lambda x: np.isclose(x[0], 0),
            lambda x: np.isclose(x[1], 0),
            lambda x: np.isclose(x[2], 0),
        ]
    ):
        dofs = dolfinx.fem.locate_dofs_topological(V.sub(c), 2, _facets(msh, where))
        bcs.append(dolfinx.fem.dirichletbc(0.0, dofs, V.sub(c)))
    top = dolfinx.fem.locate_dofs_topological(
        V.sub(1), 2, _facets(msh, lambda x: np.isclose(x[1], 1))
    )
    bcs.append(dolfinx.fem.dirichletbc(top_displacement, top, V.sub(1)))
    A = dolfinx.fem.petsc.create_matrix(a)
    b = dolfinx.fem.petsc.create_vector(V)
    uh = dolfinx.fem.Function(V)
    best = None
    for _ in range(2):  # the first repeat warms caches up
        t = {}
        start = time.perf_counter()
        A.zeroEntries()
        dolfinx.fem.petsc.assemble_matrix(A, a, bcs=bcs)
        A.assemble()
        t["matrix_assembly"] = time.perf_counter() - start
        start = time.perf_counter()
        with b.localForm() as bl:
            bl.set(0.0)
        dolfinx.fem.petsc.assemble_vector(b, L)
        dolfinx.fem.petsc.apply_lifting(b, [a], bcs=[bcs])
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(b, bcs)
        t["vector_assembly"] = time.perf_counter() - start
        start = time.perf_counter()
        ksp = PETSc.KSP().create(msh.comm)
        ksp.setOptionsPrefix("fe_")
        db = PETSc.Options()
        for k, val in options.items():
            db[f"fe_{k}"] = val
        ksp.setFromOptions()
        if options.get("pc_type") == "gamg":
            A.setNearNullSpace(_rigid_body_modes(V))
        ksp.setOperators(A)
        ksp.solve(b, uh.x.petsc_vec)
        t["ksp"] = time.perf_counter() - start
        t["ksp_iterations"] = ksp.getIterationNumber()
        t["total"] = t["matrix_assembly"] + t["vector_assembly"] + t["ksp"]
        ksp.destroy()
        best = t if best is None or t["total"] < best["total"] else best
    return best


def one_size(n: int, solver: str) -> dict:
    comm = MPI.COMM_WORLD
    msh = dolfinx.mesh.create_unit_cube(comm, n, n, n, dolfinx.mesh.CellType.tetrahedron)
    particles = create_particles(msh, "child-centroid")
    options = SOLVERS[solver]
    prob = MPMProblem(
        msh,
        particles,
        HenckyVonMises(E=E, nu=NU, rho_y=RHO_Y),
        formulation="Fbar",
        mesh_motion="follow",
        petsc_options=options,
        petsc_options_prefix="scaling_",
    )
    V = prob.V
    du = 0.01
    prob.set_bcs(
        [
            fixed(V, _facets(msh, lambda x: np.isclose(x[0], 0)), components=[0], name="x0"),
            fixed(V, _facets(msh, lambda x: np.isclose(x[1], 0)), components=[1], name="y0"),
            fixed(V, _facets(msh, lambda x: np.isclose(x[2], 0)), components=[2], name="z0"),
            prescribed_displacement(
                V, _facets(msh, lambda x: np.isclose(x[1], 1)), [0, du, 0], components=[1],
                name="top",
            ),
        ]
    )  # fmt: skip
    prob.solve_step()  # warm-up: compiles kernels and forms
    prob.timings.reset()
    iterations0 = prob.linear_solver.ksp_iterations
    solves0 = prob.linear_solver.solves
    result = prob.solve_step()
    mpm_solves = prob.linear_solver.solves - solves0
    ksp_its = prob.linear_solver.ksp_iterations - iterations0
    fe = plain_fe_solve(msh, options, du)
    per_solve = result.wall_time / max(mpm_solves, 1)
    nparticles = comm.allreduce(len(prob.particles), op=MPI.SUM)
    return {
        "n": n,
        "parents": msh.topology.index_map(3).size_global,
        "particles": nparticles,
        "dofs": 3 * V.dofmap.index_map.size_global,
        "solver": solver,
        "newton_solves": mpm_solves,
        "residual_evaluations": result.evaluations,
        "step_s": result.wall_time,
        "per_solve_s": per_solve,
        "per_solve_parts_s": {k: v / max(mpm_solves, 1) for k, v in prob.timings.items()},
        "ksp_iterations_per_solve": ksp_its / max(mpm_solves, 1),
        "fe_solve": fe,
        "mpm_solve_over_fe_solve": per_solve / fe["total"],
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
    }


def slope(x, y) -> float:
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="sizes 6, 9, 12 (10 k – 83 k)")
    parser.add_argument("--sizes", type=int, nargs="*", help="cube divisions n (6 n³ parents)")
    parser.add_argument("--solver", choices=sorted(SOLVERS), default="iterative")
    parser.add_argument("--one", type=int, help=argparse.SUPPRESS)  # one size, JSON to stdout
    parser.add_argument("--out", type=Path, default=Path("out/scaling.json"))
    args = parser.parse_args()
    if args.one is not None:
        print("RESULT " + json.dumps(one_size(args.one, args.solver)), flush=True)
        return
    sizes = args.sizes or ([6, 9, 12] if args.quick else [6, 9, 12, 18, 24, 27])
    rows = []
    for n in sizes:
        cmd = [sys.executable, __file__, "--one", str(n), "--solver", args.solver]
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
        if proc.returncode != 0 or not line:
            print(proc.stdout[-2000:], proc.stderr[-2000:], file=sys.stderr)
            raise SystemExit(f"size {n} failed")
        row = json.loads(line[0][7:])
        rows.append(row)
        print(
            f"n={n:3d} particles {row['particles']:8d} dofs {row['dofs']:8d}: "
            f"MPM {row['per_solve_s']:.3f} s/solve ({row['newton_solves']} solves, "
            f"{row['ksp_iterations_per_solve']:.0f} KSP its), "
            f"FE {row['fe_solve']['total']:.3f} s "
            f"({row['fe_solve']['ksp_iterations']} its), "
            f"ratio {row['mpm_solve_over_fe_solve']:.2f}, peak RSS {row['peak_rss_mb']:.0f} MB",
            flush=True,
        )
    particles = [r["particles"] for r in rows]
    slopes = {}
    if len(rows) > 1:
        slopes["mpm_per_solve"] = slope(particles, [r["per_solve_s"] for r in rows])
        slopes["fe_solve"] = slope(particles, [r["fe_solve"]["total"] for r in rows])
        for part in rows[-1]["per_solve_parts_s"]:
            values = [r["per_solve_parts_s"].get(part, 0.0) for r in rows]
            if min(values) > 0:
                slopes[part] = slope(particles, values)
    out = {
        "benchmark": "scaling",
        "command": " ".join(sys.argv),
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "cpu_count": os.cpu_count()},
        "solver": args.solver,
        "options": {k: str(v) for k, v in SOLVERS[args.solver].items()},
        "rows": rows,
        "loglog_slopes_against_particles": slopes,
    }
    print(json.dumps(slopes, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
