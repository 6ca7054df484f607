"""Generate a screw-pile mesh (soil and air around a wished-in-place pile) and write it as XDMF.

    python meshes/pile.py                 # -> fenicsx_mpm/data/meshes/pile_small.xdmf/.h5/.json
    python meshes/pile.py --name fine     # -> fenicsx_mpm/data/meshes/pile_fine.xdmf/.h5/.json
    python meshes/pile.py --png meshes/pile_small.png   # and a picture
    python meshes/pile.py --set pitch=0 --set tip=flat --out /tmp/disc.xdmf

The mesh holds the P2 parents (linear tets); the analysis splits each into 8 children.
Writes beside the mesh a JSON summary (the geometry, the zone planes, the cell counts,
the facet counts per tag, the cell quality and the generation time) and prints it.
"""

import argparse
import json
import time
from dataclasses import asdict
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx.mesh
import dolfinx.plot

from fenicsx_mpm.io import offscreen_pyvista
from fenicsx_mpm.meshes import MESH_DIR, write_mesh_with_tags
from fenicsx_mpm.pile_mesh import (
    PILE_AIR,
    PILE_HELIX,
    PILE_MESHES,
    PILE_SHAFT,
    PILE_TIP,
    PileGeometry,
    cell_quality,
    create_pile_mesh,
)


def parse_setting(text: str) -> tuple[str, object]:
    key, _, value = text.partition("=")
    if key == "tip":
        return key, value
    number = float(value)
    return key, int(number) if key == "num_helices" else number


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--name", default="small", choices=sorted(PILE_MESHES))
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="change a PileGeometry field of the named mesh (needs --out)",
    )
    parser.add_argument("--out", type=Path, default=None, help="output .xdmf file")
    parser.add_argument("--png", type=Path, default=None, help="also draw the mesh (pyvista)")
    args = parser.parse_args()
    if args.set and args.out is None:
        parser.error("--set needs --out (the named meshes keep their geometry)")

    comm = MPI.COMM_WORLD
    geometry = PILE_MESHES[args.name].replace(**dict(map(parse_setting, args.set)))
    out = args.out or MESH_DIR / f"pile_{args.name}.xdmf"
    start = time.perf_counter()
    msh, cell_tags, facet_tags = create_pile_mesh(comm, geometry)
    elapsed = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
    write_mesh_with_tags(out, msh, cell_tags, facet_tags)

    counts = {}
    for name, tag in geometry.tags().items():
        tags = cell_tags if name in ("soil", "air") else facet_tags
        dim = 3 if name in ("soil", "air") else 2
        owned = tags.find(tag)
        owned = owned[owned < msh.topology.index_map(dim).size_local]
        counts[name] = comm.allreduce(int(owned.size), op=MPI.SUM)
    num_cells = msh.topology.index_map(3).size_global
    summary = {
        "file": out.name,
        "name": args.name,
        "geometry": asdict(geometry),
        "zone_planes": list(geometry.zone_planes()),
        "parent_cells": num_cells,
        "linear_children": 8 * num_cells,
        "vertices": msh.topology.index_map(0).size_global,
        "tag_counts": counts,
        "quality": cell_quality(msh),
        "generation_seconds": round(elapsed, 2),
    }
    if comm.rank == 0:
        out.with_suffix(".json").write_text(json.dumps(summary, indent=1) + "\n")
        print(json.dumps(summary, indent=1))
    if args.png is not None:
        draw(msh, cell_tags, facet_tags, geometry, args.png)


def draw(msh, cell_tags, facet_tags, geometry: PileGeometry, path: Path) -> None:
    """The pile's surface mesh, and the cells behind the section ``y = 0`` (serial only)."""
    if msh.comm.size > 1:
        return
    pyvista = offscreen_pyvista()
    topology, types, x = dolfinx.plot.vtk_mesh(msh)
    grid = pyvista.UnstructuredGrid(topology, types, x)
    material = np.zeros(grid.n_cells)
    material[cell_tags.indices[cell_tags.values == PILE_AIR]] = 1.0
    grid.cell_data["air"] = material

    pile_tags = [PILE_SHAFT, PILE_TIP] + [PILE_HELIX + k for k in range(geometry.num_helices)]
    facets = np.concatenate([facet_tags.find(t) for t in pile_tags])
    part = np.concatenate([np.full(facet_tags.find(t).size, i) for i, t in enumerate(pile_tags)])
    nodes = dolfinx.mesh.entities_to_geometry(msh, 2, facets)
    faces = np.hstack([np.full((len(nodes), 1), 3), nodes]).ravel()
    pile = pyvista.PolyData(msh.geometry.x, faces=faces)
    pile.cell_data["part"] = part

    plotter = pyvista.Plotter(off_screen=True, shape=(1, 2), window_size=(1800, 1000))
    plotter.subplot(0, 0)
    plotter.add_text("pile facets: shaft, tip, helix", font_size=11)
    plotter.add_mesh(
        pile,
        scalars="part",
        cmap=["lightgrey", "tan", "steelblue", "seagreen", "indianred"][: len(pile_tags)],
        show_edges=True,
        edge_color="black",
        show_scalar_bar=False,
    )
    plotter.camera_position = [(1.4, -1.9, 0.2), (0.0, 0.0, -0.25), (0.0, 0.0, 1.0)]
    plotter.camera.zoom(1.4)

    plotter.subplot(0, 1)
    z_a, z_b = geometry.zone_planes()
    plotter.add_text(
        f"cells behind y = 0 (soil, air); zone planes z = {z_a:g}, {z_b:g}", font_size=11
    )
    behind = grid.extract_cells(np.flatnonzero(grid.cell_centers().points[:, 1] > 0))
    plotter.add_mesh(
        behind,
        scalars="air",
        cmap=["burlywood", "lightcyan"],
        show_edges=True,
        edge_color="dimgrey",
        show_scalar_bar=False,
        lighting=False,
    )
    radius = geometry.soil_radius
    for z in (z_a, z_b):
        line = pyvista.Line((-radius, -radius, z), (radius, -radius, z))
        plotter.add_mesh(line, color="red", line_width=4)
    plotter.view_xz(negative=False)
    plotter.camera.parallel_projection = True
    plotter.reset_camera()
    plotter.camera.zoom(1.3)
    plotter.screenshot(str(path))
    plotter.close()


if __name__ == "__main__":
    main()
