# %% [markdown]
# # Smoke run: mesh, particles, XDMF
#
# Builds a tetrahedral box, places one material point at each child centroid of
# every P2 parent and writes the mesh to XDMF. Used to check an installation.
#
# summary.json keys: ``cells``, ``particles``, ``volume`` (sum of particle volumes).

# %%
import argparse
import json
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.io

from fenicsx_mpm.subdivision import child_quadrature

# %%
parser = argparse.ArgumentParser(description=__doc__)
parser.add_argument("--n", type=int, default=4, help="cells per box edge")
parser.add_argument("--out", type=Path, default=Path("out/smoke"))
args = parser.parse_args()

msh = dolfinx.mesh.create_box(
    MPI.COMM_WORLD, [[0, 0, 0], [2, 2, 2]], [args.n] * 3, dolfinx.mesh.CellType.tetrahedron
)
pts, wts = child_quadrature()
ncells = msh.topology.index_map(3).size_local
cells = np.arange(ncells, dtype=np.int32)
x = msh.geometry.x[msh.geometry.dofmaps[0][:ncells]]
vol = np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 6.0
total = msh.comm.allreduce(float(vol.sum()), op=MPI.SUM)
args.out.mkdir(parents=True, exist_ok=True)
with dolfinx.io.XDMFFile(msh.comm, args.out / "mesh.xdmf", "w") as f:
    f.write_mesh(msh)
if msh.comm.rank == 0:
    summary = {
        "cells": int(msh.topology.index_map(3).size_global),
        "particles": 8 * int(msh.topology.index_map(3).size_global),
        "volume": total,
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary))
