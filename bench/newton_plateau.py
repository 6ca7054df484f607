"""Newton at the large-rotation vane's plateau, once particles cross cells: where it is linear.

Continues the large-rotation vane (``demos/demo_vane_large_rotation.py``: small layered
mesh, F̄, filled integration, one particle per child) from a checkpoint of that demo and
takes ``--steps`` steps of ``--dtheta`` (the demo's cap, 2e-3 rad). Per step it records
the Newton history: the out-of-balance force after the predictor and each solve, the step
length the line search took, and how many integration points switched between elastic
and plastic from one iterate to the next (``NewtonHistory.switches``). The first step
after the checkpoint is left out of the averages (its predictor comes from the
checkpointed step, often a shorter one trimmed to a target).

Two checks at the state of the first step counted (serial only):

* the linear predictor instead of the extrapolated one, on the same state
  (``--compare-linear``);
* the tangent against central differences of the out-of-balance force along the Newton
  direction d (``MPMProblem.linearisation``): ``‖(r(u + h d) − r(u − h d)) / 2h − K d‖ /
  ‖K d‖`` on the free DOFs for h = 1e-2 … 1e-6, at ``--fd-iterates`` full Newton iterates
  from the previous step's increment. An exact tangent gives an error that grows as 1/h
  (round-off) where no point switches within ±h d, and a jump where one does.

Run from the top of the source tree, after a checkpointed demo run::

    python demos/demo_vane_large_rotation.py --formulation Fbar --no-xdmf --snapshots '' \\
        --target 0.12 --checkpoint-every 10 --out out/vane_large_0.12
    python bench/newton_plateau.py out/vane_large_0.12/checkpoint_Fbar --steps 31 \\
        --compare-linear --out out/newton_plateau.json
"""

import argparse
import json
import time
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.meshes import load_vane_mesh
from fenicsx_mpm.motion import RigidRotation
from fenicsx_mpm.problem import MPMProblem
from fenicsx_mpm.scenes import vane

parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
parser.add_argument("checkpoint", type=Path, help="a checkpoint folder of the demo (F̄)")
parser.add_argument("--steps", type=int, default=11, help="steps to take (the first not counted)")
parser.add_argument("--dtheta", type=float, default=2e-3, help="rotation per step (rad)")
parser.add_argument("--compare-linear", action="store_true", help="also the linear predictor")
parser.add_argument("--fd-iterates", type=int, default=4, help="Newton iterates of the FD check")
parser.add_argument("--out", type=Path, default=None, help="JSON output")
args = parser.parse_args()
comm = MPI.COMM_WORLD
NOMINAL = 5e-5  # the demo's nominal step: its checkpoints count in it

msh, cell_tags, facet_tags = load_vane_mesh(comm, "layered-small")
material = HenckyVonMises(E=vane.E, nu=vane.NU, rho_y=vane.RHO_Y)
T_lim = vane.torque_limit(material)


def problem(predictor: str = "extrapolated") -> MPMProblem:
    """The demo's F̄ problem, continued from the checkpoint."""
    prob = MPMProblem(
        msh,
        vane.soil_particles(msh, cell_tags, "child-centroid"),
        material,
        formulation="Fbar",
        mesh_motion=RigidRotation(axis=vane.AXIS, centre=vane.CENTRE, angle_per_step=0.0),
        petsc_options_prefix=f"vane_large_Fbar_{predictor}_",
        max_iterations=40,
        integration="filled",
        on_lost="drop",
        predictor=predictor,
    )
    vane.set_rotation(prob, facet_tags, NOMINAL)
    prob.restore(args.checkpoint)
    return prob


def record(result) -> dict:
    attempt = [a for a in result.attempts if a.converged][-1]  # the last, if it was cut
    return {
        "step": result.step,
        "solves": result.iterations,
        "evaluations": result.evaluations,
        "cuts": result.cuts,
        "predictor": attempt.predictor,
        "attempts": [(a.predictor, a.converged, a.solves) for a in result.attempts],
        "residuals": attempt.residuals,
        "step_lengths": attempt.step_lengths,
        "switches": attempt.switches,
        "torque_ratio": result.torques["blade"] / T_lim,
        "particles_crossed": result.particles_crossed,
    }


