"""Checkpoint and restart of an :class:`~fenicsx_mpm.problem.MPMProblem`: the full state.

A checkpoint is a folder holding

* ``manifest.json``: the format and version, the step counter, the state of the grid motion
  and of the moving structures (rotation angle, translation) and the grid's last turn, the
  Newton, solver and material settings, the boundary conditions'
  fingerprints, an identity of the mesh, the names, sizes and SHA-256 digests of the data
  files, and the caller's ``user_data`` (e.g. a demo's step history);
* ``state-<step>-<token>-rank<r>.npz``, one per rank: every particle field (global ids
  included, the parent cell as its original, partition-independent index), and on the
  rank's nodes (owned and ghost, keyed by the original indices of the vertices they sit
  on) the grid displacement ``Ug``, the last converged increment and out-of-balance force
  (which the Newton predictor starts from), and the global ids of dropped particles.

**Atomic writing.** Each rank writes its data file under a new name (temporary file,
fsync, rename); once every rank is done, rank 0 writes the manifest to a temporary file,
fsyncs it and renames it over ``manifest.json`` (an atomic replacement), fsyncs the
folder, and only then removes the data files of the previous checkpoint. A run killed at
any moment leaves either the previous checkpoint or the new one, complete: the manifest
names only files that were complete before it was written.

**Format: NumPy .npz per rank and a JSON manifest.** ``.npz`` is NumPy's documented,
stable format (a zip of ``.npy`` arrays, NEP 1), readable by any NumPy without this
package, and it keeps every array bit for bit, which an exact restart needs. HDF5 is not
needed for it: the files are per rank (nothing is written collectively), and h5py would be
one more dependency (docs/design.md, "File formats and their back ends"). adios4dolfinx
(ADIOS2) stores mesh functions, not the per-particle arrays and small scalars that make up
most of this state, and it is not a dependency. The SHA-256 digests in the manifest turn a
truncated or altered data file into a clear error instead of a silently wrong restart.

**Restart.** :func:`restore_checkpoint` fills a freshly built problem, set up as when the
checkpoint was written (same mesh, materials, settings, boundary conditions for the next
step, same grid motion); everything is checked before anything is changed, so a refused
restore leaves the problem (and the checkpoint) as they were. On the same number of ranks
each rank reads its own file and the run continues bit for bit. On another number of ranks
every rank reads all files and keeps the particles of its owned cells and the values of
its nodes (particles redistributed by cell ownership); the run then continues to the
round-off of the parallel linear solves, not bit for bit.
"""

import hashlib
import io
import json
import os
import secrets
import time
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

from mpi4py import MPI

import numpy as np

import basix
import dolfinx

from fenicsx_mpm.io import check_writable_folder
from fenicsx_mpm.particles import ParticleSet

__all__ = [
    "FORMAT",
    "MANIFEST",
    "VERSION",
    "CheckpointError",
    "find_checkpoint",
    "mesh_identity",
    "node_keys",
    "read_manifest",
    "read_particles",
    "restore_checkpoint",
    "write_checkpoint",
]

FORMAT = "fenicsx_mpm-checkpoint"
"""The ``format`` entry of a manifest."""
VERSION = 2
"""The version of the layout written."""
MANIFEST = "manifest.json"
"""The manifest's file name in a checkpoint folder."""

_PARTICLE_FIELDS = tuple(f.name for f in fields(ParticleSet))
_MIX = 0x9E3779B97F4A7C15  # odd 64-bit constant: multiplying by it mixes the bits of a key
_MASK = (1 << 64) - 1


class CheckpointError(RuntimeError):
    """A checkpoint that cannot be written or restored.

    Unreadable, truncated, corrupted or incomplete, of another mesh, or of a problem set up
    differently; the message names the file.
    """


# ------------------------------------------------------------------ identities and keys
def _hash64(keys: np.ndarray) -> np.ndarray:
    """A 64-bit mix of non-negative integer keys (order-free sums of it fingerprint sets)."""
    with np.errstate(over="ignore"):
        return np.asarray(keys, dtype=np.uint64) * np.uint64(_MIX)


