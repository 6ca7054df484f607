"""The stretch demo and a small vane give the same results on 1, 2 and 3 ranks.

Each demo runs in subprocesses on 1, 2 and 3 ranks with the direct solver (MUMPS); the
per-step results in summary.json (τ₂₂ statistics and the top reaction of both
formulations; the vane's F̄ torque and plastic profile) and every particle field of the
final checkpoint (particles matched by position) agree with the 1-rank run to 1e-8
relative. The particles are partitioned differently on
each rank count (and migrate between ranks on the vane), so this compares three different
parallel computations of the same discrete problem.
"""

import numpy as np
import pytest
from demo_runs import run_demo, write_tiny_vane_mesh
from scipy.spatial import cKDTree
from test_checkpoint import FLOAT_FIELDS

from fenicsx_mpm.checkpoint import read_particles

RANKS = (1, 2, 3)


def assert_same_particle_state(folder_a, folder_b, rtol: float) -> None:
    """The particles of two checkpoints agree, matched by position (to 1e-9 of the extent).

    Global ids are numbered per rank at generation, so the same particle has another id on
    another number of ranks; its position identifies it.
    """
    a, b = read_particles(folder_a), read_particles(folder_b)
    extent = np.ptp(a["x"], axis=0).max()
    distance, match = cKDTree(a["x"]).query(b["x"])
    assert distance.max() <= 1e-9 * extent and np.unique(match).size == match.size
    for name in ("cell_key", "child", "material"):
        np.testing.assert_array_equal(b[name], a[name][match], err_msg=name)
    for name in FLOAT_FIELDS:
        scale = max(float(np.abs(a[name]).max()), 1e-300)
        assert np.abs(b[name] - a[name][match]).max() <= rtol * scale, name


@pytest.mark.serial
def test_stretch_demo_is_the_same_on_1_2_and_3_ranks(tmp_path):
    args = ("--compare", "", "--no-progress", "--steps", "6", "--checkpoint-every", "6")
    runs = {
        n: run_demo("demo_uniaxial_stretch.py", tmp_path / f"n{n}", *args, ranks=n)[1]
        for n in RANKS
    }
    for n in RANKS[1:]:
        assert runs[n]["parameters"]["ranks"] == n
        for form in ("F", "Fbar"):
            ref, other = runs[1]["formulations"][form], runs[n]["formulations"][form]
            assert other["converged_steps"] == ref["converged_steps"] == 6
            for a, b in zip(ref["steps"], other["steps"], strict=True):
                for key in ("tau22_mean", "tau22_min", "tau22_max", "reaction_top"):
                    assert b[key] == pytest.approx(a[key], rel=1e-8), (n, form, key)
            assert_same_particle_state(
                tmp_path / "n1" / f"checkpoint_{form}",
                tmp_path / f"n{n}" / f"checkpoint_{form}",
                rtol=1e-8,
            )


@pytest.mark.serial
def test_small_vane_is_the_same_on_1_2_and_3_ranks(tmp_path):
    mesh = write_tiny_vane_mesh(tmp_path / "tiny.xdmf")
    args = ("--mesh", str(mesh), "--steps", "5", "--no-xdmf", "--checkpoint-every", "5")
    args += ("--formulation", "Fbar")  # F's locking adds nothing to a comparison of ranks
    runs = {n: run_demo("demo_vane_shear.py", tmp_path / f"n{n}", *args, ranks=n)[1] for n in RANKS}
    for n in RANKS[1:]:
        for form in ("Fbar",):
            ref, other = runs[1], runs[n]
            assert other["failed"][form] is None
            np.testing.assert_allclose(other["torque"][form], ref["torque"][form], rtol=1e-8)
            np.testing.assert_allclose(
                other["plastic_profile"][form],
                ref["plastic_profile"][form],
                rtol=1e-8,
                atol=1e-8 * max(ref["plastic_profile"][form]),
            )
            assert_same_particle_state(
                tmp_path / "n1" / f"checkpoint_{form}",
                tmp_path / f"n{n}" / f"checkpoint_{form}",
                rtol=1e-8,
            )
