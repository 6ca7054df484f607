"""The tangent's element kernel, compiled with numba: ∫ G : Â : H dx₀ child by child.

The UFL tangent (:func:`fenicsx_mpm.forms.create_step_forms`, ``"tangent"``) is compiled by
FFCx for the whole 10-node parent: at each of the 8 child points it contracts the
81-component modulus with all 30 basis gradients of the parent, though only the 4 nodes of
the child have a non-zero gradient there. This kernel computes the same element matrix
from those 4 nodes alone (12 × 12 entries per child instead of 30 × 30), which is the
largest single cost of a Newton iteration on these meshes. For F̄ it adds the condensed
patch term C D⁻¹ B in the same pass: θ is constant on each parent, so the term is a
rank-one 30 × 30 block per parent, and no separate matrices or product are needed.

It is a UFCx ``tabulate_tensor`` (a numba ``cfunc``), handed to DOLFINx as a custom
integral, so DOLFINx still packs the coefficient, gathers the geometry and inserts into
the PETSc matrix. ``tests/test_tangent_kernel.py`` checks its matrix against FFCx's forms
(K, and C D⁻¹ B formed with PETSc).
"""

import numba
import numpy as np

import basix
import dolfinx.fem
from ffcx.codegeneration.utils import numba_ufcx_kernel_signature

from fenicsx_mpm.subdivision import child_quadrature

__all__ = ["tangent_form"]


def _child_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per child point: its 4 nodes, their reference gradients and the point's weight.

    From basix's own iso element, so the node order is the space's: nodes ``(8, 4)``,
    gradients ``(8, 4, 3)``, weights ``(8,)``.
    """
    pts, wts = child_quadrature()
    iso = basix.create_element(basix.ElementFamily.iso, basix.CellType.tetrahedron, 1)
    grads = np.moveaxis(iso.tabulate(1, pts)[1:, :, :, 0], 0, -1)  # (8, 10, 3)
    nodes = np.array([np.flatnonzero(np.abs(g).sum(axis=1) > 1e-12) for g in grads])
    if nodes.shape != (8, 4):
        raise RuntimeError("the iso element should have 4 nodes per child")
    return nodes.astype(np.int64), np.take_along_axis(grads, nodes[:, :, None], 1), wts


_NODES, _DPHI, _WEIGHTS = _child_tables()


@numba.njit(cache=True, inline="always")
def _gradients(x, g_all):
    """|det J| of the affine parent, and ∇₀φ of each child's 4 nodes into ``g_all``."""
    J = np.empty((3, 3))
    for r in range(3):
        for c in range(3):
            J[r, c] = x[c + 1, r] - x[0, r]
    det = (
        J[0, 0] * (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1])
        - J[0, 1] * (J[1, 0] * J[2, 2] - J[1, 2] * J[2, 0])
        + J[0, 2] * (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0])
    )
    K = np.empty((3, 3))  # J⁻¹
    K[0, 0] = (J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1]) / det
    K[0, 1] = (J[0, 2] * J[2, 1] - J[0, 1] * J[2, 2]) / det
    K[0, 2] = (J[0, 1] * J[1, 2] - J[0, 2] * J[1, 1]) / det
    K[1, 0] = (J[1, 2] * J[2, 0] - J[1, 0] * J[2, 2]) / det
    K[1, 1] = (J[0, 0] * J[2, 2] - J[0, 2] * J[2, 0]) / det
    K[1, 2] = (J[0, 2] * J[1, 0] - J[0, 0] * J[1, 2]) / det
    K[2, 0] = (J[1, 0] * J[2, 1] - J[1, 1] * J[2, 0]) / det
    K[2, 1] = (J[0, 1] * J[2, 0] - J[0, 0] * J[2, 1]) / det
    K[2, 2] = (J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]) / det
    for q in range(8):
        for n in range(4):
            for j in range(3):
                g_all[q, n, j] = (
                    _DPHI[q, n, 0] * K[0, j] + _DPHI[q, n, 1] * K[1, j] + _DPHI[q, n, 2] * K[2, j]
                )
    return abs(det)


@numba.njit(cache=True, inline="always")
def _add_local_tangent(Ae, moduli, g_all, det):
    """Ae += Σ_children ∫ G : Â : H over each child's 4 nodes."""
    t = np.empty((3, 3))
    for q in range(8):
        g = g_all[q]
        wq = _WEIGHTS[q] * det
        Aq = moduli[q]
        for b in range(4):
            col0 = 3 * _NODES[q, b]
            for k in range(3):
                # t_ij = Σ_l Â_ijkl ∂φ_b/∂x_l, then the row (a, i) is Σ_j t_ij ∂φ_a/∂x_j.
                for i in range(3):
                    for j in range(3):
                        t[i, j] = wq * (
                            Aq[i, j, k, 0] * g[b, 0]
                            + Aq[i, j, k, 1] * g[b, 1]
                            + Aq[i, j, k, 2] * g[b, 2]
                        )
                for a in range(4):
                    row0 = 3 * _NODES[q, a]
                    for i in range(3):
                        Ae[row0 + i, col0 + k] += (
                            t[i, 0] * g[a, 0] + t[i, 1] * g[a, 1] + t[i, 2] * g[a, 2]
                        )