def _set_hash(comm: MPI.Comm, keys: np.ndarray) -> int:
    """Fingerprint of a set of keys spread over the ranks (each key on one rank)."""
    local = int(np.sum(_hash64(keys), dtype=np.uint64)) if keys.size else 0
    return comm.allreduce(local, op=MPI.SUM) & _MASK


def _weights(keys: np.ndarray) -> np.ndarray:
    """Pseudo-random weights in [0.5, 1.5) derived from keys (for fingerprints of values)."""
    return (_hash64(keys) >> np.uint64(11)).astype(np.float64) / 2.0**53 + 0.5


def mesh_identity(msh: dolfinx.mesh.Mesh) -> dict[str, Any]:
    """Partition-independent identity of a mesh: global sizes, cell ids, volume, moments.

    Collective. Counts and the fingerprint of the original cell indices are exact; the
    volume and the first and second moments of the cell centroids are sums that differ
    between partitions only by round-off (compared with a relative tolerance of 1e-10).
    """
    comm = msh.comm
    tdim = msh.topology.dim
    imap = msh.topology.index_map(tdim)
    n = imap.size_local
    x = msh.geometry.x[msh.geometry.dofmaps[0][:n]]
    volume = np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 6.0
    centre = x.mean(axis=1)
    sums = comm.allreduce(
        np.concatenate([[volume.sum()], volume @ centre, volume @ centre**2]), op=MPI.SUM
    )
    inputs = msh.geometry.input_global_indices
    return {
        "num_cells": int(imap.size_global),
        "num_vertices": int(msh.topology.index_map(0).size_global),
        "num_geometry_nodes": int(comm.allreduce(int(np.max(inputs, initial=-1)), op=MPI.MAX)) + 1,
        "cell_ids": _set_hash(comm, msh.topology.original_cell_index[:n].astype(np.int64)),
        "volume": float(sums[0]),
        "moments": [float(v) for v in sums[1:]],
    }


def _identity_differences(saved: dict, current: dict) -> list[str]:
    out = []
    for key in ("num_cells", "num_vertices", "num_geometry_nodes", "cell_ids"):
        if saved.get(key) != current[key]:
            out.append(f"{key} {saved.get(key)} ≠ {current[key]}")
    scale = abs(current["volume"]) + 1e-300
    for key in ("volume", "moments"):
        a = np.atleast_1d(np.asarray(saved.get(key, np.nan), dtype=np.float64))
        b = np.atleast_1d(np.asarray(current[key], dtype=np.float64))
        size = scale if key == "volume" else np.abs(b).max() + scale
        if a.shape != b.shape or not np.all(np.abs(a - b) <= 1e-10 * size):
            out.append(f"{key} {a.tolist()} ≠ {b.tolist()}")
    return out


def node_keys(V: dolfinx.fem.FunctionSpace) -> np.ndarray:
    """Partition-independent key of each local node of a P1-iso-P2 space, ``shape=(num_nodes,)``.

    A vertex node is keyed by the original (input) index ``a`` of its geometry node, an
    edge-midpoint node by the pair ``(a, b)``, ``a < b``, of its edge's vertices:
    ``a * N + b`` with ``N`` the number of geometry nodes (``a * N + a`` for a vertex).

    Raises:
        RuntimeError: If the space's nodes are not at the mesh's vertices and edge midpoints
            (not a P1-iso-P2 space on an affine mesh).
    """
    msh = V.mesh
    geo = msh.geometry.dofmaps[0]
    inputs = msh.geometry.input_global_indices.astype(np.int64)
    count = msh.comm.allreduce(int(np.max(inputs, initial=-1)), op=MPI.MAX) + 1
    vin = inputs[geo]  # (cells, 4): the input index of each cell vertex
    edges = np.asarray(basix.topology(basix.CellType.tetrahedron)[1])  # (6, 2), basix order
    a = np.concatenate([vin, np.minimum(vin[:, edges[:, 0]], vin[:, edges[:, 1]])], axis=1)
    b = np.concatenate([vin, np.maximum(vin[:, edges[:, 0]], vin[:, edges[:, 1]])], axis=1)
    layout = V.dofmap.dof_layout
    position = [layout.entity_dofs(0, i)[0] for i in range(4)]
    position += [layout.entity_dofs(1, j)[0] for j in range(6)]
    dofs = V.dofmap.list[:, position]  # (cells, 10) nodes in entity order
    imap = V.dofmap.index_map
    keys = np.full(imap.size_local + imap.num_ghosts, -1, dtype=np.int64)
    keys[dofs] = a * count + b
    # The nodes must sit where their keys say (vertices, edge midpoints).
    X = V.tabulate_dof_coordinates()[:, :3]
    x = msh.geometry.x[geo]
    where = np.concatenate([x, 0.5 * (x[:, edges[:, 0]] + x[:, edges[:, 1]])], axis=1)
    if np.any(keys < 0) or not np.allclose(X[dofs], where, rtol=0.0, atol=1e-12):
        raise RuntimeError("node_keys: the space is not P1-iso-P2 on an affine mesh")
    return keys


