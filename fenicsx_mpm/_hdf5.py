"""The HDF5 library DOLFINx already loaded, called through ctypes (for the VTKHDF writers).

VTKHDF files hold each step's rows of all ranks appended to one dataset, so every rank
must write its rows in parallel (collective MPI-IO) to keep the output from being gathered
on one rank. The parallel HDF5 inside the DOLFINx stack is the one library in the process
that can do it: the h5py wheel is built without MPI-IO, and PETSc's HDF5 viewer writes
whole vectors, not appendable datasets (docs/design.md, "File formats and their back
ends"). Only what the VTKHDF writers need is wrapped: files, groups, attributes, and
one-dimensional or row-appendable datasets.

The library is found among the libraries mapped into the process (``/proc/self/maps``),
which exists on Linux only; elsewhere the VTKHDF writers raise a ``RuntimeError`` saying
so, and the XDMF writers of :mod:`fenicsx_mpm.io` (PETSc's HDF5 viewer) remain.
"""

import ctypes
from collections.abc import Iterable
from pathlib import Path

from mpi4py import MPI

import numpy as np

_hid = ctypes.c_int64
_hsize = ctypes.c_uint64
_H5P_DEFAULT = 0
_H5F_ACC_RDWR = 0x0001
_H5F_ACC_TRUNC = 0x0002
_H5S_SCALAR = 0
_H5S_SELECT_SET = 0
_H5S_UNLIMITED = 2**64 - 1
_H5FD_MPIO_COLLECTIVE = 1
_H5T_STR_NULLTERM = 0

# numpy dtype -> name of the HDF5 native type global
_NATIVE = {
    np.dtype(np.float64): "H5T_NATIVE_DOUBLE_g",
    np.dtype(np.float32): "H5T_NATIVE_FLOAT_g",
    np.dtype(np.int64): "H5T_NATIVE_LLONG_g",
    np.dtype(np.int32): "H5T_NATIVE_INT_g",
    np.dtype(np.uint8): "H5T_NATIVE_UCHAR_g",
}


MAPS = Path("/proc/self/maps")
"""Where the libraries mapped into the process are listed (Linux)."""


def _loaded_hdf5_path(maps_file: Path = MAPS) -> str:
    """The HDF5 library mapped into this process, preferring the one beside libdolfinx.

    Raises:
        RuntimeError: Without ``/proc/self/maps`` (not Linux), or if no HDF5 is mapped.
    """
    try:
        with open(maps_file) as maps:
            paths = {line.rsplit(maxsplit=1)[-1] for line in maps if "/" in line}
    except OSError as err:
        raise RuntimeError(
            f"VTKHDF output finds the HDF5 library DOLFINx loaded through {maps_file}, which "
            f"this system does not have ({err.strerror}): it works on Linux only; write XDMF "
            "(fenicsx_mpm.MeshWriter, ParticleWriter) instead"
        ) from None
    names = {Path(p).name: Path(p) for p in paths}
    found = sorted(p for n, p in names.items() if n.startswith(("libhdf5.so", "libhdf5-")))
    dolfinx_dirs = {p.parent for n, p in names.items() if n.startswith("libdolfinx")}
    for path in found:
        if path.parent in dolfinx_dirs:
            return str(path)
    if not found:
        raise RuntimeError("VTKHDF output: no HDF5 library is loaded (DOLFINx links one)")
    return str(found[0])


