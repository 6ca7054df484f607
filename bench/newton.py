"""The Newton loop of the vane shear test against one plain FE solve of the same space.

Runs the vane (the demo's set-up: E = 1e8 Pa, ν = 0.3, ρ_y = √3·10⁴ Pa, one particle at
each child centroid of the soil, the mesh turning with the blade, outer surface fixed,
rollers top and bottom, the blade turned by a prescribed rotation; ``--dtheta`` per step
for the first ``--late-after`` steps, then ``--dtheta-late``) and records, per load step:
Newton solves, residual evaluations (line-search trials included), evaluations per solve,
step cuts, the predictor, the torque and T/T_lim (T_lim = 2π r_v² H c_u), the wall time,
and the time per Newton solve split into the parts of ``MPMProblem.timings`` (setup,
kinematics, constitutive, child_sums, tangent_moduli, residual_assembly,
tangent_assembly (F̄'s condensation included), solve, particle_update, search, migration;
``search`` is inside ``particle_update``) with ``solve`` split further into the free-DOF sub-matrix
refill (``set_operator``) and the KSP itself (``ksp``: setup, i.e. the factorisation or
the GAMG hierarchy, and solve). Averages are taken over the plateau steps: those ending
past ``--plateau-after`` rad (3e-4), where the torque is at its limit (the steps are
listed, with their T/T_lim, in the output).

In the same process, and with the same ranks, mesh and PETSc options, it times the
natural baseline: one plain DOLFINx FE solve of linear elasticity (the soil's E, ν) in
the same vector P1-iso-P2 space with the same exact per-child quadrature and the same
Dirichlet boundaries (outer fixed, u_z = 0 top and bottom, the blade turned by the first
step's rotation): matrix assembly (``assemble_matrix`` with the BCs), vector assembly
(``assemble_vector``, ``apply_lifting``, ``set_bc``), KSP setup (with the rigid-body
near-nullspace for GAMG) and solve, from scratch each time (a new matrix and KSP: the full
LU analysis, where the MPM keeps MUMPS's symbolic analysis within a load step and solves
on the free DOFs only, the constrained ones eliminated). It is timed in 3 repeats before
the MPM runs and 3 after, the first of each a warm-up (JIT compilation is outside every
measurement), and ``fe_solve_s`` is the best of the other repeats. The ratios are

* ``mpm_solve_over_fe_solve``: MPM wall time per Newton solve (step wall time / solves,
  averaged over the plateau steps) over ``fe_solve_s``;
* ``newton_work_over_fe_solve``: the same without the KSP (everything the Newton loop does
  but the KSP's setup and solve) over ``fe_solve_s``;
* ``mpm_ksp_over_fe_ksp``: the MPM's KSP time per solve over the FE solve's KSP setup and
  solve;
* ``mpm_solve_over_fe_solve_side_by_side``: the median over the plateau steps of the
  step's wall time per solve over one FE solve timed right after that step (so both see
  the same machine load; ``--no-interleave`` skips these FE solves).

The MPM's first load step is also compared with the FE solution (``step1_vs_fe_rel_diff``:
the same elastic problem up to finite-strain effects and, for F̄, the patch average).

Run from the top of the source tree::

    python bench/newton.py --quick --out out/newton_quick.json      # layered-small, ~1 min
    mpiexec -n 2 python bench/newton.py --quick --out out/newton_quick_np2.json
    python bench/newton.py --quick --solver both --out out/newton_solvers.json  # MUMPS, GAMG
    python bench/newton.py --out out/newton.json                    # paper scale: layered,
    mpiexec -n 2 python bench/newton.py --out out/newton_np2.json   # 24 steps, F̄ and F
    mpiexec -n 2 python bench/newton.py --large-rotation --out out/newton_large_np2.json

``--large-rotation`` is the large-rotation demo's set-up (``demo_vane_large_rotation.py
--steps schedule``): filled integration, 4 steps of ``--dtheta``, 4 of twice that, then
each 1.5 times the last up to ``--dtheta-max`` (2e-3 rad), to ``--target`` (0.06 rad);
particles cross cells at every step from about 0.01 rad on, and the plateau is taken from
0.02 rad. Each step also records ``particles_crossed``.

Timings are wall-clock seconds (the maximum over ranks) on a possibly shared machine:
other jobs show in them, so only ratios measured within one run are meaningful. The load
average at the start and end is recorded with the machine facts.
"""

