"""The numba tangent kernel against FFCx's compilation of the same UFL form.

``fenicsx_mpm.tangent_kernel`` computes ∫ G : Â : H dx₀ child by child from the 4 nodes of
each child; FFCx compiles the form from UFL over the whole 10-node parent. On a distorted
mesh with a general (unsymmetric) modulus at every child, and on a subset of the cells,
the two matrices must agree to round-off; the Taylor tests of ``test_problem.py`` check the
tangent against the residual as well.
"""

from mpi4py import MPI

import numpy as np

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


def test_tangent_kernel_equals_the_ffcx_form():
    msh = _distorted_box()
    forms = create_step_forms(msh, fbar=True)
    # A modulus that differs at every child and in every component (no symmetry), from the
    # global DOF index so that it is the same field on any number of ranks.
    imap = forms.A.function_space.dofmap.index_map
    n_local = imap.size_local + imap.num_ghosts
    global_dof = imap.local_to_global(np.arange(n_local, dtype=np.int32))
    comp = np.arange(81)
    values = np.sin(1.3 * global_dof[:, None] + 0.7 * comp[None, :]) + (comp == 0)
    forms.A.x.array[:] = values.ravel()
    num_cells = msh.topology.index_map(3).size_local
    for cells in (np.arange(num_cells), np.arange(0, num_cells, 3)):  # all, and a subset
        ours = _assembled(forms.create("tangent", cells))
        ffcx = _assembled(forms.create("tangent", cells, ffcx=True))
        scale = ffcx.norm()
        assert scale > 1.0
        ffcx.axpy(-1.0, ours)
        assert ffcx.norm() < 1e-13 * scale
        ours.destroy()
        ffcx.destroy()
