"""Constitutive models against closed forms, finite differences and brute force."""

import warnings

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

from fenicsx_mpm import _return_map_kernel
from fenicsx_mpm.materials import (
    ConstitutiveUpdate,
    HenckyElastic,
    HenckyVonMises,
    LinearElastic,
    Material,
    _hencky_von_mises_numpy,
    lame_parameters,
)

E, NU, RHO_Y = 1.0e3, 0.3, 400.0


def eyes(n):
    return np.broadcast_to(np.eye(3), (n, 3, 3)).copy()


def rotations(n, seed):
    return Rotation.random(n, random_state=seed).as_matrix()


def spd(n, seed, scale=0.2):
    """Random symmetric positive definite elastic states near I (states a step could start from)."""
    rng = np.random.default_rng(seed)
    A = scale * rng.standard_normal((n, 3, 3))
    S = 0.5 * (A + np.swapaxes(A, 1, 2))
    return np.stack([scipy.linalg.expm(s) for s in S])


def random_dF(n, seed, scale):
    """Random increments R U, U = exp(sym) with entries of sym ~ scale: well away from inversion."""
    return rotations(n, seed) @ spd(n, seed + 1000, scale)


def hencky_reference(F, be_n, lmbda, mu):
    """Elastic Hencky stress with scipy's matrix logarithm, one point at a time."""
    out = []
    for f, b0 in zip(F, be_n, strict=True):
        eps = 0.5 * np.real(scipy.linalg.logm(f @ b0 @ f.T))
        out.append(lmbda * np.trace(eps) * np.eye(3) + 2.0 * mu * eps)
    return np.array(out)


def fd_tangent(mat, dF, be_n, eps_p_n, h=1e-6):
    """Central finite differences of τ with respect to each ΔF_kl, all points at once."""
    fd = np.zeros((dF.shape[0], 3, 3, 3, 3))
    for k in range(3):
        for l in range(3):
            dp, dm = dF.copy(), dF.copy()
            dp[:, k, l] += h
            dm[:, k, l] -= h
            tp = mat.update(dp, be_n, eps_p_n, tangent=False).tau
            tm = mat.update(dm, be_n, eps_p_n, tangent=False).tau
            fd[..., k, l] = (tp - tm) / (2.0 * h)
    return fd


def assert_tangent(mat, dF, be_n, eps_p_n=None, rtol=1e-6):
    n = dF.shape[0]
    eps_p_n = np.zeros(n) if eps_p_n is None else eps_p_n
    out = mat.update(dF, be_n, eps_p_n)
    fd = fd_tangent(mat, dF, be_n, eps_p_n)
    scale = np.abs(fd).reshape(n, -1).max(axis=1)
    err = np.abs(out.dtau_ddF - fd).reshape(n, -1).max(axis=1) / scale
    assert np.all(err < rtol), err.max()
    return out


@pytest.fixture
def mat():
    return HenckyVonMises(E, NU, RHO_Y)