import argparse
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
import time
import traceback
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import ufl

from fenicsx_mpm import (
    ConvergenceError,
    HenckyVonMises,
    MPMProblem,
    RigidRotation,
)
from fenicsx_mpm.boundary import rotation_matrix
from fenicsx_mpm.forms import iso_element
from fenicsx_mpm.linear_solver import (
    DEFAULT_PETSC_OPTIONS,
    ITERATIVE_PETSC_OPTIONS,
    NAMED_SOLVERS,
)
from fenicsx_mpm.meshes import VANE_TAGS, load_vane_mesh
from fenicsx_mpm.scenes import vane
from fenicsx_mpm.subdivision import child_quadrature

# The vane of the demo (fenicsx_mpm.scenes.vane): geometry, clay, boundary conditions.
AXIS, CENTRE = vane.AXIS, vane.CENTRE
E, NU, RHO_Y = vane.E, vane.NU, vane.RHO_Y

SOLVERS = {
    "direct": dict(DEFAULT_PETSC_OPTIONS),  # MUMPS in GMRES, factors kept within a step
    "direct_each": NAMED_SOLVERS["direct_each"],  # a MUMPS factorisation at every solve
    "iterative": ITERATIVE_PETSC_OPTIONS,
}
SOLVER_GROUPS = {"both": ["direct", "iterative"], "direct_both": ["direct", "direct_each"]}

# Parts of MPMProblem.timings; "search" is measured inside "particle_update", "step" is
# the whole load step. "set_operator" and "ksp" (this benchmark's) split "solve".
PARTS = (
    "setup",
    "kinematics",
    "constitutive",
    "child_sums",
    "tangent_moduli",
    "residual_assembly",
    "tangent_assembly",
    "solve",
    "particle_update",
    "search",
    "migration",
)
NESTED = {"search", "set_operator", "ksp"}
# The per-step split: the parts, "solve"'s halves, the rest of the step ("other") and
# everything but the KSP ("newton_work").
SPLIT = (*PARTS, "set_operator", "ksp", "other", "newton_work")
TABLE_PARTS = (  # columns of the per-solve split printed per step (ms)
    ("setup", "setup"),
    ("kin", "kinematics"),
    ("const", "constitutive"),
    ("sums", "child_sums"),
    ("moduli", "tangent_moduli"),
    ("res", "residual_assembly"),
    ("tan", "tangent_assembly"),
    ("subK", "set_operator"),
    ("ksp", "ksp"),
    ("upd", "particle_update"),
    ("other", "other"),
)

comm = MPI.COMM_WORLD
rank0 = comm.rank == 0


def log(*a) -> None:
    if rank0:
        print(*a, flush=True)


