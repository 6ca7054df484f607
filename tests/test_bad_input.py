"""Bad input is refused before any work, with a message naming the problem and the argument.

Each case builds the input the way a user would and asserts the message of the refusal
(on every rank: a refusal on one rank only would leave the others waiting in a collective).
The classes: meshes (non-tetrahedral, degenerate, inverted cells; missing or unreadable
files), NaN/inf in arrays and options, material parameters out of range, Newton
tolerances, boundary conditions (facets selecting nothing, wrong indices, components,
increments), rotation axes of zero length, arrays of the wrong shape, PETSc options that
name no solver, unknown particle rules and options, and output folders that cannot be
written.
"""

from pathlib import Path

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx

from fenicsx_mpm.boundary import (
    fixed,
    prescribed,
    prescribed_displacement,
    prescribed_motion,
    prescribed_rotation,
)
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.io import MeshWriter, ParticleWriter, check_writable_folder
from fenicsx_mpm.materials import HenckyElastic, HenckyVonMises, LinearElastic
from fenicsx_mpm.meshes import create_five_tet_cube, cube_boundary_facets, load_vane_mesh
from fenicsx_mpm.motion import RigidBodyMotion, RigidGrid, RigidRotation, ZonedGrid
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.problem import MPMProblem

COMM = MPI.COMM_WORLD
MATERIAL = HenckyVonMises(E=1e3, nu=0.3, rho_y=400.0)


def _box(n: int = 2) -> dolfinx.mesh.Mesh:
    """The unit cube in 6 n³ tetrahedra, ghosted across shared facets."""
    return dolfinx.mesh.create_box(
        COMM,
        [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]],
        [n, n, n],
        dolfinx.mesh.CellType.tetrahedron,
        ghost_mode=dolfinx.mesh.GhostMode.shared_facet,
    )


@pytest.fixture(scope="module")
def cube():
    return create_five_tet_cube(COMM)


@pytest.fixture(scope="module")
def problem(cube):
    """A valid problem on the five-tet cube (for the boundary-condition cases)."""
    return MPMProblem(cube, create_particles(cube, "child-centroid"), MATERIAL)


# ------------------------------------------------------------------------------- meshes
def test_non_tetrahedral_mesh_is_refused(cube):
    hexes = dolfinx.mesh.create_unit_cube(COMM, 1, 1, 1, dolfinx.mesh.CellType.hexahedron)
    with pytest.raises(ValueError, match="create_particles: the mesh must be tetrahedral"):
        create_particles(hexes, "paper11")
    with pytest.raises(ValueError, match="MPMProblem: the mesh must be tetrahedral, got hexa"):
        MPMProblem(hexes, create_particles(cube, "paper11"), MATERIAL)


def test_degenerate_cells_are_refused():
    msh = _box()
    x = msh.geometry.x
    x[:, 0] = np.minimum(x[:, 0], 0.5)  # the cells beyond x = 0.5 collapse onto its plane
    particles = ParticleSet(
        x=np.zeros((0, 3)),
        volume0=np.zeros(0),
        mass=np.zeros(0),
        cell=np.zeros(0, np.int32),
        xi=np.zeros((0, 3)),
        child=np.zeros(0, np.int32),
        gid=np.zeros(0, np.int64),
    )
    with pytest.raises(ValueError, match=r"create_particles: the mesh has \d+ degenerate cells"):
        create_particles(msh, "paper11")
    with pytest.raises(ValueError, match=r"MPMProblem: the mesh has \d+ degenerate cells"):
        MPMProblem(msh, particles, MATERIAL)


def test_inverted_cells_are_refused():
    msh = _box(4)
    x = msh.geometry.x
    x[:, 0] = np.where(x[:, 0] > 0.6, 1.6 - x[:, 0], x[:, 0])  # fold the mesh back at 0.6
    with pytest.raises(ValueError, match=r"the mesh has \d+ pairs of inverted cells"):
        create_particles(msh, "paper11")


