"""The large-rotation vane demo on the small layered mesh, a few large steps past crossing.

References, each computed here and not taken from the demo: the limit torque
``T_lim = 2π r_v² H c_u`` of a perfectly plastic soil, which holds however far the vane
turns (F̄ must stay within ±5 % of it from the plateau on); no particle may leave the
closed container; the plastic flow is isochoric and the elastic dilatation tiny, so the
particles' total volume at the end (from the run's last checkpoint) stays within 1e-6 of
the soil volume of the mesh (summed over its tetrahedra here); the particles must really
have streamed through the mesh: located again from their final positions with DOLFINx's
own point locator, each is in the cell the run says, and more than a tenth of them are not
in the cell they started in (the run's count of crossings, which also counts particles that
came back, is at least that). On 2 ranks the run must give the same torques (the parallel
LU differs from run to run only by round-off).
"""

from mpi4py import MPI

import numpy as np
import pytest
from demo_runs import error_line, run_demo, write_tiny_vane_mesh

import dolfinx.geometry

from fenicsx_mpm.checkpoint import read_particles
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.meshes import VANE_TAGS, load_vane_mesh

DEMO = "demo_vane_large_rotation.py"
# 24 steps of the hand-built schedule (a run on 2 ranks must give the same torques step by
# step): 8 small ones to the plateau, then growing to 2e-3 rad, to 0.03 rad; the serial run
# checkpoints at its last step.
SHORT = ("--formulation", "Fbar", "--target", "0.03", "--no-xdmf", "--snapshots", "0.03")
SHORT += ("--steps", "schedule")
RULE = "child-centroid"  # the demo's default
# The paper's vane: r_v = H = 0.05 m, ρ_y = √3·10⁴ Pa, c_u = ρ_y / √2.
T_LIM = 2.0 * np.pi * 0.05**2 * 0.05 * np.sqrt(3.0) * 1e4 / np.sqrt(2.0)


def check_run(s: dict) -> np.ndarray:
    assert s["error"] is None and s["failed"] == {"Fbar": None}
    assert 0.03 <= s["rotation"][-1] < 0.03 + 2e-3  # the last step reaches the target
    assert s["torque_limit_analytical"] == pytest.approx(T_LIM, rel=1e-12)
    ratio = np.array(s["torque"]["Fbar"]) / T_LIM
    assert s["plateau"]["Fbar"]["within_5pct"], s["plateau"]["Fbar"]
    late = ratio[np.array(s["rotation"]) >= 1e-3]  # the demo's default --plateau-from
    assert late.size > 10 and np.all(np.abs(late - 1.0) <= 0.05), late
    assert s["lost_particles"]["Fbar"][-1] == 0
    assert abs(s["mass_change"]["Fbar"][-1]) < 1e-14  # the same particles (round-off)
    assert max(abs(v) for v in s["volume_change"]["Fbar"]) < 1e-6
    assert s["particles_crossed"]["Fbar"][0] == 0  # not before the band has formed
    return np.array(s["torque"]["Fbar"])