# ------------------------------------------------------------------------------ settings
def _material(m) -> dict[str, Any]:
    params = {f.name: getattr(m, f.name) for f in fields(m)} if is_dataclass(m) else repr(m)
    return {"class": type(m).__name__, "params": params}


def _motion(prob) -> dict[str, Any]:
    return prob.motion.settings()


def _vector(v) -> list[float] | None:
    return None if v is None else [float(x) for x in v]


def _gravity_settings(prob) -> dict[str, Any]:
    """Gravity as set; or, ramped by the steps, its increment (its value is state)."""
    if prob.gravity_per_step is None:
        return {"gravity": _vector(prob.gravity)}
    return {"gravity_per_step": _vector(prob.gravity_per_step)}


def _motion_state(prob) -> dict[str, Any]:
    """The state of what moves with the steps.

    The grid motion's, every moving structure's (in the order of ``bodies()``), every
    load's, and gravity where the steps ramp it.
    """
    out = {
        "grid": prob.motion.state(),
        "bodies": [b.state() for b in prob.bodies()],
        "loads": [load.state() for load in prob.loads],
    }
    if prob.gravity_per_step is not None:
        out["gravity"] = _vector(prob.gravity)
    return out


def _set_motion_state(prob, state: dict[str, Any]) -> None:
    if state.get("gravity") is not None:
        prob.gravity = np.array(state["gravity"], dtype=float)
    prob.motion.set_state(state["grid"])
    for body, s in zip(prob.bodies(), state["bodies"], strict=True):
        body.set_state(s)
    for load, s in zip(prob.loads, state["loads"], strict=True):
        load.set_state(s)


def _solver(prob) -> dict[str, Any]:
    ksp = prob.linear_solver.ksp
    pc = ksp.getPC()
    out = {"ksp_type": ksp.getType(), "pc_type": pc.getType()}
    if pc.getType() in ("lu", "cholesky"):
        out["factor"] = pc.getFactorSolverType()
    return out


def _settings(prob) -> dict[str, Any]:
    """What must be the same in a problem that continues from a checkpoint."""
    newton = {f.name: getattr(prob.newton_options, f.name) for f in fields(prob.newton_options)}
    return {
        "formulation": prob.formulation,
        "small_strain": bool(prob.small_strain),
        "predictor": prob.predictor,
        "integration": prob.integration,
        "on_lost": prob.on_lost,
        "max_cuts": int(prob.max_cuts),
        **newton,  # rtol, atol, max_iterations, max_backtracks, ...
        **_gravity_settings(prob),
        "materials": {str(k): _material(m) for k, m in sorted(prob.materials.items())},
        "motion": _motion(prob),
        "structures": [b.settings() for b in prob.bodies()],
        "loads": [
            {"name": load.name, "kind": load.kind, "per_step": load.per_step.tolist()}
            for load in prob.loads
        ],
        "solver": _solver(prob),
    }