def test_the_unfolded_box_is_accepted():
    # The reference for the two cases above: the same mesh untouched passes both checks.
    p = create_particles(_box(4), "child-centroid")
    assert COMM.allreduce(p.volume0.sum()) == pytest.approx(1.0, rel=1e-12)


def test_missing_or_unreadable_mesh_files_are_refused(mpi_tmp_path):
    accepted = "Accepted: a named mesh"
    with pytest.raises(ValueError, match=rf"'nowhere.xdmf' does not exist. {accepted}"):
        load_vane_mesh(COMM, "nowhere.xdmf")
    readme = Path(__file__).resolve().parent.parent / "README.md"
    with pytest.raises(ValueError, match=r"is not a mesh written by write_mesh_with_tags"):
        load_vane_mesh(COMM, readme)
    garbage = mpi_tmp_path / "garbage.xdmf"
    broken = mpi_tmp_path / "broken.xdmf"
    if COMM.rank == 0:
        garbage.write_text("<Xdmf><Domain><Grid Name='mesh'>")  # truncated XML
        # Grids of the right names whose heavy data is missing.
        broken.write_text(
            "<Xdmf><Domain>"
            + "".join(
                f"<Grid Name='{g}'><DataItem Format='HDF'>broken.h5:/x</DataItem></Grid>"
                for g in ("mesh", "cell_tags", "facet_tags")
            )
            + "</Domain></Xdmf>"
        )
    COMM.Barrier()
    with pytest.raises(ValueError, match=r"garbage.xdmf' is not readable XDMF"):
        load_vane_mesh(COMM, garbage)
    with pytest.raises(ValueError, match=r"the heavy data of .*broken.h5', does not exist"):
        load_vane_mesh(COMM, broken)


# ------------------------------------------------------------------ materials, tolerances
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"E": 0.0}, "Young's modulus E must be finite and > 0, got E=0.0"),
        ({"E": -1.0}, "Young's modulus E must be finite and > 0, got E=-1.0"),
        ({"E": np.inf}, "Young's modulus E must be finite and > 0, got E=inf"),
        ({"nu": 0.5}, "Poisson's ratio nu must be < 0.5, got nu=0.5"),
        ({"nu": -1.0}, "Poisson's ratio nu must be > -1, got nu=-1.0"),
        ({"nu": np.nan}, "Poisson's ratio nu must be > -1, got nu=nan"),
        ({"rho_y": 0.0}, "yield strength rho_y must be > 0, got rho_y=0.0"),
        ({"rho_y": np.nan}, "yield strength rho_y must be > 0, got rho_y=nan"),
    ],
)
def test_material_parameters_out_of_range_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        HenckyVonMises(**{"E": 1e3, "nu": 0.3, "rho_y": 400.0, **kwargs})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rtol": 0.0}, r"rtol must be finite and > 0, got rtol=0.0"),
        ({"rtol": -1e-9}, r"rtol must be finite and > 0, got rtol=-1e-09"),
        ({"rtol": np.nan}, r"rtol must be finite and > 0, got rtol=nan"),
        ({"atol": np.inf}, r"atol must be finite and ≥ 0, got atol=inf"),
        ({"max_cuts": -1}, r"max_cuts must be ≥ 0, got -1"),
        ({"max_iterations": 2.5}, r"max_iterations must be an integer, got 2.5"),
        ({"gravity": [0.0, np.nan, 0.0]}, r"gravity must be finite, got \[0.0, nan, 0.0\]"),
        ({"gravity": [0.0, -9.81]}, r"gravity must have shape \(3,\), got shape \(2,\)"),
        ({"formulation": "Fbarr"}, r"formulation must be 'F' or 'Fbar', got 'Fbarr'"),
        ({"mesh_motion": "rotate"}, r"mesh_motion must be 'reset', 'follow' or a RigidRot"),
        ({"on_lost": "ignore"}, r"on_lost must be 'raise' or 'drop', got 'ignore'"),
        ({"predictor": "quadratic"}, r"predictor must be one of"),
        ({"integration": "gauss"}, r"integration must be one of"),
    ],
)
def test_bad_problem_options_are_refused(cube, kwargs, match):
    with pytest.raises(ValueError, match=match):
        MPMProblem(cube, create_particles(cube, "child-centroid"), MATERIAL, **kwargs)


