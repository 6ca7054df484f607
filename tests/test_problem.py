"""The implicit core against independent references.

Taylor tests of the consistent tangent (F and F̄), quadratic Newton convergence,
the homogeneous stretch against the analytical curve, one small-strain step
against DOLFINx's own FE solution, objectivity under a rigid rotation, and
locking of a nearly incompressible thick cylinder against Lamé's solution.
"""

import itertools

from mpi4py import MPI

import numpy as np
import pytest
from cube_stretch import cube_stretch_setup

import dolfinx
import dolfinx.fem.petsc
import ufl

from fenicsx_mpm.boundary import (
    fixed,
    prescribed,
    prescribed_displacement,
    prescribed_rotation,
    rotation_matrix,
)
from fenicsx_mpm.forms import iso_element
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyElastic, HenckyVonMises, LinearElastic
from fenicsx_mpm.meshes import (
    VANE_BLADE,
    VANE_BOTTOM,
    VANE_OUTER,
    VANE_TOP,
    create_named_vane_mesh,
)
from fenicsx_mpm.migration import LostParticlesError
from fenicsx_mpm.motion import RigidRotation
from fenicsx_mpm.problem import ConvergenceError, MPMProblem
from fenicsx_mpm.subdivision import child_quadrature

E, NU, RHO_Y = 1.0e3, 0.0, 400.0
TAU_Y = np.sqrt(1.5) * RHO_Y


def _box(n, *, edge=2.0, distort=0.0):
    msh = dolfinx.mesh.create_box(
        MPI.COMM_WORLD, [[0, 0, 0], [edge] * 3], [n] * 3, dolfinx.mesh.CellType.tetrahedron
    )
    if distort:
        x = msh.geometry.x
        interior = np.all((x > 1e-12) & (x < edge - 1e-12), axis=1)
        shift = distort * edge / n * np.sin(7.0 * x[:, [1, 2, 0]] + 3.0 * x[:, [2, 0, 1]])
        x[interior] += shift[interior]  # a function of position: the same on every rank
    return msh


def _facets(msh, where):
    return dolfinx.mesh.locate_entities_boundary(msh, msh.topology.dim - 1, where)


def _stretch_bcs(V, msh, du, edge=2.0):
    return [
        fixed(V, _facets(msh, lambda x: np.isclose(x[0], 0.0)), components=[0], name="x0"),
        fixed(V, _facets(msh, lambda x: np.isclose(x[1], 0.0)), components=[1], name="y0"),
        fixed(V, _facets(msh, lambda x: np.isclose(x[2], 0.0)), components=[2], name="z0"),
        prescribed_displacement(
            V,
            _facets(msh, lambda x: np.isclose(x[1], edge)),
            [0, du, 0],
            components=[1],
            name="top",
        ),
    ]


def _space(msh):
    return dolfinx.fem.functionspace(msh, iso_element())


def _node_field(V, fn):
    """A smooth field evaluated at the iso nodes (owned and ghost), flattened."""
    return fn(V.tabulate_dof_coordinates()).ravel()