def rank_max(values: dict) -> dict:
    """The maximum over ranks of each value (wall-clock seconds as the slowest rank saw them)."""
    keys = sorted(values)
    mine = np.array([float(values[k]) for k in keys])
    arr = np.empty_like(mine)
    comm.Allreduce(mine, arr, op=MPI.MAX)
    return dict(zip(keys, arr.tolist(), strict=True))


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--quick", action="store_true", help="layered-small, 8 steps (4 of --dtheta)"
    )
    parser.add_argument(
        "--large-rotation",
        action="store_true",
        help="the large-rotation demo's set-up: filled integration, the hand-built schedule "
        "(4 steps of --dtheta, 4 of twice that, then growing by 1.5 to --dtheta-max) to "
        "--target, particles crossing; the plateau from 0.02 rad",
    )
    parser.add_argument("--target", type=float, default=0.06, help="large rotation: total (rad)")
    parser.add_argument(
        "--dtheta-max", type=float, default=2e-3, help="large rotation: largest step (rad)"
    )
    parser.add_argument(
        "--integration",
        choices=["particles", "filled", "mixed"],
        default=None,
        help="particles (filled with --large-rotation)",
    )
    parser.add_argument("--out", type=Path, default=None, help="JSON file of the results")
    parser.add_argument("--mesh", default=None, help="vane mesh (layered-small / layered)")
    parser.add_argument("--steps", type=int, default=None, help="load steps (8 / 24)")
    parser.add_argument(
        "--late-after", type=int, default=None, help="steps taken with --dtheta (4 / 6)"
    )
    parser.add_argument("--dtheta", type=float, default=5e-5, help="rotation per early step")
    parser.add_argument("--dtheta-late", type=float, default=1e-4, help="rotation per late step")
    parser.add_argument(
        "--plateau-after",
        type=float,
        default=3e-4,
        help="steps ending past this rotation (rad) count as the plateau",
    )
    parser.add_argument("--formulation", choices=["F", "Fbar", "both"], default="both")
    parser.add_argument(
        "--solver",
        choices=[*SOLVERS, *SOLVER_GROUPS],
        default="direct",
        help="direct: MUMPS, its factors kept within a step; direct_each: a factorisation "
        "per solve; iterative: GMRES + GAMG; both: direct and iterative; direct_both: "
        "direct and direct_each",
    )
    parser.add_argument("--predictor", choices=["extrapolated", "linear"], default="extrapolated")
    parser.add_argument(
        "--max-iterations", type=int, default=40, help="Newton iterations per attempt"
    )
    parser.add_argument(
        "--no-interleave",
        action="store_true",
        help="no FE solve after each load step (the side-by-side ratio)",
    )
    parser.add_argument(
        "--fe-repeats", type=int, default=3, help="FE solves per timing block (first: warm-up)"
    )
    args = parser.parse_args()
    if args.large_rotation:
        args.mesh = args.mesh or "layered-small"
        args.integration = args.integration or "filled"
        if args.plateau_after == 3e-4:
            args.plateau_after = 0.02  # particles cross cells at every step from 0.01 rad on
        increments = [args.dtheta] * 4 + [2 * args.dtheta] * 4
        while sum(increments) < args.target * (1 - 1e-12):
            increments.append(min(increments[-1] * 1.5, args.dtheta_max))
        args.steps, args.late_after, args.increments = len(increments), len(increments), increments
    args.integration = args.integration or "particles"
    defaults = ("layered-small", 8, 4) if args.quick else ("layered", 24, 6)
    for name, value in zip(("mesh", "steps", "late_after"), defaults, strict=True):
        if getattr(args, name) is None:
            setattr(args, name, value)
    if args.out is None:
        name = "newton_large" if args.large_rotation else "newton_quick" if args.quick else "newton"
        args.out = Path(f"out/{name}.json")
    if args.steps < 1 or not (args.dtheta > 0 and args.dtheta_late > 0):
        parser.error("--steps must be ≥ 1 and the rotations > 0")
    if args.fe_repeats < 2:
        parser.error("--fe-repeats must be ≥ 2 (the first is a warm-up)")
    return args


def machine_facts() -> dict:
    def git(*cmd):
        try:
            out = subprocess.run(
                ["git", *cmd], capture_output=True, text=True, timeout=10, check=True
            )
            return out.stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return None

    status = git("status", "--porcelain", "--", "fenicsx_mpm")
    return {
        "ranks": comm.size,
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "dolfinx": dolfinx.__version__,
        "petsc": ".".join(str(v) for v in PETSc.Sys.getVersion()),
        "numpy": np.__version__,
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": shlex.join([sys.executable, *sys.argv]),
        "git_commit": git("rev-parse", "HEAD"),
        "package_modified": None if status is None else bool(status),
        "load_average_start": list(os.getloadavg()),
    }


# --------------------------------------------------------------------------- plain FE


def rigid_body_modes(V: dolfinx.fem.FunctionSpace, A: PETSc.Mat) -> PETSc.NullSpace:
    """The six rigid-body modes on the owned DOFs of ``V``, orthonormal across ranks."""
    n = V.dofmap.index_map.size_local
    x = V.tabulate_dof_coordinates()[:n, :3]
    basis = np.zeros((6, n, 3))
    for k in range(3):
        basis[k, :, k] = 1.0
    for k, (i, j) in enumerate([(1, 2), (2, 0), (0, 1)]):  # rotations ω × x
        basis[3 + k, :, i] = -x[:, j]
        basis[3 + k, :, j] = x[:, i]
    basis = basis.reshape(6, -1)
    for k in range(6):  # modified Gram–Schmidt across ranks
        for m in range(k):
            basis[k] -= comm.allreduce(float(basis[k] @ basis[m])) * basis[m]
        basis[k] /= np.sqrt(comm.allreduce(float(basis[k] @ basis[k])))
    modes = []
    for b in basis:
        v = A.createVecLeft()
        v.array[:] = b
        modes.append(v)
    return PETSc.NullSpace().create(vectors=modes, comm=comm)


