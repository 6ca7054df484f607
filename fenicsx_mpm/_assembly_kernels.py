"""Compiled loops of the per-step assembly: particle sums per child, per-child moduli.

Both are short loops over particles or children with tiny dense algebra per item, where
numpy pays more for temporaries and per-segment overhead than for the arithmetic. numba
compiles them once per machine (``cache=True``) from plain Python, needs no C compiler at
run time and installs from PyPI as a wheel.
"""

import numpy as np
from numba import njit

__all__ = ["moduli", "segment_sums"]


@njit(cache=True, nogil=True)
def segment_sums(
    values: np.ndarray, weights: np.ndarray, starts: np.ndarray, rows: np.ndarray, out: np.ndarray
) -> None:
    """``out[rows[s]] = Σ_{i in segment s} weights[i] · values[i]`` over sorted segments.

    Args:
        values: ``shape=(n, k)``, rows grouped by segment.
        weights: ``shape=(n,)``.
        starts: First row of each segment, increasing, ``shape=(m,)``.
        rows: Output row of each segment, ``shape=(m,)``.
        out: Its rows ``rows`` are overwritten, the others left as they are,
            ``shape=(num_rows, k)``.
    """
    n, k = values.shape
    m = starts.size
    for s in range(m):
        end = starts[s + 1] if s + 1 < m else n
        r = rows[s]
        for j in range(k):
            out[r, j] = 0.0
        for i in range(starts[s], end):
            w = weights[i]
            for j in range(k):
                out[r, j] += w * values[i, j]


@njit(cache=True, nogil=True)
def moduli(
    A: np.ndarray,
    Pg: np.ndarray,
    dF: np.ndarray,
    M: np.ndarray,
    P: np.ndarray,
    ratio: np.ndarray,
    fbar: bool,
    out: np.ndarray,
) -> None:
    """Per-child tangent moduli Â_ikml = ∂P_ik/∂H_ml of the finite-strain forms.

    Â = Σ_j M_kj (A L)_ij,ml − M_km P_il with L = ∂ΔF̄/∂H: δ_am Fg⁻¹_lb for F, and
    r (δ_am Fg⁻¹_lb − ⅓ ΔF_ab M_lm) for F̄ at fixed ΔJ̄ (see
    :meth:`fenicsx_mpm.step_assembly.StepSystem._moduli`).

    Args:
        A: Return-map tangent densities ``[ij, ab]``, ``shape=(n, 9, 9)``.
        Pg: Fg⁻¹, ``shape=(n, 3, 3)``.
        dF: ΔF, ``shape=(n, 3, 3)``.
        M: Fg⁻¹ ΔF⁻¹, ``shape=(n, 3, 3)``.
        P: Force densities S Mᵀ, ``shape=(n, 3, 3)``.
        ratio: (ΔJ̄/ΔJ)^{1/3} (read only for F̄), ``shape=(n,)``.
        fbar: Whether ΔF̄ is the F̄-patch modification.
        out: Filled with Â, ``shape=(n, 3, 3, 3, 3)``.
    """
    n = A.shape[0]
    L = np.empty((9, 9))
    AL = np.empty((9, 9))
    for e in range(n):
        for a in range(3):
            for b in range(3):
                for m in range(3):
                    for l in range(3):
                        v = Pg[e, l, b] if a == m else 0.0
                        if fbar:
                            v = ratio[e] * (v - dF[e, a, b] * M[e, l, m] / 3.0)
                        L[a * 3 + b, m * 3 + l] = v
        for p in range(9):
            for q in range(9):
                s = 0.0
                for r in range(9):
                    s += A[e, p, r] * L[r, q]
                AL[p, q] = s
        for i in range(3):
            for k in range(3):
                for m in range(3):
                    for l in range(3):
                        s = -M[e, k, m] * P[e, i, l]
                        for j in range(3):
                            s += M[e, k, j] * AL[i * 3 + j, m * 3 + l]
                        out[e, i, k, m, l] = s