# --------------------------------------------------------------------------- Taylor test
@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_taylor_tangent_distorted_partly_filled_plastic(formulation):
    msh = _box(3, distort=0.15)
    p = create_particles(msh, "degree-2", predicate=lambda x: x[0] < 1.3)
    # A deviatoric pre-strain close to yield, so the increment below makes most points plastic.
    mat = HenckyVonMises(E=E, nu=0.3, rho_y=RHO_Y)
    a = 0.99 * RHO_Y / (2 * mat.mu) / np.sqrt(1.5)
    p.be[:] = np.diag(np.exp(2 * np.array([-0.5 * a, a, -0.5 * a])))
    V = _space(msh)
    bcs = [fixed(V, _facets(msh, lambda x: np.isclose(x[0], 0.0)), name="x0")]
    prob = MPMProblem(msh, p, mat, bcs=bcs, formulation=formulation, mesh_motion="reset")

    def u0(x):
        return np.stack(
            [0.06 * x[:, 1] * x[:, 0], 0.15 * x[:, 0] ** 2, -0.03 * x[:, 2] * x[:, 0]], 1
        )

    def d(x):
        return np.stack([np.sin(x[:, 1] + 2 * x[:, 2]), np.cos(3 * x[:, 0]), x[:, 0] * x[:, 1]], 1)

    du0, dirn = _node_field(prob.V, u0), _node_field(prob.V, d)
    r0, K, _ = prob.linearisation(du0)
    owned = r0.size
    x, y = K.createVecs()
    x.array[:] = dirn[:owned]
    K.mult(x, y)
    Kd = y.array.copy()
    active = np.flatnonzero(np.abs(Kd) + np.abs(r0) > 0)
    errors = []
    # Small enough that no particle crosses the yield surface between the perturbations.
    for h in [1e-4, 5e-5, 2.5e-5, 1.25e-5]:
        rh, Kh, _ = prob.linearisation(du0 + h * dirn)
        Kh.destroy()
        e = rh[active] - r0[active] - h * Kd[active]
        errors.append(np.sqrt(msh.comm.allreduce(float(e @ e), op=MPI.SUM)))
    first = np.sqrt(msh.comm.allreduce(float(Kd[active] @ Kd[active]), op=MPI.SUM)) * 1e-4
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[0] < 5e-2 * first, (errors, first)  # remainder ≪ first-order term
    assert np.all(rates > 1.9), (rates, errors)
    # The check is meaningful only if the increment makes particles plastic.
    system = prob._system(1.0)
    prob.forms.du.x.array[:] = du0
    system.evaluate()
    prob.forms.du.x.array[:] = 0.0
    tau = system.update["tau"]
    system.destroy()
    dev = tau - np.trace(tau, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
    rho = np.linalg.norm(dev, axis=(1, 2))
    plastic = msh.comm.allreduce(int(np.sum(np.isclose(rho, RHO_Y, rtol=1e-9))), op=MPI.SUM)
    total = msh.comm.allreduce(len(p), op=MPI.SUM)
    assert plastic > 0.2 * total, (rho.min(), rho.max(), len(rho))
    K.destroy()


# --------------------------------------------------------------------------- homogeneous stretch
def _child_centroid_stretch(formulation, *, n=1, steps=6, du=0.4, integration="particles"):
    msh = _box(n)
    p = create_particles(msh, "child-centroid")
    mat = HenckyVonMises(E=E, nu=NU, rho_y=RHO_Y)
    prob = MPMProblem(
        msh, p, mat, formulation=formulation, mesh_motion="follow", integration=integration
    )
    prob.set_bcs(_stretch_bcs(prob.V, msh, du))
    results = [prob.solve_step() for _ in range(steps)]
    return msh, prob, results


@pytest.mark.parametrize("integration", ["particles", "mixed"])
@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_homogeneous_stretch_matches_analytical(formulation, integration):
    _, prob, results = _child_centroid_stretch(formulation, n=1, steps=1, integration=integration)
    for s in range(2, 7):  # elastic steps 1-3, plastic 4-6 (yield at u = 1.2643)
        results.append(prob.solve_step())
        lam = 1.0 + 0.4 * s / 2.0
        tau22 = min(E * np.log(lam), TAU_Y)
        t = prob.particles.tau
        np.testing.assert_allclose(t[:, 1, 1], tau22, rtol=1e-8)
        np.testing.assert_allclose(t[:, 0, 0], 0.0, atol=1e-8 * TAU_Y)
        J = lam if E * np.log(lam) < TAU_Y else np.exp(TAU_Y / E)
        np.testing.assert_allclose(prob.particles.J, J, rtol=1e-8)
        # Reaction on the top face: Cauchy stress × current area (4 J / λ).
        area = 4.0 * J / lam
        assert results[-1].reactions["top"][1] == pytest.approx(tau22 / J * area, rel=1e-8)


def test_newton_converges_quadratically_on_plastic_step():
    _, _, results = _child_centroid_stretch("Fbar", steps=4)
    res = np.array(results[-1].residuals)  # step 4: first plastic step
    assert results[-1].attempts[-1].converged and res[-1] < 1e-9
    pairs = [(a, b) for a, b in itertools.pairwise(res) if a < 1e-1 and b > 1e-14]
    assert pairs, res
    for a, b in pairs:
        assert np.log(b) / np.log(a) > 1.7, res  # order of convergence ≈ 2


# --------------------------------------------------------------------------- plain FE
@pytest.mark.parametrize("integration", ["particles", "mixed"])
def test_small_strain_step_equals_dolfinx_fe(integration):
    """Cantilever block under gravity and an end displacement: MPM one step == DOLFINx FE."""
    msh = dolfinx.mesh.create_box(
        MPI.COMM_WORLD, [[0, 0, 0], [4, 1, 1]], [6, 2, 2], dolfinx.mesh.CellType.tetrahedron
    )
    mat = LinearElastic(E=2.1e5, nu=0.3)
    rho, g = 2.0, np.array([0.0, -0.5, -1.0])
    p = create_particles(msh, "child-centroid", density=rho)
    prob = MPMProblem(
        msh, p, mat, formulation="F", mesh_motion="reset", gravity=g, integration=integration
    )
    V = prob.V
    left = _facets(msh, lambda x: np.isclose(x[0], 0.0))
    right = _facets(msh, lambda x: np.isclose(x[0], 4.0))
    prob.set_bcs(
        [
            fixed(V, left, name="left"),
            prescribed_displacement(V, right, [0.0, 0.0, 0.01], components=[2], name="right"),
        ]
    )
    x0 = p.x.copy()
    result = prob.solve_step()

    # Plain DOLFINx FE on the same space with the exact per-child rule.
    pts, wts = child_quadrature()
    dx = ufl.dx(
        metadata={"quadrature_rule": "custom", "quadrature_points": pts, "quadrature_weights": wts}
    )
    Vfe = dolfinx.fem.functionspace(msh, iso_element())
    u, v = ufl.TrialFunction(Vfe), ufl.TestFunction(Vfe)

    def eps(w):
        return ufl.sym(ufl.grad(w))

    def sigma(w):
        return mat.lmbda * ufl.tr(eps(w)) * ufl.Identity(3) + 2 * mat.mu * eps(w)

    a = ufl.inner(sigma(u), eps(v)) * dx
    L = ufl.inner(dolfinx.fem.Constant(msh, rho * g), v) * dx
    fdim = msh.topology.dim - 1
    bcs = [
        dolfinx.fem.dirichletbc(
            np.zeros(3), dolfinx.fem.locate_dofs_topological(Vfe, fdim, left), Vfe
        )
    ]
    Vz = Vfe.sub(2)
    bcs.append(
        dolfinx.fem.dirichletbc(0.01, dolfinx.fem.locate_dofs_topological(Vz, fdim, right), Vz)
    )
    fe = dolfinx.fem.petsc.LinearProblem(
        a,
        L,
        bcs=bcs,
        petsc_options_prefix="fe_",
        petsc_options={
            "ksp_type": "preonly",
            "pc_type": "lu",
            "pc_factor_mat_solver_type": "mumps",
        },
    )
    u_fe = fe.solve()
    owned = V.dofmap.index_map.size_local * 3
    du, ref = prob.last_increment[:owned], u_fe.x.array[:owned]
    diff = msh.comm.allreduce(float(np.sum((du - ref) ** 2)), op=MPI.SUM)
    norm = msh.comm.allreduce(float(np.sum(ref**2)), op=MPI.SUM)
    assert np.sqrt(diff / norm) < 1e-10
    assert result.iterations == 1
    # Particles moved with the FE displacement evaluated at their positions.
    u_at_particles = u_fe.eval(x0, p.cell)
    np.testing.assert_allclose(
        prob.particles.x - x0, u_at_particles, atol=1e-10 * np.abs(ref).max()
    )


# --------------------------------------------------------------------------- objectivity
def test_objectivity_prestretched_block_rotated_90_degrees():
    msh = _box(2, distort=0.1)
    p = create_particles(msh, "degree-2")
    mat = HenckyVonMises(E=E, nu=0.3, rho_y=RHO_Y)
    prob = MPMProblem(msh, p, mat, formulation="Fbar", mesh_motion="follow")
    boundary = _facets(msh, lambda x: np.full(x.shape[1], True))
    U = np.diag([1.7, 0.75, 1.1])  # large enough to yield

    def stretch(x, s):  # half of the stretch per step, in the current configuration
        return x @ (np.diag(np.diag(U) ** (0.5 * s)) - np.eye(3)).T

    prob.set_bcs([prescribed(prob.V, boundary, stretch, name="stretch")])
    for _ in range(2):
        prob.solve_step()
    tau0, F0 = prob.particles.tau.copy(), prob.particles.F.copy()
    np.testing.assert_allclose(F0, np.broadcast_to(U, F0.shape), atol=1e-10)
    assert np.all(prob.particles.eps_p > 0)  # the pre-stretch yielded

    axis, angle = [0.0, 0.0, 1.0], 0.5 * np.pi / 10
    prob.set_bcs(
        [prescribed_rotation(prob.V, boundary, axis=axis, centre=[0, 0, 0], angle_per_step=angle)]
    )
    for _ in range(10):
        prob.solve_step()
    R = rotation_matrix(axis, 0.5 * np.pi)
    expected = R @ tau0 @ R.T
    scale = np.abs(tau0).max()
    np.testing.assert_allclose(prob.particles.tau, expected, atol=1e-8 * scale)
    np.testing.assert_allclose(prob.particles.F, R @ F0, atol=1e-10)


# --------------------------------------------------------------------------- locking
def _quarter_cylinder(a, b, height, n):
    """Quarter of a thick-walled cylinder: a box in (r, θ, z) mapped to x, y, z."""
    msh = dolfinx.mesh.create_box(
        MPI.COMM_WORLD,
        [[a, 0.0, 0.0], [b, 0.5 * np.pi, height]],
        [n, 2 * n, 1],
        dolfinx.mesh.CellType.tetrahedron,
    )
    x = msh.geometry.x
    r, t = x[:, 0].copy(), x[:, 1].copy()
    x[:, 0], x[:, 1] = r * np.cos(t), r * np.sin(t)
    return msh


def _lame_force(E_, nu, a, b, height, delta):
    """Radial force on the inner face of a quarter cylinder (plane strain), u_r(a) = δ."""
    lmbda, mu = E_ * nu / ((1 + nu) * (1 - 2 * nu)), E_ / (2 * (1 + nu))
    # u = A r + B / r with σ_rr(b) = 2(λ+μ)A − 2μB/b² = 0 and u(a) = δ.
    B = delta / (mu * a / ((lmbda + mu) * b**2) + 1.0 / a)
    A = mu * B / ((lmbda + mu) * b**2)
    p = -(2 * (lmbda + mu) * A - 2 * mu * B / a**2)  # inner pressure
    return p * a * height * 0.5 * np.pi  # ∫ p a dθ dz over a quarter


@pytest.mark.parametrize("nu", [0.3, 0.4999])
def test_locking_thick_cylinder_against_lame(nu):
    # δ small enough for linear elasticity, large enough that round-off in the Hencky
    # logarithm (≈1e-16 λ) stays below the Newton tolerance at ν = 0.4999.
    a, b, height, delta = 1.0, 2.0, 0.25, 1e-3
    msh = _quarter_cylinder(a, b, height, 4)
    forces = {}
    for formulation in ["F", "Fbar"]:
        p = create_particles(msh, "child-centroid")
        prob = MPMProblem(
            msh,
            p,
            HenckyElastic(E=E, nu=nu),
            formulation=formulation,
            mesh_motion="reset",
            rtol=1e-8,
        )
        V = prob.V

        def radial(x, s):
            r = np.linalg.norm(x[:, :2], axis=1)
            return s * delta * np.stack([x[:, 0] / r, x[:, 1] / r, 0 * r], axis=1)

        inner = _facets(msh, lambda x: np.isclose(np.hypot(x[0], x[1]), a))
        prob.set_bcs(
            [
                prescribed(V, inner, radial, name="inner"),
                fixed(V, _facets(msh, lambda x: np.isclose(x[1], 0.0)), components=[1], name="y0"),
                fixed(V, _facets(msh, lambda x: np.isclose(x[0], 0.0)), components=[0], name="x0"),
                fixed(
                    V,
                    _facets(msh, lambda x: np.isclose(x[2], 0.0) | np.isclose(x[2], height)),
                    components=[2],
                    name="z",
                ),
            ]
        )
        prob.solve_step()
        # Radial resultant Σ f·e_r: free of the symmetry planes' reactions at the corners.
        bc = prob.bcs[0]
        nodes = bc.nodes[bc.nodes < V.dofmap.index_map.size_local]
        x = prob.grid_nodes[nodes]
        er = x[:, :2] / np.linalg.norm(x[:, :2], axis=1)[:, None]
        f = prob.last_out_of_balance.reshape(-1, 3)[nodes, :2]
        forces[formulation] = msh.comm.allreduce(float(np.sum(f * er)), op=MPI.SUM)
    ref = _lame_force(E, nu, a, b, height, delta)
    err = {k: abs(v / ref - 1.0) for k, v in forces.items()}
    assert err["Fbar"] < 0.05
    if nu > 0.49:
        assert err["F"] > 0.5  # F locks: far too stiff


# --------------------------------------------------------------------------- bad input, failure
def test_bad_input_is_refused_with_clear_errors():
    msh = _box(1)
    p = create_particles(msh, "child-centroid")
    mat = HenckyVonMises(E=E, nu=0.3, rho_y=RHO_Y)
    with pytest.raises(ValueError, match="formulation"):
        MPMProblem(msh, p, mat, formulation="Q")
    with pytest.raises(ValueError, match="mesh_motion"):
        MPMProblem(msh, p, mat, mesh_motion="spin")
    bad = p.copy()
    bad.cell[:] = -1
    with pytest.raises(ValueError, match="not in a cell"):
        MPMProblem(msh, bad, mat)
    with pytest.raises(ValueError, match="material ids"):
        MPMProblem(msh, p, {7: mat})
    hexes = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, 1, 1, 1, dolfinx.mesh.CellType.hexahedron)
    with pytest.raises(ValueError, match="tetrahedral"):
        MPMProblem(hexes, p, mat)
    with pytest.raises(ValueError, match=r"0\.5"):
        HenckyVonMises(E=E, nu=0.5, rho_y=RHO_Y)


