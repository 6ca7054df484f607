"""The consistent tangent on a moved grid (Ug ≠ 0), against finite differences of the residual.

The reset-grid Taylor test in ``test_problem.py`` has Ug = 0, where the grid's deformation
gradient Fg = I + ∇Ug drops out of every form. Here the start-of-step grid is displaced:
by the body's own accumulated motion (``mesh_motion="follow"``, Fg a general, non-uniform
deformation) and by a rigid rotation (:class:`~fenicsx_mpm.motion.RigidRotation` with a
rotating inner blade, Fg = R). Both are reached by converged load steps that leave a good
share of the particles on the yield surface; the tangent is then checked, for F and F̄,
only through the public ``MPMProblem.linearisation``.

Reference: the out-of-balance force itself. The Taylor remainder
|r(Δu₀ + h d) − r(Δu₀) − h K d| must fall as h² (rate > 1.9) and be far below the
first-order term. The tests also check their own premises independently of the problem's
forms: ΔF (and ΔF̄) of every particle is rebuilt here from the node values, basix's iso
basis at the particle's reference point and the parent's geometry; the particle sum
Σ_p V₀ τ_p ∇ₓN_a from those ΔF reproduces the assembled force, a good share of the
particles is plastic at Δu₀, and no particle crosses the yield surface between the
perturbations (which would break the rate without the tangent being wrong). A tangent whose
ΔF derivative omits Fg⁻¹ passes the reset-grid test and fails all four here at rate 1.0.
"""

from mpi4py import MPI

import numpy as np
import pytest

import basix
import dolfinx
import dolfinx.la

from fenicsx_mpm.boundary import fixed, prescribed_displacement, prescribed_rotation
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.motion import RigidRotation
from fenicsx_mpm.problem import MPMProblem

STEPS = [1e-4, 5e-5, 2.5e-5, 1.25e-5]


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


def _node_field(V, fn, Ug=None):
    """A smooth field at the iso nodes (owned and ghost), at their current positions, flat."""
    x = V.tabulate_dof_coordinates()
    if Ug is not None:
        x = x + Ug.x.array.reshape(-1, 3)
    return fn(x).ravel()


def _total(comm, n):
    return comm.allreduce(int(n), op=MPI.SUM)


# --------------------------------------------------------------------------- independent state
def _particle_gradients(prob):
    """∇₀N_a at every particle (basix's iso basis at ξ, the parent's affine map): (n, 10, 3)."""
    p, msh = prob.particles, prob.V.mesh
    iso = basix.create_element(basix.ElementFamily.iso, basix.CellType.tetrahedron, 1)
    dN = iso.tabulate(1, p.xi)[1:4, :, :, 0]  # ∂N_a/∂ξ_k: (3, n, 10)
    gx = msh.geometry.x[msh.geometry.dofmaps[0][p.cell]]  # (n, 4, 3) parent vertices
    jac = np.swapaxes(gx[:, 1:] - gx[:, :1], 1, 2)  # ∂x_i/∂ξ_k
    return np.einsum("kpa,pki->pai", dN, np.linalg.inv(jac))


def _particle_state(prob, mat, du):
    """The constitutive update and ∇ₓN_a (``shape=(n, 10, 3)``) of every particle at ``du``.

    ΔF = I + ∇₀Δu Fg⁻¹ with Fg = I + ∇₀Ug; for F̄, ΔF̄ = (ΔJ̄/ΔJ)^{1/3} ΔF with ΔJ̄ the
    particle-volume weighted mean of ΔJ over the parent (its particles are all on one rank).
    """
    p = prob.particles
    dN = _particle_gradients(prob)
    nodes = prob.V.dofmap.list[p.cell]  # (n, 10)

    def grad(u):
        return np.einsum("pai,paj->pij", u.reshape(-1, 3)[nodes], dN)

    eye = np.eye(3)
    Fg_inv = np.linalg.inv(eye + grad(prob.forms.Ug.x.array))
    dF = eye + grad(du) @ Fg_inv
    dFm = dF
    if prob.formulation == "Fbar":
        dJ = np.linalg.det(dF)
        ncell = int(p.cell.max()) + 1 if len(p) else 0
        v = p.volume
        Jbar = np.bincount(p.cell, v * dJ, ncell) / np.bincount(p.cell, v, ncell).clip(1e-300)
        dFm = np.cbrt(Jbar[p.cell] / dJ)[:, None, None] * dF
    upd = mat.update(dFm, p.be, p.eps_p, tangent=False)
    grad_x = dN @ Fg_inv @ np.linalg.inv(dF)  # ∇ₓN_a at the end of the step: (n, 10, 3)
    return upd, grad_x


