"""Two HDF5 libraries in one process: DOLFINx's parallel HDF5 beside the h5py wheel's.

The evidence behind the choice of back ends in docs/design.md ("File formats and their
back ends"). Run it beside the DOLFINx wheel, with h5py installed somewhere out of the
project's environment::

    python -m pip install --target /tmp/h5 h5py
    PYTHONPATH=/tmp/h5 mpiexec -n 2 python scripts/two_hdf5.py /tmp/two_hdf5 [--h5py-first]

Each rank writes, at every step, a P1 function with DOLFINx's XDMFFile (collective
parallel HDF5) and the same values with h5py (serial: the PyPI wheel has no MPI-IO, so
each rank writes its own file); then rank 0 reads DOLFINx's file with h5py, and every rank
reads h5py's files back and DOLFINx's mesh with XDMFFile. It prints the HDF5 libraries
mapped into the process and either ``OK`` with what was checked or the first failure.
"""

import sys
from pathlib import Path

if "--h5py-first" in sys.argv:
    import h5py

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.fem
import dolfinx.io
import dolfinx.mesh

if "--h5py-first" not in sys.argv:
    import h5py

comm = MPI.COMM_WORLD
out = Path(sys.argv[1])
if comm.rank == 0:
    out.mkdir(parents=True, exist_ok=True)
comm.barrier()

with open("/proc/self/maps") as maps:
    libs = sorted({line.split()[-1] for line in maps if "libhdf5" in line})
if comm.rank == 0:
    print("h5py", h5py.__version__, "built on HDF5", h5py.version.hdf5_version)
    print("h5py MPI-IO:", h5py.get_config().mpi)
    print("HDF5 libraries mapped:", *libs, sep="\n  ")

msh = dolfinx.mesh.create_unit_cube(comm, 12, 12, 12)
V = dolfinx.fem.functionspace(msh, ("Lagrange", 1))
u = dolfinx.fem.Function(V, name="u")
owned = V.dofmap.index_map.size_local
steps = 10
with dolfinx.io.XDMFFile(comm, out / "u.xdmf", "w") as xdmf:
    xdmf.write_mesh(msh)
    for k in range(steps):
        u.interpolate(lambda x, k=k: np.sin(x[0] + k) * x[1])
        xdmf.write_function(u, float(k))  # DOLFINx's HDF5, collective
        with h5py.File(out / f"h5py_rank{comm.rank}.h5", "a") as f:  # the wheel's HDF5
            f.create_dataset(f"step{k}", data=u.x.array[:owned])
            f[f"step{k}"].attrs["time"] = float(k)
        comm.barrier()

checked = []
with h5py.File(out / f"h5py_rank{comm.rank}.h5", "r") as f:
    assert np.array_equal(f[f"step{steps - 1}"][...], u.x.array[:owned])
    checked.append(f"h5py read back its {len(f)} datasets")
comm.barrier()
if comm.rank == 0:
    with h5py.File(out / "u.h5", "r") as f:  # DOLFINx's file, read by the wheel's HDF5
        values = f["Function/u"]
        last = values[sorted(values, key=float)[-1]][...].ravel()
        n = V.dofmap.index_map.size_global
        assert last.size == n, (last.size, n)
        checked.append(f"h5py read DOLFINx's u.h5 ({len(values)} steps, {n} values)")
with dolfinx.io.XDMFFile(comm, out / "u.xdmf", "r") as xdmf:
    back = xdmf.read_mesh(name="mesh")
cells = back.topology.index_map(3).size_global
assert cells == msh.topology.index_map(3).size_global
checked.append(f"XDMFFile read the mesh back ({cells} cells)")
try:
    h5py.File(out / "mpio.h5", "w", driver="mpio", comm=comm)
    checked.append("h5py opened a file with the mpio driver")
except Exception as err:  # the PyPI wheel is built without MPI
    checked.append(f"h5py's mpio driver refused: {type(err).__name__}: {err}")
comm.barrier()
print(f"rank {comm.rank}: OK:", "; ".join(checked), flush=True)