class PlainFE:
    """Linear elasticity in the MPM's displacement space, on the vane mesh, for timing."""

    def __init__(self, msh, facet_tags, material: HenckyVonMises, dtheta: float):
        self.V = V = dolfinx.fem.functionspace(msh, iso_element())
        pts, wts = child_quadrature()
        dx = ufl.dx(
            domain=msh,
            metadata={
                "quadrature_rule": "custom",
                "quadrature_points": pts,
                "quadrature_weights": wts,
            },
        )
        u, v = ufl.TrialFunction(V), ufl.TestFunction(V)

        def eps(w):
            return ufl.sym(ufl.grad(w))

        def sigma(w):
            return material.lmbda * ufl.tr(eps(w)) * ufl.Identity(3) + 2.0 * material.mu * eps(w)

        zero = dolfinx.fem.Constant(msh, np.zeros(3))
        self.a = dolfinx.fem.form(ufl.inner(sigma(u), eps(v)) * dx)  # compiled here, untimed
        self.L = dolfinx.fem.form(ufl.inner(zero, v) * dx)
        fdim = msh.topology.dim - 1
        msh.topology.create_connectivity(fdim, msh.topology.dim)

        def dofs(space, tag):
            return dolfinx.fem.locate_dofs_topological(space, fdim, facet_tags.find(VANE_TAGS[tag]))

        blade = dolfinx.fem.Function(V)
        R = rotation_matrix(AXIS, dtheta)
        blade.interpolate(lambda x: (R - np.eye(3)) @ (x - CENTRE[:, None]))
        Vz = V.sub(2)
        self.bcs = [
            dolfinx.fem.dirichletbc(np.zeros(3), dofs(V, "outer"), V),
            dolfinx.fem.dirichletbc(0.0, dofs(Vz, "top"), Vz),
            dolfinx.fem.dirichletbc(0.0, dofs(Vz, "bottom"), Vz),
            dolfinx.fem.dirichletbc(blade, dofs(V, "blade")),
        ]
        self.dofs = 3 * V.dofmap.index_map.size_global
        self.solution: np.ndarray | None = None  # owned DOFs of the last solve

    def solve(self, petsc_options: dict | None, prefix: str) -> dict:
        """One FE solve from scratch; the wall time of its parts (max over ranks)."""
        opts = dict(DEFAULT_PETSC_OPTIONS if petsc_options is None else petsc_options)
        t = {}
        comm.barrier()
        start = time.perf_counter()
        A = dolfinx.fem.petsc.assemble_matrix(self.a, bcs=self.bcs)
        A.assemble()
        t["matrix_assembly_s"] = time.perf_counter() - start

        start = time.perf_counter()
        b = dolfinx.fem.petsc.assemble_vector(self.L)
        dolfinx.fem.petsc.apply_lifting(b, [self.a], bcs=[self.bcs])
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        dolfinx.fem.petsc.set_bc(b, self.bcs)
        t["vector_assembly_s"] = time.perf_counter() - start

        start = time.perf_counter()
        ksp = PETSc.KSP().create(comm)
        ksp.setOptionsPrefix(prefix)
        db = PETSc.Options()
        db.prefixPush(prefix)
        for k, v in opts.items():
            db[k] = v
        db.prefixPop()
        ksp.setFromOptions()
        db.prefixPush(prefix)
        for k in opts:
            del db[k]
        db.prefixPop()
        nullspace = None
        if ksp.getPC().getType() == PETSc.PC.Type.GAMG:
            nullspace = rigid_body_modes(self.V, A)
            A.setNearNullSpace(nullspace)
        ksp.setOperators(A)
        ksp.setUp()
        t["ksp_setup_s"] = time.perf_counter() - start

        start = time.perf_counter()
        x = A.createVecRight()
        ksp.solve(b, x)
        t["ksp_solve_s"] = time.perf_counter() - start

        reason, its = ksp.getConvergedReason(), ksp.getIterationNumber()
        self.solution = x.array.copy()
        for obj in (A, b, x, ksp, nullspace):
            if obj is not None:
                obj.destroy()
        t = rank_max(t)
        t["total_s"] = sum(t.values())
        t["ksp_iterations"] = its
        t["ksp_reason"] = reason
        if reason < 0:
            raise RuntimeError(f"plain FE solve failed (PETSc reason {reason})")
        return t


