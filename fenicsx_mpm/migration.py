"""Send particles to the MPI rank that owns their cell.

After a search (:mod:`fenicsx_mpm.search`) each rank knows, for its
particles, a local cell (owned or ghost) or that the particle left its local
mesh. :func:`migrate_particles` moves

* particles in a ghost cell to the rank owning that cell (the cell travels as
  its global index and is turned back into the owner's local index there),
* particles in no local cell to the rank that DOLFINx's
  :func:`dolfinx.geometry.determine_point_ownership` finds for them,

with one ``alltoallv`` of packed float and one of packed integer arrays
holding every field of the :class:`~fenicsx_mpm.particles.ParticleSet`.
Particles in no cell of any rank are *lost*: the caller chooses to raise,
drop or keep them (``on_lost``).
"""

from collections.abc import Callable
from typing import Literal

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.geometry
import dolfinx.mesh

from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.search import RigidMotion, SearchResult, pull_back
from fenicsx_mpm.subdivision import locate_child

__all__ = ["LostParticlesError", "migrate_particles"]


class LostParticlesError(RuntimeError):
    """Particles are in no cell of the mesh on any rank.

    Attributes:
        gids: Global ids of the lost particles (all ranks), sorted.
    """

    def __init__(self, gids: np.ndarray):
        self.gids = np.asarray(gids)
        shown = ", ".join(str(g) for g in self.gids[:20])
        more = " ..." if self.gids.size > 20 else ""
        super().__init__(f"{self.gids.size} particles left the mesh (global ids {shown}{more})")


def _lost(comm: MPI.Comm, gids: np.ndarray) -> np.ndarray:
    """All ranks' lost global ids, sorted (collective)."""
    return np.sort(np.concatenate(comm.allgather(np.asarray(gids, dtype=np.int64))))


def _handle_lost(
    comm: MPI.Comm, particles: ParticleSet, lost: np.ndarray, on_lost: str
) -> ParticleSet:
    """Apply the ``on_lost`` policy to the rows ``lost`` (boolean mask) of ``particles``."""
    num = comm.allreduce(int(np.count_nonzero(lost)), op=MPI.SUM)
    if num == 0 or on_lost == "keep":
        return particles
    if on_lost == "raise":
        raise LostParticlesError(_lost(comm, particles.gid[lost]))
    return particles.take(~lost)


def _pack(particles: ParticleSet, order: np.ndarray) -> tuple[np.ndarray, np.ndarray, list]:
    """Rows ``order`` of every field as one float64 and one int64 block, and the layout."""
    floats, ints, layout = [], [], []
    for name, a in particles.arrays().items():
        flat = a[order].reshape(order.size, int(np.prod(a.shape[1:], dtype=np.int64)))
        is_int = np.issubdtype(a.dtype, np.integer)
        (ints if is_int else floats).append(flat.astype(np.int64 if is_int else np.float64))
        layout.append((name, a.dtype, a.shape[1:], is_int, flat.shape[1]))
    f = np.hstack(floats) if floats else np.empty((order.size, 0))
    i = np.hstack(ints) if ints else np.empty((order.size, 0), dtype=np.int64)
    return np.ascontiguousarray(f), np.ascontiguousarray(i), layout


def _unpack(f: np.ndarray, i: np.ndarray, layout: list) -> ParticleSet:
    """Inverse of :func:`_pack`."""
    out, fo, io = {}, 0, 0
    n = f.shape[0]
    for name, dtype, shape, is_int, width in layout:
        if is_int:
            block, io = i[:, io : io + width], io + width
        else:
            block, fo = f[:, fo : fo + width], fo + width
        out[name] = np.ascontiguousarray(block.reshape((n, *shape)).astype(dtype))
    return ParticleSet(**out)


