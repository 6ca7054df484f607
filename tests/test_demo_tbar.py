"""The T-bar known answer: the mesh, and the demo's resistance factor against 11.94.

A rough cylinder dragged through von Mises clay in plane strain carries ``N = 2π + 4√2``
(Randolph & Houlsby 1984; exact for Tresca, which plane-strain von Mises with
``c_u = ρ_y / √2`` is). The demo runs in a subprocess, so that test runs only when pytest
itself runs on one rank; it starts its own two-rank run.
"""

from mpi4py import MPI

import numpy as np
import pytest
from demo_runs import error_line, run_demo, run_demo_killed

import dolfinx.mesh

from fenicsx_mpm.scenes import tbar
from fenicsx_mpm.tbar_mesh import TBAR_TAGS, create_tbar_mesh

# The small mesh (h = 0.14 D on the cylinder) overestimates the limit force. The excess
# falls with h (demos/README.md, T-bar: +5.8 % at 0.1 D and +2.5 % at 0.05 D with steps of
# 0.01 D); at 0.14 D and steps of 0.02 D it is +8.3 %
# (N = 12.93), and a step halved by the step cutting raises N by about 1.5 % more. The
# band allows that discretisation error and little else: a smooth cylinder (9.14) or the
# loss of the rough condition falls below it, unmodified F (locking: N = 20.7 at 0.06 D on
# this mesh) far above.
SMALL_MESH_BAND = (1.0, 1.12)


def test_tbar_mesh_tags_and_zone_planes():
    comm = MPI.COMM_WORLD
    msh, cell_tags, facet_tags = create_tbar_mesh(
        comm, diameter=2.0, h_cylinder=0.25, h_near=0.5, h_far=1.5
    )
    x = msh.geometry.x
    lo = np.array([comm.allreduce(float(v), op=MPI.MIN) for v in x.min(axis=0)])
    hi = np.array([comm.allreduce(float(v), op=MPI.MAX) for v in x.max(axis=0)])
    assert np.allclose(lo, [-2.0 * 4.75, -6.0, 0.0]) and np.allclose(hi, [2.0 * 6.75, 6.0, 0.2])
    # Every cell is tagged soil; no cell straddles the zone planes x = ±w = ±3.5.
    num = msh.topology.index_map(3).size_local
    assert comm.allreduce(len(cell_tags.find(TBAR_TAGS["soil"])), op=MPI.SUM) == (
        msh.topology.index_map(3).size_global
    )
    cx = x[msh.geometry.dofmaps[0][:num], 0]
    for plane in (-3.5, 3.5):
        assert not np.any((cx.min(axis=1) < plane - 1e-9) & (cx.max(axis=1) > plane + 1e-9))
    # The facets of each tag lie where they should: the cylinder on r = D/2.
    fdim = msh.topology.dim - 1

    def midpoints(tag):
        facets = facet_tags.find(TBAR_TAGS[tag])
        nodes = dolfinx.mesh.entities_to_geometry(msh, fdim, facets)
        return x[nodes].mean(axis=1) if len(facets) else np.zeros((0, 3))

    r = np.hypot(*midpoints("cylinder")[:, :2].T)
    assert np.all((r > 0.9) & (r <= 1.0 + 1e-9))
    assert np.allclose(midpoints("front")[:, 2], 0.2) and np.allclose(midpoints("back")[:, 2], 0)
    out = midpoints("outer")
    on_side = np.isclose(np.abs(out[:, 1]), 6.0) | np.isclose(out[:, 0], -9.5)
    assert np.all(on_side | np.isclose(out[:, 0], 13.5))
    # The whole area: the rectangle minus the polygon inscribed in the circle.
    vol = (
        comm.allreduce(
            float(np.sum(np.abs(np.linalg.det(np.diff(x[msh.geometry.dofmaps[0][:num]], axis=1))))),
            op=MPI.SUM,
        )
        / 6.0
    )
    assert vol == pytest.approx((23.0 * 12.0 - np.pi) * 0.2, rel=2e-3)


def test_increments_add_up_to_the_travel():
    d = tbar.increments(2.0, 0.1, 0.02, 0.1)
    assert d.sum() == pytest.approx(2.0, rel=1e-14)
    assert np.allclose(d[:5], 0.02) and np.allclose(d[5:], 0.1) and len(d) == 24
    assert tbar.increments(0.25, 0.1, 0.1, 0.0)[-1] == pytest.approx(0.05)


