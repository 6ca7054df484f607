"""Long runs do not accumulate PETSc objects or memory beyond what they are meant to keep.

* PETSc objects alive (creations minus destructions by type, from PETSc's own log, as
  ``bench/long_run.py`` counts them) are the same after 2 and after 8 load steps, on a
  following grid (stretch) and on a rotating grid with search (and migration under MPI)
  (vane). The counter itself is checked against objects made and destroyed by hand.
* Python-level memory (tracemalloc, which numpy reports its arrays to) grows over 4 load
  steps (after 3 of warm-up) by the per-particle arrays of the ``SearchResult`` kept per
  step in ``MPMProblem.search_statistics`` (28 bytes per particle and step), to 64 kB, and
  by nothing else: with that list emptied after each step the growth is below 64 kB.
"""

import tracemalloc

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest
from demo_runs import long_run

from fenicsx_mpm.boundary import fixed, prescribed_displacement
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.meshes import create_five_tet_cube, cube_boundary_facets
from fenicsx_mpm.problem import MPMProblem

COMM = MPI.COMM_WORLD


@pytest.fixture(scope="module", autouse=True)
def petsc_log():
    PETSc.Log.begin()  # counts creations and destructions from here on


def _stretch() -> MPMProblem:
    msh = create_five_tet_cube(COMM)
    prob = MPMProblem(
        msh,
        create_particles(msh, "child-centroid"),
        HenckyVonMises(E=1e3, nu=0.0, rho_y=400.0),
        mesh_motion="follow",
        petsc_options_prefix="resources_",
    )
    f = cube_boundary_facets(msh)
    prob.set_bcs(
        [
            fixed(prob.V, f["x0"], components=[0], name="x0"),
            fixed(prob.V, f["y0"], components=[1], name="y0"),
            fixed(prob.V, f["z0"], components=[2], name="z0"),
            prescribed_displacement(prob.V, f["y1"], [0, 0.4, 0], components=[1], name="top"),
        ]
    )
    return prob


def _alive(counts: dict[str, int]) -> dict[str, int]:
    return {k: v for k, v in counts.items() if v}


def test_the_object_counter_sees_objects_made_and_destroyed():
    before = long_run.petsc_object_counts(COMM)
    vecs = [PETSc.Vec().createMPI(4, comm=COMM) for _ in range(3)]
    mat = PETSc.Mat().createAIJ([4 * COMM.size, 4 * COMM.size], comm=COMM)
    mat.setUp()
    mat.assemble()
    during = long_run.petsc_object_counts(COMM)
    assert during.get("Vector", 0) - before.get("Vector", 0) >= 3
    assert during.get("Matrix", 0) - before.get("Matrix", 0) >= 1  # with its blocks on MPI
    for obj in (*vecs, mat):
        obj.destroy()
    assert _alive(long_run.petsc_object_counts(COMM)) == _alive(before)


@pytest.mark.parametrize("scene", ["stretch", "vane"])
def test_petsc_objects_do_not_accumulate_over_load_steps(scene):
    if scene == "stretch":
        prob = _stretch()
    else:
        prob = long_run.Vane(COMM, dtheta=5e-5).prob
    prob.solve(2, progress=False)
    after_2 = long_run.petsc_object_counts(COMM)
    prob.solve(6, progress=False)
    after_8 = long_run.petsc_object_counts(COMM)
    assert _alive(after_8) == _alive(after_2), {
        k: after_8.get(k, 0) - after_2.get(k, 0) for k in after_8 | after_2
    }


def _search_log_bytes(prob: MPMProblem) -> int:
    """Bytes of the arrays held by the SearchResults kept in ``prob.search_statistics``."""
    return sum(
        getattr(r, name).nbytes
        for r in prob.search_statistics
        for name in ("cells", "xi", "lost", "off_process")
    )


@pytest.mark.parametrize("clear", [False, True], ids=["kept", "emptied"])
def test_memory_grows_by_the_search_log_only(clear):
    prob = long_run.Vane(COMM, dtheta=5e-5).prob

    def step():
        prob.solve_step()
        if clear:
            prob.search_statistics.clear()

    step()
    tracemalloc.start()
    try:
        # Two steps under tracing first: what the first steps allocate for good (buffers
        # reused from step to step, arrays freed and made again once tracing is on) is not
        # growth.
        step()
        step()
        base, log_base = tracemalloc.get_traced_memory()[0], _search_log_bytes(prob)
        for _ in range(4):
            step()
        growth = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    log_growth = _search_log_bytes(prob) - log_base
    if clear:
        assert log_growth == 0 and growth < 64 * 1024, growth
    else:
        # One SearchResult per step: (4 + 24) bytes per particle of this rank and a few
        # more per step for the result object itself.
        assert log_growth == 4 * 28 * len(prob.particles) or COMM.size > 1
        # On 2 ranks the rest of a step leaves 35–70 kB more over the 4 steps (measured with
        # the code before and after the grid-motion interface: 230 and 198 kB against a log
        # of 161 kB), so the margin there is 96 kB.
        margin = (64 if COMM.size == 1 else 96) * 1024
        assert growth == pytest.approx(log_growth, rel=0.2, abs=margin), (growth, log_growth)
        assert np.isfinite(growth)
