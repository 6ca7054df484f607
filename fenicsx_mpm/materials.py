"""Constitutive models: stress update and consistent tangent, vectorised over particles.

Every model maps the incremental deformation gradient ΔF of a load step and the
state at the start of the step (elastic left Cauchy–Green tensor bᵉₙ and
accumulated plastic multiplier) to the Kirchhoff stress τ at the end of the
step, the new state, and the consistent tangent ∂τ/∂ΔF the Newton solver needs.
All arrays carry the particles on their first axis; nothing loops over
particles in Python (:class:`HenckyVonMises` runs a compiled per-particle kernel,
:mod:`fenicsx_mpm._return_map_kernel`; the others are vectorised numpy).

Conventions (Coombs' notation, as in AMPLE): Hencky elasticity
τ = λ tr(εᵉ) I + 2μ εᵉ with εᵉ = ½ ln bᵉ, multiplicative split, von Mises
yield function f = ρ − ρ_y with ρ = ‖dev τ‖ = √(2 J₂). The uniaxial yield
stress is τ_y = √(3/2) ρ_y and the shear strength c_u = ρ_y / √2.

New models subclass :class:`Material` and implement :meth:`Material.update`;
the solver needs nothing else.
"""

import abc
from dataclasses import dataclass

import numpy as np

from fenicsx_mpm._return_map_kernel import _SERIES_X, _YIELD_TOL, hencky_von_mises_return_map

__all__ = [
    "ConstitutiveUpdate",
    "HenckyElastic",
    "HenckyVonMises",
    "LinearElastic",
    "Material",
    "lame_parameters",
]

# _YIELD_TOL (relative elastic margin above ρ_y) and _SERIES_X (where the divided
# difference of ln switches to its series) are defined with the kernel and shared
# by the numpy reference below.


@dataclass(frozen=True)
class ConstitutiveUpdate:
    """Result of a constitutive update of ``n`` particles.

    Attributes:
        tau: Kirchhoff stress at the end of the increment, ``shape=(n, 3, 3)``.
            For a small-strain model (``Material.small_strain``) this is the
            Cauchy stress σ.
        be: New elastic left Cauchy–Green tensor bᵉ, ``shape=(n, 3, 3)``. A
            small-strain model stores ``I + ε`` here, ε the total small strain.
        eps_p: Accumulated plastic multiplier, ``shape=(n,)``.
        dtau_ddF: Consistent tangent ``dtau_ddF[p, i, j, k, l] = ∂τ_ij/∂ΔF_kl``
            at fixed start-of-step state, ``shape=(n, 3, 3, 3, 3)``; ``None``
            when the update was called with ``tangent=False``.
        plastic: Which points yielded in this increment, ``shape=(n,)``, bool.
    """

    tau: np.ndarray
    be: np.ndarray
    eps_p: np.ndarray
    dtau_ddF: np.ndarray | None
    plastic: np.ndarray


def lame_parameters(E: float, nu: float) -> tuple[float, float, float]:
    """Lamé parameters and bulk modulus from Young's modulus and Poisson's ratio.

    Args:
        E: Young's modulus, > 0.
        nu: Poisson's ratio, in (−1, 0.5).

    Returns:
        ``(lmbda, mu, K)``: first Lamé parameter λ, shear modulus μ, bulk modulus K.

    Raises:
        ValueError: If ``E`` or ``nu`` is out of range.
    """
    E = float(E)
    nu = float(nu)
    if not (np.isfinite(E) and E > 0.0):
        raise ValueError(f"Young's modulus E must be finite and > 0, got E={E}")
    if not np.isfinite(nu) or nu <= -1.0:
        raise ValueError(f"Poisson's ratio nu must be > -1, got nu={nu}")
    if nu >= 0.5:
        raise ValueError(
            f"Poisson's ratio nu must be < 0.5, got nu={nu}: at nu = 0.5 the material is "
            "incompressible, the bulk modulus and λ are infinite, and a displacement-only "
            "formulation cannot represent it (use e.g. nu = 0.4999 with F̄)"
        )
    lmbda = E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))
    mu = E / (2.0 * (1.0 + nu))
    K = E / (3.0 * (1.0 - 2.0 * nu))
    return lmbda, mu, K


