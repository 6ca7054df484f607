"""Generate the vane shear mesh (Griffiths & Lane 1990 set-up) and write it as XDMF.

    python meshes/vane.py --size coarse     # -> fenicsx_mpm/data/meshes/vane_coarse.xdmf/.h5
    python meshes/vane.py --size paper      # -> fenicsx_mpm/data/meshes/vane_paper.xdmf/.h5
    python meshes/vane.py --size layered    # -> .../vane_layered.xdmf/.h5 (thin layers at r_v)
    python meshes/vane.py --size 1.0 --out /tmp/vane.xdmf
    python meshes/vane.py --size layered --png demos/vane_mesh_layered.png   # and a picture

The mesh holds the P2 parents (linear tets); the analysis splits each into 8 children.
Prints the cell count and the generation time as JSON. Named meshes are written to
``fenicsx_mpm/data/meshes/`` (``fenicsx_mpm.meshes.MESH_DIR``), where they ship with the
package as package data.
"""

import argparse
import json
import time
from pathlib import Path

from mpi4py import MPI

import dolfinx.mesh

from fenicsx_mpm.meshes import (
    MESH_DIR,
    VANE_LAYERED,
    VANE_SIZES,
    create_layered_vane_mesh,
    create_vane_mesh,
    write_mesh_with_tags,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--size",
        default="coarse",
        help=f"one of {sorted(VANE_SIZES | VANE_LAYERED)} or a size factor",
    )
    parser.add_argument("--r-v", type=float, default=0.05, help="vane radius r_v [m]")
    parser.add_argument("--out", type=Path, default=None, help="output .xdmf file")
    parser.add_argument(
        "--png", type=Path, default=None, help="also draw the bottom face z = 0 (pyvista)"
    )
    args = parser.parse_args()

    comm = MPI.COMM_WORLD
    start = time.perf_counter()
    if args.size in VANE_LAYERED:
        factor = None
        out = args.out or MESH_DIR / f"vane_{args.size}.xdmf"
        mesh_and_tags = create_layered_vane_mesh(comm, r_v=args.r_v, **VANE_LAYERED[args.size])
    else:
        factor = VANE_SIZES[args.size] if args.size in VANE_SIZES else float(args.size)
        name = args.size if args.size in VANE_SIZES else f"{factor:g}"
        out = args.out or MESH_DIR / f"vane_{name}.xdmf"
        mesh_and_tags = create_vane_mesh(comm, r_v=args.r_v, size_factor=factor)
    msh, cell_tags, facet_tags = mesh_and_tags
    elapsed = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
    write_mesh_with_tags(out, msh, cell_tags, facet_tags)
    num_cells = msh.topology.index_map(3).size_global
    if comm.rank == 0:
        summary = {
            "file": str(out),
            "size_factor": factor,
            "layered": VANE_LAYERED.get(args.size),
            "parent_cells": num_cells,
            "linear_children": 8 * num_cells,
            "vertices": msh.topology.index_map(0).size_global,
            "generation_seconds": round(elapsed, 3),
        }
        print(json.dumps(summary, indent=1))
    if args.png is not None:
        draw_bottom(msh, facet_tags, args.png, args.r_v)


def draw_bottom(msh, facet_tags, path: Path, r_v: float) -> None:
    """The triangles of the bottom face: the whole section and a close-up of one tip."""
    import numpy as np
    import pyvista

    from fenicsx_mpm.meshes import VANE_BOTTOM

    facets = facet_tags.find(VANE_BOTTOM)
    nodes = dolfinx.mesh.entities_to_geometry(msh, 2, facets)  # geometry nodes per facet
    points = msh.geometry.x
    cells = np.hstack([np.full((len(nodes), 1), 3), nodes]).ravel()
    surface = pyvista.PolyData(points, faces=cells)
    plotter = pyvista.Plotter(off_screen=True, shape=(1, 2), window_size=(1600, 800))
    for col, (zoom, centre) in enumerate(((1.0, (0.0, 0.0)), (6.0, (r_v, 0.0)))):
        plotter.subplot(0, col)
        plotter.add_mesh(surface, color="white", show_edges=True, edge_color="black")
        plotter.view_xy()
        plotter.camera.focal_point = (*centre, 0.0)
        plotter.camera.position = (*centre, 1.0)
        plotter.reset_camera_clipping_range()
        plotter.camera.parallel_projection = True
        plotter.camera.parallel_scale = 3.2 * r_v / zoom
    plotter.screenshot(str(path))
    plotter.close()


if __name__ == "__main__":
    main()
