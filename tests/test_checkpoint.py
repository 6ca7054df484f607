"""Checkpoint and restart against uninterrupted runs.

* A demo run killed with SIGKILL in the middle of a load step after a checkpoint, then
  restarted from it, ends with the particle state and the torque (vane) or reaction
  (stretch) of an uninterrupted run to 1e-12, and its summary holds the whole history from
  step 1 (serially and on 2 ranks; the 2-rank vane with SuperLU_dist: MUMPS's parallel
  factorisation is not reproducible from run to run, so two uninterrupted MUMPS runs
  already differ by ~1e-11).
* In the library, a restored problem holds exactly the checkpointed state (particles,
  grid, step, rotation, the predictor's start) and continues as the uninterrupted run to
  1e-12 (following and rotating grids); restored on another number of ranks (particles
  redistributed by cell ownership) it continues to 1e-8, the agreement of runs on
  different rank counts.
* Truncated, corrupted or missing files are refused with the file named, and nothing is
  changed or overwritten; a checkpoint of another mesh, or of a problem set up
  differently, is refused; a write that fails keeps the previous checkpoint.
"""

import json
import shutil
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest
from demo_runs import error_line, long_run, run_demo, run_demo_killed, write_tiny_vane_mesh

import fenicsx_mpm.checkpoint as ckpt
from fenicsx_mpm.boundary import fixed, prescribed_displacement
from fenicsx_mpm.checkpoint import CheckpointError, read_manifest, read_particles
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.meshes import create_five_tet_cube, cube_boundary_facets, load_vane_mesh
from fenicsx_mpm.problem import MPMProblem

COMM = MPI.COMM_WORLD
STRETCH, VANE = "demo_uniaxial_stretch.py", "demo_vane_shear.py"
FLOAT_FIELDS = ("x", "volume0", "mass", "xi", "volume", "F", "be", "tau", "eps_p")
INT_FIELDS = ("gid", "cell_key", "child", "material")
SUPERLU = {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "superlu_dist"}


def assert_same_particles(a: dict, b: dict, rtol: float) -> float:
    """Every particle field of ``a`` and ``b`` (sorted by gid) agrees; the largest difference.

    Float fields to ``rtol`` relative to the field's largest magnitude, integer fields
    (ids, cells, children, materials) exactly.
    """
    worst = 0.0
    for name in INT_FIELDS:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    for name in FLOAT_FIELDS:
        assert a[name].shape == b[name].shape, name
        scale = max(float(np.abs(a[name]).max()), 1e-300)
        diff = float(np.abs(a[name] - b[name]).max()) / scale
        assert diff <= rtol, (name, diff)
        worst = max(worst, diff)
    return worst


# --------------------------------------------------------------- killed and restarted demos
def _stretch_args(steps: int) -> tuple[str, ...]:
    return ("--formulation", "F", "--compare", "", "--no-progress", "--steps", str(steps))


@pytest.mark.serial
@pytest.mark.parametrize("ranks", [1, 2])
def test_killed_stretch_demo_restarts_exactly(tmp_path, ranks):
    common = (*_stretch_args(6), "--checkpoint-every", "2")
    _, ref = run_demo(STRETCH, tmp_path / "ref", *common, ranks=ranks)
    killed = tmp_path / "killed"
    run_demo_killed(STRETCH, killed, *common, kill_at_step=5, ranks=ranks)
    # Killed in step 5: the checkpoint of step 4 is complete, nothing later exists.
    assert read_manifest(killed / "checkpoint_F")["step"] == 4
    assert not (killed / "summary.json").exists()
    _, s = run_demo(STRETCH, tmp_path / "restarted", *common, "--restart", str(killed), ranks=ranks)
    assert s["restarted_from"] == {"F": 4} and s["error"] is None
    a, b = ref["formulations"]["F"]["steps"], s["formulations"]["F"]["steps"]
    assert [st["step"] for st in b] == [1, 2, 3, 4, 5, 6]  # the whole history
    for sa, sb in zip(a, b, strict=True):
        for key in ("reaction_top", "tau22_mean", "tau22_min", "tau22_max", "tau22_weighted"):
            assert sb[key] == pytest.approx(sa[key], rel=1e-12, abs=1e-12), key
        assert sb["newton_iterations"] == sa["newton_iterations"]
    assert_same_particles(
        read_particles(tmp_path / "ref" / "checkpoint_F"),
        read_particles(tmp_path / "restarted" / "checkpoint_F"),
        rtol=1e-12,
    )