def test_parameters(mat):
    assert mat.mu == pytest.approx(E / 2.6)
    assert mat.lmbda == pytest.approx(E * 0.3 / (1.3 * 0.4))
    assert mat.K == pytest.approx(E / (3.0 * 0.4))
    assert lame_parameters(E, NU) == pytest.approx((mat.lmbda, mat.mu, mat.K))
    assert mat.K == pytest.approx(mat.lmbda + 2.0 * mat.mu / 3.0)
    assert mat.tau_y == pytest.approx(np.sqrt(1.5) * RHO_Y)
    assert mat.c_u == pytest.approx(RHO_Y / np.sqrt(2.0))
    assert isinstance(mat, Material) and not mat.small_strain
    assert LinearElastic(E, NU).small_strain
    assert HenckyElastic(E, NU).rho_y == np.inf


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"E": 0.0, "nu": 0.3, "rho_y": 1.0}, "E"),
        ({"E": -1.0, "nu": 0.3, "rho_y": 1.0}, "E"),
        ({"E": np.nan, "nu": 0.3, "rho_y": 1.0}, "E"),
        ({"E": 1.0, "nu": 0.5, "rho_y": 1.0}, "incompressible"),
        ({"E": 1.0, "nu": 0.7, "rho_y": 1.0}, "nu"),
        ({"E": 1.0, "nu": -1.0, "rho_y": 1.0}, "nu"),
        ({"E": 1.0, "nu": 0.3, "rho_y": 0.0}, "rho_y"),
        ({"E": 1.0, "nu": 0.3, "rho_y": -2.0}, "rho_y"),
        ({"E": 1.0, "nu": 0.3, "rho_y": np.nan}, "rho_y"),
    ],
)
def test_invalid_parameters(kwargs, name):
    with pytest.raises(ValueError, match=name):
        HenckyVonMises(**kwargs)
    if "rho_y" not in name:
        with pytest.raises(ValueError, match=name):
            LinearElastic(kwargs["E"], kwargs["nu"])
        with pytest.raises(ValueError, match=name):
            HenckyElastic(kwargs["E"], kwargs["nu"])


def test_invalid_shapes(mat):
    with pytest.raises(ValueError, match="dF"):
        mat.update(np.zeros((4, 3)), eyes(4), np.zeros(4))
    with pytest.raises(ValueError, match="be_n"):
        mat.update(eyes(4), eyes(3), np.zeros(4))
    with pytest.raises(ValueError, match="eps_p_n"):
        mat.update(eyes(4), eyes(4), np.zeros(5))


def test_inverted_increment_is_not_finite(mat):
    dF = eyes(4)
    dF[:, 0, 0] = [2.0, -1.0, 0.0, np.nan]  # fine, inverted, singular, non-finite
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = mat.update(dF, eyes(4), np.zeros(4))
    assert np.all(np.isfinite(out.tau[0])) and out.plastic[0]
    for name in ("tau", "be", "eps_p", "dtau_ddF"):
        assert np.all(np.isnan(getattr(out, name)[1:])), name
    assert not out.plastic[1:].any()


def test_elastic_diagonal_closed_form():
    mat = HenckyElastic(E, NU)
    rng = np.random.default_rng(1)
    stretch = np.exp(0.4 * rng.standard_normal((6, 3)))
    b0 = np.exp(0.2 * rng.standard_normal((6, 3)))
    dF = np.stack([np.diag(s) for s in stretch])
    for be_n, total in (
        (eyes(6), stretch),
        (np.stack([np.diag(b) for b in b0]), stretch * b0**0.5),
    ):
        out = mat.update(dF, be_n, np.zeros(6))
        ln = np.log(total)
        ref = np.stack([mat.lmbda * l.sum() * np.eye(3) + 2.0 * mat.mu * np.diag(l) for l in ln])
        np.testing.assert_allclose(out.tau, ref, rtol=0, atol=1e-12 * E)
        np.testing.assert_allclose(
            out.be, np.stack([np.diag(t**2) for t in total]), rtol=1e-14, atol=1e-14
        )
        assert not out.plastic.any()


def test_elastic_rotated_and_general():
    mat = HenckyElastic(E, NU)
    n = 8
    R, Q = rotations(n, 2), rotations(n, 3)
    stretch = np.exp(0.3 * np.random.default_rng(4).standard_normal((n, 3)))
    # F = R U with U = Q diag(s) Qᵀ: τ = (R Q) τ(diag s) (R Q)ᵀ.
    U = np.einsum("nia,na,nja->nij", Q, stretch, Q)
    ln = np.log(stretch)
    tau_d = np.stack([mat.lmbda * l.sum() * np.eye(3) + 2.0 * mat.mu * np.diag(l) for l in ln])
    RQ = R @ Q
    ref = RQ @ tau_d @ np.swapaxes(RQ, 1, 2)
    out = mat.update(R @ U, eyes(n), np.zeros(n))
    np.testing.assert_allclose(out.tau, ref, rtol=0, atol=1e-12 * E)
    # General ΔF and bᵉₙ against scipy's logm.
    dF = np.eye(3) + 0.3 * np.random.default_rng(5).standard_normal((n, 3, 3))
    dF[np.linalg.det(dF) < 0, 0] *= -1.0
    be_n = spd(n, 6)
    ref = hencky_reference(dF, be_n, mat.lmbda, mat.mu)
    out = mat.update(dF, be_n, np.zeros(n))
    np.testing.assert_allclose(out.tau, ref, rtol=0, atol=1e-11 * E)