def time_fe(fe: PlainFE, solver: str, repeats: int, label: str) -> list[dict]:
    out = [fe.solve(SOLVERS[solver], f"bench_fe_{solver}_") for _ in range(repeats)]
    log(
        f"plain FE ({solver}, {label}): "
        + ", ".join(f"{r['total_s']:.3f}" for r in out)
        + f" s (first a warm-up), KSP iterations {out[-1]['ksp_iterations']}"
    )
    return out


def fe_summary(fe: PlainFE, before: list[dict], after: list[dict] = ()) -> dict:
    timed = before[1:] + list(after)[1:]
    best = min(timed, key=lambda r: r["total_s"])
    parts = ("matrix_assembly_s", "vector_assembly_s", "ksp_setup_s", "ksp_solve_s")
    return {
        "dofs": fe.dofs,
        "fe_solve_s": best["total_s"],
        "parts": {k: best[k] for k in parts},
        "ksp_s": best["ksp_setup_s"] + best["ksp_solve_s"],
        "ksp_iterations": best["ksp_iterations"],
        "median_s": float(np.median([r["total_s"] for r in timed])),
        "repeats_before": before,
        "repeats_after": after,
    }


# --------------------------------------------------------------------------- MPM


class LinearSolverClock:
    """Times the two halves of the problem's linear solves: sub-matrix refill and KSP.

    Wraps the bound methods of one ``FreeDofSolver`` instance (nothing else changes).
    """

    def __init__(self, solver):
        self.seconds = {"set_operator": 0.0, "ksp": 0.0}
        self.free_dofs = 0
        set_operator, solve = solver.set_operator, solver.solve

        def timed_set_operator(K, is_free, *args, **kwargs):
            start = time.perf_counter()
            try:
                return set_operator(K, is_free, *args, **kwargs)
            finally:
                self.seconds["set_operator"] += time.perf_counter() - start
                self.free_dofs = is_free.getSize()

        def timed_solve(*args, **kwargs):
            start = time.perf_counter()
            try:
                return solve(*args, **kwargs)
            finally:
                self.seconds["ksp"] += time.perf_counter() - start

        solver.set_operator = timed_set_operator
        solver.solve = timed_solve


def snapshot(prob: MPMProblem, clock: LinearSolverClock) -> dict:
    s = {k: prob.timings.get(k, 0.0) for k in (*PARTS, "step")}
    s.update(clock.seconds)
    return s


