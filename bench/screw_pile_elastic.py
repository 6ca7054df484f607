"""The screw pile's elastic response by plain DOLFINx FE, converged with the mesh.

    python bench/screw_pile_elastic.py                     # P2 on 3 meshes, P3, iso (~3 min)
    mpiexec -n 2 python bench/screw_pile_elastic.py --out bench/results/screw_pile_elastic_fe.json

One increment of the installation (``--dtheta`` 0.01 rad turned clockwise and, for AR = 1,
advanced one pitch per turn; AR = 0: turned in place) of the default pile (r_s = 0.1,
R = 0.25, t = 0.02, p = 0.1) in linear-elastic soil (E = 500, ν = 0.49 unless changed),
solved by :func:`fenicsx_mpm.scenes.pile_elastic.elastic_reactions` with the rough pile's
nodes moving with it, the wall and the base fixed and the ground free. It is solved in P2
on the small, fine and finer meshes (twice and four times as fine at the helix edges and
the shaft), in P3 on the small mesh, and in the MPM's own P1-iso-P2 space on the small mesh
(the space whose answer the MPM's first step reproduces, ``tests/test_screw_pile_elastic.py``).
For each: the driving torque and downward force of each part and of each helix face
(bottom, top, rim, leading and trailing ends), and the time. The study uses it to tell a
bonded elastic response, which converges with the mesh, from an artefact of one mesh.
"""

import argparse
import datetime
import json
import math
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

from fenicsx_mpm.pile_mesh import PILE_MESHES, load_pile_mesh
from fenicsx_mpm.scenes import pile
from fenicsx_mpm.scenes.pile_elastic import elastic_reactions

CASES = [("small", "iso"), ("small", "P2"), ("fine", "P2"), ("finer", "P2"), ("small", "P3")]
"""(mesh, space) pairs, in the order they are solved."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dtheta", type=float, default=0.01, help="the increment (rad)")
    parser.add_argument("--E", type=float, default=500.0)
    parser.add_argument("--nu", type=float, default=0.49)
    parser.add_argument("--out", type=Path, default=None, help="JSON of the results")
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    rows = []
    for mesh, space in CASES:
        g = PILE_MESHES[mesh]
        t0 = time.perf_counter()
        msh, cell_tags, facet_tags = load_pile_mesh(comm, mesh, generate=True)
        t_mesh = time.perf_counter() - t0
        row = {"mesh": mesh, "space": space, "parents": msh.topology.index_map(3).size_global}
        for ar in (1.0, 0.0):
            inst = pile.Installation(rotation=args.dtheta, dtheta=args.dtheta, advance_ratio=ar)
            body = pile.pile_body(g, inst)
            t0 = time.perf_counter()
            out = elastic_reactions(
                msh,
                cell_tags,
                facet_tags,
                g,
                args.E,
                args.nu,
                lambda x, b=body: b.increment(x, 1.0),
                space=space,
            )
            total = np.sum(list(out["parts"].values()), axis=0)
            row[f"AR{ar:g}"] = {
                "torque": float(total[0]),
                "vertical_force": float(total[1]),
                "parts": out["parts"],
                "helix_faces": out["helix_faces"]["helix_0"],
                "solve_s": round(time.perf_counter() - t0, 2),
            }
        row["mesh_s"] = round(t_mesh, 2)
        rows.append(row)
        if comm.rank == 0:
            h1, h0 = row["AR1"]["parts"]["helix_0"], row["AR0"]["parts"]["helix_0"]
            print(
                f"{mesh:6s} {space:4s} {row['parents']:6d} parents: helix T {h1[0]:.4f}, "
                f"F(AR=1) {h1[1]:.4f}, F(AR=0) {h0[1]:.4f}; pile F(AR=1) "
                f"{row['AR1']['vertical_force']:.4f} ({row['AR1']['solve_s']:.1f} s)",
                flush=True,
            )
    if comm.rank == 0:
        g = PILE_MESHES["small"]
        result = {
            "command": "python bench/screw_pile_elastic.py",
            "ranks": comm.size,
            "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
            "increment": {"dtheta": args.dtheta, "advance_per_turn_AR1": g.pitch},
            "soil": {"E": args.E, "nu": args.nu},
            "pile": {
                name: getattr(g, name)
                for name in ("shaft_radius", "helix_radius", "plate_thickness", "pitch")
            },
            "sliding_faces_force_per_c_u": 2 * g.pitch * (g.helix_radius - g.shaft_radius),
            "plan_area": math.pi * (g.helix_radius**2 - g.shaft_radius**2),
            "cases": rows,
        }
        if args.out:
            args.out.parent.mkdir(parents=True, exist_ok=True)
            args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