def test_particles_leaving_the_mesh_raise_and_keep_the_last_state():
    """Standard MPM (reset grid): pulling the top face out of the mesh loses particles."""
    msh = _box(2)
    p = create_particles(msh, "child-centroid")
    prob = MPMProblem(msh, p, HenckyElastic(E=E, nu=0.0), mesh_motion="reset")
    prob.set_bcs(_stretch_bcs(prob.V, msh, 0.05))
    prob.solve_step()  # fine: the top particles stay inside the grid (y ≤ 2)
    x_before = prob.particles.x.copy()
    with pytest.raises(LostParticlesError) as err:
        for _ in range(10):
            prob.solve_step()
            x_before = prob.particles.x.copy()
    assert err.value.gids.size > 0
    np.testing.assert_array_equal(prob.particles.x, x_before)  # last converged state kept
    # Dropping instead: the particles beyond y = 2 go, the others stay.
    prob.on_lost = "drop"
    with pytest.warns(UserWarning, match="dropping"):
        prob.solve_step()
    total = msh.comm.allreduce(len(prob.particles), op=MPI.SUM)
    assert 0 < total < msh.comm.allreduce(len(p), op=MPI.SUM)


def test_non_converging_step_is_cut_then_reported():
    msh = _box(1)
    p = create_particles(msh, "child-centroid")
    prob = MPMProblem(
        msh,
        p,
        HenckyVonMises(E=E, nu=0.3, rho_y=RHO_Y),
        mesh_motion="follow",
        max_iterations=2,
        max_cuts=1,
    )
    prob.set_bcs(_stretch_bcs(prob.V, msh, 0.8))
    with pytest.raises(ConvergenceError) as err:
        prob.solve_step()
    assert err.value.step == 1
    assert len(err.value.history) == 2  # the full step, then its first half, both failed
    assert prob.step_index == 0
    np.testing.assert_array_equal(prob.particles.F, np.broadcast_to(np.eye(3), p.F.shape))
    # A large step that plain Newton cannot take is taken by cutting it.
    prob.max_cuts = 6
    result = prob.solve_step()
    assert result.cuts > 0
    lam = 1.4
    np.testing.assert_allclose(prob.particles.F[:, 1, 1], lam, rtol=1e-9)