def _bc_fingerprints(prob, keys: np.ndarray, grid_nodes: np.ndarray) -> list[dict[str, Any]]:
    """Each boundary condition's name, components, axis, node set and next increment.

    The increment is that of a full next step at ``grid_nodes``, weighted by pseudo-random
    functions of the node keys and summed over the owned nodes: a different increment or
    node set changes the sum beyond round-off.
    """
    comm, owned = prob.comm, prob._num_owned_nodes
    out = []
    for bc in prob.bcs:
        values = bc.values(grid_nodes, 1.0).reshape(bc.nodes.size, len(bc.components))
        mine = bc.nodes < owned
        k = keys[bc.nodes[mine]]
        w = _weights(k[:, None] * 3 + np.asarray(bc.components, dtype=np.int64)[None, :])
        sums = comm.allreduce(
            np.array([np.sum(w * values[mine]), np.sum(np.abs(w * values[mine]))]), op=MPI.SUM
        )
        out.append(
            {
                "name": bc.name,
                "components": [int(c) for c in bc.components],
                "axis": None if bc.axis is None else [float(v) for v in bc.axis],
                "centre": None if bc.centre is None else [float(v) for v in bc.centre],
                "nodes": int(comm.allreduce(int(k.size), op=MPI.SUM)),
                "node_hash": _set_hash(comm, k),
                "increment": float(sums[0]),
                "increment_scale": float(sums[1]),
            }
        )
    return out


def _bc_differences(saved: list[dict], current: list[dict]) -> list[str]:
    if [b["name"] for b in saved] != [b["name"] for b in current]:
        return [
            f"boundary conditions {[b['name'] for b in saved]} ≠ {[b['name'] for b in current]}"
        ]
    out = []
    for a, b in zip(saved, current, strict=True):
        for key in ("components", "axis", "centre", "nodes", "node_hash"):
            if a.get(key) != b[key]:
                out.append(f"boundary condition {b['name']!r}: {key} {a.get(key)} ≠ {b[key]}")
        tol = 1e-12 * max(a.get("increment_scale", 0.0), b["increment_scale"]) + 1e-300
        if not abs(a.get("increment", np.nan) - b["increment"]) <= tol:
            out.append(
                f"boundary condition {b['name']!r} prescribes another increment for the next "
                "step (set the boundary conditions of that step before restoring)"
            )
    return out


def _setting_differences(saved: dict, current: dict) -> list[str]:
    return [
        f"{key}: checkpoint {saved.get(key)!r}, this problem {value!r}"
        for key, value in current.items()
        if saved.get(key) != value
    ]


