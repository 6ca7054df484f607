"""Compiled Hencky–von Mises return map with its consistent tangent, one particle at a time.

The model and its notation are those of :class:`fenicsx_mpm.materials.HenckyVonMises`, whose
vectorised numpy formulation (``materials._hencky_von_mises_numpy``) is kept as the reference.
That formulation spends most of its time in batched ``eigh`` calls and in ``(n, 9, 9)``
temporaries; here the same computation runs per particle in scalar loops with no allocation
inside the particle loop.

The kernel is compiled with numba, the maintained JIT compiler for numpy-style loops: it
installs from PyPI as a binary wheel and needs no C compiler at run time. It is compiled on
the first call in a process (and cached in ``__pycache__`` for later processes), runs
single-threaded on purpose (the solver runs one MPI rank per core) and releases the GIL.
``error_model="numpy"`` gives IEEE semantics (no ``ZeroDivisionError`` checks) and
``fastmath`` stays off so that NaN tests and the rounding of the series branch hold.
"""

import math

import numpy as np
from numba import njit

__all__ = ["hencky_von_mises_return_map"]

# Relative margin above ρ_y below which a trial state counts as elastic: trial states that sit
# on the yield surface to round-off (e.g. ΔF = I on a yielded point) are then left untouched
# instead of being returned by ~1e-16.
_YIELD_TOL = 1e-12

# Below this |x| the divided difference of ln uses the series of atanh(x)/x.
_SERIES_X = 1e-3

# From this |x| on (eigenvalue ratio 3) the kernel divides the difference of the logarithms.
_DIRECT_X = 0.5

# Jacobi skips (and treats as converged) an off-diagonal entry with
# |a_pq| ≤ tol (|a_pp| + |a_qq|). Dropping it moves the eigenvalues by at most ~|a_pq| when
# a_pp ≈ a_qq and by a_pq²/|a_pp − a_qq| otherwise: a few ulps *relative* to the smaller of
# a_pp, a_qq for ratios up to ~1e16, so that small eigenvalues keep their relative accuracy
# (as with the criterion of Demmel and Veselić, tol √|a_pp a_qq|, but without a square root
# per test and without underflow for tiny entries).
_JACOBI_TOL = 5e-17

# Cyclic Jacobi converges quadratically; 3 × 3 matrices take 3–4 sweeps. The cap only guards
# against pathological input that never meets the criterion.
_JACOBI_MAX_SWEEPS = 30

# Below |tan θ| = 2⁻²⁷ the rotation is c = 1, s = tan θ = a_pq/(a_qq − a_pp): tan² θ is then
# below half an ulp of 1, so the rotation is orthogonal to round-off (the last sweep).
_SMALL_ANGLE = 2.0**-27

_jit = njit(cache=True, nogil=True, fastmath=False, error_model="numpy")


@_jit
def _rotation(app: float, aqq: float, apq: float) -> tuple[float, float, float]:
    """Jacobi rotation that zeroes ``a_pq`` (≠ 0) of a symmetric matrix.

    The smaller of the two angles, |θ| ≤ π/4. With d = a_qq − a_pp, r = √(d² + 4a_pq²) and
    u = |d| + r (so that u² + 4a_pq² = 2ur): tan θ = ±2a_pq/u, cos θ = u/√(2ur) and
    sin θ = ±2a_pq/√(2ur), one square root and one division on the critical path fewer than
    the textbook form. Where d² + 4a_pq² could under- or overflow it falls back to that form
    with ``hypot``.

    Args:
        app: Entry (p, p).
        aqq: Entry (q, q).
        apq: Entry (p, q).

    Returns:
        ``(c, s, t)``: cos θ, sin θ, tan θ.
    """
    d = aqq - app
    ad = abs(d)
    if abs(apq) < _SMALL_ANGLE * ad:
        t = apq / d
        return 1.0, t, t
    two_apq = -2.0 * apq if d < 0.0 else 2.0 * apq
    r2 = d * d + two_apq * two_apq
    if 1e-290 < r2 < 1e290:
        r = math.sqrt(r2)
        u = ad + r
        w = 1.0 / math.sqrt(2.0 * u * r)
        return u * w, two_apq * w, two_apq / u
    t = two_apq / (ad + math.hypot(d, two_apq))
    c = 1.0 / math.sqrt(1.0 + t * t)
    return c, t * c, t