def run_mpm(mesh, formulation, solver, args, increments, T_lim, fe, fe_u, plain) -> dict:
    msh, cell_tags, facet_tags = mesh
    material = HenckyVonMises(E=E, nu=NU, rho_y=RHO_Y)
    t0 = time.perf_counter()
    particles = vane.soil_particles(msh, cell_tags, "child-centroid")
    num_particles = comm.allreduce(len(particles), op=MPI.SUM)
    rotation = RigidRotation(axis=AXIS, centre=CENTRE, angle_per_step=increments[0])
    prob = MPMProblem(
        msh,
        particles,
        material,
        formulation=formulation,
        mesh_motion=rotation,
        petsc_options=SOLVERS[solver],
        petsc_options_prefix=f"bench_{formulation}_{solver}_",
        max_iterations=args.max_iterations,
        predictor=args.predictor,
        integration=args.integration,
        on_lost="drop",  # counted (none is lost in these runs)
    )
    V = prob.V

    def set_bcs(dtheta: float) -> None:
        vane.set_rotation(prob, facet_tags, dtheta)  # the mesh turns with the blade

    set_bcs(increments[0])
    clock = LinearSolverClock(prob.linear_solver)
    setup_s = comm.allreduce(time.perf_counter() - t0, op=MPI.MAX)
    log(
        f"\n== {formulation}, {solver}, predictor {args.predictor}: {num_particles} particles "
        f"(set-up and form compilation {setup_s:.1f} s)"
    )
    log(
        f"{'step':>4} {'dθ':>7} {'θ':>8} {'T/Tlim':>7} {'pred':>5} {'solves':>6} {'evals':>5} "
        f"{'ev/s':>5} {'cuts':>4} {'wall':>7} {'s/solve':>7} {'FE s':>6} | per solve (ms): "
        + " ".join(f"{h:>6}" for h, _ in TABLE_PARTS)
    )
    steps, failed, step1_diff = [], None, None
    owned = V.dofmap.index_map.size_local * 3
    for step in range(1, args.steps + 1):
        if step > 1 and increments[step - 1] != increments[step - 2]:
            set_bcs(increments[step - 1])
        ksp_its0 = prob.linear_solver.ksp_iterations
        before = snapshot(prob, clock)
        comm.barrier()
        try:
            result = prob.solve_step()
        except ConvergenceError as err:
            failed = f"step {step}: {err}"
            log(f"{formulation}: step {step} failed: {err}")
            break
        after = snapshot(prob, clock)
        seconds = {k: after[k] - before[k] for k in after if k != "step"}
        wall = result.wall_time
        seconds["other"] = wall - sum(v for k, v in seconds.items() if k not in NESTED)
        seconds["newton_work"] = wall - seconds["ksp"]
        seconds = rank_max({k: seconds[k] for k in SPLIT} | {"wall": wall})  # this rank's
        wall = seconds.pop("wall")  # derived parts first, then the slowest rank's of each
        seconds = {k: seconds[k] for k in SPLIT}
        solves = result.solves
        torque = result.torques["blade"]
        rec = {
            "step": step,
            "dtheta": float(increments[step - 1]),
            "rotation": float(prob.motion.angle),
            "torque": torque,
            "torque_over_limit": torque / T_lim,
            "predictor": result.attempts[0].predictor,
            "predictors": [a.predictor for a in result.attempts],
            "solves": solves,
            "iterations": result.iterations,
            "evaluations": result.evaluations,
            "evaluations_per_solve": result.evaluations / max(solves, 1),
            "backtracks": sum(a.backtracks for a in result.attempts),
            "cuts": result.cuts,
            "attempts": len(result.attempts),
            "ksp_iterations": prob.linear_solver.ksp_iterations - ksp_its0,
            "particles_crossed": result.particles_crossed,
            "free_dofs": clock.free_dofs,
            "wall_s": wall,
            "wall_per_solve_s": wall / max(solves, 1),
            "seconds": seconds,
            "per_solve_s": {k: v / max(solves, 1) for k, v in seconds.items()},
            "residuals": result.residuals,
        }
        if plain is not None:  # one FE solve right after the step: the same machine load
            rec["fe_solve_after_s"] = plain.solve(SOLVERS[solver], f"bench_fe_{solver}_")["total_s"]
            rec["wall_per_solve_over_fe"] = rec["wall_per_solve_s"] / rec["fe_solve_after_s"]
        steps.append(rec)
        if step == 1 and fe_u is not None:
            d = prob.last_increment[:owned] - fe_u
            sq = comm.allreduce(np.array([d @ d, fe_u @ fe_u]), op=MPI.SUM)
            step1_diff = float(np.sqrt(sq[0] / sq[1]))
        ps = rec["per_solve_s"]
        log(
            f"{step:4d} {rec['dtheta']:7.1e} {rec['rotation']:8.2e} "
            f"{rec['torque_over_limit']:7.4f} {rec['predictor'][:5]:>5} {solves:6d} "
            f"{rec['evaluations']:5d} {rec['evaluations_per_solve']:5.2f} {rec['cuts']:4d} "
            f"{wall:7.2f} {rec['wall_per_solve_s']:7.3f} {rec.get('fe_solve_after_s', 0.0):6.3f} | "
            + " ".join(f"{1e3 * ps.get(k, 0.0):6.1f}" for _, k in TABLE_PARTS)
        )
    run = {
        "formulation": formulation,
        "solver": solver,
        "predictor": args.predictor,
        "petsc_options": SOLVERS[solver] or DEFAULT_PETSC_OPTIONS,
        "particles": num_particles,
        "setup_s": setup_s,
        "failed": failed,
        "step1_vs_fe_rel_diff": step1_diff,
        "steps": steps,
        "totals": aggregate(steps) if steps else None,
    }
    plateau = [r for r in steps if r["rotation"] > args.plateau_after * (1.0 + 1e-9)]
    run["plateau"] = aggregate(plateau) if plateau else None
    run["ratios"] = ratios(run["plateau"], fe)
    return run


