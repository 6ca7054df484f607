"""The large-rotation vane demo on the small layered mesh, a few large steps past crossing.

References: the limit torque ``T_lim = 2π r_v² H c_u`` of a perfectly plastic soil, which
holds however far the vane turns (F̄ must stay within the demo's ±5 % band from the
plateau on); no particle may leave the closed container; the plastic flow is isochoric
and the elastic dilatation tiny, so the total particle volume stays within 1e-6; the
particles must really have streamed through the mesh. On 2 ranks the run must give the
same torques (the parallel LU differs from run to run only by round-off).
"""

import numpy as np
import pytest
from demo_runs import error_line, run_demo, write_tiny_vane_mesh

DEMO = "demo_vane_large_rotation.py"
# 24 steps: 8 small ones to the plateau, then growing to 2e-3 rad, to 0.03 rad.
SHORT = ("--formulation", "Fbar", "--target", "0.03", "--no-xdmf", "--snapshots", "0.03")


def check_run(s: dict) -> np.ndarray:
    assert s["error"] is None and s["failed"] == {"Fbar": None}
    assert 0.03 <= s["rotation"][-1] < 0.03 + 2e-3  # the last step reaches the target
    ratio = np.array(s["torque_ratio"]["Fbar"])
    assert np.allclose(ratio * s["torque_limit_analytical"], s["torque"]["Fbar"], rtol=1e-14)
    plateau = s["plateau"]["Fbar"]
    assert plateau["within_5pct"], plateau
    late = ratio[np.array(s["rotation"]) >= plateau["from_rotation"]]
    assert np.all(np.abs(late - 1.0) <= 0.05)
    assert s["lost_particles"]["Fbar"][-1] == 0
    assert abs(s["mass_change"]["Fbar"][-1]) < 1e-14  # the same particles (round-off)
    assert max(abs(v) for v in s["volume_change"]["Fbar"]) < 1e-6
    crossed = s["particles_crossed"]["Fbar"]
    assert s["particles_crossed_total"]["Fbar"][-1] == sum(crossed)
    assert sum(crossed) > 0.1 * s["particles"]["Fbar"]  # they streamed through the mesh
    assert crossed[0] == 0  # not before the band has formed
    return np.array(s["torque"]["Fbar"])


@pytest.fixture(scope="module")
def serial_run(tmp_path_factory):
    """The short run on one rank (shared by the tests of this module)."""
    out = tmp_path_factory.mktemp("vane_large_one")
    return out, run_demo(DEMO, out, *SHORT, timeout=900)[1]


@pytest.mark.serial
def test_large_rotation_torque_stays_in_the_band(serial_run):
    out, s = serial_run
    check_run(s)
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
    # Locking: F is stiffer than F̄ at every step after the first.
    assert np.all(np.array(s["torque"]["F"][2:]) > np.array(s["torque"]["Fbar"][2:]))