@_jit
def _eigh3(
    a00: float, a11: float, a22: float, a01: float, a02: float, a12: float, v: np.ndarray
) -> tuple[float, float, float]:
    """Eigen-decomposition of a symmetric 3 × 3 matrix by cyclic Jacobi rotations.

    Jacobi is backward stable and, unlike the closed-form (trigonometric) solution, loses no
    accuracy when eigenvalues nearly coincide: the decomposition of a matrix with a double or
    triple eigenvalue is as accurate as that of any other. The caller scales the matrix to
    entries of order one; :func:`_rotation` guards the squares it forms for the rest.

    Args:
        a00: Entry (0, 0) of the matrix.
        a11: Entry (1, 1).
        a22: Entry (2, 2).
        a01: Entry (0, 1) = (1, 0).
        a02: Entry (0, 2) = (2, 0).
        a12: Entry (1, 2) = (2, 1).
        v: Output, ``shape=(3, 3)``: the orthonormal eigenvectors as columns.

    Returns:
        The eigenvalues (unsorted), in the order of the columns of ``v``.
    """
    for i in range(3):
        for j in range(3):
            v[i, j] = 1.0 if i == j else 0.0
    for _ in range(_JACOBI_MAX_SWEEPS):
        rotated = False
        # Pair (0, 1); the third index r = 2 couples through a02 (a_rp) and a12 (a_rq).
        if abs(a01) > _JACOBI_TOL * (abs(a00) + abs(a11)):
            c, s, t = _rotation(a00, a11, a01)
            a00 -= t * a01
            a11 += t * a01
            a01 = 0.0
            a02, a12 = c * a02 - s * a12, s * a02 + c * a12
            for i in range(3):
                g, h = v[i, 0], v[i, 1]
                v[i, 0] = c * g - s * h
                v[i, 1] = s * g + c * h
            rotated = True
        # Pair (0, 2); r = 1: a_rp = a01, a_rq = a12.
        if abs(a02) > _JACOBI_TOL * (abs(a00) + abs(a22)):
            c, s, t = _rotation(a00, a22, a02)
            a00 -= t * a02
            a22 += t * a02
            a02 = 0.0
            a01, a12 = c * a01 - s * a12, s * a01 + c * a12
            for i in range(3):
                g, h = v[i, 0], v[i, 2]
                v[i, 0] = c * g - s * h
                v[i, 2] = s * g + c * h
            rotated = True
        # Pair (1, 2); r = 0: a_rp = a01, a_rq = a02.
        if abs(a12) > _JACOBI_TOL * (abs(a11) + abs(a22)):
            c, s, t = _rotation(a11, a22, a12)
            a11 -= t * a12
            a22 += t * a12
            a12 = 0.0
            a01, a02 = c * a01 - s * a02, s * a01 + c * a02
            for i in range(3):
                g, h = v[i, 1], v[i, 2]
                v[i, 1] = c * g - s * h
                v[i, 2] = s * g + c * h
            rotated = True
        if not rotated:
            break
    return a00, a11, a22


@_jit
def _dlog(la: float, lb: float, ln_a: float, ln_b: float) -> float:
    """Divided difference (ln λ_a − ln λ_b)/(λ_a − λ_b), also for λ_a ≈ λ_b.

    As in ``materials._dlog_divided_differences``: 2/(λ_a + λ_b) · atanh(x)/x with
    x = (λ_a − λ_b)/(λ_a + λ_b), by its series for |x| < ``_SERIES_X`` (truncation error
    x⁸/9 < 1e-24), which needs no cancelling subtraction. For |x| ≥ ``_DIRECT_X`` the
    logarithms differ by more than ln 3 and their difference is formed directly: as accurate,
    cheaper, and finite where x rounds to ±1 (eigenvalue ratios beyond 2⁵³).

    Args:
        la: λ_a > 0.
        lb: λ_b > 0.
        ln_a: ln λ_a.
        ln_b: ln λ_b.

    Returns:
        The divided difference; 1/λ_a when λ_a = λ_b.
    """
    s = la + lb
    x = (la - lb) / s
    if abs(x) < _SERIES_X:
        x2 = x * x
        return 2.0 / s * (1.0 + x2 * (1.0 / 3.0 + x2 * (1.0 / 5.0 + x2 / 7.0)))
    if abs(x) < _DIRECT_X:
        return 2.0 / s * (math.atanh(x) / x)
    return (ln_a - ln_b) / (la - lb)


