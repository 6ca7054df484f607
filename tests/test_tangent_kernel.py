"""The numba tangent kernel against FFCx's compilation of the same UFL form.

``fenicsx_mpm.tangent_kernel`` computes ∫ G : Â : H dx₀ child by child from the 4 nodes of
each child; FFCx compiles the form from UFL over the whole 10-node parent. On a distorted
mesh with a general (unsymmetric) modulus at every child, and on a subset of the cells,
the two matrices must agree to round-off, and for F̄ the kernel's condensed patch term
must equal C D⁻¹ B formed from FFCx's C, B and D with PETSc's product. The Taylor tests
of ``test_problem.py`` check the tangent against the residual as well.
"""

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest

import dolfinx
import dolfinx.fem.petsc

from fenicsx_mpm.forms import create_step_forms


def _distorted_box(n=3, edge=2.0, distort=0.2):
    msh = dolfinx.mesh.create_box(
        MPI.COMM_WORLD, [[0, 0, 0], [edge] * 3], [n] * 3, dolfinx.mesh.CellType.tetrahedron
    )
    x = msh.geometry.x
    interior = np.all((x > 1e-12) & (x < edge - 1e-12), axis=1)
    shift = distort * edge / n * np.sin(7.0 * x[:, [1, 2, 0]] + 3.0 * x[:, [2, 0, 1]])
    x[interior] += shift[interior]
    return msh


def _assembled(form):
    K = dolfinx.fem.petsc.create_matrix(form)
    K.zeroEntries()
    dolfinx.fem.petsc.assemble_matrix(K, form)
    K.assemble()
    return K


def _field(f, scale, shift=0.0):
    """A value that differs at every point and component, from the global DOF index (the
    same field on any number of ranks)."""
    imap, bs = f.function_space.dofmap.index_map, f.function_space.dofmap.index_map_bs
    n_local = imap.size_local + imap.num_ghosts
    dof = imap.local_to_global(np.arange(n_local, dtype=np.int32)).astype(float)
    comp = np.arange(bs)
    f.x.array[:] = (np.sin(scale * dof[:, None] + 0.7 * comp[None, :]) + shift).ravel()


@pytest.mark.parametrize("fbar", [False, True])
def test_tangent_kernel_equals_the_ffcx_forms(fbar):
    msh = _distorted_box()
    forms = create_step_forms(msh, fbar=fbar)
    # Moduli without any symmetry; positive patch weights except at a few points, so some
    # parents have less weight than others (and the DG0 inverse is not uniform).
    _field(forms.A, 1.3)
    _field(forms.c, 0.9)
    _field(forms.beta, 0.4)
    _field(forms.w, 2.1, shift=1.5)
    num_cells = msh.topology.index_map(3).size_local
    for cells in (np.arange(num_cells), np.arange(0, num_cells, 3)):  # all, and a subset
        ours = _assembled(forms.create("tangent", cells))
        ffcx = _assembled(forms.create("tangent", cells, ffcx=True))
        if fbar:  # K + C D⁻¹ B with PETSc's matrix product
            C = _assembled(forms.create("coupling", cells))
            B = _assembled(forms.create("patch_gradient", cells))
            D = dolfinx.fem.petsc.assemble_vector(forms.create("patch_weight", cells))
            D.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
            with D.localForm() as d:
                d.array[:] = np.divide(1.0, d.array, out=np.zeros_like(d.array), where=d.array != 0)
            C.diagonalScale(R=D)
            CDB = C.matMult(B)
            assert CDB.norm() > 0.1 * ffcx.norm()  # the condensed term matters
            ffcx.axpy(1.0, CDB, structure=PETSc.Mat.Structure.SUBSET_NONZERO_PATTERN)
            for obj in (C, B, D, CDB):
                obj.destroy()
        scale = ffcx.norm()
        assert scale > 1.0
        ffcx.axpy(-1.0, ours)
        assert ffcx.norm() < 1e-13 * scale
        ours.destroy()
        ffcx.destroy()