def aggregate(steps: list[dict]) -> dict:
    """Totals over ``steps`` and the averages per step and per solve."""
    solves = sum(r["solves"] for r in steps)
    evaluations = sum(r["evaluations"] for r in steps)
    seconds = {k: sum(r["seconds"][k] for r in steps) for k in steps[0]["seconds"]}
    wall = sum(r["wall_s"] for r in steps)
    interleaved = all("fe_solve_after_s" in r for r in steps)
    return {
        "steps": [r["step"] for r in steps],
        "num_steps": len(steps),
        "solves": solves,
        "evaluations": evaluations,
        "cuts": sum(r["cuts"] for r in steps),
        "backtracks": sum(r["backtracks"] for r in steps),
        "ksp_iterations": sum(r["ksp_iterations"] for r in steps),
        "wall_s": wall,
        "solves_per_step": solves / len(steps),
        "solves_per_step_range": [min(r["solves"] for r in steps), max(r["solves"] for r in steps)],
        "evaluations_per_solve": evaluations / max(solves, 1),
        "predictors": sorted({r["predictor"] for r in steps}),
        # Step wall time / solves, averaged over the steps (the ratios' numerator) ...
        "wall_per_solve_s": float(np.mean([r["wall_per_solve_s"] for r in steps])),
        "newton_work_per_solve_s": float(
            np.mean([r["seconds"]["newton_work"] / max(r["solves"], 1) for r in steps])
        ),
        "ksp_per_solve_s": float(
            np.mean([r["seconds"]["ksp"] / max(r["solves"], 1) for r in steps])
        ),
        # ... and pooled: Σ seconds / Σ solves, per part.
        "seconds": seconds,
        "per_solve_s": {k: v / max(solves, 1) for k, v in seconds.items()},
        "share_of_wall": {k: v / max(wall, 1e-300) for k, v in seconds.items()},
        # Per step over the FE solve timed right after it, median over the steps.
        "fe_solve_after_s": float(np.median([r["fe_solve_after_s"] for r in steps]))
        if interleaved
        else None,
        "wall_per_solve_over_fe_median": float(
            np.median([r["wall_per_solve_over_fe"] for r in steps])
        )
        if interleaved
        else None,
        "torque_over_limit": [r["torque_over_limit"] for r in steps],
        "all_above_limit": all(r["torque_over_limit"] > 1.0 for r in steps),
    }


def ratios(plateau: dict | None, fe: dict | None) -> dict | None:
    if plateau is None or fe is None:
        return None
    return {
        "mpm_solve_over_fe_solve": plateau["wall_per_solve_s"] / fe["fe_solve_s"],
        "newton_work_over_fe_solve": plateau["newton_work_per_solve_s"] / fe["fe_solve_s"],
        "mpm_ksp_over_fe_ksp": plateau["ksp_per_solve_s"] / fe["ksp_s"],
        "mpm_step_over_fe_solve": plateau["wall_s"] / plateau["num_steps"] / fe["fe_solve_s"],
        "mpm_solve_over_fe_solve_side_by_side": plateau["wall_per_solve_over_fe_median"],
    }


# --------------------------------------------------------------------------- main


def summary_table(results: dict) -> None:
    log("\n== summary (plateau: steps ending past the --plateau-after rotation)")
    log(
        f"{'run':>16} {'plateau':>9} {'T/Tlim':>13} {'solves/st':>9} {'ev/solve':>8} "
        f"{'s/solve':>8} {'newton':>7} {'ksp':>7} {'FE s':>7} {'MPM/FE':>7} {'work/FE':>7} "
        f"{'ksp/FE':>7} {'side':>5} {'its/solve':>9}"
    )
    for run in results["runs"]:
        p, r = run["plateau"], run["ratios"]
        fe = results["fe"][run["solver"]]
        name = f"{run['formulation']} {run['solver']}"
        if p is None:
            log(f"{name:>16} no plateau steps" + (f" ({run['failed']})" if run["failed"] else ""))
            continue
        t = p["torque_over_limit"]
        log(
            f"{name:>16} {p['steps'][0]:>4}-{p['steps'][-1]:<4} {min(t):6.4f}-{max(t):6.4f} "
            f"{p['solves_per_step']:9.2f} {p['evaluations_per_solve']:8.2f} "
            f"{p['wall_per_solve_s']:8.3f} {p['newton_work_per_solve_s']:7.3f} "
            f"{p['ksp_per_solve_s']:7.3f} {fe['fe_solve_s']:7.3f} "
            f"{r['mpm_solve_over_fe_solve']:7.2f} {r['newton_work_over_fe_solve']:7.2f} "
            f"{r['mpm_ksp_over_fe_ksp']:7.2f} "
            f"{r['mpm_solve_over_fe_solve_side_by_side'] or float('nan'):5.2f} "
            f"{p['ksp_iterations'] / max(p['solves'], 1):5.1f}/{fe['ksp_iterations']:<3d}"
        )
    for run in results["runs"]:
        p = run["plateau"]
        if p is None:
            continue
        split = ", ".join(
            f"{k} {1e3 * v:.1f}"
            for k, v in p["per_solve_s"].items()
            if k not in ("solve", "newton_work") and v > 5e-4
        )
        log(f"{run['formulation']} {run['solver']}: plateau per solve (ms): {split}")