def test_iterative_solver_with_near_nullspace_matches_direct():
    """GMRES + GAMG (rigid-body near-nullspace) reaches the direct solver's step."""
    msh = _box(3, distort=0.1)
    p = create_particles(msh, "degree-2")
    mat = HenckyVonMises(E=E, nu=0.3, rho_y=RHO_Y)
    steps = {}
    for name, opts in {
        "direct": None,
        "iterative": {"ksp_type": "gmres", "pc_type": "gamg", "ksp_rtol": 1e-12, "ksp_max_it": 500},
    }.items():
        prob = MPMProblem(
            msh,
            p.copy(),
            mat,
            mesh_motion="follow",
            petsc_options=opts,
            petsc_options_prefix=f"mpm_{name}_",
        )
        prob.set_bcs(_stretch_bcs(prob.V, msh, 0.3))
        result = prob.solve_step()
        assert result.residuals[-1] < 1e-9
        assert prob.linear_solver.ksp.getPC().getType() == ("lu" if opts is None else "gamg")
        steps[name] = prob.particles.x
    np.testing.assert_allclose(steps["iterative"], steps["direct"], atol=1e-9)


def _gathered_reset_run(comm, formulation, steps=4):
    """A standard-MPM (reset grid) shear run; returns (x0, x, τ) of all particles on rank 0.

    The body [0, 2]³ sits in a larger mesh, so it can move sideways without leaving it.
    """
    msh = dolfinx.mesh.create_box(
        comm, [[-1, 0, -1], [3, 2, 3]], [6, 3, 6], dolfinx.mesh.CellType.tetrahedron
    )
    body = np.array([[0, 0, 0], [2, 2, 2]])
    # 6 points per parent (xg-3): every child holds particles, so no near-mechanism makes
    # the F̄ solution ill-determined (with 4 per parent some children are empty).
    p = create_particles(
        msh, "xg-3", predicate=lambda x: np.all((x.T > body[0]) & (x.T < body[1]), axis=1)
    )
    x0 = dict(zip(p.gid.tolist(), p.x, strict=True))
    mat = HenckyVonMises(E=E, nu=0.3, rho_y=RHO_Y)
    prob = MPMProblem(msh, p, mat, mesh_motion="reset", formulation=formulation)
    V = prob.V
    prob.set_bcs(
        [
            fixed(V, _facets(msh, lambda x: np.isclose(x[1], 0.0)), name="base"),
            prescribed_displacement(
                V, _facets(msh, lambda x: np.isclose(x[1], 2.0)), [0.15, 0.0, 0.05], name="top"
            ),
        ]
    )
    gids0 = set(p.gid.tolist())
    for _ in range(steps):
        prob.solve_step()
    q = prob.particles
    moved_rank = comm.allreduce(int(set(q.gid.tolist()) != gids0), op=MPI.SUM)
    data = comm.gather((p.gid, np.array(list(x0.values())), q.gid, q.x, q.tau), root=0)
    if comm.rank != 0:
        return None, moved_rank
    start = {int(g): x for d in data for g, x in zip(d[0], d[1], strict=True)}
    gid = np.concatenate([d[2] for d in data])
    x = np.concatenate([d[3] for d in data])
    tau = np.concatenate([d[4] for d in data])
    xs = np.array([start[int(g)] for g in gid])
    order = np.lexsort(np.round(xs, 9).T[::-1])
    return (xs[order], x[order], tau[order]), moved_rank