@pytest.mark.serial
def test_killed_stretch_demo_with_chosen_steps_restarts_exactly(tmp_path):
    # The controller's state is in the checkpoint: the restarted run takes the same steps.
    common = (*_stretch_args(3), "--step-control", "adaptive", "--checkpoint-every", "2")
    _, ref = run_demo(STRETCH, tmp_path / "ref", *common)
    killed = tmp_path / "killed"
    run_demo_killed(STRETCH, killed, *common, kill_at_step=5)
    assert read_manifest(killed / "checkpoint_F")["step"] == 4
    _, s = run_demo(STRETCH, tmp_path / "restarted", *common, "--restart", str(killed))
    assert s["restarted_from"] == {"F": 4} and s["error"] is None
    a, b = ref["formulations"]["F"]["steps"], s["formulations"]["F"]["steps"]
    assert len(a) > 5 and [st["size"] for st in b] == pytest.approx([st["size"] for st in a])
    for sa, sb in zip(a, b, strict=True):
        assert sb["tau22_mean"] == pytest.approx(sa["tau22_mean"], rel=1e-12)
        assert sb["newton_iterations"] == sa["newton_iterations"]


@pytest.mark.serial
@pytest.mark.parametrize("ranks", [1, 2])
def test_killed_vane_demo_restarts_exactly(tmp_path, ranks):
    mesh = write_tiny_vane_mesh(tmp_path / "tiny.xdmf")
    common = ("--mesh", str(mesh), "--formulation", "Fbar", "--no-xdmf", "--steps", "4")
    # The rotation per step changes after step 3, i.e. between the checkpoint and the end.
    common += ("--late-after", "3", "--checkpoint-every", "2")
    if ranks > 1:
        common += ("--solver", "superlu_dist")
    _, ref = run_demo(VANE, tmp_path / "ref", *common, ranks=ranks)
    killed = tmp_path / "killed"
    run_demo_killed(VANE, killed, *common, kill_at_step=3, ranks=ranks)
    assert read_manifest(killed / "checkpoint_Fbar")["step"] == 2
    _, s = run_demo(VANE, tmp_path / "restarted", *common, "--restart", str(killed), ranks=ranks)
    assert s["restarted_from"] == {"Fbar": 2}
    assert len(s["torque"]["Fbar"]) == 5 and len(s["newton_iterations"]["Fbar"]) == 4
    np.testing.assert_allclose(s["torque"]["Fbar"], ref["torque"]["Fbar"], rtol=1e-12, atol=0)
    assert s["newton_iterations"] == ref["newton_iterations"]
    assert s["torque_check"] == ref["torque_check"]  # step 1's, carried by the checkpoint
    assert_same_particles(
        read_particles(tmp_path / "ref" / "checkpoint_Fbar"),
        read_particles(tmp_path / "restarted" / "checkpoint_Fbar"),
        rtol=1e-12,
    )


@pytest.mark.serial
def test_stretch_restarted_on_two_ranks_from_one(tmp_path):
    """A restart on another number of ranks: to the agreement of runs on 1 and 2 ranks."""
    common = (*_stretch_args(6), "--checkpoint-every", "3")
    _, ref = run_demo(STRETCH, tmp_path / "ref", *common)
    run_demo(STRETCH, tmp_path / "first", *_stretch_args(3), "--checkpoint-every", "3")
    _, s = run_demo(
        STRETCH, tmp_path / "second", *common, "--restart", str(tmp_path / "first"), ranks=2
    )
    assert s["parameters"]["ranks"] == 2 and s["restarted_from"] == {"F": 3}
    steps = s["formulations"]["F"]["steps"]
    for sa, sb in zip(ref["formulations"]["F"]["steps"], steps, strict=True):
        assert sb["reaction_top"] == pytest.approx(sa["reaction_top"], rel=1e-8)
    assert_same_particles(
        read_particles(tmp_path / "ref" / "checkpoint_F"),
        read_particles(tmp_path / "second" / "checkpoint_F"),
        rtol=1e-8,
    )


