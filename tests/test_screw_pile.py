"""The screw-pile demo: input refused before any work, and a short installation checked.

The checks of the short run are independent of the code that reports them: the parts'
torques and forces are summed from disjoint node sets (``scenes.pile.PileParts``) and
must add up to the whole pile's condition (the problem's own resultant); the depth must be
the embedment plus the advance ``AR p θ / 2π``; no particle may be lost and the nearly
incompressible soil keeps its volume. The estimate is checked against the formulas of the
analytical decomposition written out here.
"""

import json
import math
import re
from dataclasses import asdict

import numpy as np
import pytest
from demo_runs import run_demo

from fenicsx_mpm.pile_mesh import PILE_MESHES
from fenicsx_mpm.scenes import pile

DEMO = "demo_screw_pile.py"


@pytest.mark.serial
@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--helix-radius", "2.0"], "--helix-radius.*wider than the soil"),
        (["--advance-ratio", "40", "--rotation", "6.3"], "squeeze the compressing zone"),
        (["--helices", "0"], "--advance-per-rev: a plain shaft"),
        (["--max-strain", "0"], "--max-strain"),
        (["--first-rotation", "-0.01"], "--first-rotation: .*must be finite and ≥ 0"),
        (["--first-advance-ratio", "-1"], "--first-advance-ratio: .*must be ≥ 0"),
        (
            ["--helices", "0", "--advance-per-rev", "0.6", "--first-advance-ratio", "1"],
            "--first-advance-ratio: a plain shaft",
        ),
    ],
)
def test_demo_refuses_bad_input_before_any_work(tmp_path, args, match):
    proc, summary = run_demo(DEMO, tmp_path, *args, status=1, timeout=120)
    assert "demo_screw_pile.py: error:" in proc.stderr
    assert re.search(match, summary["error"]), summary["error"]
    assert summary["torque"] == []