@_jit
def _kernel(
    dF: np.ndarray,
    be_n: np.ndarray,
    eps_p_n: np.ndarray,
    mu: float,
    K: float,
    rho_y: np.ndarray,
    tangent: bool,
    tau: np.ndarray,
    be: np.ndarray,
    eps_p: np.ndarray,
    dtau: np.ndarray,
    plastic: np.ndarray,
) -> None:
    """Return map of every particle into the preallocated outputs (see the wrapper)."""
    n = dF.shape[0]
    # Per-call workspace, reused by every particle.
    G = np.empty((3, 3))  # bᵉₙ ΔFᵀ
    b = np.empty((3, 3))  # trial bᵉ_tr = ΔF bᵉₙ ΔFᵀ, symmetrised
    N = np.empty((3, 3))  # its eigenvectors (columns)
    lam = np.empty(3)
    s_tr = np.empty(3)
    tau_a = np.empty(3)
    H = np.empty((3, 3))  # G N
    Hs = np.empty((3, 3))  # (G N)_lc / λ_c
    C = np.empty((3, 3))  # diagonal block of ∂τ̃/∂ε̃
    W = np.empty((6, 6))  # rotation of symmetric tensors from the eigenbasis, Voigt-like order
    T = np.empty((6, 9))  # dτ̃_ab (Voigt-like rows) for dΔF = e_k ⊗ e_l (column 3k + l)
    # Voigt-like order of the 6 independent components of a symmetric tensor.
    vi = (0, 1, 2, 0, 0, 1)
    vj = (0, 1, 2, 1, 2, 2)
    nan = np.nan

    for p in range(n):
        rho_yp = rho_y[p]
        rho_lim = rho_yp * (1.0 + _YIELD_TOL)
        det = (
            dF[p, 0, 0] * (dF[p, 1, 1] * dF[p, 2, 2] - dF[p, 1, 2] * dF[p, 2, 1])
            - dF[p, 0, 1] * (dF[p, 1, 0] * dF[p, 2, 2] - dF[p, 1, 2] * dF[p, 2, 0])
            + dF[p, 0, 2] * (dF[p, 1, 0] * dF[p, 2, 1] - dF[p, 1, 1] * dF[p, 2, 0])
        )
        ok = det > 0.0  # False for NaN too
        if ok:
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for m in range(3):
                        acc += be_n[p, i, m] * dF[p, j, m]
                    G[i, j] = acc
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for m in range(3):
                        acc += dF[p, i, m] * G[m, j]
                    b[i, j] = acc
            for i in range(3):
                for j in range(i + 1, 3):
                    b[i, j] = b[j, i] = 0.5 * (b[i, j] + b[j, i])
            for i in range(3):
                for j in range(i, 3):
                    ok = ok and math.isfinite(b[i, j])
            # An SPD matrix has a positive diagonal; also the scale for Jacobi must be > 0.
            bmax = max(b[0, 0], b[1, 1], b[2, 2])
            ok = ok and min(b[0, 0], b[1, 1], b[2, 2]) > 0.0
        if ok:
            # Scale by a power of two (exact) to O(1) entries for the eigen-solver.
            e = math.frexp(bmax)[1]
            down, up = math.ldexp(1.0, -e), math.ldexp(1.0, e)
            l0, l1, l2 = _eigh3(
                b[0, 0] * down,
                b[1, 1] * down,
                b[2, 2] * down,
                b[0, 1] * down,
                b[0, 2] * down,
                b[1, 2] * down,
                N,
            )
            lam[0], lam[1], lam[2] = l0 * up, l1 * up, l2 * up
            ok = min(lam[0], lam[1], lam[2]) > 0.0  # not SPD to round-off
        if not ok:
            # Inverted, non-finite or non-SPD: NaN everywhere, never plastic.
            for i in range(3):
                for j in range(3):
                    tau[p, i, j] = nan
                    be[p, i, j] = nan
            eps_p[p] = nan
            plastic[p] = False
            if tangent:
                for ij in range(9):
                    for kl in range(9):
                        dtau[p, ij, kl] = nan
            continue

        # Elastic predictor in principal trial log strains, radial return of the deviator.
        e0, e1, e2 = 0.5 * math.log(lam[0]), 0.5 * math.log(lam[1]), 0.5 * math.log(lam[2])
        tr = e0 + e1 + e2
        mean = tr / 3.0
        s_tr[0], s_tr[1], s_tr[2] = (
            2.0 * mu * (e0 - mean),
            2.0 * mu * (e1 - mean),
            2.0 * mu * (e2 - mean),
        )
        rho_tr = math.sqrt(s_tr[0] * s_tr[0] + s_tr[1] * s_tr[1] + s_tr[2] * s_tr[2])
        yielded = rho_tr > rho_lim
        plastic[p] = yielded
        if yielded:
            c = rho_yp / rho_tr
            dgamma = (rho_tr - rho_yp) / (2.0 * mu)
            inv_rho = 1.0 / rho_tr
        else:
            c = 1.0
            dgamma = 0.0
            inv_rho = 0.0  # n̂ = 0 on elastic points
        n0, n1, n2 = s_tr[0] * inv_rho, s_tr[1] * inv_rho, s_tr[2] * inv_rho
        for a in range(3):
            tau_a[a] = K * tr + c * s_tr[a]
        for i in range(3):
            for j in range(i, 3):
                acc = 0.0
                for a in range(3):
                    acc += N[i, a] * tau_a[a] * N[j, a]
                tau[p, i, j] = tau[p, j, i] = acc
        if yielded:
            x0 = math.exp(2.0 * (e0 - dgamma * n0))
            x1 = math.exp(2.0 * (e1 - dgamma * n1))
            x2 = math.exp(2.0 * (e2 - dgamma * n2))
            for i in range(3):
                for j in range(i, 3):
                    be[p, i, j] = be[p, j, i] = (
                        N[i, 0] * x0 * N[j, 0] + N[i, 1] * x1 * N[j, 1] + N[i, 2] * x2 * N[j, 2]
                    )
        else:
            for i in range(3):
                for j in range(3):
                    be[p, i, j] = b[i, j]
        eps_p[p] = eps_p_n[p] + dgamma
        if not tangent:
            continue

        # Consistent tangent in the trial eigenbasis (see materials._tangent_numpy): for
        # dΔF = e_k ⊗ e_l, db̃_ab = N_ka H_lb + N_kb H_la with H = G N; off the diagonal
        # dτ̃_ab = μ c L_ab db̃_ab, on it dτ̃_aa = Σ_c C_ac dε̃_cc with
        # dε̃_cc = db̃_cc / (2 λ_c) = N_kc H_lc / λ_c.
        for l in range(3):
            for a in range(3):
                acc = 0.0
                for m in range(3):
                    acc += G[l, m] * N[m, a]
                H[l, a] = acc
                Hs[l, a] = acc / lam[a]
        A01 = mu * c * _dlog(lam[0], lam[1], 2.0 * e0, 2.0 * e1)
        A02 = mu * c * _dlog(lam[0], lam[2], 2.0 * e0, 2.0 * e2)
        A12 = mu * c * _dlog(lam[1], lam[2], 2.0 * e1, 2.0 * e2)
        nn = (n0, n1, n2)
        for a in range(3):
            for d in range(3):
                C[a, d] = K + 2.0 * mu * c * ((1.0 if a == d else 0.0) - 1.0 / 3.0 - nn[a] * nn[d])
        # dτ_ij = N_ia N_jb dτ̃_ab over the 6 independent components of each side: a 6 × 6
        # matrix W applied to the 6 × 9 matrix T of dτ̃_ab per (k, l), instead of the dense
        # 9 × 9 product; each output row is then 9 contiguous (k, l) entries.
        for m in range(6):
            i, j = vi[m], vj[m]
            for q in range(6):
                a, d = vi[q], vj[q]
                if a == d:
                    W[m, q] = N[i, a] * N[j, a]
                else:
                    W[m, q] = N[i, a] * N[j, d] + N[i, d] * N[j, a]
        for k in range(3):
            for l in range(3):
                kl = 3 * k + l
                # dε̃_cc, then dτ̃_ab.
                d0 = N[k, 0] * Hs[l, 0]
                d1 = N[k, 1] * Hs[l, 1]
                d2 = N[k, 2] * Hs[l, 2]
                T[0, kl] = C[0, 0] * d0 + C[0, 1] * d1 + C[0, 2] * d2
                T[1, kl] = C[1, 0] * d0 + C[1, 1] * d1 + C[1, 2] * d2
                T[2, kl] = C[2, 0] * d0 + C[2, 1] * d1 + C[2, 2] * d2
                T[3, kl] = A01 * (N[k, 0] * H[l, 1] + N[k, 1] * H[l, 0])
                T[4, kl] = A02 * (N[k, 0] * H[l, 2] + N[k, 2] * H[l, 0])
                T[5, kl] = A12 * (N[k, 1] * H[l, 2] + N[k, 2] * H[l, 1])
        for m in range(6):
            row, col = 3 * vi[m] + vj[m], 3 * vj[m] + vi[m]
            for kl in range(9):
                val = (
                    W[m, 0] * T[0, kl]
                    + W[m, 1] * T[1, kl]
                    + W[m, 2] * T[2, kl]
                    + W[m, 3] * T[3, kl]
                    + W[m, 4] * T[4, kl]
                    + W[m, 5] * T[5, kl]
                )
                dtau[p, row, kl] = val
                dtau[p, col, kl] = val