@numba.cfunc(numba_ufcx_kernel_signature(np.float64, np.float64), nopython=True, cache=True)
def _tangent_kernel(A_, w_, c_, coords_, local_index, permutation, data):
    Ae = numba.carray(A_, (30, 30))
    moduli = numba.carray(w_, (8, 3, 3, 3, 3))
    x = numba.carray(coords_, (4, 3))  # the parent's vertices come first in any geometry
    g_all = np.empty((8, 4, 3))
    det = _gradients(x, g_all)
    Ae[:, :] = 0.0
    _add_local_tangent(Ae, moduli, g_all, det)


@numba.cfunc(numba_ufcx_kernel_signature(np.float64, np.float64), nopython=True, cache=True)
def _fbar_tangent_kernel(A_, w_, c_, coords_, local_index, permutation, data):
    # Coefficients packed in order: Â (8 × 81), c (8 × 9), β (8 × 9), w (8).
    Ae = numba.carray(A_, (30, 30))
    w = numba.carray(w_, (800,))
    moduli = w[:648].reshape((8, 3, 3, 3, 3))
    coupling = w[648:720].reshape((8, 3, 3))
    beta = w[720:792].reshape((8, 3, 3))
    weight = w[792:]
    x = numba.carray(coords_, (4, 3))
    g_all = np.empty((8, 4, 3))
    det = _gradients(x, g_all)
    Ae[:, :] = 0.0
    _add_local_tangent(Ae, moduli, g_all, det)
    # The F̄ condensation C D⁻¹ B is local to the parent (θ is its DG0 function):
    # C_e = ∫ c : G, B_e = ∫ β : H, D_e = ∫ w.
    Ce = np.zeros(30)
    Be = np.zeros(30)
    De = 0.0
    for q in range(8):
        g = g_all[q]
        wq = _WEIGHTS[q] * det
        De += wq * weight[q]
        for a in range(4):
            row0 = 3 * _NODES[q, a]
            for i in range(3):
                Ce[row0 + i] += wq * (
                    coupling[q, i, 0] * g[a, 0]
                    + coupling[q, i, 1] * g[a, 1]
                    + coupling[q, i, 2] * g[a, 2]
                )
                Be[row0 + i] += wq * (
                    beta[q, i, 0] * g[a, 0] + beta[q, i, 1] * g[a, 1] + beta[q, i, 2] * g[a, 2]
                )
    if De != 0.0:  # a parent holding no particle volume has no patch
        for r in range(30):
            cr = Ce[r] / De
            for s in range(30):
                Ae[r, s] += cr * Be[s]


def tangent_form(
    V: dolfinx.fem.FunctionSpace,
    A: dolfinx.fem.Function,
    cells: np.ndarray,
    fbar: tuple[dolfinx.fem.Function, dolfinx.fem.Function, dolfinx.fem.Function] | None = None,
) -> dolfinx.fem.Form:
    """The bilinear form ∫ G : A : H dx₀ over ``cells`` of the vector P1-iso-P2 space ``V``.

    Args:
        V: The displacement space (:func:`fenicsx_mpm.forms.displacement_space`).
        A: The per-child moduli, a quadrature function with one 3×3×3×3 value at each
            child centroid (:func:`fenicsx_mpm.subdivision.child_quadrature`).
        cells: Local cells to integrate over.
        fbar: The F̄ densities ``(c, β, w)`` (3×3, 3×3 and scalar quadrature functions):
            the form is then the condensed F̄ tangent K + C D⁻¹ B, with C = ∫ c : G θ,
            B = ∫ β : H θ and D = ∫ w θ on the parents' DG0 space θ (each term local to
            its parent).
    """
    msh = V.mesh
    kernel = _tangent_kernel if fbar is None else _fbar_tangent_kernel
    coefficients = [A] if fbar is None else [A, *fbar]
    integrals = {
        dolfinx.fem.IntegralType.cell: [
            (
                0,
                kernel.address,
                np.asarray(cells, dtype=np.int32),
                np.arange(len(coefficients), dtype=np.int8),
            )
        ]
    }
    cpp_form = dolfinx.fem.form_cpp_class(np.float64)(
        [V._cpp_object, V._cpp_object],
        integrals,
        [f._cpp_object for f in coefficients],
        [],
        False,
        [],
        msh._cpp_object,
    )
    return dolfinx.fem.Form(cpp_form)