def _exchange(comm: MPI.Comm, block: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``alltoallv`` of the rows of ``block`` (sorted by destination, ``counts`` per rank)."""
    width = block.shape[1]
    recv_counts = np.asarray(comm.alltoall(counts.tolist()), dtype=np.int64)
    send = np.ascontiguousarray(block).ravel()
    recv = np.empty(int(recv_counts.sum()) * width, dtype=block.dtype)
    if width:
        sc, rc = counts * width, recv_counts * width
        sd = np.concatenate([[0], np.cumsum(sc)[:-1]])
        rd = np.concatenate([[0], np.cumsum(rc)[:-1]])
        comm.Alltoallv([send, (sc, sd)], [recv, (rc, rd)])
    return recv.reshape(-1, width)


def migrate_particles(
    msh: dolfinx.mesh.Mesh,
    particles: ParticleSet,
    result: SearchResult | np.ndarray | None = None,
    *,
    motion: RigidMotion | None = None,
    to_mesh: Callable[[np.ndarray], np.ndarray] | None = None,
    on_lost: Literal["raise", "drop", "keep"] = "raise",
) -> ParticleSet:
    """Move every particle to the rank owning the cell that contains it.

    Collective. Particles already in an owned cell stay (with their fields
    untouched); received particles get ``cell`` = the owner's local cell,
    ``xi`` recomputed there and ``child = locate_child(xi)``.

    Args:
        msh: The mesh the particles were located on.
        particles: This rank's particles; if ``result`` is given its cells
            (and reference coordinates, for a :class:`SearchResult`) are
            written into ``particles.cell`` and ``particles.xi`` first, in place.
        result: The search result, or just the local cells
            (``shape=(n,)``, ``-1`` for none); ``None`` uses ``particles.cell``.
        motion: The mesh's current rigid motion, if any (positions are
            mapped to the mesh's own frame to find owners).
        to_mesh: Or, for any grid motion, the map from current positions to the
            initial mesh (:attr:`fenicsx_mpm.motion.GridStep.to_mesh`).
        on_lost: What to do with particles in no cell on any rank: raise
            :class:`LostParticlesError` (on every rank, naming their global
            ids), drop them, or keep them on their rank with ``cell == -1``.

    Returns:
        The particles owned by this rank, every one with
        ``0 <= cell < index_map(3).size_local`` (unless kept lost). Serially
        the same object.

    Raises:
        ValueError: If ``result`` does not match the particles or ``on_lost`` is unknown.
        LostParticlesError: With ``on_lost="raise"``, if any particle is in no cell.
    """
    if on_lost not in ("raise", "drop", "keep"):
        raise ValueError(f"on_lost must be 'raise', 'drop' or 'keep', got {on_lost!r}")
    n = len(particles)
    if isinstance(result, SearchResult):
        if result.cells.shape != (n,):
            raise ValueError(f"search result has {result.cells.shape[0]} points, expected {n}")
        particles.cell[:] = result.cells
        particles.xi[:] = result.xi
    elif result is not None:
        cells = np.asarray(result)
        if cells.shape != (n,):
            raise ValueError(f"cells have shape {cells.shape}, expected ({n},)")
        particles.cell[:] = cells

    comm = msh.comm
    imap = msh.topology.index_map(3)
    size_local = imap.size_local
    cell = particles.cell
    if cell.size and cell.max() >= size_local + imap.num_ghosts:
        raise ValueError("particle cells beyond the local mesh")
    if comm.size == 1:
        return _handle_lost(comm, particles, cell < 0, on_lost)

    rank = comm.rank
    dest = np.full(n, rank, dtype=np.int32)
    ghost = np.flatnonzero(cell >= size_local)
    dest[ghost] = imap.owners[cell[ghost] - size_local]
    global_cell = np.full(n, -1, dtype=np.int64)
    global_cell[ghost] = imap.local_to_global(cell[ghost].astype(np.int32))

    # Particles off the local mesh: ask DOLFINx which rank holds them.
    missing = np.flatnonzero(cell < 0)
    if to_mesh is None and motion is not None:
        to_mesh = motion.to_mesh_frame
    X = particles.x if to_mesh is None else to_mesh(particles.x)
    X = np.ascontiguousarray(X, dtype=np.float64)
    ownership = dolfinx.geometry.determine_point_ownership(msh, X[missing], 0.0)
    owner = np.asarray(ownership.src_owner, dtype=np.int32)
    dest[missing] = owner
    lost = dest < 0
    num_lost = comm.allreduce(int(np.count_nonzero(lost)), op=MPI.SUM)
    if num_lost and on_lost == "raise":
        raise LostParticlesError(_lost(comm, particles.gid[lost]))
    # Particles without a cell go through the exchange even when this rank
    # owns them, so that every point DOLFINx assigned is matched below.
    moving = np.flatnonzero(~lost & ((dest != rank) | (cell < 0)))
    staying = np.flatnonzero((dest == rank) & (cell >= 0))
    if on_lost == "keep":
        staying = np.sort(np.concatenate([staying, np.flatnonzero(lost)]))
    moving = moving[np.argsort(dest[moving], kind="stable")]
    counts = np.bincount(dest[moving], minlength=comm.size).astype(np.int64)
    f, i, layout = _pack(particles, moving)
    i = np.hstack([i, global_cell[moving, None]])
    f = np.hstack([f, X[moving]])
    recv_f = _exchange(comm, f, counts)
    recv_i = _exchange(comm, i, counts)
    recv_counts = np.asarray(comm.alltoall(counts.tolist()), dtype=np.int64)
    recv_src = np.repeat(np.arange(comm.size), recv_counts)
    recv_X = recv_f[:, -3:]
    recv_gcell = recv_i[:, -1]
    received = _unpack(recv_f[:, :-3], recv_i[:, :-1], layout)

    # Cells of the received particles on this rank.
    local = np.full(len(received), -1, dtype=np.int32)
    by_ghost = recv_gcell >= 0
    local[by_ghost] = imap.global_to_local(recv_gcell[by_ghost])
    by_point = np.flatnonzero(~by_ghost)
    if by_point.size != ownership.dest_points.shape[0]:
        raise RuntimeError("particle migration: point ownership and received particles differ")
    if by_point.size:
        # Pair the received particles with DOLFINx's owned points: same source, same coordinates.
        dp = np.asarray(ownership.dest_points, dtype=np.float64).reshape(-1, 3)
        ds = np.asarray(ownership.dest_owner)
        a = np.lexsort((*recv_X[by_point].T[::-1], recv_src[by_point]))
        b = np.lexsort((*dp.T[::-1], ds))
        if not np.array_equal(recv_X[by_point][a], dp[b]):
            raise RuntimeError("particle migration: received positions do not match owned points")
        local[by_point[a]] = np.asarray(ownership.dest_cells)[b]
    if np.any(local < 0) or np.any(local >= size_local):
        raise RuntimeError("particle migration: a received particle is not in an owned cell")
    received.cell[:] = local
    received.xi[:] = pull_back(msh, recv_X, local)
    received.child[:] = locate_child(received.xi) if len(received) else received.child

    return ParticleSet.concatenate([particles.take(staying), received])