@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_parallel_run_equals_serial_run_with_migration(formulation):
    """The same standard-MPM run on all ranks and on one rank gives the same particles."""
    comm = MPI.COMM_WORLD
    par, moved = _gathered_reset_run(comm, formulation)
    if comm.size > 1:
        assert moved > 0  # particles changed rank during the run
    if comm.rank == 0:
        ser, _ = _gathered_reset_run(MPI.COMM_SELF, formulation)
        np.testing.assert_allclose(par[0], ser[0], atol=1e-12)
        # F̄'s positions are determined only to ~1e-6 here: the serial run alone moves them
        # by 1.4e-6 between rtol = 1e-9 and 1e-11, along a displacement mode that leaves the
        # stresses unchanged (τ agrees to 3e-10 while positions differ by 1e-6), so
        # round-off differences between partitions show at that level. F's are exact.
        atol_x = 1e-5 if formulation == "Fbar" else 1e-9
        np.testing.assert_allclose(par[1], ser[1], atol=atol_x)
        np.testing.assert_allclose(par[2], ser[2], atol=1e-7 * np.abs(ser[2]).max())


def test_rotating_mesh_carries_prestress_objectively():
    """Grid and body rotate together by 30° per step (the vane's moving mesh): τ → R τ Rᵀ."""
    msh = dolfinx.mesh.create_box(
        MPI.COMM_WORLD, [[-1, -1, 0], [1, 1, 1]], [3, 3, 2], dolfinx.mesh.CellType.tetrahedron
    )
    p = create_particles(msh, "child-centroid")  # exact per child: the pre-stress balances
    eps_e = np.array([[0.02, 0.01, 0.0], [0.01, -0.01, 0.005], [0.0, 0.005, 0.015]])
    w, Q = np.linalg.eigh(2 * eps_e)
    p.be[:] = Q @ np.diag(np.exp(w)) @ Q.T  # a homogeneous elastic pre-strain
    mat = HenckyElastic(E=E, nu=0.3)
    tau0 = mat.lmbda * np.trace(eps_e) * np.eye(3) + 2 * mat.mu * eps_e
    angle, axis = np.pi / 6, (0.0, 0.0, 1.0)
    motion = RigidRotation(axis=axis, centre=(0, 0, 0), angle_per_step=angle)
    prob = MPMProblem(msh, p, mat, formulation="Fbar", mesh_motion=motion)
    boundary = _facets(msh, lambda x: np.full(x.shape[1], True))
    prob.set_bcs(
        [prescribed_rotation(prob.V, boundary, axis=axis, centre=(0, 0, 0), angle_per_step=angle)]
    )
    x0 = prob.particles.x.copy()
    for _ in range(3):
        prob.solve_step()
    R = rotation_matrix(axis, 3 * angle)
    q = prob.particles
    np.testing.assert_allclose(q.tau, np.broadcast_to(R @ tau0 @ R.T, q.tau.shape), atol=1e-9 * E)
    order = np.argsort(q.gid)
    np.testing.assert_allclose(q.x[order], x0[np.argsort(p.gid)] @ R.T, atol=1e-10)
    np.testing.assert_allclose(prob.grid_nodes, prob._X_nodes @ R.T, atol=1e-12)
    assert all(s.max_steps == 0 for s in prob.search_statistics)  # still in the same cells