def hencky_von_mises_return_map(
    dF: np.ndarray,
    be_n: np.ndarray,
    eps_p_n: np.ndarray,
    mu: float,
    K: float,
    rho_y: float | np.ndarray,
    tangent: bool,
    out: dict | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """Hencky–von Mises return map and consistent tangent of ``n`` particles.

    Semantics of :meth:`fenicsx_mpm.materials.HenckyVonMises.update`, whose shape checks the
    caller has done. Inputs of any float layout are accepted and never written to; the
    kernel is compiled once per process, for one signature.

    Args:
        dF: Incremental deformation gradients ΔF, ``shape=(n, 3, 3)``.
        be_n: Elastic left Cauchy–Green tensors at the start of the step, ``shape=(n, 3, 3)``.
        eps_p_n: Accumulated plastic multipliers at the start of the step, ``shape=(n,)``.
        mu: Shear modulus μ.
        K: Bulk modulus K.
        rho_y: Yield strength ρ_y (``inf``: never yields), one for all or one per particle
            (``shape=(n,)``).
        tangent: Whether to compute ``dtau_ddF``.
        out: Arrays to write into instead of allocating (``tau``, ``be``, ``eps_p``,
            ``dtau_ddF``, ``plastic``, C-contiguous, of the output shapes): a solver that
            evaluates the same particles many times saves the page faults of fresh memory.

    Returns:
        ``(tau, be, eps_p, dtau_ddF, plastic)`` as in
        :class:`fenicsx_mpm.materials.ConstitutiveUpdate`; ``dtau_ddF`` is ``None`` when
        ``tangent`` is false.
    """
    # C-contiguous, aligned and writeable float64 (copies only when needed): numba types
    # read-only or unaligned arrays differently, and each type would compile anew.
    dF = np.require(dF, dtype=np.float64, requirements="CAW")
    be_n = np.require(be_n, dtype=np.float64, requirements="CAW")
    eps_p_n = np.require(eps_p_n, dtype=np.float64, requirements="CAW")
    n = dF.shape[0]
    rho = np.require(np.broadcast_to(np.asarray(rho_y, dtype=np.float64), (n,)),
                     requirements="CAW")  # fmt: skip
    if out is not None:
        tau, be, eps_p, plastic = out["tau"], out["be"], out["eps_p"], out["plastic"]
        dtau = out["dtau_ddF"] if tangent else np.empty((0, 3, 3, 3, 3))
    else:
        tau = np.empty((n, 3, 3))
        be = np.empty((n, 3, 3))
        eps_p = np.empty(n)
        plastic = np.empty(n, dtype=np.bool_)
        # Same array type with or without the tangent: one compiled specialisation.
        dtau = np.empty((n if tangent else 0, 3, 3, 3, 3))
    # The kernel sees ∂τ_ij/∂ΔF_kl as (n, 9, 9): row 3i + j, column 3k + l.
    _kernel(
        dF,
        be_n,
        eps_p_n,
        float(mu),
        float(K),
        rho,
        bool(tangent),
        tau,
        be,
        eps_p,
        dtau.reshape(-1, 9, 9),
        plastic,
    )
    return tau, be, eps_p, (dtau if tangent else None), plastic
