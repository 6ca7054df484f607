"""The vane shear demo, run in a subprocess, against independent references.

* **Rigid cylinder in an annulus.** With the cruciform replaced by a rigid cylinder of
  radius ``r_v`` (a gmsh annulus ``r_v ≤ r ≤ 3 r_v`` whose inner surface carries the blade
  tag), the elastic solution is ``u_θ = A r + B / r`` with ``u_θ(R) = 0`` and
  ``u_θ(r_v) = θ r_v``, so ``B = θ / (1/r_v² − 1/R²)``, ``τ_rθ = −2 μ B / r²`` and the
  torque ``T = 2π r² H |τ_rθ| = 4π μ H B``: the stiffness ``T/θ = 4π μ H / (1/r_v² −
  1/R²)``. The first step (``θ = 10⁻⁴ < θ_lim = 1.4·10⁻⁴``) is elastic; the demo's
  torque stiffness must match within 3 % (the inner surface is a polygon inscribed in
  the circle and the mesh is coarse, ~0.3 r_v at the cylinder), and F̄ (which relaxes the
  volumetric constraint) must not be stiffer than F.
* **Cruciform (coarse vane mesh).** The blade constrains only the slot walls, a subset of
  what the rigid cylinder constrains, so by minimum potential energy the continuum blade
  is softer than the cylinder; the first elastic step must give ``0.6 < T/θ / k_cyl <
  1``. The elastic cylinder line bounds the elastic-plastic torque at every step
  (``T ≤ k_cyl θ``), F ≥ F̄ at every step (locking only stiffens), the torque grows
  monotonically, and the reported torque equals Σ (x × f)·e_z over the blade nodes.
* **Limit torque (small layered mesh).** With thin rings of elements at ``r = r_v`` the
  torque of F̄ levels off within 5 % of ``T_lim = 2π r_v² H c_u`` (the smallest cylinder
  through yielded children transmits ``2π r² H c_u``), F overshoots and keeps rising.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx.io

from fenicsx_mpm.meshes import VANE_TAGS, create_named_vane_mesh, write_mesh_with_tags

ROOT = Path(__file__).resolve().parent.parent
DEMO = ROOT / "demos" / "demo_vane_shear.py"
R_V, E, NU = 0.05, 1e8, 0.3
MU = E / (2 * (1 + NU))
K_CYL = 4 * np.pi * MU * R_V / (1 / R_V**2 - 1 / (3 * R_V) ** 2)  # H = r_v


def annulus_mesh(path: Path, size: float = 0.3) -> None:
    """Soil annulus ``r_v ≤ r ≤ 3 r_v``, ``0 ≤ z ≤ r_v``, tagged like the vane mesh."""
    import gmsh

    gmsh.initialize(interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.add("annulus")
        occ = gmsh.model.occ
        outer = occ.addCylinder(0, 0, 0, 0, 0, R_V, 3 * R_V)
        inner = occ.addCylinder(0, 0, -0.1 * R_V, 0, 0, 1.2 * R_V, R_V)
        soil, _ = occ.cut([(3, outer)], [(3, inner)])
        occ.synchronize()
        groups: dict[str, list[int]] = {"blade": [], "outer": [], "top": [], "bottom": []}
        for _, s in gmsh.model.getBoundary(soil, oriented=False):
            _, _, z0, x1, _, z1 = gmsh.model.getBoundingBox(2, s)
            if abs(z0 - R_V) < 1e-6 and abs(z1 - R_V) < 1e-6:
                groups["top"].append(s)
            elif abs(z0) < 1e-6 and abs(z1) < 1e-6:
                groups["bottom"].append(s)
            else:
                groups["outer" if x1 > 2 * R_V else "blade"].append(s)
        for name, surfaces in groups.items():
            gmsh.model.addPhysicalGroup(2, surfaces, VANE_TAGS[name], name=name)
        gmsh.model.addPhysicalGroup(3, [soil[0][1]], VANE_TAGS["soil"], name="soil")
        field = gmsh.model.mesh.field.add("MathEval")
        h = size * R_V
        gmsh.model.mesh.field.setString(field, "F", f"{h}*(1+1.5*(Sqrt(x*x+y*y)-{R_V})/{R_V})")
        gmsh.model.mesh.field.setAsBackgroundMesh(field)
        for option in (
            "Mesh.MeshSizeExtendFromBoundary",
            "Mesh.MeshSizeFromPoints",
            "Mesh.MeshSizeFromCurvature",
        ):
            gmsh.option.setNumber(option, 0)
        gmsh.model.mesh.generate(3)
        data = dolfinx.io.gmsh.model_to_mesh(gmsh.model, MPI.COMM_SELF, 0, gdim=3)
    finally:
        gmsh.finalize()
    write_mesh_with_tags(path, data.mesh, data.cell_tags, data.facet_tags)


def run_demo(out: Path, *options: str) -> dict:
    cmd = [sys.executable, str(DEMO), "--out", str(out), "--no-xdmf", *options]
    proc = subprocess.run(cmd, cwd=ROOT, env=os.environ.copy(), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads((out / "summary.json").read_text())


@pytest.mark.serial
def test_rigid_cylinder_elastic_stiffness(tmp_path):
    mesh = tmp_path / "annulus.xdmf"
    annulus_mesh(mesh)
    s = run_demo(tmp_path / "out", "--mesh", str(mesh), "--steps", "1", "--dtheta", "1e-4")
    assert s["stiffness_rigid_cylinder"] == pytest.approx(K_CYL, rel=1e-12)
    assert K_CYL == pytest.approx(6.7967e4, rel=1e-4)  # 4π μ H / (1/r_v² − 1/R²)
    assert max(s["plastic_profile"]["Fbar"]) == 0.0  # the first step is elastic
    k = s["initial_stiffness"]
    assert k["F"] == pytest.approx(K_CYL, rel=0.03)
    assert k["Fbar"] == pytest.approx(K_CYL, rel=0.03)
    assert k["Fbar"] <= k["F"]


@pytest.mark.serial
def test_cruciform_vane(tmp_path):
    steps, dtheta = 3, 5e-5
    s = run_demo(tmp_path, "--mesh", "coarse", "--steps", str(steps), "--dtheta", str(dtheta))
    T_lim = 2 * np.pi * R_V**3 * np.sqrt(3) * 1e4 / np.sqrt(2)
    assert s["torque_limit_analytical"] == pytest.approx(T_lim, rel=1e-12)
    assert T_lim == pytest.approx(9.6191, rel=1e-4)
    assert s["c_u"] == pytest.approx(12247.45, rel=1e-6)
    assert s["failed"] == {"F": None, "Fbar": None}
    theta = np.arange(steps + 1) * dtheta
    assert np.allclose(s["rotation"], theta, rtol=1e-12)
    TF, TB = np.array(s["torque"]["F"]), np.array(s["torque"]["Fbar"])
    assert TF.shape == TB.shape == (steps + 1,)
    for f in ("F", "Fbar"):
        check = s["torque_check"][f]
        assert check["result"] == pytest.approx(check["hand"], rel=1e-12)
        assert check["result"] > 0.0  # the blade drives the soil in the rotation's sense
        assert len(s["newton_iterations"][f]) == steps
        assert all(r[-1] <= 1e-9 for r in s["residuals"][f])
    ratio = TB[1] / dtheta / K_CYL
    assert 0.6 < ratio < 1.0, ratio
    assert np.all(np.diff(TB) > 0) and np.all(np.diff(TF) > 0)
    assert np.all(TF[1:] >= TB[1:])
    assert np.all(TF <= K_CYL * theta * (1 + 1e-3))
    assert s["torque_ratio_final"]["Fbar"] == pytest.approx(TB[-1] / T_lim, rel=1e-12)


@pytest.mark.serial
def test_layered_vane_limit_torque(tmp_path):
    """On thin rings at r_v, F̄ levels off within 5 % of 2π r_v² H c_u; F keeps rising.

    The ``layered-small`` mesh (1 488 parents, first ring of parents 0.015 r_v, one prism
    layer):
    the failure surface can form in the first ring of children (0.0075 r_v thick) outside
    the tips, where a cylinder at yield transmits 2π r² H c_u ≈ 1.02 T_lim. Locking F
    stiffens the band and keeps rising.
    """
    mesh = tmp_path / "layered.xdmf"
    write_mesh_with_tags(mesh, *create_named_vane_mesh(MPI.COMM_SELF, "layered-small"))
    s = run_demo(
        tmp_path / "out",
        *("--mesh", str(mesh), "--steps", "8", "--late-after", "4", "--dtheta-late", "1e-4"),
    )
    assert np.allclose(s["rotation"][-1], 6e-4, rtol=1e-12)
    assert s["failed"] == {"F": None, "Fbar": None}
    assert s["integration"] == "particles"  # the demo's default, recorded
    T_lim = s["torque_limit_analytical"]
    TB, TF = np.array(s["torque"]["Fbar"]) / T_lim, np.array(s["torque"]["F"]) / T_lim
    assert 1.0 < TB[-1] < 1.05  # measured 1.0225
    assert TB[-1] - TB[-2] < 2e-3 * TB[-1]  # levelled: < 0.2 % per 1e-4 rad (0.08 %)
    assert TF[-1] > 1.1  # measured 1.160
    assert TF[-1] - TF[-2] > 10 * (TB[-1] - TB[-2])  # still rising (2.2 % per 1e-4 rad)
    assert np.all(TF <= K_CYL * np.array(s["rotation"]) / T_lim * (1 + 1e-3))
    assert s["failure_radius_over_rv"]["Fbar"] <= 1.03
    assert s["cuts"] == {"F": [0] * 8, "Fbar": [0] * 8}