def test_a_material_that_is_not_a_material_is_refused(cube):
    p = create_particles(cube, "child-centroid")
    with pytest.raises(ValueError, match=r"material 0 must be a Material .*got 1000.0"):
        MPMProblem(cube, p, 1e3)
    with pytest.raises(ValueError, match=r"particles have material ids \[0\] with no material"):
        MPMProblem(cube, p, {1: MATERIAL})
    with pytest.raises(ValueError, match="materials mix small-strain and finite-strain"):
        MPMProblem(cube, p, {0: MATERIAL, 1: LinearElastic(E=1.0, nu=0.0)})


# ------------------------------------------------------------------------------ particles
def test_nan_or_inf_in_particle_arrays_is_refused_on_every_rank():
    msh = _box()
    p = create_particles(msh, "child-centroid")
    # Only the last rank holding particles is given the bad values.
    holder = max(r for r, n in enumerate(COMM.allgather(len(p))) if n)
    for name, bad in (("x", np.nan), ("F", np.inf), ("tau", np.nan), ("eps_p", -np.inf)):
        q = p.copy()
        if COMM.rank == holder:
            getattr(q, name).reshape(len(q), -1)[0, 0] = bad
        with pytest.raises(ValueError, match=rf"particles: {name} has non-finite values"):
            MPMProblem(msh, q, MATERIAL)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("volume0", lambda p: -p.volume0, r"volume0 must be > 0"),
        ("F", lambda p: -p.F, r"det F must be > 0"),
        ("child", lambda p: p.child + 8, r"child must be in 0..7"),
        ("cell", lambda p: np.full_like(p.cell, -1), r"particles are not in a cell owned"),
        ("gid", lambda p: np.zeros_like(p.gid), r"particle gids are repeated"),
    ],
)
def test_particle_values_out_of_range_are_refused(cube, field, value, match):
    p = create_particles(cube, "child-centroid")
    setattr(p, field, value(p))  # on every rank holding particles (40 in all)
    with pytest.raises(ValueError, match=match):
        MPMProblem(cube, p, MATERIAL)


@pytest.mark.parametrize(
    ("field", "shape", "match"),
    [
        ("x", (4, 2), r"ParticleSet.x must have shape \(n, 3\), got \(4, 2\)"),
        ("F", (4, 3), r"ParticleSet.F must have shape \(4, 3, 3\) .*got \(4, 3\)"),
        ("volume0", (3,), r"ParticleSet.volume0 must have shape \(4,\) .*got \(3,\)"),
        ("xi", (4, 3, 1), r"ParticleSet.xi must have shape \(4, 3\) .*got \(4, 3, 1\)"),
    ],
)
def test_particle_arrays_of_the_wrong_shape_are_refused(field, shape, match):
    arrays = {
        "x": np.zeros((4, 3)),
        "volume0": np.ones(4),
        "mass": np.ones(4),
        "cell": np.zeros(4, np.int32),
        "xi": np.zeros((4, 3)),
        "child": np.zeros(4, np.int32),
        "gid": np.arange(4),
    }
    arrays[field] = np.zeros(shape)
    with pytest.raises(ValueError, match=match):
        ParticleSet(**arrays)


def test_integer_fields_given_as_floats_are_refused():
    with pytest.raises(ValueError, match=r"ParticleSet.cell must be integer, got dtype float64"):
        ParticleSet(
            x=np.zeros((2, 3)),
            volume0=np.ones(2),
            mass=np.ones(2),
            cell=np.zeros(2),
            xi=np.zeros((2, 3)),
            child=np.zeros(2, np.int32),
            gid=np.arange(2),
        )


# ------------------------------------------------------------------ particle generation
def test_unknown_particle_rule_is_refused(cube):
    with pytest.raises(ValueError, match=r"unknown particle rule 'paper12'; known rules"):
        create_particles(cube, "paper12")
    with pytest.raises(ValueError, match=r"unknown particle rule 'nope'"):
        create_particles(cube, "nope-split")