@pytest.mark.serial
@pytest.mark.parametrize("ranks", [1, 2])
def test_tbar_levels_off_near_the_exact_factor(tmp_path, ranks):
    # 7 steps of 0.02 D; N is level from about 0.04 D on.
    args = ["--mesh", "small", "--travel", "0.14", "--plateau-from", "0.06"]
    s = run_demo("demo_tbar.py", tmp_path, *args, ranks=ranks, timeout=400)[1]
    assert s["failed"] is None and s["ranks"] == ranks
    assert s["N_exact"] == pytest.approx(2 * np.pi + 4 * np.sqrt(2), rel=1e-12)
    assert s["displacement"][-1] == pytest.approx(0.14, rel=1e-12)
    assert s["lost_particles"] == 0
    # Filled integration, ν = 0.49: the particle volume changes only elastically.
    assert max(abs(v) for v in s["volume_change"]) < 5e-3
    lo, hi = SMALL_MESH_BAND
    late = [n for n, d in zip(s["N"], s["displacement"], strict=True) if d >= 0.06 - 1e-12]
    assert late and all(lo * s["N_exact"] <= n <= hi * s["N_exact"] for n in late), late
    assert s["plateau_min"] == pytest.approx(min(late)) and s["plateau_max"] == max(late)
    # The drag force is N c_u D L.
    assert s["force"][-1] == pytest.approx(s["N"][-1] * s["c_u"] * s["diameter"] * s["thickness"])
    assert (tmp_path / "tbar_N.png").stat().st_size > 0
    if ranks == 1:
        assert (tmp_path / "mesh.xdmf").exists() and (tmp_path / "particles.xdmf").exists()


@pytest.mark.serial
def test_tbar_with_steps_chosen_by_the_solver(tmp_path):
    # The same drag with --step-control adaptive: the controller starts from --early-step,
    # shrinks where Newton needs more than --max-solves, never exceeds --step, lands on the
    # travel, and N stays in the same band as with the schedule.
    args = ["--mesh", "small", "--travel", "0.14", "--plateau-from", "0.06", "--no-xdmf"]
    args += ["--step-control", "adaptive"]
    s = run_demo("demo_tbar.py", tmp_path / "straight", *args, timeout=400)[1]
    assert s["failed"] is None and s["step_control"] == "adaptive"
    sizes = np.array(s["step_size"])
    assert sizes.sum() == pytest.approx(0.14, rel=1e-12)
    assert np.diff(s["displacement"]) == pytest.approx(sizes, rel=1e-9)
    assert sizes.max() <= s["step"] * (1 + 1e-12) and s["step_reason"][0] == "initial"
    assert s["step_reason"][-1] == "target"
    assert {"grow", "keep"} & set(s["step_reason"])  # the controller chose sizes
    assert len(s["newton_solves"]) == len(sizes) == len(s["N"]) - 1
    lo, hi = SMALL_MESH_BAND
    late = [n for n, d in zip(s["N"], s["displacement"], strict=True) if d >= 0.06 - 1e-12]
    assert late and all(lo * s["N_exact"] <= n <= hi * s["N_exact"] for n in late), late
    assert s["lost_particles"] == 0

    # Killed in step 6 and continued from its checkpoint after step 4: the same steps and
    # forces as the straight run (the controller's state is in the checkpoint).
    killed = tmp_path / "killed"
    run_demo_killed("demo_tbar.py", killed, *args, "--checkpoint-every", "4", kill_at_step=6)
    s2 = run_demo("demo_tbar.py", tmp_path / "rest", *args, "--restart", str(killed))[1]
    assert s2["restarted_from"] == {"Fbar": 4}
    assert s2["step_size"] == pytest.approx(s["step_size"], rel=1e-12)
    assert s2["step_reason"] == s["step_reason"]
    assert s2["N"] == pytest.approx(s["N"], rel=1e-9)


@pytest.mark.serial
@pytest.mark.parametrize(
    ("flag", "value"), [("--min-step", "0.5"), ("--max-solves", "2"), ("--target-solves", "0")]
)
def test_tbar_refuses_bad_step_control(tmp_path, flag, value):
    args = ["--mesh", "small", "--step-control", "adaptive", flag, value]
    proc, s = run_demo("demo_tbar.py", tmp_path, *args, status=1)
    line = error_line(proc, "demo_tbar.py")
    assert flag in line and value in line, line
    assert s["N"] == []  # refused before any work
