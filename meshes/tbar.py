"""Generate the T-bar mesh (a plane-strain slab with a circular hole) and write it as XDMF.

    python meshes/tbar.py                       # -> fenicsx_mpm/data/meshes/tbar_default.xdmf/.h5
    python meshes/tbar.py --size paper          # -> fenicsx_mpm/data/meshes/tbar_paper.xdmf/.h5
    python meshes/tbar.py --h-cylinder 0.05 --out /tmp/tbar.xdmf

Lengths are multiples of the diameter D = 1 (``fenicsx_mpm.tbar_mesh``). The mesh holds
the P2 parents (linear tets); the analysis splits each into 8 children. Prints the cell
count and the generation time as JSON.
"""

import argparse
import json
import time
from pathlib import Path

from mpi4py import MPI

from fenicsx_mpm.meshes import MESH_DIR, write_mesh_with_tags
from fenicsx_mpm.tbar_mesh import TBAR_DEFAULTS, TBAR_MESHES, create_tbar_mesh


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="default", choices=sorted(TBAR_MESHES))
    for key in TBAR_DEFAULTS:
        parser.add_argument(
            f"--{key.replace('_', '-')}", type=float, default=None, help=f"{key} in D"
        )
    parser.add_argument("--out", type=Path, default=None, help="output .xdmf file")
    args = parser.parse_args()
    layout = dict(TBAR_MESHES[args.size])
    layout.update({k: getattr(args, k) for k in TBAR_DEFAULTS if getattr(args, k) is not None})
    out = args.out or MESH_DIR / f"tbar_{args.size}.xdmf"
    comm = MPI.COMM_WORLD
    start = time.perf_counter()
    msh, cell_tags, facet_tags = create_tbar_mesh(comm, **layout)
    elapsed = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
    write_mesh_with_tags(out, msh, cell_tags, facet_tags)
    if comm.rank == 0:
        num_cells = msh.topology.index_map(3).size_global
        summary = {
            "file": str(out),
            "layout": {**TBAR_DEFAULTS, **layout},
            "parent_cells": num_cells,
            "linear_children": 8 * num_cells,
            "vertices": msh.topology.index_map(0).size_global,
            "generation_seconds": round(elapsed, 3),
        }
        print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