@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_nearly_empty_child_acts_as_an_empty_one(formulation):
    """A child holding 1e-10 of its volume changes nothing: same as leaving it empty."""
    msh = _box(2, distort=0.1)
    p = create_particles(msh, "child-centroid")
    # An inner child of each parent in one corner region, chosen by position: the same
    # particles whatever the partition.
    k = np.flatnonzero((p.child == 5) & np.all(p.x < 0.8, axis=1))
    assert msh.comm.allreduce(k.size, op=MPI.SUM) > 0
    tiny = p.copy()
    for name in ("volume0", "volume", "mass"):
        getattr(tiny, name)[k] *= 1e-10
    empty = p.take(np.setdiff1d(np.arange(len(p)), k))
    taus, paths = [], []
    for q in (tiny, empty):
        prob = MPMProblem(
            msh,
            q,
            HenckyVonMises(E=E, nu=0.3, rho_y=RHO_Y),
            formulation=formulation,
            mesh_motion="follow",
            max_backtracks=0,  # plain Newton: its cut steps do not hinge on round-off
        )
        # Compression: stable after yield (tension at finite strain softens and localises
        # from any imperfection, which would test the bifurcation, not the weights).
        prob.set_bcs(_stretch_bcs(prob.V, msh, -0.1))
        fractions = []
        for _ in range(9):  # yield at λ = 0.613; λ = 0.55 at the end
            result = prob.solve_step()
            assert result.residuals[-1] < 1e-9
            fractions += [a.fraction for a in result.attempts if a.converged]
        paths.append(fractions)
        keep = ~np.isin(prob.particles.gid, p.gid[k])
        taus.append(prob.particles.tau[keep][np.argsort(prob.particles.gid[keep])])
    assert paths[0] == paths[1]  # plasticity is path dependent: the same (cut) increments
    np.testing.assert_allclose(taus[0], taus[1], atol=1e-6 * TAU_Y)