def test_uniaxial_beyond_yield():
    # Paper stretch test, ν = 0: uniaxial stress τ = diag(0, τ_y, 0) after yield, J = exp(τ_y/E).
    mat = HenckyVonMises(1.0e3, 0.0, 400.0)
    tau_y = mat.tau_y
    assert tau_y == pytest.approx(489.898, abs=1e-3)

    def total_F(lam):
        ln_p = max(np.log(lam) - tau_y / mat.E, 0.0)  # plastic log strain along the load
        a = np.exp(-0.5 * ln_p) if ln_p > 0 else 1.0
        return np.diag([a, lam, a]), ln_p

    lams = [1.3, 1.6, 1.7, 2.0, 2.6]
    be, eps_p, F_prev = eyes(1), np.zeros(1), np.eye(3)
    for lam in lams:
        F, ln_p = total_F(lam)
        out = mat.update((F @ np.linalg.inv(F_prev))[None], be, eps_p)
        be, eps_p, F_prev = out.be, out.eps_p, F
        if ln_p == 0.0:
            assert not out.plastic[0]
            np.testing.assert_allclose(out.tau[0], np.diag([0, mat.E * np.log(lam), 0]), atol=1e-10)
            continue
        assert out.plastic[0]
        np.testing.assert_allclose(out.tau[0], np.diag([0.0, tau_y, 0.0]), rtol=0, atol=1e-10)
        J_e = np.sqrt(np.linalg.det(out.be[0]))
        assert J_e == pytest.approx(np.exp(tau_y / mat.E), rel=1e-13)
        assert np.linalg.det(F) == pytest.approx(np.exp(tau_y / mat.E), rel=1e-13)
        # Accumulated Δγ = ‖εᵖ‖ with εᵖ = ln_p · diag(−½, 1, −½).
        assert eps_p[0] == pytest.approx(np.sqrt(1.5) * ln_p, rel=1e-12)
        assert abs(mat.yield_function(out.tau)[0]) < 1e-12 * RHO_Y


def test_pure_shear_beyond_yield(mat):
    # ΔF = Q diag(e^a, e^-a, 1) Qᵀ with Q a 45° rotation about z: τ = [[0, s, 0], [s, 0, 0], 0],
    # |s| = 2μa while elastic and c_u = ρ_y/√2 after yield.
    Q = Rotation.from_euler("z", 45, degrees=True).as_matrix()
    a = np.array([0.01, 0.05, 0.3, 1.0])
    dF = np.stack([Q @ np.diag([np.exp(x), np.exp(-x), 1.0]) @ Q.T for x in a])
    out = mat.update(dF, eyes(4), np.zeros(4))
    expected = np.minimum(2.0 * mat.mu * a, mat.c_u)
    np.testing.assert_allclose(out.tau[:, 0, 1], expected, rtol=1e-13)
    np.testing.assert_array_equal(out.plastic, 2.0 * mat.mu * a > mat.c_u)
    rest = out.tau.copy()
    rest[:, 0, 1] = rest[:, 1, 0] = 0.0
    np.testing.assert_allclose(rest, 0.0, atol=1e-11)
    f = mat.yield_function(out.tau)
    assert np.all(np.abs(f[out.plastic]) < 1e-12 * RHO_Y)

    # Simple shear (det F = 1): after yield the stress is deviatoric and on the yield surface.
    g = np.array([1.0, 2.0, 4.0])
    dF = eyes(3)
    dF[:, 0, 1] = g
    out = mat.update(dF, eyes(3), np.zeros(3))
    assert out.plastic.all()
    np.testing.assert_allclose(np.trace(out.tau, axis1=1, axis2=2), 0.0, atol=1e-11)
    assert np.all(np.abs(mat.yield_function(out.tau)) < 1e-12 * RHO_Y)
    # Elastic part of the new state carries exactly that stress: ‖dev εᵉ‖ = ρ_y/(2μ).
    for b in out.be:
        ee = 0.5 * np.real(scipy.linalg.logm(b))
        assert np.linalg.norm(ee) == pytest.approx(RHO_Y / (2 * mat.mu), rel=1e-12)