def check_particles(s: dict, checkpoint) -> None:
    """The final particles against the mesh: their volume, their cells, how many moved."""
    msh, cell_tags, _ = load_vane_mesh(MPI.COMM_SELF, "layered-small")
    soil = cell_tags.find(VANE_TAGS["soil"])
    x = msh.geometry.x[msh.geometry.dofmaps[0]]
    volumes = np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 6.0
    p = read_particles(checkpoint)
    assert int(p["step"]) == s["steps"] and len(p["gid"]) == s["particles"]["Fbar"]
    assert np.sum(p["volume"]) == pytest.approx(volumes[soil].sum(), rel=1e-6)

    # The mesh has turned with the blade about z: locate the particles in its own frame.
    c, sn = np.cos(-s["rotation"][-1]), np.sin(-s["rotation"][-1])  # turned back
    back = p["x"] @ np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]]).T
    original = msh.topology.original_cell_index

    def cells_of(points):
        tree = dolfinx.geometry.bb_tree(msh, 3)
        hits = dolfinx.geometry.compute_colliding_cells(
            msh, dolfinx.geometry.compute_collisions_points(tree, points), points
        )
        assert np.all(np.diff(hits.offsets) >= 1)  # every particle is in the mesh
        return hits

    now = cells_of(back)
    for i in np.flatnonzero(original[now.array[now.offsets[:-1]]] != p["cell_key"]):
        assert p["cell_key"][i] in original[now.links(i)], i  # a point on a shared face
    start = create_particles(msh, RULE, cell_tags=cell_tags, tags=VANE_TAGS["soil"])
    assert np.array_equal(start.gid, p["gid"])  # the run's particles, in the same order
    moved = original[start.cell] != p["cell_key"]
    assert moved.sum() > 0.1 * len(moved)  # they streamed through the mesh
    assert sum(s["particles_crossed"]["Fbar"]) >= moved.sum()


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    """The short run on one rank (shared by the tests of this module)."""
    out = tmp_path_factory.mktemp("vane_large_one")
    return out, run_demo(DEMO, out, *SHORT, "--checkpoint-every", "1000", timeout=900)[1]


@pytest.mark.serial
def test_large_rotation_torque_stays_in_the_band(serial_run):
    out, s = serial_run
    check_run(s)
    check_particles(s, out / "checkpoint_Fbar")
    assert s["pictures"]["Fbar"] == "section_Fbar.png"
    assert (out / "torque.png").exists()


@pytest.mark.serial
def test_large_rotation_on_two_ranks_gives_the_same_torques(serial_run, tmp_path):
    one = check_run(serial_run[1])
    two = check_run(run_demo(DEMO, tmp_path / "two", *SHORT, ranks=2, timeout=900)[1])
    assert np.allclose(two, one, rtol=1e-6, atol=0.0)


@pytest.mark.serial
def test_large_rotation_refuses_bad_arguments_before_any_work(tmp_path):
    proc, s = run_demo(DEMO, tmp_path, "--growth", "0.5", "--snapshots", "a,b", status=1)
    assert "--growth must be ≥ 1" in s["error"] and "--snapshots" in s["error"]
    assert error_line(proc, DEMO).endswith(s["error"])
    assert s["torque"] == {}


@pytest.mark.serial
def test_tiny_mesh_keeps_converging_after_crossing(tmp_path):
    """On the two-ring tiny mesh, F̄ stalled at 0.027 rad (a Newton stagnation at 5e-2 that
    no step cut removed) before crossing particles got their patch's volumetric state."""
    mesh = write_tiny_vane_mesh(tmp_path / "tiny.xdmf")
    args = ("--mesh", str(mesh), "--target", "0.04", "--snapshots", "0.002,0.04")
    args += ("--rule", "child-centroid")
    s = run_demo(DEMO, tmp_path / "out", *args, "--no-xdmf", timeout=900)[1]
    assert s["error"] is None
    assert s["rotation"][-1] >= 0.04 and sum(s["particles_crossed"]["Fbar"]) > 0
    assert set(s["pictures"]) == {"torque", "F", "Fbar"}
    # The default: the solver chose F̄'s steps, and F took the same ones.
    assert s["step_control"] == "adaptive" and s["step_reason"]["Fbar"][0] == "initial"
    assert {"grow", "target"} <= set(s["step_reason"]["Fbar"])
    assert s["step_size"]["F"] == s["step_size"]["Fbar"]
    assert len(s["step_size"]["Fbar"]) == s["steps"] == len(s["torque"]["Fbar"]) - 1
    np.testing.assert_allclose(np.cumsum(s["step_size"]["Fbar"]), s["rotation"][1:], rtol=1e-12)
    assert s["rotation"][-1] == pytest.approx(0.04, rel=1e-9)  # landed on the target
    assert max(s["step_size"]["Fbar"]) <= s["dtheta_max"] * (1 + 1e-12)
    # Locking: F is stiffer than F̄ at every step after the first.
    assert np.all(np.array(s["torque"]["F"][2:]) > np.array(s["torque"]["Fbar"][2:]))