def test_non_finite_density_is_refused(cube):
    with pytest.raises(ValueError, match="density must be finite and positive"):
        create_particles(cube, "paper11", density=np.nan)


# --------------------------------------------------------------------- boundary conditions
def test_boundary_facets_that_select_nothing_are_refused(cube, problem):
    nothing = dolfinx.mesh.locate_entities_boundary(cube, 2, lambda x: x[0] > 5.0)
    bc = fixed(problem.V, nothing, name="far_away")
    with pytest.raises(ValueError, match=r"'far_away' constrains no node: its facets select"):
        problem.set_bcs([bc])


def test_boundary_facets_that_are_not_facet_indices_are_refused(problem):
    with pytest.raises(ValueError, match=r"'left': facet indices must be in \[0, "):
        fixed(problem.V, np.array([10**6], dtype=np.int32), name="left")
    with pytest.raises(ValueError, match=r"'left': facets must be a 1D array of local facet"):
        fixed(problem.V, np.array([0.0, 1.0]), name="left")


def test_bad_components_and_increments_are_refused(cube, problem):
    facets = cube_boundary_facets(cube)["y1"]
    with pytest.raises(ValueError, match=r"'top': components must be a non-empty subset"):
        fixed(problem.V, facets, components=[3], name="top")
    with pytest.raises(ValueError, match=r"'top': increment_per_step must have shape \(3,\)"):
        prescribed_displacement(problem.V, facets, [0.0, 0.4], name="top")
    with pytest.raises(ValueError, match=r"'top': increment_per_step must be finite"):
        prescribed_displacement(problem.V, facets, [0.0, np.nan, 0.0], name="top")
    with pytest.raises(ValueError, match=r"'top': increment must be a function"):
        prescribed(problem.V, facets, [0.0, 0.4, 0.0], name="top")
    # A function that gives NaN on the nodes is found when the condition is set.
    bad = prescribed(problem.V, facets, lambda x, s: np.full_like(x, np.nan), name="top")
    with pytest.raises(ValueError, match=r"'top' prescribes non-finite increments"):
        problem.set_bcs([bad])
    with pytest.raises(ValueError, match=r"must be DisplacementBC .*got tuple"):
        problem.set_bcs([(facets, 0.4)])


def test_rotation_axis_of_zero_length_is_refused(cube, problem):
    facets = cube_boundary_facets(cube)["y1"]
    with pytest.raises(ValueError, match=r"'blade': axis has zero length"):
        prescribed_rotation(
            problem.V, facets, axis=[0, 0, 0], centre=[0, 0, 0], angle_per_step=1e-3, name="blade"
        )
    with pytest.raises(ValueError, match=r"'blade': angle_per_step must be a finite number"):
        prescribed_rotation(
            problem.V, facets, axis=[0, 0, 1], centre=[0, 0, 0], angle_per_step=np.nan, name="blade"
        )
    with pytest.raises(ValueError, match=r"RigidRotation: axis has zero length"):
        RigidRotation(axis=[0.0, 0.0, 0.0], centre=[0.0, 0.0, 0.0], angle_per_step=1e-3)
    with pytest.raises(ValueError, match=r"RigidRotation: centre must have shape \(3,\)"):
        RigidRotation(axis=[0.0, 0.0, 1.0], centre=[0.0, 0.0], angle_per_step=1e-3)