class Material(abc.ABC):
    """Base class of constitutive models; subclass it to add a model.

    To add a model, subclass and implement :meth:`update`; set the class
    attribute ``small_strain``. The contract the solver relies on:

    * ``update(dF, be_n, eps_p_n, *, tangent=True)`` takes the incremental
      deformation gradient ΔF of the load step (possibly the F̄-modified one),
      ``shape=(n, 3, 3)``, the elastic left Cauchy–Green tensor at the start of
      the step, ``shape=(n, 3, 3)`` (the solver initialises it to I), and the
      accumulated plastic multiplier at the start of the step, ``shape=(n,)``.
      Inputs are never modified.
    * It returns a :class:`ConstitutiveUpdate` with the Kirchhoff stress at the
      end of the step, the new state (same shapes as the inputs), a bool mask
      of yielded points, and, unless ``tangent=False``, the consistent tangent
      ``∂τ_ij/∂ΔF_kl`` with the start-of-step state held fixed. The tangent
      must be the exact derivative of the returned τ (Newton converges
      quadratically only then); check it against finite differences.
    * Any extra model state must be folded into ``be`` and ``eps_p`` (the
      particle set stores nothing else), or the model documents how the
      ``be`` slot is reinterpreted (as :class:`LinearElastic` does).
    * ``small_strain = True`` tells the solver to use linearised kinematics
      (no push-forward, τ read as the Cauchy stress σ).
    * Finite-strain models answer unphysical increments (``det ΔF ≤ 0``) with
      NaN stresses rather than an exception, so that the driver can detect them collectively
      across MPI ranks and cut the load step.

    :meth:`_check` validates input shapes and can be reused by subclasses.
    """

    small_strain: bool = False
    accepts_out: bool = False
    """Whether :meth:`update` takes ``out=``, a dict of preallocated C-contiguous outputs
    (``tau``, ``be``, ``eps_p``, ``dtau_ddF``, ``plastic``) that it fills and returns
    instead of allocating; the solver then reuses them across Newton iterations."""
    accepts_strength: bool = False
    """Whether :meth:`update` takes ``strength=``, each point's strength as a multiple of
    the material's (:attr:`fenicsx_mpm.particles.ParticleSet.strength`)."""

    @abc.abstractmethod
    def update(
        self,
        dF: np.ndarray,
        be_n: np.ndarray,
        eps_p_n: np.ndarray,
        *,
        tangent: bool = True,
    ) -> ConstitutiveUpdate:
        """Stress update over one load increment.

        Args:
            dF: Incremental deformation gradient ΔF, ``shape=(n, 3, 3)``.
            be_n: Elastic left Cauchy–Green tensor at the start of the step,
                ``shape=(n, 3, 3)``.
            eps_p_n: Accumulated plastic multiplier at the start of the step,
                ``shape=(n,)``.
            tangent: Whether to compute the consistent tangent (skip it in
                residual-only evaluations).

        Returns:
            The stress, new state and (optionally) tangent.
        """

    @staticmethod
    def _check(
        dF: np.ndarray, be_n: np.ndarray, eps_p_n: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Validate and convert the inputs of :meth:`update` to float arrays."""
        dF = np.asarray(dF, dtype=np.float64)
        be_n = np.asarray(be_n, dtype=np.float64)
        eps_p_n = np.asarray(eps_p_n, dtype=np.float64)
        if dF.ndim != 3 or dF.shape[1:] != (3, 3):
            raise ValueError(f"dF must have shape (n, 3, 3), got {dF.shape}")
        n = dF.shape[0]
        if be_n.shape != (n, 3, 3):
            raise ValueError(f"be_n must have shape ({n}, 3, 3), got {be_n.shape}")
        if eps_p_n.shape != (n,):
            raise ValueError(f"eps_p_n must have shape ({n},), got {eps_p_n.shape}")
        return dF, be_n, eps_p_n


def _det3(A: np.ndarray) -> np.ndarray:
    """Determinants of 3 × 3 matrices, ``shape=(n,)``; NaN propagates without warnings."""
    return (
        A[:, 0, 0] * (A[:, 1, 1] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 1])
        - A[:, 0, 1] * (A[:, 1, 0] * A[:, 2, 2] - A[:, 1, 2] * A[:, 2, 0])
        + A[:, 0, 2] * (A[:, 1, 0] * A[:, 2, 1] - A[:, 1, 1] * A[:, 2, 0])
    )


def _dlog_divided_differences(lam: np.ndarray) -> np.ndarray:
    """Divided differences of ln over the eigenvalues, for the Daleckii–Krein formula.

    ``D[p, a, b] = (ln λ_a − ln λ_b) / (λ_a − λ_b)``, and ``1/λ_a`` on the
    diagonal. Written as ``2/(λ_a + λ_b) · atanh(x)/x`` with
    ``x = (λ_a − λ_b)/(λ_a + λ_b)``, a smooth function of x that needs no
    cancelling subtraction: it is accurate for distinct, nearly equal and equal
    eigenvalues alike (at x = 0 it is f′ at the mean, 2/(λ_a + λ_b)).

    Args:
        lam: Positive eigenvalues, ``shape=(n, 3)``.

    Returns:
        The symmetric matrix of divided differences, ``shape=(n, 3, 3)``.
    """
    s = lam[:, :, None] + lam[:, None, :]
    x = (lam[:, :, None] - lam[:, None, :]) / s
    x2 = x * x
    small = np.abs(x) < _SERIES_X
    # Series of atanh(x)/x; truncation error x^8/9 < 1e-24 for |x| < 1e-3.
    ratio = 1.0 + x2 * (1.0 / 3.0 + x2 * (1.0 / 5.0 + x2 / 7.0))
    big = ~small
    ratio[big] = np.arctanh(x[big]) / x[big]
    return 2.0 / s * ratio


@dataclass(frozen=True)
class HenckyVonMises(Material):
    """Hencky hyperelasticity with von Mises perfect plasticity (finite strain).

    Elastic predictor in principal elastic logarithmic strains of the trial
    state bᵉ_tr = ΔF bᵉₙ ΔFᵀ, radial return of the deviatoric stress to
    ρ = ρ_y (volumetric part untouched), exponential map back to
    bᵉ = exp(2εᵉ) in the trial eigenbasis. The tangent is the exact
    algorithmic one: ∂τ/∂εᵉ_tr (K 1⊗1 + 2μ I_dev when elastic,
    K 1⊗1 + 2μ (ρ_y/ρ_tr)(I_dev − n̂⊗n̂) when plastic) chained with
    ½ ∂ln b/∂b (Daleckii–Krein) and ∂bᵉ_tr/∂ΔF.

    :meth:`update` runs a compiled per-particle kernel
    (:mod:`fenicsx_mpm._return_map_kernel`); ``_hencky_von_mises_numpy`` in this
    module is the vectorised numpy reference it is tested against.

    Args:
        E: Young's modulus, > 0.
        nu: Poisson's ratio, −1 < ν < 0.5.
        rho_y: Yield strength ρ_y = ‖dev τ‖ at yield, > 0 (``inf``: never yields).

    Raises:
        ValueError: If a parameter is out of range.
    """

    E: float
    nu: float
    rho_y: float

    small_strain = False
    accepts_out = True
    accepts_strength = True

    def __post_init__(self) -> None:
        lame_parameters(self.E, self.nu)
        rho_y = float(self.rho_y)
        if np.isnan(rho_y) or rho_y <= 0.0:
            raise ValueError(f"yield strength rho_y must be > 0, got rho_y={self.rho_y}")

    @property
    def lmbda(self) -> float:
        """First Lamé parameter λ."""
        return lame_parameters(self.E, self.nu)[0]

    @property
    def mu(self) -> float:
        """Shear modulus μ."""
        return lame_parameters(self.E, self.nu)[1]

    @property
    def K(self) -> float:
        """Bulk modulus K = λ + 2μ/3."""
        return lame_parameters(self.E, self.nu)[2]

    @property
    def tau_y(self) -> float:
        """Uniaxial yield stress τ_y = √(3/2) ρ_y."""
        return float(np.sqrt(1.5) * self.rho_y)

    @property
    def c_u(self) -> float:
        """Shear strength c_u = ρ_y / √2."""
        return float(self.rho_y / np.sqrt(2.0))

    def yield_function(self, tau: np.ndarray) -> np.ndarray:
        """Von Mises yield function f = ‖dev τ‖ − ρ_y.

        Args:
            tau: Kirchhoff stresses, ``shape=(n, 3, 3)``.

        Returns:
            f, ``shape=(n,)``.
        """
        tau = np.asarray(tau, dtype=np.float64)
        p = np.trace(tau, axis1=1, axis2=2) / 3.0
        s = tau - p[:, None, None] * np.eye(3)
        return np.sqrt(np.einsum("nij,nij->n", s, s)) - self.rho_y

    def update(
        self,
        dF: np.ndarray,
        be_n: np.ndarray,
        eps_p_n: np.ndarray,
        *,
        tangent: bool = True,
        out: dict | None = None,
        strength: np.ndarray | None = None,
    ) -> ConstitutiveUpdate:
        """Return-map one increment; see :meth:`Material.update`.

        Args:
            dF: Incremental deformation gradient ΔF, ``shape=(n, 3, 3)``.
            be_n: Elastic left Cauchy–Green tensor at the start of the step,
                ``shape=(n, 3, 3)``.
            eps_p_n: Accumulated plastic multiplier at the start of the step,
                ``shape=(n,)``.
            tangent: Whether to compute ``dtau_ddF``.
            out: Preallocated outputs to write into (``tau``, ``be``, ``eps_p``,
                ``dtau_ddF``, ``plastic``; see :attr:`Material.accepts_out`).
            strength: Each point's strength as a multiple of ``rho_y`` (``shape=(n,)``), or
                ``None`` for ``rho_y`` everywhere.

        Returns:
            The stress, new state and (optionally) tangent. ``eps_p`` grows by
            the plastic multiplier Δγ = (ρ_tr − ρ_y)/(2μ) = ‖Δεᵖ‖ of the
            increment (the von Mises equivalent plastic strain is √(2/3) times
            it). Points with ``det ΔF ≤ 0`` or non-finite input get NaN in every
            output and ``plastic = False``.
        """
        dF, be_n, eps_p_n = self._check(dF, be_n, eps_p_n)
        _, mu, K = lame_parameters(self.E, self.nu)
        rho_y = float(self.rho_y)
        if strength is not None:
            rho_y = rho_y * np.asarray(strength, dtype=np.float64)
        tau, be, eps_p, dtau, plastic = hencky_von_mises_return_map(
            dF, be_n, eps_p_n, mu, K, rho_y, tangent, out
        )
        return ConstitutiveUpdate(tau=tau, be=be, eps_p=eps_p, dtau_ddF=dtau, plastic=plastic)


def _hencky_von_mises_numpy(
    dF: np.ndarray,
    be_n: np.ndarray,
    eps_p_n: np.ndarray,
    mu: float,
    K: float,
    rho_y: float,
    tangent: bool = True,
) -> ConstitutiveUpdate:
    """Vectorised numpy reference of :meth:`HenckyVonMises.update`, for tests and benchmarks.

    The same algorithm as the compiled kernel, written with batched ``np.linalg.eigh`` and
    einsum; several times slower, but independent of it.

    Args:
        dF: Incremental deformation gradient ΔF, float64, ``shape=(n, 3, 3)``.
        be_n: Elastic left Cauchy–Green tensor at the start of the step, ``shape=(n, 3, 3)``.
        eps_p_n: Accumulated plastic multiplier at the start of the step, ``shape=(n,)``.
        mu: Shear modulus μ.
        K: Bulk modulus K.
        rho_y: Yield strength ρ_y (``inf``: never yields).
        tangent: Whether to compute ``dtau_ddF``.

    Returns:
        As :meth:`HenckyVonMises.update`.
    """
    dF, be_n, eps_p_n = Material._check(dF, be_n, eps_p_n)
    G = be_n @ np.swapaxes(dF, 1, 2)  # bᵉₙ ΔFᵀ
    b_tr = dF @ G
    b_tr = 0.5 * (b_tr + np.swapaxes(b_tr, 1, 2))
    # Inverted or non-finite increments (and non-SPD trial states) are computed on a dummy
    # identity state and flagged with NaN at the end, so no floating-point warnings escape.
    bad = ~(_det3(dF) > 0.0) | ~np.isfinite(b_tr).all(axis=(1, 2))
    b_tr[bad] = np.eye(3)
    lam, N = np.linalg.eigh(b_tr)  # b_tr = N diag(lam) Nᵀ
    not_spd = ~(lam[:, 0] > 0.0)
    if np.any(not_spd):
        bad |= not_spd
        lam[not_spd], N[not_spd] = 1.0, np.eye(3)
    eps_tr = 0.5 * np.log(lam)  # principal trial elastic log strains
    tr = eps_tr.sum(axis=1)
    s_tr = 2.0 * mu * (eps_tr - tr[:, None] / 3.0)  # principal trial deviator
    rho_tr = np.sqrt(np.einsum("na,na->n", s_tr, s_tr))
    plastic = rho_tr > rho_y * (1.0 + _YIELD_TOL)
    plastic &= ~bad

    # Radial return: c = ρ_y/ρ_tr scales the deviator on yielded points.
    c = np.ones_like(rho_tr)
    c[plastic] = rho_y / rho_tr[plastic]
    n_hat = np.zeros_like(s_tr)
    n_hat[plastic] = s_tr[plastic] / rho_tr[plastic, None]
    dgamma = np.where(plastic, (rho_tr - rho_y) / (2.0 * mu), 0.0)

    tau_a = K * tr[:, None] + c[:, None] * s_tr
    tau = np.einsum("nia,na,nja->nij", N, tau_a, N)
    be = b_tr.copy()
    if np.any(plastic):
        eps_e = eps_tr[plastic] - dgamma[plastic, None] * n_hat[plastic]
        Np = N[plastic]
        be[plastic] = np.einsum("nia,na,nja->nij", Np, np.exp(2.0 * eps_e), Np)
    eps_p = eps_p_n + dgamma
    if np.any(bad):
        tau[bad], be[bad], eps_p[bad] = np.nan, np.nan, np.nan

    dtau = None
    if tangent:
        dtau = _tangent_numpy(N, lam, G, c, n_hat, mu, K)
        if np.any(bad):
            dtau[bad] = np.nan
    return ConstitutiveUpdate(tau=tau, be=be, eps_p=eps_p, dtau_ddF=dtau, plastic=plastic)


def _tangent_numpy(
    N: np.ndarray,
    lam: np.ndarray,
    G: np.ndarray,
    c: np.ndarray,
    n_hat: np.ndarray,
    mu: float,
    K: float,
) -> np.ndarray:
    """Consistent tangent ∂τ_ij/∂ΔF_kl, computed in the trial eigenbasis.

    With db = dΔF G + (dΔF G)ᵀ (G = bᵉₙ ΔFᵀ) and tildes for components in
    the eigenbasis N of bᵉ_tr: dε̃_ab = ½ L_ab db̃_ab (Daleckii–Krein, L the
    divided differences of ln); off the diagonal dτ̃_ab = 2μc dε̃_ab, on
    it dτ̃_aa = Σ_c [K + 2μc(δ_ac − ⅓ − n̂_a n̂_c)] dε̃_cc, since n̂ is
    diagonal there. For the unit perturbation dΔF = e_k ⊗ e_l,
    db̃_ab = N_ka H_lb + N_kb H_la with H = G N.

    Args:
        N: Trial eigenvectors (columns), ``shape=(n, 3, 3)``.
        lam: Trial eigenvalues, ``shape=(n, 3)``.
        G: bᵉₙ ΔFᵀ, ``shape=(n, 3, 3)``.
        c: ρ_y/ρ_tr on yielded points, 1 elsewhere, ``shape=(n,)``.
        n_hat: Principal flow direction (0 on elastic points), ``shape=(n, 3)``.
        mu: Shear modulus.
        K: Bulk modulus.

    Returns:
        ``shape=(n, 3, 3, 3, 3)``.
    """
    n = lam.shape[0]
    H = G @ N
    S = np.einsum("nka,nlb->nabkl", N, H)
    S = S + np.swapaxes(S, 1, 2)  # db̃_ab for dΔF = e_k ⊗ e_l
    L = _dlog_divided_differences(lam)
    T = (mu * c[:, None, None] * L)[:, :, :, None, None] * S
    diag = np.arange(3)
    de_diag = 0.5 * L[:, diag, diag, None, None] * S[:, diag, diag]  # dε̃_cc, (n,3,3,3)
    C = K + 2.0 * mu * c[:, None, None] * (
        np.eye(3) - 1.0 / 3.0 - n_hat[:, :, None] * n_hat[:, None, :]
    )
    T[:, diag, diag] = np.einsum("nac,nckl->nakl", C, de_diag)
    # Back to the coordinate basis, dτ_ij = N_ia N_jb dτ̃_ab, as one (9 × 9) product per point
    # (several times faster than chained einsums).
    P = (N[:, :, None, :, None] * N[:, None, :, None, :]).reshape(n, 9, 9)
    return (P @ T.reshape(n, 9, 9)).reshape(n, 3, 3, 3, 3)


class HenckyElastic(HenckyVonMises):
    """Hencky hyperelasticity without yield: :class:`HenckyVonMises` with ρ_y = ∞.

    Args:
        E: Young's modulus, > 0.
        nu: Poisson's ratio, −1 < ν < 0.5.

    Raises:
        ValueError: If a parameter is out of range.
    """

    def __init__(self, E: float, nu: float) -> None:
        super().__init__(E=E, nu=nu, rho_y=np.inf)

    def __repr__(self) -> str:
        return f"HenckyElastic(E={self.E!r}, nu={self.nu!r})"


@dataclass(frozen=True)
class LinearElastic(Material):
    """Small-strain isotropic linear elasticity, for comparisons with plain FE.

    σ = λ tr(ε) I + 2μ ε with the total small strain updated additively,
    ε_{n+1} = ε_n + sym(ΔF − I). The solver uses linearised kinematics
    (``small_strain = True``) and reads τ as σ.

    Args:
        E: Young's modulus, > 0.
        nu: Poisson's ratio, −1 < ν < 0.5.

    Raises:
        ValueError: If a parameter is out of range.

    Note:
        The ``be`` slot of the particle state holds ``I + ε`` (so the solver's
        initial ``be = I`` means zero strain): ε = be − I. ``eps_p`` is passed
        through and ``plastic`` is all False.
    """

    E: float
    nu: float

    small_strain = True

    def __post_init__(self) -> None:
        lame_parameters(self.E, self.nu)

    @property
    def lmbda(self) -> float:
        """First Lamé parameter λ."""
        return lame_parameters(self.E, self.nu)[0]

    @property
    def mu(self) -> float:
        """Shear modulus μ."""
        return lame_parameters(self.E, self.nu)[1]

    @property
    def K(self) -> float:
        """Bulk modulus K = λ + 2μ/3."""
        return lame_parameters(self.E, self.nu)[2]

    def update(
        self,
        dF: np.ndarray,
        be_n: np.ndarray,
        eps_p_n: np.ndarray,
        *,
        tangent: bool = True,
    ) -> ConstitutiveUpdate:
        """Additive small-strain update; see :meth:`Material.update`.

        Args:
            dF: Incremental deformation gradient I + ∇Δu, ``shape=(n, 3, 3)``.
            be_n: ``I + ε_n``, ``shape=(n, 3, 3)``.
            eps_p_n: Passed through, ``shape=(n,)``.
            tangent: Whether to compute ``dtau_ddF = C : sym``.

        Returns:
            σ in ``tau``, ``I + ε_{n+1}`` in ``be``.
        """
        dF, be_n, eps_p_n = self._check(dF, be_n, eps_p_n)
        lmbda, mu, _ = lame_parameters(self.E, self.nu)
        n = dF.shape[0]
        eye = np.eye(3)
        grad = dF - eye
        eps = (be_n - eye) + 0.5 * (grad + np.swapaxes(grad, 1, 2))
        tr = np.trace(eps, axis1=1, axis2=2)
        sigma = lmbda * tr[:, None, None] * eye + 2.0 * mu * eps
        dtau = None
        if tangent:
            C = lmbda * np.einsum("ij,kl->ijkl", eye, eye) + mu * (
                np.einsum("ik,jl->ijkl", eye, eye) + np.einsum("il,jk->ijkl", eye, eye)
            )
            dtau = np.broadcast_to(C, (n, 3, 3, 3, 3)).copy()
        return ConstitutiveUpdate(
            tau=sigma,
            be=eps + eye,
            eps_p=eps_p_n.copy(),
            dtau_ddF=dtau,
            plastic=np.zeros(n, dtype=bool),
        )