def free_residual_check(prob: MPMProblem) -> list[dict]:
    """Central differences of r along Newton directions against K d (serial)."""
    du = prob.last_increment.copy()  # a plateau increment, set to this step's prescribed one
    for bc in prob.bcs:
        du[bc.dofs] = bc.values(prob.grid_nodes, size)
    out = []
    for k in range(args.fd_iterates):
        r, K, free = prob.linearisation(du)
        is_free = PETSc.IS().createGeneral(free.astype(PETSc.IntType), comm=comm)
        Kff = K.createSubMatrix(is_free, is_free)
        ksp = PETSc.KSP().create(comm)
        ksp.setOperators(Kff)
        ksp.setType("preonly")
        ksp.getPC().setType("lu")
        ksp.getPC().setFactorSolverType("mumps")
        b, x = Kff.createVecs()
        b.array[:] = -r[free]
        ksp.solve(b, x)
        d = x.array.copy()
        Kd = -r[free]  # K_ff d, to the accuracy of the direct solve
        rows = {"iterate": k, "residual": float(np.linalg.norm(r[free])), "relerr": {}}
        for h in (1e-2, 1e-3, 1e-4, 1e-5, 1e-6):
            plus, minus = du.copy(), du.copy()
            plus[free] += h * d
            minus[free] -= h * d
            dr = (prob.linearisation(plus)[0][free] - prob.linearisation(minus)[0][free]) / (2 * h)
            rows["relerr"][f"{h:.0e}"] = float(np.linalg.norm(dr - Kd) / np.linalg.norm(Kd))
        out.append(rows)
        print(f"FD iterate {k}: |r| {rows['residual']:.3e}, relerr {rows['relerr']}", flush=True)
        du[free] += d
        for obj in (ksp, Kff, K, b, x, is_free):
            obj.destroy()
    return out


t0 = time.perf_counter()
prob = problem()
size = args.dtheta / NOMINAL
steps = []
summary: dict = {"checkpoint": str(args.checkpoint), "dtheta": args.dtheta}
for n in range(args.steps):
    steps.append(record(prob.solve_step(size)))
    s = steps[-1]
    print(
        f"step {s['step']}: {s['solves']} solves, T/T_lim {s['torque_ratio']:.6f}, residuals "
        f"{' '.join(f'{v:.1e}' for v in s['residuals'])}, switches {s['switches']}, "
        f"step lengths {s['step_lengths']}",
        flush=True,
    )
    if n == 0 and comm.size == 1 and args.fd_iterates:  # at the first counted step's state
        summary["fd_check"] = free_residual_check(prob)
    if n == 0 and args.compare_linear:
        linear = problem()
        linear.solve_step(size)  # the same step as the first above
        linear.predictor = "linear"  # for the first counted step
        lin = record(linear.solve_step(size))
        summary["linear_predictor"] = lin
        print(f"linear predictor: {lin['solves']} solves, T/T_lim {lin['torque_ratio']:.6f}")
        del linear
counted = steps[1:]
solves = np.array([s["solves"] for s in counted])
# (residual before, residual after, switches) of every solve after the predictor
solve_pairs = [
    (a, b, w)
    for s in counted
    for a, b, w in zip(s["residuals"][:-1], s["residuals"][1:], s["switches"], strict=True)
]
summary.update(
    steps=steps,
    solves_per_step=float(solves.mean()) if solves.size else None,
    solves_histogram=np.bincount(solves).tolist() if solves.size else [],
    full_steps=float(np.mean([a == 1.0 for s in counted for a in s["step_lengths"]])),
    # Reduction of the out-of-balance force by one solve, with and without switches.
    reduction_with_switches=[float(b / a) for a, b, w in solve_pairs if w > 0],
    reduction_without_switches=[float(b / a) for a, b, w in solve_pairs if w == 0],
    iterations_with_switches=sum(w > 0 for _, _, w in solve_pairs),
    iterations=len(solve_pairs),
    run_time=time.perf_counter() - t0,
)
if comm.rank == 0:
    print(
        f"{len(counted)} steps: {summary['solves_per_step']:.2f} solves per step "
        f"{summary['solves_histogram']}, full steps {summary['full_steps']:.3f}, iterations "
        f"with switches {summary['iterations_with_switches']} of {summary['iterations']}, "
        f"median reduction per solve with switches "
        f"{np.median(summary['reduction_with_switches']):.2e}, without "
        f"{np.median(summary['reduction_without_switches']):.2e}"
    )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(summary, indent=1, default=float))