def _particle_force(prob, upd, grad_x):
    """Σ_p V₀_p τ_p ∇ₓN_a on the owned DOFs (ghost contributions summed on their owners)."""
    p = prob.particles
    f = np.einsum("p,pij,paj->pai", p.volume0, upd.tau, grad_x)
    dofs = prob.V.dofmap.list[p.cell][:, :, None] * 3 + np.arange(3)
    vec = dolfinx.la.vector(prob.V.dofmap.index_map, 3)
    vec.array[:] = 0.0
    np.add.at(vec.array, dofs.ravel(), f.ravel())
    vec.scatter_reverse(dolfinx.la.InsertMode.add)
    return vec.array[: prob.V.dofmap.index_map.size_local * 3].copy()


# --------------------------------------------------------------------------- Taylor test
def _taylor(prob, mat, du0, dirn, steps=STEPS):
    """Remainders of the Taylor expansion of r about ``du0`` along ``dirn``, and its premises."""
    comm = prob.V.mesh.comm

    def norm(a):
        return np.sqrt(comm.allreduce(float(a @ a), op=MPI.SUM))

    r0, K, _ = prob.linearisation(du0)
    x, y = K.createVecs()
    x.array[:] = dirn[: r0.size]
    K.mult(x, y)
    Kd = y.array.copy()
    for m in (x, y, K):
        m.destroy()

    # The assembled force is the particle sum of the state rebuilt here.
    upd0, grad_x = _particle_state(prob, mat, du0)
    f0 = _particle_force(prob, upd0, grad_x)
    assert norm(f0 - r0) < 1e-10 * norm(r0), (norm(f0 - r0), norm(r0))

    errors, crossed = [], 0
    for h in steps:
        rh, Kh, _ = prob.linearisation(du0 + h * dirn)
        Kh.destroy()
        errors.append(norm(rh - r0 - h * Kd))
        upd = _particle_state(prob, mat, du0 + h * dirn)[0]
        crossed += int(np.sum(upd.plastic != upd0.plastic))
    errors = np.array(errors)
    rates = np.log2(errors[:-1] / errors[1:])
    return {
        "errors": errors,
        "rates": rates,
        "first": steps[0] * norm(Kd),
        "plastic": _total(comm, upd0.plastic.sum()),
        "crossed": _total(comm, crossed),
        "total": _total(comm, len(prob.particles)),
    }