@pytest.mark.serial
def test_demo_refuses_options_that_contradict_the_mesh_file(tmp_path):
    # The mesh file's JSON records a flat disc; --pitch 0.1 contradicts it. The refusal comes
    # from the JSON alone, before the mesh is read.
    disc = PILE_MESHES["small"].replace(pitch=0.0)
    mesh = tmp_path / "disc.xdmf"
    mesh.with_suffix(".json").write_text(json.dumps({"geometry": asdict(disc)}))
    _, summary = run_demo(DEMO, tmp_path, "--mesh", str(mesh), "--pitch", "0.1", status=1,
                             timeout=120)  # fmt: skip
    assert re.search(r"--pitch: 0\.1, but the mesh .*disc\.xdmf was made with pitch = 0\.0",
                     summary["error"]), summary["error"]  # fmt: skip
    assert summary["torque"] == []


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: PILE_MESHES["small"].replace(helix_radius=2.0), "helix_radius.*wider than"),
        (lambda: PILE_MESHES["small"].replace(pitch=0.01), "pitch.*must exceed plate_thick"),
        (lambda: PILE_MESHES["small"].replace(embedment=0.1), "embedment.*above the ground"),
        (lambda: pile.Soil(c_u=1.0, cu_gradient=-5.0).check_depth(1.2), "positive at every"),
        (lambda: pile.Soil(alpha=1.5), r"alpha must be in \(0, 1\]"),
        (lambda: pile.Soil(nu=0.5), r"nu must be in \(-1, 0.5\)"),
        (
            lambda: pile.check_installation(
                PILE_MESHES["small"], pile.Soil(), pile.Installation(6.3, 0.01, 40.0), 0.5
            ),
            "squeeze the compressing zone",
        ),
        (lambda: pile.Installation(rotation=-1.0), "rotation must be finite and > 0"),
    ],
)
def test_bad_pile_input_names_the_parameter(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_estimate_is_the_analytical_decomposition():
    g = PILE_MESHES["small"]
    soil = pile.Soil(c_u=2.0)
    inst = pile.Installation(rotation=1.0, dtheta=0.01, advance_ratio=1.0)
    est = pile.estimates(g, soil, inst)
    rs, R, t, p, cu = g.shaft_radius, g.helix_radius, g.plate_thickness, g.pitch, 2.0
    faces = 2 * (2 * math.pi / 3) * cu * (R**3 - rs**3)
    rim = 2 * math.pi * R**2 * t * cu
    edge = pile.N_EDGE * cu * t * (R - rs) * (R + rs) / 2
    assert est["torque_parts"]["helix_0"] == pytest.approx(faces + rim + edge, rel=1e-12)
    L = g.embedment - g.tip_height
    beta = math.atan(p / (2 * math.pi * rs))
    assert est["torque_parts"]["shaft"] == pytest.approx(
        2 * math.pi * rs**2 * L * cu * math.cos(beta)
    )
    assert est["vertical_force_parts"]["shaft"] == pytest.approx(
        2 * math.pi * rs * L * cu * math.sin(beta)
    )
    assert est["vertical_force_parts"]["tip"] == pytest.approx(9.0 * cu * math.pi * rs**2)
    assert est["helix_terms"]["helix_0"]["faces_force"] == pytest.approx(2 * cu * p * (R - rs))


def test_estimate_of_a_disc_turned_in_place_is_the_limit_torque():
    """p = 0, AR = 0: the disc's faces and rim, c_u (4π/3)(R³ − r_s³) + 2π R² t c_u (no
    leading edge: the disc is closed), the whole shaft 2π r_s² L c_u, and no axial force."""
    g = PILE_MESHES["small"].replace(pitch=0.0)
    cu = 1.5
    est = pile.estimates(g, pile.Soil(c_u=cu), pile.Installation(0.1, 0.01, advance_ratio=0.0))
    rs, R, t = g.shaft_radius, g.helix_radius, g.plate_thickness
    disc = cu * (4 * math.pi / 3) * (R**3 - rs**3) + 2 * math.pi * R**2 * t * cu
    assert est["torque_parts"]["helix_0"] == pytest.approx(disc, rel=1e-12)
    L = g.embedment - g.tip_height
    assert est["torque_parts"]["shaft"] == pytest.approx(2 * math.pi * rs**2 * L * cu, rel=1e-12)
    assert est["vertical_force_parts"]["helix_0"] == 0.0
    assert est["vertical_force_parts"]["shaft"] == pytest.approx(0.0, abs=1e-15)


def test_estimate_of_a_plain_shaft_is_the_exact_split():
    """No helix, advanced one circumference per turn (β = 45° at the shaft): the shaft's
    terms are the exact split 2π r_s² L c_u cos β and 2π r_s L c_u sin β."""
    g = PILE_MESHES["small"].replace(num_helices=0)
    rs, cu = g.shaft_radius, 2.0
    est = pile.estimates(g, pile.Soil(c_u=cu), pile.Installation(0.1, 0.01, 1.0, 2 * math.pi * rs))
    L = g.embedment - g.tip_height
    assert set(est["torque_parts"]) == {"shaft", "tip"}
    assert est["shaft_helix_angle"] == pytest.approx(45.0, rel=1e-12)
    c = math.cos(math.pi / 4)
    assert est["torque_parts"]["shaft"] == pytest.approx(2 * math.pi * rs**2 * L * cu * c)
    assert est["vertical_force_parts"]["shaft"] == pytest.approx(2 * math.pi * rs * L * cu * c)


@pytest.mark.serial
def test_short_installation(tmp_path):
    _, s = run_demo(
        DEMO, tmp_path, "--rotation", "0.004", "--dtheta", "0.002", "--no-xdmf", timeout=600
    )
    assert s["error"] is None
    n = len(s["rotation"])
    assert n >= 2 and s["rotation"][-1] == pytest.approx(0.004, rel=1e-9)
    g = PILE_MESHES["small"]
    depth = g.embedment + np.array(s["rotation"]) * g.pitch / (2 * math.pi)
    np.testing.assert_allclose(s["depth"], depth, rtol=1e-12)
    for key in ("torque", "vertical_force"):
        parts = np.sum([v for v in s[f"{key}_parts"].values()], axis=0)
        np.testing.assert_allclose(parts, s[key], rtol=1e-9, atol=1e-12)
    assert set(s["torque_parts"]) == {"shaft", "helix_0", "tip"}
    assert s["helix_soil"]["below_near"]["particles"] > 0
    for key in ("torque", "vertical_force"):  # the helix's faces hold all of its part
        faces = s[f"{key}_faces"]["helix_0"]
        assert set(faces) == {"bottom", "top", "rim", "leading_end", "trailing_end"}
        np.testing.assert_allclose(
            np.sum(list(faces.values()), axis=0), s[f"{key}_parts"]["helix_0"], rtol=1e-9
        )
    assert all(np.diff(s["torque"]) > 0) and s["torque"][0] > 0  # the elastic rise
    assert s["torque"][-1] < 1.5 * s["torque_estimate"][-1]
    assert max(s["lost_particles"]) == 0
    assert max(abs(v) for v in s["volume_change"]) < 1e-3
    for key in ("newton_solves", "cuts", "step_size", "step_reason", "particles_crossed"):
        assert len(s[key]) == n


def test_soil_strength_by_depth_and_the_interface_layer():
    from mpi4py import MPI

    from fenicsx_mpm.pile_mesh import load_pile_mesh

    g = PILE_MESHES["small"]
    msh, cell_tags, facet_tags = load_pile_mesh(MPI.COMM_WORLD, "small")
    soil = pile.Soil(c_u=2.0, cu_gradient=3.0, alpha=0.5)
    p = pile.soil_particles(msh, cell_tags, facet_tags, g, soil)
    c_u = soil.reference_strength / np.sqrt(2.0) * p.strength
    # The layer: cells with three vertices on a pile facet (found here from the vertices).
    tags = [g.tags()[k] for k in ("shaft", "tip", "helix_0")]
    fv = msh.topology.connectivity(2, 0)
    pile_vertices = {tuple(sorted(fv.links(f))) for t in tags for f in facet_tags.find(t)}
    cv = msh.topology.connectivity(3, 0)
    touching = np.array(
        [
            any(tuple(sorted(np.delete(cv.links(c), k))) in pile_vertices for k in range(4))
            for c in p.cell
        ]
    )
    assert 0 < touching.sum() < len(p)
    expected = (2.0 + 3.0 * np.maximum(-p.x[:, 2], 0.0)) * np.where(touching, 0.5, 1.0)
    np.testing.assert_allclose(c_u, expected, rtol=1e-12)


def test_helix_soil_tells_soil_carried_with_the_pile_from_soil_left_in_place():
    from types import SimpleNamespace

    from mpi4py import MPI

    from fenicsx_mpm.motion import RigidBodyMotion

    g = PILE_MESHES["small"]
    rng = np.random.default_rng(7)
    n = 20000
    r = rng.uniform(0.5 * g.shaft_radius, 1.5 * g.helix_radius, n)
    a = rng.uniform(0.0, 2 * math.pi, n)
    z = rng.uniform(g.helix_bottoms()[0] - 0.1, g.helix_top + 0.1, n)
    x0 = np.column_stack([r * np.cos(a), r * np.sin(a), z])
    turned, advance = 0.05, 0.05 * g.pitch / (2 * math.pi)
    body = RigidBodyMotion(angle=-turned, translation=(0.0, 0.0, -advance))
    c, s = math.cos(-turned), math.sin(-turned)
    carried = np.column_stack(
        [c * x0[:, 0] - s * x0[:, 1], s * x0[:, 0] + c * x0[:, 1], x0[:, 2] - advance]
    )
    tau = np.zeros((n, 3, 3))
    tau[:, 0, 0] = tau[:, 1, 1] = tau[:, 2, 2] = -2.0  # a pressure of 2
    for x, expected in ((carried, 1.0), (x0, 0.0)):
        p = SimpleNamespace(x=x, gid=np.arange(n), tau=tau, eps_p=np.zeros(n))
        out = pile.helix_soil(p, x0, g, body, MPI.COMM_SELF)
        assert set(out) == {*pile.HELIX_SOIL_LAYERS, "outside_rim"}
        for name, layer in out.items():
            assert layer["particles"] > 50, name
            assert layer["advance_fraction"] == pytest.approx(expected, abs=1e-9), name
            assert layer["turn_fraction"] == pytest.approx(expected, abs=1e-9), name
            assert layer["pressure"] == pytest.approx(2.0)


@pytest.mark.serial
def test_grid_following_the_soil_crosses_no_particle(tmp_path):
    _, s = run_demo(
        DEMO, tmp_path, "--grid", "follow", "--rotation", "0.004", "--dtheta", "0.002",
        "--no-xdmf", timeout=600,
    )  # fmt: skip
    assert s["error"] is None and s["grid"] == "follow"
    assert s["rotation"][-1] == pytest.approx(0.004, rel=1e-9)
    assert max(s["particles_crossed"]) == 0  # an updated-Lagrangian FE: the soil keeps its cells
    assert max(s["lost_particles"]) == 0
    assert all(np.diff(s["torque"]) > 0) and s["torque"][0] > 0


def test_installation_in_two_stages():
    # Turned in place by 0.3 rad, then advanced at AR = 1.5: the advance, written out.
    g = PILE_MESHES["small"]
    inst = pile.Installation(1.0, 0.01, 1.5, first_rotation=0.3, first_advance_ratio=0.0)
    assert inst.stage_ends == pytest.approx([30.0, 100.0])
    assert inst.advance(g, 0.2) == 0.0 and inst.advance(g, 0.3) == 0.0
    assert inst.advance(g, 0.8) == pytest.approx(1.5 * g.pitch * 0.5 / (2 * math.pi))
    assert inst.advance(g) == pytest.approx(1.5 * g.pitch * 0.7 / (2 * math.pi))
    assert inst.advance_per_step(g, 0.29) == 0.0  # a step starting in the first stage
    assert inst.advance_per_step(g, 0.3) == pytest.approx(1.5 * g.pitch * 0.01 / (2 * math.pi))
    # The estimate takes the shaft's helix angle of the stage: none while turned in place.
    soil = pile.Soil()
    assert pile.estimates(g, soil, inst, 0.0, 0.3)["shaft_helix_angle"] == 0.0
    beta = math.degrees(math.atan2(1.5 * g.pitch / (2 * math.pi), g.shaft_radius))
    assert pile.estimates(g, soil, inst, 0.0, 0.31)["shaft_helix_angle"] == pytest.approx(beta)
    # A first stage beyond the run is the whole run (a piece of a run continued later).
    whole = pile.Installation(0.2, 0.01, 1.5, first_rotation=0.3)
    assert whole.stage_ends == pytest.approx([20.0]) and whole.advance(g) == 0.0


@pytest.mark.serial
def test_pile_turned_in_place_first_then_advanced(tmp_path):
    # The pile is turned in place by 0.002 rad, then advanced pitch-matched to 0.004 rad.
    # Its depth (the pose of the pile's motion) stays at the embedment through the first
    # stage and then grows at p / 2π per radian; a step ends on the stage's end. Turned in
    # place, the helix screws itself in, so the pile is pulled down (a negative force, as
    # plain FE gives, demos/SCREW_PILE.md §4.1); advanced, it is pushed.
    _, s = run_demo(
        DEMO, tmp_path, "--rotation", "0.004", "--dtheta", "0.002", "--first-rotation", "0.002",
        "--first-advance-ratio", "0", "--no-xdmf", timeout=600,
    )  # fmt: skip
    assert s["error"] is None and s["first_rotation"] == 0.002
    g = PILE_MESHES["small"]
    rot = np.array(s["rotation"])
    assert np.any(np.isclose(rot, 0.002, rtol=1e-12, atol=0))
    first = rot <= 0.002 * (1 + 1e-12)
    rate = np.where(first, 0.0, g.pitch / (2 * math.pi))  # advance per radian, by stage
    np.testing.assert_allclose(
        s["depth"], g.embedment + np.maximum(rot - 0.002, 0.0) * g.pitch / (2 * math.pi),
        rtol=1e-12,
    )  # fmt: skip
    np.testing.assert_allclose(
        s["work_per_radian"], np.array(s["torque"]) + np.array(s["vertical_force"]) * rate,
        rtol=1e-12,
    )  # fmt: skip
    force = np.array(s["vertical_force_parts"]["helix_0"])
    assert np.all(force[first] < 0) and force[-1] > 0


@pytest.mark.serial
def test_installation_continues_from_its_checkpoint(tmp_path):
    # The run's checkpoint is OUT/checkpoint_pile (named for the run, not a formulation):
    # `--restart OUT` finds it and continues with the steps and forces of one straight run.
    # The straight run keeps its state after step 4 (`--checkpoint-every 4`), where the pile,
    # turned in place first to 0.004 rad, is still in that stage: the continued run goes on
    # in it and then advances. (A first piece run to a target of its own would end on its
    # own "finish" step, not on the straight run's steps.)
    common = ("--dtheta", "0.002", "--no-xdmf", "--checkpoint-every", "4",
              "--first-rotation", "0.004")  # fmt: skip
    ref_out = tmp_path / "ref"
    _, ref = run_demo(DEMO, ref_out, "--rotation", "0.006", *common, timeout=600)
    assert len(ref["rotation"]) > 4 and ref["rotation"][3] < 0.004
    _, s = run_demo(
        DEMO, tmp_path / "rest", "--rotation", "0.006", *common, "--restart", str(ref_out),
        timeout=600,
    )  # fmt: skip
    assert s["error"] is None and s["restarted_from"]["pile"] == 4
    assert s["rotation"] == pytest.approx(ref["rotation"], rel=1e-12)
    np.testing.assert_allclose(s["torque"], ref["torque"], rtol=1e-9)
    np.testing.assert_allclose(s["vertical_force"], ref["vertical_force"], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(s["depth"], ref["depth"], rtol=1e-12)
    assert s["depth"][-1] > ref["depth"][0] == PILE_MESHES["small"].embedment