def main() -> None:
    args = parse_args()
    facts = machine_facts()
    if args.large_rotation:
        increments = np.array(args.increments)
    else:
        increments = vane.increments(args.steps, args.dtheta, args.dtheta_late, args.late_after)
    solvers = SOLVER_GROUPS.get(args.solver, [args.solver])
    formulations = ["Fbar", "F"] if args.formulation == "both" else [args.formulation]
    material = HenckyVonMises(E=E, nu=NU, rho_y=RHO_Y)
    T_lim = vane.torque_limit(material)

    start = time.perf_counter()
    mesh = load_vane_mesh(comm, args.mesh)
    msh = mesh[0]
    parents = msh.topology.index_map(3).size_global
    log(
        f"mesh {args.mesh}: {parents} parents, {comm.size} rank(s), {args.steps} steps "
        f"({args.late_after} of {args.dtheta:g} rad, then {args.dtheta_late:g}), "
        f"T_lim = {T_lim:.4f} N m"
    )
    fe = PlainFE(msh, mesh[2], material, float(increments[0]))
    log(f"plain FE: {fe.dofs} DOFs (P1-iso-P2), per-child quadrature")
    results = {
        "benchmark": "newton",
        "machine": facts,
        "mesh": str(args.mesh),
        "parents": parents,
        "children": 8 * parents,
        "dofs": fe.dofs,
        "steps": args.steps,
        "late_after": args.late_after,
        "dtheta": args.dtheta,
        "dtheta_late": args.dtheta_late,
        "increments": increments.tolist(),
        "plateau_after": args.plateau_after,
        "large_rotation": args.large_rotation,
        "integration": args.integration,
        "max_iterations": args.max_iterations,
        "E": E,
        "nu": NU,
        "rho_y": RHO_Y,
        "c_u": material.c_u,
        "r_v": vane.R_V,
        "H": vane.HEIGHT,
        "torque_limit": T_lim,
        "fe": {},
        "runs": [],
    }

    def write() -> None:
        if rank0:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(results, indent=1))

    fe_before = {s: time_fe(fe, s, args.fe_repeats, "before") for s in solvers}
    fe_u = fe.solution  # for the comparison with the MPM's first step
    for solver in solvers:
        results["fe"][solver] = fe_summary(fe, fe_before[solver])
        for formulation in formulations:
            run = run_mpm(
                mesh,
                formulation,
                solver,
                args,
                increments,
                T_lim,
                results["fe"][solver],
                fe_u,
                None if args.no_interleave else fe,
            )
            results["runs"].append(run)
            write()
    for solver in solvers:  # again, after the MPM runs: the machine's load may have changed
        after = time_fe(fe, solver, args.fe_repeats, "after")
        results["fe"][solver] = fe_summary(fe, fe_before[solver], after)
    for run in results["runs"]:
        run["ratios"] = ratios(run["plateau"], results["fe"][run["solver"]])
    results["total_s"] = time.perf_counter() - start
    results["machine"]["load_average_end"] = list(os.getloadavg())
    write()
    summary_table(results)
    log(f"\nwritten {args.out} ({results['total_s']:.0f} s)")


if __name__ == "__main__":
    try:
        main()
    except Exception:
        if comm.size == 1:
            raise
        traceback.print_exc()
        sys.stderr.flush()
        comm.Abort(1)  # a rank that fails alone would leave the others waiting