def _check(prob, mat, taylor, min_ug):
    """Premises (moved grid, start-of-step state on the yield surface, plastic Δu₀, no
    crossing of the yield surface) and the second-order remainder."""
    comm = prob.V.mesh.comm
    p = prob.particles
    ug = comm.allreduce(float(np.abs(prob.forms.Ug.x.array).max(initial=0.0)), op=MPI.MAX)
    assert ug > min_ug, ug  # the grid is not the initial one
    total = taylor["total"]
    dev = p.tau - np.trace(p.tau, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
    on_surface = np.isclose(np.linalg.norm(dev, axis=(1, 2)), mat.rho_y, rtol=1e-9)
    yielded = _total(comm, np.sum((p.eps_p > 0.0) & on_surface))
    assert yielded > 0.2 * total, (yielded, total)  # start of step: on the yield surface
    assert taylor["plastic"] > 0.2 * total, (taylor["plastic"], total)  # plastic at Δu₀
    assert taylor["crossed"] == 0, taylor  # the same plastic set at every perturbation
    assert taylor["errors"][0] < 5e-2 * taylor["first"], taylor  # remainder ≪ first order
    assert np.all(taylor["rates"] > 1.9), taylor


def _bend(x):
    """A smooth direction d of the Taylor expansion."""
    return np.stack(
        [np.sin(x[:, 1] + 2 * x[:, 2]), np.cos(3 * x[:, 0]), x[:, 0] * x[:, 1] + x[:, 2]], 1
    )


# --------------------------------------------------------------------------- grid following
def following_case(formulation):
    """Distorted 3×3×3 box, particles in x < 1.3, stretched and sheared in two load steps.

    Returns the problem, its material, Δu₀ (continuing the loading, with a smooth bend), d
    and the steps h.
    """
    msh = _box(3, distort=0.15)
    p = create_particles(msh, "degree-2", predicate=lambda x: x[0] < 1.3)
    mat = HenckyVonMises(E=1e3, nu=0.3, rho_y=20.0)
    prob = MPMProblem(msh, p, mat, formulation=formulation, mesh_motion="follow")
    V = prob.V
    prob.set_bcs(
        [
            fixed(V, _facets(msh, lambda x: np.isclose(x[0], 0.0)), components=[0], name="x0"),
            fixed(V, _facets(msh, lambda x: np.isclose(x[1], 0.0)), name="y0"),
            prescribed_displacement(
                V, _facets(msh, lambda x: np.isclose(x[1], 2.0)), [0.04, 0.1, 0.0], name="top"
            ),
        ]
    )
    for _ in range(2):
        prob.solve_step()

    def u0(x):
        return np.stack(
            [
                0.01 * x[:, 1] + 0.004 * x[:, 0] * x[:, 2],
                0.025 * x[:, 1] + 0.01 * x[:, 0] ** 2,
                -0.005 * x[:, 2] * x[:, 1],
            ],
            1,
        )

    Ug = prob.forms.Ug
    return prob, mat, _node_field(V, u0, Ug), _node_field(V, _bend, Ug), STEPS


@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_taylor_tangent_grid_following_the_body_plastic(formulation):
    prob, mat, du0, dirn, steps = following_case(formulation)
    _check(prob, mat, _taylor(prob, mat, du0, dirn, steps), min_ug=0.1)


# --------------------------------------------------------------------------- rotating grid
def _disk(n, height):
    """A cylinder of radius 1 about the z axis: a box [-1, 1]² × [0, height] mapped onto it."""
    msh = dolfinx.mesh.create_box(
        MPI.COMM_WORLD,
        [[-1, -1, 0], [1, 1, height]],
        [n, n, 1],
        dolfinx.mesh.CellType.tetrahedron,
    )
    x = msh.geometry.x
    s, t = x[:, 0].copy(), x[:, 1].copy()
    x[:, 0] = s * np.sqrt(1.0 - 0.5 * t**2)  # the square's boundary onto the unit circle
    x[:, 1] = t * np.sqrt(1.0 - 0.5 * s**2)
    return msh


def rotating_case(formulation, *, dtheta=0.1, steps=2):
    """A cylinder full of particles; grid and an inner blade rotate about z, 0.1 rad a step.

    The blade is the inner facets on y = 0, |x| ≤ 0.5; the wall is fixed, the ends are
    rollers. Returns the problem, its material, Δu₀ (a further turn fading towards the
    wall), d and the steps h.
    """
    msh = _disk(4, 0.5)
    p = create_particles(msh, "degree-2")
    mat = HenckyVonMises(E=1e3, nu=0.3, rho_y=20.0)
    axis, centre = (0.0, 0.0, 1.0), (0.0, 0.0, 0.0)
    motion = RigidRotation(axis=axis, centre=centre, angle_per_step=dtheta)
    prob = MPMProblem(msh, p, mat, formulation=formulation, mesh_motion=motion)
    V = prob.V
    blade = dolfinx.mesh.locate_entities(
        msh, 2, lambda x: np.isclose(x[1], 0.0) & (np.abs(x[0]) < 0.5 + 1e-9)
    )
    outer = _facets(msh, lambda x: np.isclose(x[0] ** 2 + x[1] ** 2, 1.0))
    ends = _facets(msh, lambda x: np.isclose(x[2], 0.0) | np.isclose(x[2], 0.5))
    prob.set_bcs(
        [
            fixed(V, outer, name="outer"),
            fixed(V, ends, components=[2], name="ends"),
            prescribed_rotation(
                V, blade, axis=axis, centre=centre, angle_per_step=dtheta, name="blade"
            ),
        ]
    )
    for _ in range(steps):
        prob.solve_step()

    def u0(x):
        g = 0.1 * (1.0 - x[:, 0] ** 2 - x[:, 1] ** 2)
        return np.stack([-g * x[:, 1] + 0.002 * x[:, 2], g * x[:, 0], 0.003 * x[:, 0] * x[:, 1]], 1)

    # Near the blade tips some points lie within h ≈ 1.6e-4 of the yield surface along d:
    # steps ten times smaller keep every point on its side (checked in _check).
    Ug = prob.forms.Ug
    steps_h = [0.1 * h for h in STEPS]
    return prob, mat, _node_field(V, u0, Ug), _node_field(V, _bend, Ug), steps_h


@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_taylor_tangent_rotating_grid_plastic(formulation):
    prob, mat, du0, dirn, steps = rotating_case(formulation)
    assert prob.motion.angle == pytest.approx(0.2)
    _check(prob, mat, _taylor(prob, mat, du0, dirn, steps), min_ug=0.15)