@pytest.mark.serial
def test_demo_refuses_a_corrupted_checkpoint_and_overwrites_nothing(tmp_path):
    first = tmp_path / "first"
    run_demo(STRETCH, first, *_stretch_args(2), "--checkpoint-every", "2")
    folder = first / "checkpoint_F"
    data = next(folder.glob("state-*.npz"))
    data.write_bytes(data.read_bytes()[:-100])  # truncated
    before = {f.name: f.read_bytes() for f in folder.iterdir()}
    # Restarting into the same OUT (the usual case): refused before any new checkpoint.
    common = (*_stretch_args(4), "--checkpoint-every", "1", "--restart", str(first))
    proc, s = run_demo(STRETCH, first, *common, status=1)
    line = error_line(proc, STRETCH)
    assert f"checkpoint file {data} is corrupted" in line
    assert "checkpoint file" in s["error"] and s["formulations"] == {}
    assert {f.name: f.read_bytes() for f in folder.iterdir()} == before


# ---------------------------------------------------------------------- in the library
def _stretch(comm: MPI.Comm = COMM, *, rtol: float = 1e-9, edge: float = 2.0) -> MPMProblem:
    msh = create_five_tet_cube(comm, edge=edge)
    prob = MPMProblem(
        msh,
        create_particles(msh, "paper11"),
        HenckyVonMises(E=1e3, nu=0.3, rho_y=400.0),
        mesh_motion="follow",
        rtol=rtol,
        petsc_options=SUPERLU if COMM.size > 1 else None,  # the same on COMM_SELF
        petsc_options_prefix="ckpt_stretch_",
    )
    f = cube_boundary_facets(msh, edge=edge)
    prob.set_bcs(
        [
            fixed(prob.V, f["x0"], components=[0], name="x0"),
            fixed(prob.V, f["y0"], components=[1], name="y0"),
            fixed(prob.V, f["z0"], components=[2], name="z0"),
            prescribed_displacement(
                prob.V, f["y1"], [0, 0.2 * edge, 0], components=[1], name="top"
            ),
        ]
    )
    return prob


def _vane(comm: MPI.Comm, mesh: Path) -> MPMProblem:
    return long_run.Vane(
        comm,
        mesh=load_vane_mesh(comm, mesh),
        petsc_options=SUPERLU if COMM.size > 1 else None,  # the same on COMM_SELF
        petsc_options_prefix="ckpt_vane_",
    ).prob


def _state(prob: MPMProblem) -> dict:
    """Every particle field of every rank, sorted by gid (cells by original index)."""
    p = prob.particles
    ncells = prob.msh.topology.index_map(3).size_local
    local = {name: getattr(p, name) for name in (*FLOAT_FIELDS, "gid", "child", "material")}
    local["cell_key"] = prob.msh.topology.original_cell_index[:ncells][p.cell].astype(np.int64)
    rows = {k: np.concatenate(prob.comm.allgather(v)) for k, v in local.items()}
    order = np.argsort(rows["gid"])
    return {k: v[order] for k, v in rows.items()}


@pytest.fixture(scope="module")
def tiny_vane(tmp_path_factory) -> Path:
    folder = Path(COMM.bcast(str(tmp_path_factory.mktemp("vane")), root=0))
    if COMM.rank == 0:
        write_tiny_vane_mesh(folder / "tiny.xdmf")
    COMM.Barrier()
    return folder / "tiny.xdmf"


def _snapshot(prob: MPMProblem) -> dict:
    """The state a restart needs, copied: particles, grid, step, predictor's start."""
    return {
        "particles": _state(prob),
        "Ug": prob.forms.Ug.x.array.copy(),
        "last_increment": None if prob.last_increment is None else prob.last_increment.copy(),
        "out_of_balance": prob.last_out_of_balance.copy(),
        "turn": prob._last_grid_rotation,
        "step": prob.step_index,
        "angle": getattr(prob.motion, "angle", None),
    }


def _assert_restored(prob: MPMProblem, snap: dict) -> None:
    """``prob`` holds exactly the state of ``snap``, bit for bit."""
    assert assert_same_particles(snap["particles"], _state(prob), rtol=0.0) == 0.0
    np.testing.assert_array_equal(prob.forms.Ug.x.array, snap["Ug"])
    np.testing.assert_array_equal(prob.last_increment, snap["last_increment"])
    np.testing.assert_array_equal(prob.last_out_of_balance, snap["out_of_balance"])
    np.testing.assert_array_equal(prob._last_grid_rotation, snap["turn"])
    assert prob.step_index == snap["step"]
    assert getattr(prob.motion, "angle", None) == snap["angle"]