def test_tangent_elastic(mat):
    n = 10
    dF = np.eye(3) + 0.02 * np.random.default_rng(7).standard_normal((n, 3, 3))
    out = assert_tangent(mat, dF, spd(n, 8, scale=0.02))
    assert not out.plastic.any()


def test_tangent_plastic(mat):
    n = 10
    dF = random_dF(n, 9, 0.4)
    out = assert_tangent(mat, dF, spd(n, 10), np.full(n, 0.1))
    assert out.plastic.all()


@pytest.mark.parametrize("rho_y", [RHO_Y, np.inf])
def test_tangent_repeated_eigenvalues(rho_y):
    mat = HenckyVonMises(E, 0.0, rho_y)
    R = rotations(3, 11)
    Rx = Rotation.from_euler("x", 30, degrees=True).as_matrix()
    cases = [
        np.eye(3),  # three equal eigenvalues
        R[0],  # rigid rotation: three equal eigenvalues
        1.1 * R[1],  # dilatation and rotation
        np.diag([1.0, 1.3, 1.0]),  # uniaxial (2 equal), elastic
        np.diag([1.0, 2.0, 1.0]),  # uniaxial (2 equal), plastic when ρ_y is finite
        R[2] @ np.diag([0.6, 1.0, 1.0]),  # rotated, 2 equal
        np.diag([1.0, 1.0 + 1e-9, 1.0 - 1e-9]),  # nearly equal
        Rx @ np.diag([1.8, 1.0 + 1e-8, 1.0 - 1e-8]) @ Rx.T,  # nearly equal, rotated, plastic
    ]
    out = assert_tangent(mat, np.stack(cases), eyes(len(cases)))
    if np.isfinite(rho_y):
        assert out.plastic[4] and out.plastic[7] and not out.plastic[3]


def test_tangent_rotated_plastic(mat):
    # Same stretch, rotated: a plastic state whose axes are not the coordinate axes, from a
    # rotated start state.
    n = 6
    R = rotations(n, 12)
    U = np.diag([2.2, 0.9, 0.6])
    be_n = R @ spd(1, 13)[0] @ np.swapaxes(R, 1, 2)
    out = assert_tangent(mat, R @ U, be_n)
    assert out.plastic.all()


def test_tangent_random_batch(mat):
    n = 200
    dF = random_dF(n, 14, 0.2) @ spd(n, 19, 0.01)
    out = mat.update(dF, spd(n, 15), np.zeros(n))
    # Keep points away from the yield surface, where τ is not differentiable.
    f = mat.yield_function(
        HenckyElastic(E, NU).update(dF, spd(n, 15), np.zeros(n), tangent=False).tau
    )
    keep = np.abs(f) > 1e-3 * RHO_Y
    assert 0.2 * n < out.plastic[keep].sum() < 0.9 * n
    assert_tangent(mat, dF[keep], spd(n, 15)[keep])


