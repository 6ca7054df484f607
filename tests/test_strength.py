"""Particles that carry their own strength (ParticleSet.strength), against exact answers.

The return map with a per-particle strength s must equal, particle by particle, that of a
material of yield strength s ρ_y; the homogeneous stretch of a cube whose particles have
half the strength yields at half the stress (τ₂₂ = √(3/2) ρ_y / 2 after yield).
"""

import numpy as np
import pytest
from cube_stretch import cube_stretch_setup

from fenicsx_mpm import HenckyVonMises, LinearElastic, MPMProblem, create_particles

E, RHO_Y = 1e3, 400.0


def test_per_particle_strength_equals_scaled_materials():
    rng = np.random.default_rng(3)
    n = 40
    dF = np.eye(3) + 0.3 * rng.standard_normal((n, 3, 3))
    be = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    eps = np.zeros(n)
    strength = rng.uniform(0.2, 2.0, n)
    mat = HenckyVonMises(E=E, nu=0.3, rho_y=RHO_Y)
    got = mat.update(dF, be, eps, strength=strength)
    assert 0 < np.count_nonzero(got.plastic) < n  # both kinds of points are compared
    for i in range(n):
        ref = HenckyVonMises(E=E, nu=0.3, rho_y=RHO_Y * strength[i]).update(
            dF[i : i + 1], be[i : i + 1], eps[i : i + 1]
        )
        np.testing.assert_allclose(got.tau[i], ref.tau[0], rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(got.dtau_ddF[i], ref.dtau_ddF[0], rtol=1e-10, atol=1e-6)


def _cube_stretch(material, strength):
    msh, V, bcs = cube_stretch_setup(2.0, 0.4)
    p = create_particles(msh, "child-centroid")
    p.strength[:] = strength
    return MPMProblem(msh, p, material, V=V, bcs=bcs, mesh_motion="follow")


def test_weaker_particles_yield_at_their_own_strength():
    prob = _cube_stretch(HenckyVonMises(E=E, nu=0.0, rho_y=RHO_Y), 0.5)
    tau_y = np.sqrt(1.5) * 0.5 * RHO_Y  # 244.9: yield at λ = exp(τ_y / E) = 1.277
    for s in range(1, 5):
        prob.solve_step()
        lam = 1.0 + 0.4 * s / 2.0
        np.testing.assert_allclose(prob.particles.tau[:, 1, 1], min(E * np.log(lam), tau_y),
                                   rtol=1e-8)  # fmt: skip


def test_strength_of_a_material_without_one_is_refused():
    with pytest.raises(ValueError, match="carry their own strength, but LinearElastic"):
        _cube_stretch(LinearElastic(E=E, nu=0.0), 0.5)
    with pytest.raises(ValueError, match="strength must be > 0"):
        _cube_stretch(HenckyVonMises(E=E, nu=0.0, rho_y=RHO_Y), -1.0)