# The continuation is compared with the uninterrupted run to 1e-12 on 1 and 2 ranks (where
# it is bit for bit). On 3 ranks SuperLU_dist, like MUMPS on 2, is not reproducible: two
# uninterrupted runs differ by ~1e-15 (stretch) and ~1e-11 (plastic vane) in τ, so there the
# continuation is held to 1e-10; the restored state itself is exact on any number of ranks.
CONTINUATION_RTOL = 1e-12 if COMM.size <= 2 else 1e-10


def test_restored_stretch_continues_as_the_uninterrupted_run(mpi_tmp_path):
    a = _stretch()
    a.solve(3, progress=False)
    a.checkpoint(mpi_tmp_path / "ck", user_data={"note": "after 3"})
    snap = _snapshot(a)
    ra = a.solve(3, progress=False)
    b = _stretch()
    assert b.restore(mpi_tmp_path / "ck") == {"note": "after 3"}
    _assert_restored(b, snap)
    rb = b.solve(3, progress=False)
    assert_same_particles(_state(a), _state(b), rtol=CONTINUATION_RTOL)
    np.testing.assert_allclose(
        [r.reactions["top"][1] for r in rb],
        [r.reactions["top"][1] for r in ra],
        rtol=CONTINUATION_RTOL,
    )
    assert [r.iterations for r in ra] == [r.iterations for r in rb]


def test_restored_vane_continues_as_the_uninterrupted_run(mpi_tmp_path, tiny_vane):
    a = _vane(COMM, tiny_vane)
    a.solve(2, progress=False)
    a.checkpoint(mpi_tmp_path / "ck")
    snap = _snapshot(a)
    assert snap["turn"] is not None and snap["last_increment"] is not None
    ra = a.solve(2, progress=False)
    b = _vane(COMM, tiny_vane)
    b.restore(mpi_tmp_path / "ck")
    _assert_restored(b, snap)  # the rotation angle and the predictor's start included
    assert b.motion.angle == pytest.approx(2e-4, rel=1e-15)
    rb = b.solve(2, progress=False)
    assert_same_particles(_state(a), _state(b), rtol=CONTINUATION_RTOL)
    np.testing.assert_allclose(
        [r.torques["blade"] for r in rb],
        [r.torques["blade"] for r in ra],
        rtol=CONTINUATION_RTOL,
    )
    np.testing.assert_allclose(a.forms.Ug.x.array, b.forms.Ug.x.array, rtol=0, atol=1e-15)


@pytest.mark.skipif(COMM.size == 1, reason="needs a checkpoint written on more than one rank")
def test_restore_on_one_rank_of_a_parallel_checkpoint(mpi_tmp_path, tiny_vane):
    a = _vane(COMM, tiny_vane)
    a.solve(2, progress=False)
    a.checkpoint(mpi_tmp_path / "ck")
    ra = a.solve(2, progress=False)
    ref = _state(a)
    if COMM.rank == 0:  # every rank's file read, the particles of all cells kept
        b = _vane(MPI.COMM_SELF, tiny_vane)
        b.restore(mpi_tmp_path / "ck")
        assert len(b.particles) == len(ref["gid"])
        rb = b.solve(2, progress=False)
        assert_same_particles(ref, _state(b), rtol=1e-8)
        torques = [r.torques["blade"] for r in rb]
        np.testing.assert_allclose(torques, [r.torques["blade"] for r in ra], rtol=1e-8)
    COMM.Barrier()


# ------------------------------------------------------------------------ bad checkpoints
@pytest.fixture
def written(mpi_tmp_path) -> Path:
    prob = _stretch()
    prob.solve(1, progress=False)
    prob.checkpoint(mpi_tmp_path / "ck")
    return mpi_tmp_path / "ck"


