"""Properties of the Hencky–von Mises update over generated deformation gradients (hypothesis).

Three properties that hold for every increment, checked on increments hypothesis draws
(deterministically: ``derandomize=True`` and a fixed number of examples, so a run is
reproducible and fast):

* objectivity: a rotation R applied after the increment (R ΔF) gives R τ Rᵀ and R bᵉ Rᵀ and
  the same plastic multiplier;
* the yield condition: after the return map ‖dev τ‖ ≤ ρ_y to round-off, with equality where
  the point yielded, and the multiplier grows by (ρ_tr − ρ_y)/(2μ) with ρ_tr from the
  elastic trial (Hencky elasticity, ρ_y = ∞);
* the consistent tangent ∂τ/∂ΔF against central finite differences, including increments
  whose trial bᵉ has two or three nearly coincident eigenvalues (the divided differences of
  ln switch to their series there).

Increments are R₁ diag(λ) R₂ᵀ with principal log stretches up to ±0.5, the start states
Q diag(exp 2e) Qᵀ with elastic log strains e up to ±0.05.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from fenicsx_mpm.materials import HenckyElastic, HenckyVonMises

E = 1.0e3
SETTINGS = settings(
    derandomize=True,
    max_examples=150,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much],
)

unit = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def rotations(draw) -> np.ndarray:
    """A rotation matrix from a (normalised) quaternion."""
    q = np.array([draw(unit) for _ in range(4)])
    q = q if np.linalg.norm(q) > 0.1 else q + np.array([1.0, 0.0, 0.0, 0.0])
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@st.composite
def log_stretches(draw, scale: float) -> np.ndarray:
    """Three principal log stretches; sometimes two or three of them nearly coincide."""
    e = np.array([draw(st.floats(-scale, scale)) for _ in range(3)])
    kind = draw(st.sampled_from(["distinct", "two", "three"]))
    gap = 10.0 ** draw(st.floats(-12.0, -5.0))
    if kind == "two":
        e[1] = e[0] + gap
    elif kind == "three":
        e[1], e[2] = e[0] + gap, e[0] - 0.7 * gap
    return e


@st.composite
def materials(draw) -> HenckyVonMises:
    nu = draw(st.sampled_from([0.0, 0.3, 0.45]))
    rho_y = 10.0 ** draw(st.floats(0.5, 2.6))  # 3 to 400 (E = 1000): many points yield
    return HenckyVonMises(E, nu, rho_y)


@st.composite
def states(draw, coincident: bool = False):
    """(ΔF, bᵉₙ, εᵖₙ) of one point, shapes (1, 3, 3), (1, 3, 3), (1,).

    With ``coincident`` the start state is I and ΔF = R U, so the trial bᵉ = R U² Rᵀ has the
    (nearly) coincident eigenvalues of U.
    """
    R1, R2 = draw(rotations()), draw(rotations())
    lam = np.exp(draw(log_stretches(0.5)))
    dF = R1 @ np.diag(lam) @ (np.eye(3) if coincident else R2.T)
    if coincident:
        be_n = np.eye(3)
    else:
        Q = draw(rotations())
        be_n = Q @ np.diag(np.exp(2.0 * draw(log_stretches(0.05)))) @ Q.T
    eps_p_n = draw(st.floats(0.0, 0.5))
    return dF[None], be_n[None], np.array([eps_p_n])


def _dev_norm(tau: np.ndarray) -> np.ndarray:
    s = tau - np.trace(tau, axis1=1, axis2=2)[:, None, None] / 3.0 * np.eye(3)
    return np.sqrt(np.einsum("nij,nij->n", s, s))


@SETTINGS
@given(mat=materials(), state=states(), R=rotations())
def test_objectivity_rotation_after_the_increment(mat, state, R):
    dF, be_n, eps_p_n = state
    out = mat.update(dF, be_n, eps_p_n, tangent=False)
    rot = mat.update(R @ dF, be_n, eps_p_n, tangent=False)
    scale = np.abs(out.tau).max() + mat.rho_y
    np.testing.assert_allclose(rot.tau[0], R @ out.tau[0] @ R.T, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(rot.be[0], R @ out.be[0] @ R.T, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(rot.eps_p, out.eps_p, rtol=1e-11, atol=1e-14)
    assert rot.plastic[0] == out.plastic[0]


@SETTINGS
@given(mat=materials(), state=st.one_of(states(), states(coincident=True)))
def test_yield_condition_after_the_return_map(mat, state):
    dF, be_n, eps_p_n = state
    out = mat.update(dF, be_n, eps_p_n, tangent=False)
    trial = HenckyElastic(mat.E, mat.nu).update(dF, be_n, eps_p_n, tangent=False)
    rho, rho_tr = _dev_norm(out.tau)[0], _dev_norm(trial.tau)[0]
    event("plastic" if out.plastic[0] else "elastic")
    assert rho <= mat.rho_y * (1.0 + 1e-10)
    # The volumetric part is untouched by the return map.
    assert np.trace(out.tau[0]) == pytest.approx(np.trace(trial.tau[0]), rel=1e-10, abs=1e-9)
    if out.plastic[0]:
        assert rho == pytest.approx(mat.rho_y, rel=1e-10)
        assert rho_tr > mat.rho_y
        d_gamma = (rho_tr - mat.rho_y) / (2.0 * mat.mu)
        assert out.eps_p[0] - eps_p_n[0] == pytest.approx(d_gamma, rel=1e-9, abs=1e-14)
    else:
        assert rho_tr <= mat.rho_y * (1.0 + 1e-10)
        np.testing.assert_allclose(out.tau, trial.tau, rtol=0, atol=1e-10 * (rho_tr + 1.0))
        assert out.eps_p[0] == eps_p_n[0]


def _fd_tangent(mat, dF, be_n, eps_p_n, h):
    fd = np.zeros((3, 3, 3, 3))
    for k in range(3):
        for l in range(3):
            dp, dm = dF.copy(), dF.copy()
            dp[0, k, l] += h
            dm[0, k, l] -= h
            tp = mat.update(dp, be_n, eps_p_n, tangent=False).tau[0]
            tm = mat.update(dm, be_n, eps_p_n, tangent=False).tau[0]
            fd[..., k, l] = (tp - tm) / (2.0 * h)
    return fd


@SETTINGS
@given(mat=materials(), state=st.one_of(states(), states(coincident=True)))
def test_consistent_tangent_against_central_differences(mat, state):
    dF, be_n, eps_p_n = state
    # τ is not differentiable on the yield surface: keep points whose trial state is clearly
    # elastic or clearly plastic (a step of h moves ρ_tr by about 2μ h / λ_min).
    trial = HenckyElastic(mat.E, mat.nu).update(dF, be_n, eps_p_n, tangent=False)
    assume(abs(_dev_norm(trial.tau)[0] / mat.rho_y - 1.0) > 1e-3)
    h = 1e-6
    out = mat.update(dF, be_n, eps_p_n)
    event("plastic" if out.plastic[0] else "elastic")
    gaps = np.diff(np.sort(np.linalg.eigvalsh(dF[0] @ be_n[0] @ dF[0].T)))
    event("nearly coincident" if gaps.min() < 1e-4 else "distinct")
    fd = _fd_tangent(mat, dF, be_n, eps_p_n, h)
    scale = np.abs(fd).max()
    err = np.abs(out.dtau_ddF[0] - fd).max() / scale
    assert err < 1e-6, (err, out.plastic[0])
