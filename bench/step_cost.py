"""Where the time of an implicit MPM load step goes: the vane shear test, F̄, direct solver.

Runs a few load steps of the vane (the demo's set-up: E = 1e8 Pa, ν = 0.3, ρ_y = √3·10⁴ Pa,
blade turned by 5e-5 rad per step, mesh turning with it, one particle per child) under
cProfile and reports, per step and per Newton solve, the time of: the linear solve (MUMPS),
tangent assembly (forms and the F̄ condensation), the return map with its tangent, residual
assembly, the particle search and the total. Serial; the machine's other load shows in the
wall times, so read ratios within one run.

    python bench/step_cost.py --quick --out out/step_cost_quick.json   # coarse mesh
    python bench/step_cost.py --out out/step_cost.json                 # paper mesh
"""

import argparse
import cProfile
import json
import pstats
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from fenicsx_mpm import (
    HenckyVonMises,
    MPMProblem,
    RigidRotation,
    create_particles,
    fixed,
    prescribed_rotation,
)
from fenicsx_mpm.meshes import VANE_TAGS, load_vane_mesh

PARTS = {
    "solve": "_solve",
    "tangent_assembly": "_assemble_tangent",
    "return_map": "_constitutive_update",
    "evaluate_total": "_evaluate",
    "search": "locate",
    "step_total": "solve_step",
}


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="coarse mesh")
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path("out/step_cost.json"))
    args = parser.parse_args()
    name = "coarse" if args.quick else "paper"
    msh, _, facets = load_vane_mesh(MPI.COMM_WORLD, name)
    particles = create_particles(msh, "child-centroid")
    mat = HenckyVonMises(E=1e8, nu=0.3, rho_y=np.sqrt(3.0) * 1e4)
    dtheta = 5e-5
    prob = MPMProblem(
        msh,
        particles,
        mat,
        formulation="Fbar",
        mesh_motion=RigidRotation((0, 0, 1), (0, 0, 0), dtheta),
    )
    V = prob.V
    prob.set_bcs(
        [
            fixed(V, facets.find(VANE_TAGS["outer"]), name="outer"),
            fixed(V, facets.find(VANE_TAGS["top"]), components=[2], name="top"),
            fixed(V, facets.find(VANE_TAGS["bottom"]), components=[2], name="bottom"),
            prescribed_rotation(
                V,
                facets.find(VANE_TAGS["blade"]),
                axis=(0, 0, 1),
                centre=(0, 0, 0),
                angle_per_step=dtheta,
                name="blade",
            ),
        ]
    )
    profile = cProfile.Profile()
    start = time.perf_counter()
    profile.enable()
    results = [prob.solve_step() for _ in range(args.steps)]
    profile.disable()
    wall = time.perf_counter() - start
    stats = pstats.Stats(profile).stats  # {(file, line, func): (cc, nc, tt, ct, callers)}
    seconds = {}
    for part, func in PARTS.items():
        seconds[part] = sum(
            v[3] for k, v in stats.items() if k[2] == func and "fenicsx_mpm" in k[0]
        )
    solves = sum(r.iterations for r in results)
    row = {
        "mesh": name,
        "parents": msh.topology.index_map(3).size_global,
        "particles": len(particles),
        "dofs": 3 * V.dofmap.index_map.size_global,
        "steps": args.steps,
        "newton_solves": solves,
        "wall_s": wall,
        "seconds": seconds,
        "per_solve_s": {k: v / max(solves, 1) for k, v in seconds.items()},
        "share_of_step": {k: v / seconds["step_total"] for k, v in seconds.items()},
    }
    print(json.dumps(row, indent=2))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(row, indent=2))


if __name__ == "__main__":
    main()