# ------------------------------------------------------------------------------ writing
def _fsync_folder(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_file(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file, fsync and rename."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_checkpoint(prob, folder: str | Path, *, user_data: Any = None) -> Path:
    """Write the full state of ``prob`` to the checkpoint folder ``folder`` (collective).

    Args:
        prob: The problem, between load steps.
        folder: The checkpoint folder (created if needed); a previous checkpoint in it is
            replaced atomically.
        user_data: JSON-serialisable data stored with the checkpoint (rank 0's is kept),
            returned by :func:`restore_checkpoint`.

    Returns:
        The manifest's path.

    Raises:
        ValueError: If the folder cannot be written, or ``user_data`` is not JSON.
        CheckpointError: If a rank fails to write its file (the previous checkpoint is
            kept).
    """
    comm = prob.comm
    folder = check_writable_folder(comm, folder, "checkpoint folder")
    error = None
    if comm.rank == 0:
        try:
            json.dumps(user_data)
        except (TypeError, ValueError) as err:
            error = f"user_data is not JSON-serialisable: {err}"
    if (error := comm.bcast(error, root=0)) is not None:
        raise ValueError(f"write_checkpoint: {error}")

    keys = node_keys(prob.V)
    p = prob.particles
    ncells = prob.msh.topology.index_map(3).size_local
    arrays = {name: getattr(p, name) for name in _PARTICLE_FIELDS if name != "cell"}
    arrays["cell_key"] = prob.msh.topology.original_cell_index[:ncells][p.cell].astype(np.int64)
    arrays["node_keys"] = keys
    arrays["Ug"] = prob.forms.Ug.x.array.reshape(-1, 3)
    for name in ("last_increment", "last_out_of_balance"):
        value = getattr(prob, name)
        if value is not None:
            arrays[name] = np.asarray(value).reshape(-1, 3)
    lost = [np.asarray(g, dtype=np.int64) for g in prob.lost_gids]
    arrays["lost_gids"] = np.concatenate(lost) if lost else np.zeros(0, np.int64)
    arrays["lost_counts"] = np.array([g.size for g in lost], dtype=np.int64)

    # Collective parts first, so that a failure below is the only thing left to agree on.
    identity = mesh_identity(prob.msh)
    bcs = _bc_fingerprints(prob, keys, prob.grid_nodes)
    num_particles = comm.allreduce(len(p), op=MPI.SUM)
    step = int(prob.step_index)
    token = comm.bcast(secrets.token_hex(4) if comm.rank == 0 else None, root=0)
    name = f"state-{step:06d}-{token}-rank{comm.rank:04d}.npz"
    entry = {"name": name, "rank": comm.rank, "particles": len(p)}
    try:
        buffer = io.BytesIO()
        np.savez(buffer, **arrays)
        data = buffer.getvalue()
        entry["sha256"] = hashlib.sha256(data).hexdigest()
        entry["bytes"] = len(data)
        _write_file(folder / name, data)
    except OSError as err:
        entry["error"] = f"{folder / name}: {err}"
    entries = comm.gather(entry, root=0)

    error = None
    if comm.rank == 0:
        failed = [e["error"] for e in entries if "error" in e]
        if failed:
            error = f"checkpoint not written, the previous one is kept: {failed[0]}"
        else:
            motion = prob.motion
            manifest = {
                "format": FORMAT,
                "version": VERSION,
                "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "step": step,
                "ranks": comm.size,
                "num_particles": int(num_particles),
                "angle": float(motion.angle) if hasattr(motion, "angle") else None,
                "motion_state": _motion_state(prob),
                "linear_solver_state": prob.linear_solver.state(),
                "last_grid_rotation": None
                if prob._last_grid_rotation is None
                else np.asarray(prob._last_grid_rotation).tolist(),
                "mesh": identity,
                "settings": _settings(prob),
                "bcs": bcs,
                "files": [
                    {k: e[k] for k in ("name", "rank", "particles", "sha256", "bytes")}
                    for e in entries
                ],
                "user_data": user_data,
            }
            try:
                _fsync_folder(folder)  # the data files' renames are durable first
                _write_file(folder / MANIFEST, json.dumps(manifest, indent=1).encode())
                _fsync_folder(folder)
            except OSError as err:
                error = f"checkpoint manifest {folder / MANIFEST} not written: {err}"
            else:  # the new checkpoint is complete: the previous one's files may go
                keep = {e["name"] for e in entries}
                for old in folder.glob("state-*.npz*"):
                    if old.name not in keep:
                        old.unlink(missing_ok=True)
    if (error := comm.bcast(error, root=0)) is not None:
        (folder / name).unlink(missing_ok=True)  # named by no manifest
        raise CheckpointError(error)
    return folder / MANIFEST


# ------------------------------------------------------------------------------ reading
def read_manifest(folder: str | Path, comm: MPI.Comm = MPI.COMM_SELF) -> dict[str, Any]:
    """The manifest of a checkpoint folder, checked for format and version.

    Rank 0 of ``comm`` reads it and every rank gets the same answer (or error).

    Raises:
        CheckpointError: If the manifest is missing, unreadable (truncated or corrupted),
            or not a manifest of this format and version; naming the file.
    """
    path = Path(folder) / MANIFEST
    result: Any = None
    if comm.rank == 0:
        try:
            result = json.loads(path.read_bytes())
            if not isinstance(result, dict) or result.get("format") != FORMAT:
                result = f"checkpoint manifest {path} is not a {FORMAT} manifest"
            elif result.get("version") != VERSION:
                result = (
                    f"checkpoint manifest {path} has version {result.get('version')!r}, "
                    f"this code reads version {VERSION}"
                )
        except FileNotFoundError:
            result = f"checkpoint manifest {path} does not exist (no checkpoint in {folder})"
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            result = f"checkpoint manifest {path} is unreadable (truncated or corrupted): {err}"
    result = comm.bcast(result, root=0)
    if isinstance(result, str):
        raise CheckpointError(result)
    return result


def find_checkpoint(
    path: str | Path, formulation: str, comm: MPI.Comm = MPI.COMM_SELF
) -> Path | None:
    """The checkpoint of a formulation (or a run's name) in ``path``, or ``None``.

    Runs that keep one checkpoint per formulation (the demos' ``OUT/checkpoint_<F|Fbar>``)
    or per named run (``OUT/checkpoint_pile``) are restarted from their output folder:
    ``path/checkpoint_<formulation>`` is looked at first, then ``path`` itself. A folder
    named ``checkpoint_<formulation>`` counts; any other counts if the formulation of its
    checkpoint is ``formulation``. Collective over ``comm``.

    Raises:
        CheckpointError: If a manifest found there is unreadable.
    """
    path = Path(path)
    for folder in (path / f"checkpoint_{formulation}", path):
        if comm.bcast((folder / MANIFEST).is_file() if comm.rank == 0 else None, root=0):
            settings = read_manifest(folder, comm)["settings"]
            named = folder.name == f"checkpoint_{formulation}"
            if named or settings["formulation"] == formulation:
                return folder
    return None


def _read_data(folder: Path, entry: dict) -> dict[str, np.ndarray]:
    """One rank file's arrays, checked against the manifest's size and digest."""
    path = folder / entry["name"]
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(
            f"checkpoint file {path} named by {folder / MANIFEST} is missing"
        ) from None
    except OSError as err:
        raise CheckpointError(f"checkpoint file {path} is unreadable: {err}") from None
    if len(data) != entry["bytes"] or hashlib.sha256(data).hexdigest() != entry["sha256"]:
        raise CheckpointError(
            f"checkpoint file {path} is corrupted: {len(data)} bytes whose SHA-256 differs "
            f"from the manifest's ({entry['bytes']} bytes; truncated or overwritten?)"
        )
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        raise CheckpointError(f"checkpoint file {path} is unreadable: {err}") from None


def _collective(comm: MPI.Comm, function, *args):
    """``function(*args)`` on every rank; a CheckpointError on any rank is raised on all."""
    result, error = None, None
    try:
        result = function(*args)
    except CheckpointError as err:
        error = str(err)
    errors = comm.allgather(error)
    first = next((e for e in errors if e is not None), None)
    if first is not None:
        raise CheckpointError(first)
    return result


def _read_all(folder: Path, manifest: dict) -> list[dict[str, np.ndarray]]:
    return [_read_data(folder, e) for e in sorted(manifest["files"], key=lambda e: e["rank"])]


def _lookup(sorted_keys: np.ndarray, order: np.ndarray, wanted: np.ndarray) -> np.ndarray:
    """Row of each wanted key in the key array ``sorted_keys`` came from, -1 where absent.

    ``sorted_keys = keys[order]`` with ``order`` an argsort of ``keys``.
    """
    if sorted_keys.size == 0:
        return np.full(wanted.shape, -1, dtype=np.int64)
    pos = np.minimum(np.searchsorted(sorted_keys, wanted), sorted_keys.size - 1)
    return np.where(sorted_keys[pos] == wanted, order[pos], -1)


def restore_checkpoint(prob, folder: str | Path) -> Any:
    """Restore the state of a checkpoint into a freshly built problem (collective).

    ``prob`` must be set up as the checkpointed problem was when it was written: the same
    mesh (checked by :func:`mesh_identity`), materials, formulation, Newton and solver
    settings, grid motion (axis, centre, angle per step) and boundary conditions for the
    next step (names, nodes, components and increments, checked by fingerprints). Its
    particles, grid displacement, step counter, rotation angle, last converged increment
    and out-of-balance force, last grid turn and dropped particles are replaced.

    Args:
        prob: The problem to fill.
        folder: The checkpoint folder.

    Returns:
        The ``user_data`` stored with the checkpoint.

    Raises:
        CheckpointError: If the checkpoint is missing, unreadable, truncated or corrupted,
            of another mesh, or of a problem set up differently (naming the differences);
            nothing is changed then.
    """
    comm = prob.comm
    folder = Path(folder)
    manifest = read_manifest(folder, comm)
    where = f"checkpoint {folder / MANIFEST}"
    if diff := _identity_differences(manifest["mesh"], mesh_identity(prob.msh)):
        raise CheckpointError(f"{where} was written for another mesh: {'; '.join(diff)}")
    if diff := _setting_differences(manifest["settings"], _settings(prob)):
        raise CheckpointError(f"{where}: the problem is set up differently: {'; '.join(diff)}")
    entries = {e["rank"]: e for e in manifest["files"]}
    if sorted(entries) != list(range(manifest["ranks"])):
        raise CheckpointError(f"{where} does not name one file per rank")

    keys = node_keys(prob.V)
    ncells = prob.msh.topology.index_map(3).size_local
    cell_ids = prob.msh.topology.original_cell_index[:ncells].astype(np.int64)
    cell_order = np.argsort(cell_ids)
    sorted_cells = cell_ids[cell_order]

    # Same ranks and partition: each rank's own file holds exactly its particles and nodes.
    own = None
    if manifest["ranks"] == comm.size:
        own = _collective(comm, _read_data, folder, entries[comm.rank])
        fits = np.array_equal(own["node_keys"], keys) and bool(
            np.all(_lookup(sorted_cells, cell_order, own["cell_key"]) >= 0)
        )
        if not comm.allreduce(fits, op=MPI.LAND):
            own = None
    parts = [own] if own is not None else _collective(comm, _read_all, folder, manifest)

    # Particles: those in this rank's owned cells, in the order of the files.
    rows = {name: np.concatenate([d[name] for d in parts]) for name in parts[0]}
    cell = _lookup(sorted_cells, cell_order, rows["cell_key"])
    mine = cell >= 0
    particle_arrays = {name: rows[name][mine] for name in _PARTICLE_FIELDS if name != "cell"}
    particle_arrays["cell"] = cell[mine].astype(np.int32)
    if comm.allreduce(int(mine.sum()), op=MPI.SUM) != manifest["num_particles"]:
        raise CheckpointError(
            f"{where}: its particles are not all in cells of this mesh's partition"
        )
    particles = ParticleSet(**particle_arrays)

    # Node values: by key, from whichever file holds the node (owned and ghost copies agree).
    node_order = np.argsort(rows["node_keys"], kind="stable")
    at = _lookup(rows["node_keys"][node_order], node_order, keys)
    if not comm.allreduce(bool(np.all(at >= 0)), op=MPI.LAND):
        raise CheckpointError(f"{where}: grid nodes of this mesh are missing from it")
    Ug = rows["Ug"][at]
    state = {  # stored by every rank's file or by none (set at the same commit on all)
        name: rows[name][at].ravel().copy() if name in rows else None
        for name in ("last_increment", "last_out_of_balance")
    }

    # The boundary conditions must prescribe what they did, on the restored grid with the
    # structures where they were (a structure's increment turns about its current axis).
    grid = prob._X_nodes + Ug
    before = _motion_state(prob)
    _set_motion_state(prob, manifest["motion_state"])
    if diff := _bc_differences(manifest["bcs"], _bc_fingerprints(prob, keys, grid)):
        _set_motion_state(prob, before)
        raise CheckpointError(f"{where}: {'; '.join(diff)}")

    # Everything is checked: take the state.
    prob.particles = particles
    prob.forms.Ug.x.array[:] = Ug.ravel()
    prob.last_increment = state["last_increment"]
    prob.last_out_of_balance = state["last_out_of_balance"]
    rotation = manifest["last_grid_rotation"]
    prob._last_grid_rotation = None if rotation is None else np.asarray(rotation, np.float64)
    prob.step_index = int(manifest["step"])
    # Where reusing old factors paid (absent from checkpoints written before it was kept).
    prob.linear_solver.set_state(manifest.get("linear_solver_state", {}))
    lost, counts = parts[0]["lost_gids"], parts[0]["lost_counts"]
    prob.lost_gids = np.split(lost, np.cumsum(counts)[:-1]) if counts.size else []
    return manifest["user_data"]


def read_particles(folder: str | Path) -> dict[str, np.ndarray]:
    """Every particle of a checkpoint, all ranks' files together, sorted by global id.

    For post-processing and comparisons without a mesh or a problem (run on one process).

    Returns:
        The particle fields by name (``cell`` as ``cell_key``, the original cell index),
        and ``step``, the step counter, as a 0-d array.

    Raises:
        CheckpointError: As :func:`restore_checkpoint`, for a bad manifest or data file.
    """
    folder = Path(folder)
    manifest = read_manifest(folder)
    parts = _read_all(folder, manifest)
    names = [n for n in _PARTICLE_FIELDS if n != "cell"] + ["cell_key"]
    rows = {name: np.concatenate([d[name] for d in parts]) for name in names}
    order = np.argsort(rows["gid"], kind="stable")
    out = {name: a[order] for name, a in rows.items()}
    out["step"] = np.array(manifest["step"])
    return out