def _bytes(folder: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(folder.iterdir())}


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _flip_a_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize(
    ("damage", "match"),
    [(_truncate, "is corrupted"), (_flip_a_byte, "is corrupted"), (Path.unlink, "is missing")],
    ids=["truncated", "flipped-byte", "missing"],
)
def test_damaged_data_file_is_refused_and_nothing_changes(written, damage, match):
    target = sorted(written.glob("state-*.npz"))[-1]  # the last rank's: read by every rank
    COMM.Barrier()
    if COMM.rank == 0:
        damage(target)
    COMM.Barrier()
    before = _bytes(written)
    prob = _stretch()
    state, ug = _state(prob), prob.forms.Ug.x.array.copy()
    with pytest.raises(CheckpointError, match=rf"checkpoint file {target} .*{match}"):
        prob.restore(written)
    assert prob.step_index == 0 and prob.last_increment is None
    assert_same_particles(state, _state(prob), rtol=0.0)
    np.testing.assert_array_equal(ug, prob.forms.Ug.x.array)
    assert _bytes(written) == before  # nothing overwritten


def test_truncated_or_missing_manifest_is_refused(written):
    manifest = written / ckpt.MANIFEST
    text = COMM.bcast(manifest.read_text() if COMM.rank == 0 else None, root=0)
    COMM.Barrier()
    if COMM.rank == 0:
        manifest.write_text(text[: len(text) // 3])
    COMM.Barrier()
    prob = _stretch()
    with pytest.raises(CheckpointError, match=rf"manifest {manifest} is unreadable \(truncated"):
        prob.restore(written)
    with pytest.raises(CheckpointError, match=r"manifest .*nowhere.* does not exist"):
        prob.restore(written.parent / "nowhere")
    assert prob.step_index == 0


def test_checkpoint_of_another_mesh_is_refused(written, tiny_vane):
    other = _stretch(edge=3.0)  # the same topology, other coordinates
    with pytest.raises(CheckpointError, match=r"was written for another mesh: volume \["):
        other.restore(written)
    vane = _vane(COMM, tiny_vane)
    with pytest.raises(CheckpointError, match=r"another mesh: num_cells 5 ≠ 360"):
        vane.restore(written)
    assert other.step_index == vane.step_index == 0


def test_checkpoint_of_a_problem_set_up_differently_is_refused(written):
    with pytest.raises(CheckpointError, match=r"set up differently: rtol: checkpoint 1e-09"):
        _stretch(rtol=1e-10).restore(written)
    prob = _stretch()
    f = cube_boundary_facets(prob.msh)
    top = prescribed_displacement(prob.V, f["y1"], [0, 0.5, 0], components=[1], name="top")
    prob.set_bcs([*prob.bcs[:3], top])
    with pytest.raises(CheckpointError, match=r"'top' prescribes another increment"):
        prob.restore(written)


def test_a_failed_write_keeps_the_previous_checkpoint(written, monkeypatch):
    before = _bytes(written)
    step = read_manifest(written, COMM)["step"]
    prob = _stretch()
    prob.restore(written)
    prob.solve(1, progress=False)
    real = ckpt._write_file

    def no_manifest(path, data):  # the data files are written, the manifest is not
        if path.name == ckpt.MANIFEST:
            raise OSError(28, "No space left on device")
        real(path, data)

    monkeypatch.setattr(ckpt, "_write_file", no_manifest)
    with pytest.raises(CheckpointError, match=r"manifest .* not written: .*No space left"):
        prob.checkpoint(written)
    COMM.Barrier()
    assert _bytes(written) == before  # the new data files are gone, the old ones kept
    again = _stretch()
    again.restore(written)
    assert again.step_index == step


def test_user_data_must_be_json(mpi_tmp_path):
    prob = _stretch()
    with pytest.raises(ValueError, match="user_data is not JSON-serialisable"):
        prob.checkpoint(mpi_tmp_path / "ck", user_data={"array": np.zeros(2)})
    assert not (mpi_tmp_path / "ck" / ckpt.MANIFEST).exists()


def test_manifest_records_the_state_it_claims(written):
    m = read_manifest(written, COMM)
    assert m["format"] == ckpt.FORMAT and m["ranks"] == COMM.size and m["step"] == 1
    assert m["num_particles"] == 5 * 11 and len(m["files"]) == COMM.size
    assert m["settings"]["materials"]["0"] == {
        "class": "HenckyVonMises",
        "params": {"E": 1e3, "nu": 0.3, "rho_y": 400.0},
    }
    assert [b["name"] for b in m["bcs"]] == ["x0", "y0", "z0", "top"]
    json.dumps(m)  # plain JSON
    if COMM.rank == 0:
        shutil.rmtree(written)
    COMM.Barrier()