def test_linear_elastic():
    mat = LinearElastic(E, NU)
    n = 10
    rng = np.random.default_rng(16)
    dF = np.eye(3) + 0.01 * rng.standard_normal((n, 3, 3))
    eps_n = 0.01 * rng.standard_normal((n, 3, 3))
    eps_n = 0.5 * (eps_n + np.swapaxes(eps_n, 1, 2))
    out = assert_tangent(mat, dF, np.eye(3) + eps_n)
    g = dF - np.eye(3)
    eps = eps_n + 0.5 * (g + np.swapaxes(g, 1, 2))
    # Brute force: Voigt stiffness matrix times Voigt strain.
    lm, mu = mat.lmbda, mat.mu
    Cv = np.diag([2 * mu] * 3 + [mu] * 3) + np.pad(lm * np.ones((3, 3)), (0, 3))
    idx = [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]
    ev = np.stack([eps[:, i, j] * (1 if i == j else 2) for i, j in idx], axis=1)
    sv = ev @ Cv.T
    for m, (i, j) in enumerate(idx):
        np.testing.assert_allclose(out.tau[:, i, j], sv[:, m], rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(out.tau[:, j, i], sv[:, m], rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(out.be, np.eye(3) + eps, rtol=0, atol=1e-15)
    assert not out.plastic.any()
    # The solver's initial state be = I is zero strain: ΔF = I gives zero stress.
    assert np.all(mat.update(eyes(2), eyes(2), np.zeros(2)).tau == 0.0)


@pytest.mark.parametrize("which", ["hencky", "linear"])
def test_batch_equals_pointwise_and_deterministic(which):
    mat = HenckyVonMises(E, NU, RHO_Y) if which == "hencky" else LinearElastic(E, NU)
    n = 30
    dF = random_dF(n, 17, 0.3)
    be_n, eps_p_n = spd(n, 18), np.linspace(0.0, 1.0, n)
    batch = mat.update(dF, be_n, eps_p_n)
    again = mat.update(dF, be_n, eps_p_n)
    for name in ("tau", "be", "eps_p", "dtau_ddF", "plastic"):
        np.testing.assert_array_equal(getattr(batch, name), getattr(again, name))
    ones = [mat.update(dF[i : i + 1], be_n[i : i + 1], eps_p_n[i : i + 1]) for i in range(n)]
    for name in ("tau", "be", "eps_p", "dtau_ddF"):
        single = np.concatenate([getattr(o, name) for o in ones])
        np.testing.assert_allclose(getattr(batch, name), single, rtol=1e-14, atol=1e-14 * E)
    np.testing.assert_array_equal(batch.plastic, np.concatenate([o.plastic for o in ones]))
    lean = mat.update(dF, be_n, eps_p_n, tangent=False)
    assert isinstance(lean, ConstitutiveUpdate) and lean.dtau_ddF is None
    np.testing.assert_array_equal(lean.tau, batch.tau)
    # Inputs are not modified.
    assert np.all(be_n == spd(n, 18))


def numpy_reference(mat, dF, be_n, eps_p_n, tangent=True):
    return _hencky_von_mises_numpy(dF, be_n, eps_p_n, mat.mu, mat.K, mat.rho_y, tangent)


def assert_matches_reference(out, ref, rtol=1e-10):
    """Kernel against the numpy reference, relative to each point's largest entry.

    Stresses far below E (from nearly rigid increments) carry the round-off of bᵉ_tr, ~1e-16 in
    strain, in both implementations: below 1e-3 E they are compared to 1e-3 E instead.
    """
    np.testing.assert_array_equal(out.plastic, ref.plastic)
    floors = {"tau": 1e-3 * E, "be": 1.0, "eps_p": 1.0, "dtau_ddF": 1e-3 * E}
    for name, floor in floors.items():
        a, r = getattr(out, name), getattr(ref, name)
        assert a.shape == r.shape, name
        np.testing.assert_array_equal(np.isnan(a), np.isnan(r), err_msg=name)
        a, r = a.reshape(len(a), -1), r.reshape(len(r), -1)
        scale = np.maximum(np.nanmax(np.abs(r), axis=1, initial=0.0), floor)
        err = np.nanmax(np.abs(a - r), axis=1, initial=0.0) / scale
        assert np.all(err < rtol), (name, err.max())


def coincident_cases():
    """Increments and start states with exactly and nearly equal trial eigenvalues."""
    R = rotations(4, 20)
    Rz = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    dF = [
        np.eye(3),  # b = I: triple eigenvalue
        R[0],  # rigid rotation: triple
        1.2 * R[1],  # dilatation: triple
        np.diag([1.0, 1.5, 1.0]),  # pure uniaxial stretch: double
        np.diag([1.0, 2.2, 1.0]),  # uniaxial, plastic
        R[2] @ np.diag([0.7, 1.0, 1.0]),  # rotated uniaxial: double
        np.diag([1.3, 1.3 * (1.0 + 1e-9), 0.8]),  # nearly double
        Rz @ np.diag([1.9, 1.0 + 1e-12, 1.0 - 1e-12]) @ Rz.T,  # nearly double, rotated
        R[3] @ np.diag([1.0, 1.0 + 1e-7, 1.0 - 1e-7]),  # nearly triple
        np.eye(3),  # with the two-equal-eigenvalue start state below
        Rz,  # same, rotated
    ]
    be_n = eyes(len(dF))
    two_equal = Rz @ np.diag([1.4, 1.4, 0.6]) @ Rz.T
    be_n[-2:] = two_equal
    return np.stack(dF), be_n


@pytest.mark.parametrize("rho_y", [RHO_Y, 40.0, np.inf])
def test_kernel_matches_numpy_reference(rho_y):
    mat = HenckyVonMises(E, NU, rho_y)
    n = 300
    dF = np.concatenate(
        [
            np.eye(3) + 0.02 * np.random.default_rng(21).standard_normal((n, 3, 3)),  # elastic
            random_dF(n, 22, 0.4),  # mostly plastic for finite ρ_y
            coincident_cases()[0],
        ]
    )
    be_n = np.concatenate([spd(n, 23, 0.05), spd(n, 24), coincident_cases()[1]])
    eps_p_n = np.random.default_rng(25).uniform(0.0, 0.5, len(dF))
    for tangent in (True, False):
        out = mat.update(dF, be_n, eps_p_n, tangent=tangent)
        ref = numpy_reference(mat, dF, be_n, eps_p_n, tangent=tangent)
        if tangent:
            assert_matches_reference(out, ref)
        else:
            assert out.dtau_ddF is None and ref.dtau_ddF is None
            np.testing.assert_array_equal(out.plastic, ref.plastic)
            np.testing.assert_allclose(out.tau, ref.tau, rtol=0, atol=1e-10 * np.abs(ref.tau).max())
    if np.isfinite(rho_y):
        assert 0.1 * len(dF) < out.plastic.sum() < 0.9 * len(dF)
    else:
        assert not out.plastic.any()


@pytest.mark.parametrize("rho_y", [RHO_Y, np.inf])
def test_kernel_coincident_eigenvalues(rho_y):
    # Exactly and nearly equal eigenvalues: tangent by finite differences, stress by the
    # closed form of a rotated stretch, to the accuracy of LAPACK's eigh.
    mat = HenckyVonMises(E, NU, rho_y)
    dF, be_n = coincident_cases()
    out = mat.update(dF, be_n, np.zeros(len(dF)))
    assert_matches_reference(out, numpy_reference(mat, dF, be_n, np.zeros(len(dF))))
    assert_tangent(mat, dF, be_n)
    n = 400
    R = rotations(n, 26)
    stretch = np.exp(0.3 * np.random.default_rng(27).standard_normal((n, 1))) * np.ones((n, 3))
    stretch[:, 2] *= 0.7
    stretch[:, 1] *= 1.0 + np.logspace(-16, -3, n)  # from equal to well separated
    U = np.einsum("nia,na,nja->nij", R, stretch, R)
    ln = np.log(stretch)
    lmbda, mu = mat.lmbda, mat.mu
    tau_d = lmbda * ln.sum(axis=1)[:, None] + 2.0 * mu * ln
    exact = np.einsum("nia,na,nja->nij", R, tau_d, R)
    scale = np.abs(exact).reshape(n, -1).max(axis=1)
    for tau in (
        HenckyElastic(E, NU).update(U, eyes(n), np.zeros(n), tangent=False).tau,
        numpy_reference(HenckyElastic(E, NU), U, eyes(n), np.zeros(n), tangent=False).tau,
    ):
        err = np.abs(tau - exact).reshape(n, -1).max(axis=1) / scale
        assert err.max() < 1e-13, err.max()


def test_kernel_bad_inputs_give_nan_without_warnings(mat):
    n = 8
    dF = random_dF(n, 28, 0.4)
    be_n = spd(n, 29)
    dF[1] = np.diag([-1.0, 1.0, 1.0])  # inverted
    dF[2, 0] = 0.0  # singular
    dF[3, 1, 2] = np.nan
    dF[4, 0, 0] = np.inf
    be_n[5, 2, 2] = np.nan
    be_n[6] = np.diag([1.0, 1.0, -1.0])  # trial state not SPD
    bad = np.zeros(n, dtype=bool)
    bad[1:7] = True
    dF_in, be_in = dF.copy(), be_n.copy()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = mat.update(dF, be_n, np.zeros(n))
    with np.errstate(invalid="ignore"):  # the numpy reference warns on inf · 0 in matmul
        ref = numpy_reference(mat, dF, be_n, np.zeros(n))
    for name in ("tau", "be", "eps_p", "dtau_ddF"):
        value = getattr(out, name)
        assert np.all(np.isnan(value[bad])), name
        assert np.all(np.isfinite(value[~bad])), name
    assert not out.plastic[bad].any() and out.plastic[~bad].all()
    assert_matches_reference(out, ref)
    np.testing.assert_array_equal(dF, dF_in)
    np.testing.assert_array_equal(be_n, be_in)


def test_kernel_input_layouts_compile_once(mat):
    n = 12
    dF = random_dF(n, 30, 0.3)
    be_n = spd(n, 31)
    eps_p_n = np.linspace(0.0, 0.2, n)
    expected = mat.update(dF, be_n, eps_p_n)
    # Non-contiguous views, Fortran order and a strided 1-d array give the same result.
    dF_t = np.ascontiguousarray(np.swapaxes(dF, 1, 2)).swapaxes(1, 2)
    be_f = np.asfortranarray(be_n)
    wide = np.zeros(2 * n)
    wide[::2] = eps_p_n
    out = mat.update(dF_t, be_f, wide[::2])
    for name in ("tau", "be", "eps_p", "dtau_ddF", "plastic"):
        np.testing.assert_array_equal(getattr(out, name), getattr(expected, name))
    # Read-only input (numba types it apart from writeable arrays).
    frozen = dF.copy()
    frozen.setflags(write=False)
    np.testing.assert_array_equal(mat.update(frozen, be_n, eps_p_n).tau, expected.tau)
    # Integer input is converted: ΔF = I on bᵉ = I is the stress-free state.
    ints = np.broadcast_to(np.eye(3, dtype=np.int64), (3, 3, 3))
    out = mat.update(ints, ints, np.zeros(3, dtype=np.int64), tangent=False)
    assert np.all(out.tau == 0.0) and np.all(out.be == np.eye(3)) and out.dtau_ddF is None
    HenckyElastic(E, NU).update(dF[:0], be_n[:0], eps_p_n[:0])
    # Every call above ran the one compiled specialisation.
    assert len(_return_map_kernel._kernel.signatures) == 1