class _HDF5:
    """The few HDF5 C functions the writers need, from the library DOLFINx links."""

    _instance: "_HDF5 | None" = None

    @classmethod
    def get(cls) -> "_HDF5":
        if cls._instance is None:
            cls._instance = cls()
        return cls._instance

    def __init__(self):
        import dolfinx.cpp  # noqa: F401  (maps DOLFINx's HDF5 into the process first)

        path = _loaded_hdf5_path()
        lib = ctypes.CDLL(path)
        self.lib = lib
        self.path = path
        sig = {
            "H5open": ([], ctypes.c_int),
            "H5Pcreate": ([_hid], _hid),
            "H5Pclose": ([_hid], ctypes.c_int),
            "H5Pset_chunk": ([_hid, ctypes.c_int, ctypes.POINTER(_hsize)], ctypes.c_int),
            "H5Fcreate": ([ctypes.c_char_p, ctypes.c_uint, _hid, _hid], _hid),
            "H5Fopen": ([ctypes.c_char_p, ctypes.c_uint, _hid], _hid),
            "H5Fclose": ([_hid], ctypes.c_int),
            "H5Gcreate2": ([_hid, ctypes.c_char_p, _hid, _hid, _hid], _hid),
            "H5Gclose": ([_hid], ctypes.c_int),
            "H5Screate": ([ctypes.c_int], _hid),
            "H5Screate_simple": (
                [ctypes.c_int, ctypes.POINTER(_hsize), ctypes.POINTER(_hsize)],
                _hid,
            ),
            "H5Sselect_hyperslab": (
                [_hid, ctypes.c_int] + [ctypes.POINTER(_hsize)] * 4,
                ctypes.c_int,
            ),
            "H5Sselect_none": ([_hid], ctypes.c_int),
            "H5Sclose": ([_hid], ctypes.c_int),
            "H5Dcreate2": ([_hid, ctypes.c_char_p, _hid, _hid, _hid, _hid, _hid], _hid),
            "H5Dopen2": ([_hid, ctypes.c_char_p, _hid], _hid),
            "H5Dset_extent": ([_hid, ctypes.POINTER(_hsize)], ctypes.c_int),
            "H5Dget_space": ([_hid], _hid),
            "H5Dwrite": ([_hid, _hid, _hid, _hid, _hid, ctypes.c_void_p], ctypes.c_int),
            "H5Dclose": ([_hid], ctypes.c_int),
            "H5Acreate2": ([_hid, ctypes.c_char_p, _hid, _hid, _hid, _hid], _hid),
            "H5Aopen": ([_hid, ctypes.c_char_p, _hid], _hid),
            "H5Aexists": ([_hid, ctypes.c_char_p], ctypes.c_int),
            "H5Awrite": ([_hid, _hid, ctypes.c_void_p], ctypes.c_int),
            "H5Aclose": ([_hid], ctypes.c_int),
            "H5Tcopy": ([_hid], _hid),
            "H5Tset_size": ([_hid, ctypes.c_size_t], ctypes.c_int),
            "H5Tset_strpad": ([_hid, ctypes.c_int], ctypes.c_int),
            "H5Tclose": ([_hid], ctypes.c_int),
            "H5Oopen": ([_hid, ctypes.c_char_p, _hid], _hid),
            "H5Oclose": ([_hid], ctypes.c_int),
        }
        for name, (args, res) in sig.items():
            fn = getattr(lib, name)
            fn.argtypes, fn.restype = args, res
        self._call("H5open")
        # Property-list classes and native types are globals filled in by H5open.
        self.FILE_ACCESS = _hid.in_dll(lib, "H5P_CLS_FILE_ACCESS_ID_g").value
        self.DATASET_CREATE = _hid.in_dll(lib, "H5P_CLS_DATASET_CREATE_ID_g").value
        self.DATASET_XFER = _hid.in_dll(lib, "H5P_CLS_DATASET_XFER_ID_g").value
        self.C_S1 = _hid.in_dll(lib, "H5T_C_S1_g").value
        self.native = {dt: _hid.in_dll(lib, g).value for dt, g in _NATIVE.items()}
        try:
            mpio = (lib.H5Pset_fapl_mpio, lib.H5Pset_dxpl_mpio)
        except AttributeError:
            mpio = None
        if mpio is not None:
            # MPI_Comm / MPI_Info are ints in MPICH and pointers in Open MPI: the C type of
            # the handles mpi4py gives (Comm.handle) has the size of an MPI_Comm.
            handle = ctypes.c_int if MPI._sizeof(MPI.Comm) == 4 else ctypes.c_void_p
            mpio[0].argtypes = [_hid, handle, handle]
            mpio[0].restype = ctypes.c_int
            mpio[1].argtypes = [_hid, ctypes.c_int]
            mpio[1].restype = ctypes.c_int
        self.mpio = mpio

    def _call(self, name: str, *args):
        result = getattr(self.lib, name)(*args)
        if result < 0:
            raise RuntimeError(f"VTKHDF output: HDF5 call {name} failed")
        return result


def _dims(values: Iterable[int]) -> ctypes.Array:
    values = list(values)
    return (_hsize * len(values))(*values)


