"""Particle migration between ranks: owners by brute force, fields intact, count conserved."""

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx
import dolfinx.mesh

from fenicsx_mpm.migration import LostParticlesError, migrate_particles
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.search import RigidMotion, create_search
from fenicsx_mpm.subdivision import locate_child

TOL = 1e-9


def _box(ghost_mode=dolfinx.mesh.GhostMode.shared_facet):
    return dolfinx.mesh.create_box(
        MPI.COMM_WORLD, [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], [5, 5, 5], ghost_mode=ghost_mode
    )


def _fields(gid):
    """Every field of a particle as a deterministic function of its global id."""
    g = gid.astype(np.float64)
    n = gid.size
    mat = np.eye(3)[None] + 1e-3 * g[:, None, None] * np.arange(9.0).reshape(1, 3, 3)
    return {
        "volume0": 1.0 + g,
        "mass": 2.0 + g,
        "material": (gid % 3).astype(np.int32),
        "volume": 3.0 + g,
        "F": mat,
        "be": 2.0 * mat,
        "tau": -mat,
        "eps_p": 0.1 * g,
        "gid": gid,
        "child": np.zeros(n, dtype=np.int32),
    }


def _particles(msh, rng, per_cell=2, spread=0.3, motion=None):
    """Particles around the centroids of this rank's owned cells, moved by up to ``spread``."""
    comm = msh.comm
    nc = msh.topology.index_map(3).size_local
    v = msh.geometry.x[msh.geometry.dofmaps[0][:nc, :4]]
    cells = np.repeat(np.arange(nc, dtype=np.int32), per_cell)
    X = v[cells].mean(axis=1) + rng.uniform(-spread, spread, (cells.size, 3))
    X = np.clip(X, 0.0, 1.0)
    offset = comm.exscan(cells.size) or 0
    gid = np.arange(offset, offset + cells.size, dtype=np.int64)
    x = X if motion is None else motion.to_current(X)
    return ParticleSet(
        x=x, cell=cells, xi=np.zeros((cells.size, 3)), **_fields(gid)
    ), comm.allreduce(cells.size)


def _check_owned(msh, p, motion=None):
    """Each particle is in an owned cell of this rank (brute force), with matching ξ and child."""
    nc = msh.topology.index_map(3).size_local
    v = msh.geometry.x[msh.geometry.dofmaps[0][:nc, :4]]
    X = p.x if motion is None else motion.to_mesh_frame(p.x)
    assert np.all((p.cell >= 0) & (p.cell < nc))
    J = np.transpose(v[:, 1:] - v[:, :1], (0, 2, 1))
    xi = np.einsum("cij,ncj->nci", np.linalg.inv(J), X[:, None, :] - v[None, :, 0])
    lam = np.concatenate([1.0 - xi.sum(axis=2, keepdims=True), xi], axis=2).min(axis=2)
    rows = np.arange(len(p))
    assert np.all(lam[rows, p.cell] >= -TOL)
    np.testing.assert_allclose(p.xi, xi[rows, p.cell], atol=1e-12)
    np.testing.assert_array_equal(p.child, locate_child(p.xi))


def _check_fields(p):
    expected = _fields(p.gid)
    for name, value in expected.items():
        if name == "child":
            continue
        np.testing.assert_array_equal(getattr(p, name), value, err_msg=name)


@pytest.mark.parametrize(
    "ghost_mode", [dolfinx.mesh.GhostMode.shared_facet, dolfinx.mesh.GhostMode.none]
)
@pytest.mark.parametrize("rotate", [False, True])
def test_migration_to_owner(ghost_mode, rotate):
    comm = MPI.COMM_WORLD
    msh = _box(ghost_mode)
    motion = RigidMotion.about_axis(0.4, (0.3, 0.2, 1.0), (0.5, 0.5, 0.5)) if rotate else None
    rng = np.random.default_rng(23 + comm.rank)
    p, total = _particles(msh, rng, motion=motion)
    search = create_search(msh)
    result = search.locate(p.x, p.cell, motion=motion)
    assert result.num_lost == 0
    p.child[:] = locate_child(np.nan_to_num(result.xi))
    moved = migrate_particles(msh, p, result, motion=motion)
    assert comm.allreduce(len(moved)) == total
    all_gids = np.sort(np.concatenate(comm.allgather(moved.gid)))
    np.testing.assert_array_equal(all_gids, np.arange(total))
    _check_owned(msh, moved, motion)
    _check_fields(moved)
    if comm.size > 1:
        # The test really moved particles between ranks.
        off = result.off_process.size + np.count_nonzero(
            result.cells >= msh.topology.index_map(3).size_local
        )
        assert comm.allreduce(off) > 0


def test_serial_is_a_no_op():
    msh = _box()
    rng = np.random.default_rng(29)
    p, _ = _particles(msh, rng, spread=0.0)
    result = create_search(msh).locate(p.x, p.cell)
    p.child[:] = locate_child(result.xi)
    moved = migrate_particles(msh, p, result)
    if MPI.COMM_WORLD.size == 1:
        assert moved is p
    _check_owned(msh, moved)
    _check_fields(moved)


@pytest.mark.parametrize("on_lost", ["raise", "drop", "keep"])
def test_lost_particles(on_lost):
    comm = MPI.COMM_WORLD
    msh = _box()
    rng = np.random.default_rng(31 + comm.rank)
    p, total = _particles(msh, rng, per_cell=1, spread=0.05)
    # Push every tenth particle out of the cube.
    out = p.gid % 10 == 0
    p.x[out, 0] += 2.0
    expected_lost = np.sort(np.concatenate(comm.allgather(p.gid[out])))
    search = create_search(msh)
    result = search.locate(p.x, p.cell)
    p.child[:] = locate_child(np.nan_to_num(result.xi))
    if on_lost == "raise":
        with pytest.raises(LostParticlesError) as info:
            migrate_particles(msh, p, result, on_lost=on_lost)
        np.testing.assert_array_equal(info.value.gids, expected_lost)
        return
    moved = migrate_particles(msh, p, result, on_lost=on_lost)
    kept = moved.cell >= 0
    lost_here = np.sort(np.concatenate(comm.allgather(moved.gid[~kept])))
    np.testing.assert_array_equal(lost_here, expected_lost if on_lost == "keep" else [])
    assert comm.allreduce(int(np.count_nonzero(kept))) == total - expected_lost.size
    _check_owned(msh, moved.take(kept))
    _check_fields(moved)


def test_bad_input():
    msh = _box()
    rng = np.random.default_rng(37)
    p, _ = _particles(msh, rng, per_cell=1)
    with pytest.raises(ValueError, match="on_lost"):
        migrate_particles(msh, p, on_lost="ignore")
    with pytest.raises(ValueError, match="shape"):
        migrate_particles(msh, p, np.zeros(len(p) + 1, dtype=np.int32))