def test_structure_motions_are_checked(cube, problem):
    facets = cube_boundary_facets(cube)["y1"]
    with pytest.raises(ValueError, match=r"RigidBodyMotion: axis has zero length"):
        RigidBodyMotion(axis=[0, 0, 0])
    with pytest.raises(ValueError, match=r"RigidBodyMotion: translation_per_step must be fin"):
        RigidBodyMotion(translation_per_step=[0.0, np.inf, 0.0])
    body = RigidBodyMotion()
    with pytest.raises(ValueError, match=r"RigidBodyMotion: angle_per_step must be a finite"):
        body.angle_per_step = np.nan
    with pytest.raises(ValueError, match=r"'pile': body must be a RigidBodyMotion"):
        prescribed_motion(problem.V, facets, "spin", name="pile")
    with pytest.raises(ValueError, match=r"RigidGrid: body must be a RigidBodyMotion"):
        RigidGrid(None)
    with pytest.raises(ValueError, match=r"ZonedGrid: structure must be .* ζ_hi > ζ_lo"):
        ZonedGrid(body, structure=(1.0, 0.5))
    with pytest.raises(ValueError, match=r"ZonedGrid: max_compression must be in \(0, 1\)"):
        ZonedGrid(body, structure=(0.5, 1.0), max_compression=1.0)
    with pytest.raises(ValueError, match=r"the fixed ends .* must lie outside the structure"):
        ZonedGrid(body, structure=(0.5, 1.0), ends=(0.6, 2.0))


def test_zone_plane_off_the_facets_is_refused_before_work(cube):
    # The five-tet cube's cells straddle z = 0.7: no plane of facets there.
    p = create_particles(cube, "child-centroid")
    body = RigidBodyMotion(axis=(0, 0, 1), translation_per_step=(0, 0, 0.1))
    with pytest.raises(ValueError, match=r"zone plane ζ_lo = 0.7 .* does not lie on mesh facets"):
        MPMProblem(cube, p, HenckyElastic(E=1.0, nu=0.0), mesh_motion=ZonedGrid(body, (0.7, 1.5)))


# -------------------------------------------------------------------------- PETSc options
@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"ksp_type": "gmress"}, r"petsc_options\['ksp_type'\] = 'gmress' names no Krylov"),
        ({"ksp_type": "gmres", "pc_type": "hypre"}, r"'pc_type'\] = 'hypre' names no precond"),
        (
            {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "umfpack"},
            r"'pc_factor_mat_solver_type'\] = 'umfpack' names no factorisation package",
        ),
        ({"ksp_type": "preonly", "pc_type": "none"}, r"'preonly' with pc_type 'none' .*solves"),
        ({"ksp_type": "preonly"}, r"'preonly' with pc_type None"),
        ({"-ksp_type": "cg"}, r"keys are option names without the leading '-', got '-ksp_type'"),
        ({"ksp_rtol": np.nan}, r"petsc_options\['ksp_rtol'\] is not finite"),
        (["ksp_type", "cg"], r"petsc_options must be a dict"),
    ],
)
def test_petsc_options_that_name_no_solver_are_refused(cube, options, match):
    with pytest.raises(ValueError, match=match):
        MPMProblem(cube, create_particles(cube, "child-centroid"), MATERIAL, petsc_options=options)


def test_valid_petsc_options_are_accepted(cube):
    # The refusals above are of the names, not of the options: GMRES + GAMG is fine.
    prob = MPMProblem(
        cube,
        create_particles(cube, "child-centroid"),
        MATERIAL,
        petsc_options={"ksp_type": "gmres", "pc_type": "gamg", "ksp_rtol": 1e-10},
        petsc_options_prefix="bad_input_ok_",
    )
    assert prob.linear_solver.ksp.getType() == "gmres"


# -------------------------------------------------------------------------- output folders
def test_output_folders_that_cannot_be_written_are_refused(cube, mpi_tmp_path):
    blocker = mpi_tmp_path / "a_file"
    if COMM.rank == 0:
        blocker.write_text("a file where a folder is expected")
    COMM.Barrier()
    target = blocker / "out"
    with pytest.raises(ValueError, match=rf"particles: the output folder '{target}' cannot be"):
        ParticleWriter(COMM, target / "particles.xdmf")
    with pytest.raises(ValueError, match=rf"mesh: the output folder '{target}' cannot be"):
        MeshWriter(target / "mesh.xdmf", cube)
    with pytest.raises(ValueError, match=r"--out '.*' cannot be written: Not a directory"):
        check_writable_folder(COMM, target, "--out")
    assert blocker.read_text() == "a file where a folder is expected"