class H5File:
    """An HDF5 file opened collectively on ``comm``: groups, attributes, appendable datasets.

    Datasets are chunked with an unlimited first dimension; :meth:`append` grows one by the
    rows of all ranks and writes each rank's rows at its offset (collective in parallel).
    """

    def __init__(self, comm: MPI.Comm, path: Path, mode: str):
        self.h5 = h5 = _HDF5.get()
        self.comm = comm
        fapl = h5._call("H5Pcreate", h5.FILE_ACCESS)
        self.dxpl = h5._call("H5Pcreate", h5.DATASET_XFER)
        try:
            if comm.size > 1:
                if h5.mpio is None:
                    raise RuntimeError(
                        f"VTKHDF output: the HDF5 library {h5.path} is serial; "
                        "writing on several ranks needs parallel HDF5"
                    )
                comm_h, info_h = comm.handle, MPI.INFO_NULL.handle
                if (
                    h5.mpio[0](fapl, comm_h, info_h) < 0
                    or h5.mpio[1](self.dxpl, _H5FD_MPIO_COLLECTIVE) < 0
                ):
                    raise RuntimeError("VTKHDF output: HDF5 MPI-IO set-up failed")
            name = str(path).encode()
            if mode == "w":
                self.fid = h5._call("H5Fcreate", name, _H5F_ACC_TRUNC, _H5P_DEFAULT, fapl)
            else:
                self.fid = h5._call("H5Fopen", name, _H5F_ACC_RDWR, fapl)
        finally:
            h5._call("H5Pclose", fapl)

    def close(self) -> None:
        self.h5._call("H5Pclose", self.dxpl)
        self.h5._call("H5Fclose", self.fid)

    def group(self, name: str) -> None:
        self.h5._call("H5Gclose", self.h5._call("H5Gcreate2", self.fid, name.encode(), 0, 0, 0))

    def attribute(self, obj: str, name: str, value: str | np.ndarray) -> None:
        """Create or overwrite attribute ``name`` of group ``obj`` (every rank, same value)."""
        h5 = self.h5
        loc = h5._call("H5Oopen", self.fid, obj.encode(), 0)
        try:
            if isinstance(value, str):
                data = value.encode()
                dtype = h5._call("H5Tcopy", h5.C_S1)
                h5._call("H5Tset_size", dtype, len(data) + 1)
                h5._call("H5Tset_strpad", dtype, _H5T_STR_NULLTERM)
                space = h5._call("H5Screate", _H5S_SCALAR)
                buffer = ctypes.create_string_buffer(data, len(data) + 1)
                pointer = ctypes.cast(buffer, ctypes.c_void_p)
            else:
                arr = np.ascontiguousarray(value)
                dtype = h5._call("H5Tcopy", h5.native[arr.dtype])
                space = h5._call("H5Screate_simple", 1, _dims([arr.size]), None)
                pointer = arr.ctypes.data_as(ctypes.c_void_p)
            try:
                if h5.lib.H5Aexists(loc, name.encode()) > 0:
                    attr = h5._call("H5Aopen", loc, name.encode(), 0)
                else:
                    attr = h5._call("H5Acreate2", loc, name.encode(), dtype, space, 0, 0)
                h5._call("H5Awrite", attr, dtype, pointer)
                h5._call("H5Aclose", attr)
            finally:
                h5._call("H5Sclose", space)
                h5._call("H5Tclose", dtype)
        finally:
            h5._call("H5Oclose", loc)

    def create(self, name: str, dtype: np.dtype, trailing: tuple[int, ...], chunk_rows: int):
        """An empty dataset of rows ``trailing`` (chunked, growable along the rows)."""
        h5 = self.h5
        rank = 1 + len(trailing)
        space = h5._call(
            "H5Screate_simple",
            rank,
            _dims([0, *trailing]),
            _dims([_H5S_UNLIMITED, *trailing]),
        )
        dcpl = h5._call("H5Pcreate", h5.DATASET_CREATE)
        try:
            h5._call("H5Pset_chunk", dcpl, rank, _dims([chunk_rows, *trailing]))
            dset = h5._call(
                "H5Dcreate2", self.fid, name.encode(), h5.native[dtype], space, 0, dcpl, 0
            )
            h5._call("H5Dclose", dset)
        finally:
            h5._call("H5Pclose", dcpl)
            h5._call("H5Sclose", space)

    def append(self, name: str, local: np.ndarray, start: int, old: int, new: int) -> None:
        """Grow dataset ``name`` from ``old`` to ``new`` rows; write ``local`` at ``old + start``.

        Collective: every rank calls it with the same ``old`` and ``new``.
        """
        h5 = self.h5
        local = np.ascontiguousarray(local)
        trailing = local.shape[1:]
        rank = 1 + len(trailing)
        dset = h5._call("H5Dopen2", self.fid, name.encode(), 0)
        try:
            if new != old:
                h5._call("H5Dset_extent", dset, _dims([new, *trailing]))
            fspace = h5._call("H5Dget_space", dset)
            rows = local.shape[0]
            if not rows:  # H5Dwrite wants a buffer even when nothing is selected
                local = np.zeros((1, *trailing), dtype=local.dtype)
            mspace = h5._call("H5Screate_simple", rank, _dims(local.shape), None)
            try:
                if rows:
                    zero = _dims([0] * rank)
                    count = _dims([rows, *trailing])
                    h5._call(
                        "H5Sselect_hyperslab",
                        fspace,
                        _H5S_SELECT_SET,
                        _dims([old + start] + [0] * len(trailing)),
                        None,
                        count,
                        None,
                    )
                    h5._call(
                        "H5Sselect_hyperslab", mspace, _H5S_SELECT_SET, zero, None, count, None
                    )
                else:
                    h5._call("H5Sselect_none", fspace)
                    h5._call("H5Sselect_none", mspace)
                h5._call(
                    "H5Dwrite",
                    dset,
                    h5.native[local.dtype],
                    mspace,
                    fspace,
                    self.dxpl,
                    local.ctypes.data_as(ctypes.c_void_p),
                )
            finally:
                h5._call("H5Sclose", mspace)
                h5._call("H5Sclose", fspace)
        finally:
            h5._call("H5Dclose", dset)
