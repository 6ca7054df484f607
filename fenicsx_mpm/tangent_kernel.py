"""The tangent's element kernel, compiled with numba: ∫ G : Â : H dx₀ child by child.

The UFL tangent (:func:`fenicsx_mpm.forms.create_step_forms`, ``"tangent"``) is compiled by
FFCx for the whole 10-node parent: at each of the 8 child points it contracts the
81-component modulus with all 30 basis gradients of the parent, though only the 4 nodes of
the child have a non-zero gradient there. This kernel computes the same element matrix
from those 4 nodes alone (12 × 12 entries per child instead of 30 × 30), which is the
largest single cost of a Newton iteration on these meshes.

It is a UFCx ``tabulate_tensor`` (a numba ``cfunc``), handed to DOLFINx as a custom
integral, so DOLFINx still packs the coefficient, gathers the geometry and inserts into
the PETSc matrix. ``tests/test_problem.py`` checks its matrix against the FFCx form's.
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


@numba.cfunc(numba_ufcx_kernel_signature(np.float64, np.float64), nopython=True, cache=True)
def _tangent_kernel(A_, w_, c_, coords_, local_index, permutation, data):
    Ae = numba.carray(A_, (30, 30))
    moduli = numba.carray(w_, (8, 3, 3, 3, 3))
    x = numba.carray(coords_, (4, 3))  # the parent's vertices come first in any geometry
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
    Ae[:, :] = 0.0
    g = np.empty((4, 3))  # ∇₀φ of the child's 4 nodes
    t = np.empty((3, 3))
    for q in range(8):
        for n in range(4):
            for j in range(3):
                g[n, j] = (
                    _DPHI[q, n, 0] * K[0, j] + _DPHI[q, n, 1] * K[1, j] + _DPHI[q, n, 2] * K[2, j]
                )
        wq = _WEIGHTS[q] * abs(det)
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


def tangent_form(
    V: dolfinx.fem.FunctionSpace, A: dolfinx.fem.Function, cells: np.ndarray
) -> dolfinx.fem.Form:
    """The bilinear form ∫ G : A : H dx₀ over ``cells`` of the vector P1-iso-P2 space ``V``.

    Args:
        V: The displacement space (:func:`fenicsx_mpm.forms.displacement_space`).
        A: The per-child moduli, a quadrature function with one 3×3×3×3 value at each
            child centroid (:func:`fenicsx_mpm.subdivision.child_quadrature`).
        cells: Local cells to integrate over.
    """
    msh = V.mesh
    integrals = {
        dolfinx.fem.IntegralType.cell: [
            (
                0,
                _tangent_kernel.address,
                np.asarray(cells, dtype=np.int32),
                np.array([0], dtype=np.int8),
            )
        ]
    }
    cpp_form = dolfinx.fem.form_cpp_class(np.float64)(
        [V._cpp_object, V._cpp_object], integrals, [A._cpp_object], [], False, [], msh._cpp_object
    )
    return dolfinx.fem.Form(cpp_form)
