"""Surface loads (tractions, pressures) and the DOLFINx-shaped set-up, against exact answers.

A cube on rollers (x = 0, y = 0, z = 0) loaded on its top face z = L, Hencky elasticity with
ν = 0 and the grid following the body: the deformation is the homogeneous stretch
F = diag(1, 1, λ) with τ_zz = E ln λ. A nominal (dead) traction t on the initial area gives
P_zz = τ_zz / λ = t; a pressure p on the current face (whose area does not change with
ν = 0) gives σ_zz = τ_zz / λ = −p. Both are solved for λ by bisection and compared with the
particles' F and the reaction of the rollers on z = 0.
"""

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx

from fenicsx_mpm import (
    HenckyElastic,
    MPMProblem,
    create_particles,
    displacement_space,
    fixed,
)
from fenicsx_mpm.loads import pressure, traction

E, L = 100.0, 2.0


def _cube():
    return dolfinx.mesh.create_box(
        MPI.COMM_WORLD, [[0, 0, 0], [L] * 3], [2, 2, 2], dolfinx.mesh.CellType.tetrahedron
    )


def _facets(msh, where):
    return dolfinx.mesh.locate_entities_boundary(msh, msh.topology.dim - 1, where)


def _stretch(value: float) -> float:
    """λ with E ln λ / λ = value (the branch λ < e, where the curve rises)."""
    lo, hi = 1e-3, np.e
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if E * np.log(mid) / mid < value else (lo, mid)
    return 0.5 * (lo + hi)


def _problem(load_factory, per_step):
    msh = _cube()
    V = displacement_space(msh)  # first, as in DOLFINx: conditions and loads on it
    bcs = [
        fixed(V, _facets(msh, lambda x, i=i: np.isclose(x[i], 0.0)), components=[i], name=f"r{i}")
        for i in range(3)
    ]
    top = _facets(msh, lambda x: np.isclose(x[2], L))
    loads = [load_factory(V, top, per_step, name="top")]
    p = create_particles(msh, "child-centroid")
    prob = MPMProblem(
        msh, p, HenckyElastic(E=E, nu=0.0), V=V, bcs=bcs, loads=loads, mesh_motion="follow"
    )
    return prob


@pytest.mark.parametrize(
    ("kind", "per_step", "nominal"),
    [("traction", [0.0, 0.0, 6.0], 6.0), ("pressure", 8.0, -8.0)],
)
def test_surface_load_gives_the_exact_homogeneous_stretch(kind, per_step, nominal):
    factory = traction if kind == "traction" else pressure
    prob = _problem(factory, per_step)
    steps = 3
    for k in range(1, steps + 1):
        result = prob.solve_step()
        lam = _stretch(k * nominal)
        F = prob.particles.F
        np.testing.assert_allclose(F[:, 2, 2], lam, rtol=1e-9)
        np.testing.assert_allclose(F[:, 0, 0], 1.0, atol=1e-9)
        # The rollers on z = 0 carry the load: initial area L² times the nominal stress.
        assert result.reactions["r2"][2] == pytest.approx(-k * nominal * L * L, rel=1e-9)
    assert prob.loads[0].total == pytest.approx(np.asarray(per_step) * steps)


def test_load_refuses_interior_facets():
    msh = _cube()
    V = displacement_space(msh)
    msh.topology.create_entities(2)
    interior = dolfinx.mesh.locate_entities(msh, 2, lambda x: np.isclose(x[2], 1.0))
    with pytest.raises(ValueError, match="not on the boundary"):
        pressure(V, interior, 1.0, name="inside")
    with pytest.raises(ValueError, match="per_step must be a finite number"):
        pressure(V, interior, np.nan)


def test_space_given_to_the_problem_must_be_its_own():
    msh = _cube()
    other = dolfinx.fem.functionspace(msh, ("Lagrange", 1, (3,)))
    with pytest.raises(ValueError, match="P1-iso-P2"):
        MPMProblem(msh, create_particles(msh, "child-centroid"), HenckyElastic(E=E, nu=0.0),
                   V=other)  # fmt: skip