def _thin_band_vane(max_backtracks, max_cuts=5):
    """The vane on a small mesh with thin rings at r_v (1 488 parents), F̄, 5e-5 rad/step."""
    msh, _, facets = create_named_vane_mesh(MPI.COMM_WORLD, "layered-small")
    dtheta = 5e-5
    prob = MPMProblem(
        msh,
        create_particles(msh, "child-centroid"),
        HenckyVonMises(E=1e8, nu=0.3, rho_y=np.sqrt(3.0) * 1e4),
        mesh_motion=RigidRotation(axis=(0, 0, 1), centre=(0, 0, 0), angle_per_step=dtheta),
        max_backtracks=max_backtracks,
        max_cuts=max_cuts,
    )
    V = prob.V
    prob.set_bcs(
        [
            fixed(V, facets.find(VANE_OUTER)),
            fixed(
                V,
                np.concatenate([facets.find(VANE_TOP), facets.find(VANE_BOTTOM)]),
                components=[2],
            ),
            prescribed_rotation(
                V,
                facets.find(VANE_BLADE),
                axis=(0, 0, 1),
                centre=(0, 0, 0),
                angle_per_step=dtheta,
                name="blade",
            ),
        ]
    )
    return prob


def test_line_search_keeps_newton_converging_at_a_thin_plastic_band():
    """Once the tips yield, plain Newton diverges on thin rings; the line search converges.

    Step 2 (the band at the tips is plastic): full Newton corrections raise the
    out-of-balance force from 0.1 to ~1 and the attempt fails; with the line search every
    correction lowers it, the step converges uncut, and the last iterations are full steps
    (quadratic convergence kept).
    """
    plain = _thin_band_vane(max_backtracks=0, max_cuts=0)
    plain.solve_step()
    with pytest.raises(ConvergenceError):
        plain.solve_step()
    damped = _thin_band_vane(max_backtracks=6, max_cuts=0)
    first = damped.solve_step()
    assert first.attempts[0].backtracks == 0  # elastic with a few yielding points: plain
    result = damped.solve_step()
    assert result.cuts == 0 and result.attempts[0].backtracks > 0
    res = np.array(result.residuals)
    assert np.all(np.diff(res) < 0.0) and res[-1] < 1e-9
    assert res[-1] < res[-2] ** 1.5  # the last iteration is a full Newton step: superlinear
    # One step length per correction, some damped; points switch between elastic and
    # plastic in the first iterations, none in the last (the quadratic phase).
    (attempt,) = result.attempts
    assert len(attempt.step_lengths) == attempt.solves - (attempt.predictor == "linear")
    assert min(attempt.step_lengths) < 1.0 and attempt.step_lengths[-1] == 1.0
    assert len(attempt.switches) == len(attempt.residuals) - 1
    assert sum(attempt.switches) > 0 and attempt.switches[-1] == 0, attempt.switches
    t_lim = 2 * np.pi * 0.05**3 * damped.materials[0].c_u
    # Below the limit torque and the elastic rigid-cylinder line (T/θ ≤ 6.8e4 N m/rad).
    assert 0.45 * t_lim < result.torques["blade"] < 0.5 * t_lim


