"""Volumetric locking: a thick-walled cylinder under internal loading against Lamé.

A quarter of a cylinder a ≤ r ≤ b, 0 ≤ z ≤ H, in plane strain: symmetry rollers on the
planes x = 0 and y = 0, u_z = 0 on both ends, the outer surface free and the inner surface
pushed out radially by δ (there is no traction boundary condition in
:class:`~fenicsx_mpm.problem.MPMProblem`, so the load is a prescribed displacement and the
answer is the force it takes). One load step of Hencky–von Mises with ρ_y = ∞ (elastic) and
δ/a = 1e-3 (small strain), grid reset, one MPM problem per run.

Lamé's solution for plane strain, u_r = A r + B / r with σ_rr(b) = 0 and u_r(a) = δ, gives
the inner pressure p; the MPM's is the radial resultant Σ f·e_r of the out-of-balance force
over the inner nodes divided by the inner area a H π/2 (the radial resultant is free of the
rollers' reactions at the corners). Linear tetrahedra lock as ν → 1/2: with F the pressure
grows far above Lamé's, with F̄ it stays close.

The mesh is a box in (r, θ, z), n × 2n × 1 cubes of 6 tetrahedra each, mapped to x, y, z
(straight-sided parents on the curved surfaces: a geometric error of O(h²) in the area).
"""

import time

from mpi4py import MPI

import numpy as np

import dolfinx

from fenicsx_mpm import HenckyVonMises, MPMProblem, create_particles, fixed
from fenicsx_mpm.boundary import prescribed

INNER, OUTER, HEIGHT = 1.0, 2.0, 0.25
DELTA = 1e-3  # inner radial displacement: small strain, far above the Hencky round-off
E = 1.0e3


def lame_pressure(E_: float, nu: float, a: float, b: float, delta: float) -> float:
    """Inner pressure of a plane-strain thick cylinder whose inner radius moves by δ.

    Args:
        E_: Young's modulus.
        nu: Poisson's ratio, in (-1, 0.5).
        a: Inner radius.
        b: Outer radius (traction free), > a.
        delta: Radial displacement of the inner surface.

    Returns:
        The pressure p = −σ_rr(a) (positive for δ > 0).

    Raises:
        ValueError: If ν or the radii are out of range.
    """
    if not -1.0 < nu < 0.5:
        raise ValueError(f"lame_pressure: nu must be in (-1, 0.5), got {nu}")
    if not 0.0 < a < b:
        raise ValueError(f"lame_pressure: need 0 < a < b, got a={a}, b={b}")
    lmbda, mu = E_ * nu / ((1 + nu) * (1 - 2 * nu)), E_ / (2 * (1 + nu))
    # σ_rr = 2(λ+μ) A − 2μ B / r²; σ_rr(b) = 0 gives A = μ B / ((λ+μ) b²).
    B = delta / (mu * a / ((lmbda + mu) * b**2) + 1.0 / a)
    A = mu * B / ((lmbda + mu) * b**2)
    return -(2 * (lmbda + mu) * A - 2 * mu * B / a**2)


def quarter_cylinder(comm: MPI.Comm, n: int) -> dolfinx.mesh.Mesh:
    """The quarter cylinder as a mapped box of n × 2n × 1 cubes (6 tetrahedra each).

    Raises:
        ValueError: If ``n < 1``.
    """
    if n < 1:
        raise ValueError(f"quarter_cylinder: n must be ≥ 1, got {n}")
    msh = dolfinx.mesh.create_box(
        comm,
        [[INNER, 0.0, 0.0], [OUTER, 0.5 * np.pi, HEIGHT]],
        [n, 2 * n, 1],
        dolfinx.mesh.CellType.tetrahedron,
    )
    x = msh.geometry.x
    r, t = x[:, 0].copy(), x[:, 1].copy()
    x[:, 0], x[:, 1] = r * np.cos(t), r * np.sin(t)
    return msh


def run(
    *,
    nu: float,
    formulation: str,
    n: int = 4,
    rule: str = "child-centroid",
    rtol: float = 1e-7,
) -> dict:
    """One run: the MPM's inner pressure against Lamé's.

    Args:
        nu: Poisson's ratio.
        formulation: ``"F"`` or ``"Fbar"``.
        n: Cubes across the wall (2n around the quarter, 1 along z).
        rule: Particle rule.
        rtol: Newton tolerance (the residual's round-off floor rises as ν → 1/2).

    Returns:
        ``pressure``, ``pressure_lame``, ``error`` (|p/p_Lamé − 1|), ``run_time`` (problem
        set-up and the step, s), ``newton_solves``, ``converged``, ``dofs``,
        ``particles``, ``parents``, ``ranks``, ``failure`` (the message or ``None``).

    Raises:
        ValueError: If an argument is refused (by this function or by the library).
    """
    comm = MPI.COMM_WORLD
    p_ref = lame_pressure(E, nu, INNER, OUTER, DELTA)
    msh = quarter_cylinder(comm, n)
    t0 = time.perf_counter()
    particles = create_particles(msh, rule)
    prob = MPMProblem(
        msh,
        particles,
        HenckyVonMises(E=E, nu=nu, rho_y=np.inf),
        formulation=formulation,
        mesh_motion="reset",
        rtol=rtol,
        petsc_options_prefix="lame_",
    )
    V = prob.V

    def where(test):
        return dolfinx.mesh.locate_entities_boundary(msh, 2, test)

    def radial(x, fraction):
        r = np.linalg.norm(x[:, :2], axis=1)
        return fraction * DELTA * np.stack([x[:, 0] / r, x[:, 1] / r, 0.0 * r], axis=1)

    inner = where(lambda x: np.isclose(np.hypot(x[0], x[1]), INNER))
    ends = where(lambda x: np.isclose(x[2], 0.0) | np.isclose(x[2], HEIGHT))
    prob.set_bcs(
        [
            prescribed(V, inner, radial, name="inner"),
            fixed(V, where(lambda x: np.isclose(x[1], 0.0)), components=[1], name="y0"),
            fixed(V, where(lambda x: np.isclose(x[0], 0.0)), components=[0], name="x0"),
            fixed(V, ends, components=[2], name="ends"),
        ]
    )
    failure, solves = None, 0
    try:
        result = prob.solve_step()
        solves = result.solves
    except Exception as err:  # a failed run is a measured outcome, recorded as such
        failure = f"{type(err).__name__}: {err}"
        solves = sum(a.solves for a in getattr(err, "history", []))
    run_time = time.perf_counter() - t0
    pressure = float("nan")
    if failure is None:
        bc = prob.bcs[0]
        nodes = bc.nodes[bc.nodes < V.dofmap.index_map.size_local]
        x = prob.grid_nodes[nodes]
        er = x[:, :2] / np.linalg.norm(x[:, :2], axis=1)[:, None]
        f = prob.last_out_of_balance.reshape(-1, 3)[nodes, :2]
        force = comm.allreduce(float(np.sum(f * er)), op=MPI.SUM)
        pressure = force / (INNER * HEIGHT * 0.5 * np.pi)
    return {
        "pressure": pressure,
        "pressure_lame": p_ref,
        "error": abs(pressure / p_ref - 1.0) if failure is None else float("nan"),
        "run_time": run_time,
        "newton_solves": int(solves),
        "converged": failure is None,
        "failure": failure,
        "dofs": 3 * V.dofmap.index_map.size_global,
        "particles": comm.allreduce(len(prob.particles), op=MPI.SUM),
        "parents": msh.topology.index_map(3).size_global,
        "ranks": comm.size,
    }