def test_volume_follows_the_steps_where_a_stretched_F_has_lost_its_determinant():
    """A particle sheared at a rough wall for long carries an F with singular values 1e8 and
    1e-8 (the T-bar's interface layer reached 3e5 and 3e-11): det F has no correct digit
    left, and the volume computed from it went negative there. The volume must follow each
    step's det ΔF̄ instead: a homogeneous stretch λ of an unstressed cube gives V = λ V₀
    exactly (ν = 0: no lateral strain), whatever F was (the stress comes from bᵉ)."""
    msh, V, bcs = cube_stretch_setup(1.0, 0.1)
    p = create_particles(msh, "child-centroid")
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    F = (
        R
        @ np.diag([1e8, 1e-8, 1.0])
        @ R.T
        @ np.array([[1.0, 0.7, 0.0], [0, 1.0, 0.0], [0, 0, 1.0]])
    )
    p.F = np.broadcast_to(F, (len(p), 3, 3)).copy()  # det F = 1 exactly, not in floating point
    for formulation in ("F", "Fbar"):
        prob = MPMProblem(msh, p.copy(), HenckyElastic(E=100.0, nu=0.0), V=V, bcs=bcs,
                          formulation=formulation, mesh_motion="follow")  # fmt: skip
        prob.solve_step()
        q = prob.particles
        assert np.allclose(q.volume, 1.1 * q.volume0, rtol=1e-12, atol=0.0)
        assert np.allclose(q.J, 1.1, rtol=1e-12, atol=0.0)
