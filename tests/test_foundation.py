"""The machinery the solver stands on: P1-iso-P2 space, custom per-child quadrature."""

from mpi4py import MPI

import numpy as np
import pytest

import basix
import basix.ufl
import dolfinx
import dolfinx.fem.petsc
import ufl

import fenicsx_mpm
from fenicsx_mpm.subdivision import CHILD_NODES, REFERENCE_NODES, child_quadrature


def test_version_and_exports():
    assert isinstance(fenicsx_mpm.__version__, str)
    assert fenicsx_mpm.__all__ == sorted(fenicsx_mpm.__all__)


def _children_brute_force(msh):
    """Vertex coordinates of every child of every local parent cell, from first principles."""
    x = msh.geometry.x
    geo = msh.geometry.dofmaps[0]
    ncells = msh.topology.index_map(3).size_local
    verts = x[geo[:ncells]]  # (nc, 4, 3): geometry is affine P1
    bary = np.hstack([1.0 - REFERENCE_NODES.sum(axis=1, keepdims=True), REFERENCE_NODES])
    nodes = np.einsum("ka,cad->ckd", bary, verts)  # (nc, 10, 3)
    return nodes[:, CHILD_NODES, :]  # (nc, 8, 4, 3)


def test_child_subdivision_matches_basix_rule():
    pts, wts = child_quadrature()
    centroids = REFERENCE_NODES[CHILD_NODES].mean(axis=1)
    np.testing.assert_allclose(centroids, pts, atol=1e-15)
    np.testing.assert_allclose(wts, np.full(8, 1.0 / 48.0), rtol=1e-14)
    vols = [
        np.linalg.det((REFERENCE_NODES[c][1:] - REFERENCE_NODES[c][0]).T) / 6 for c in CHILD_NODES
    ]
    np.testing.assert_allclose(vols, 1.0 / 48.0, rtol=1e-13)


@pytest.mark.parametrize("n", [2, 3])
def test_iso_energy_with_custom_rule_equals_brute_force(n):
    """∫|∇u_h|² for the iso interpolant of u = (x², yz, 0) equals a numpy sum over children."""
    msh = dolfinx.mesh.create_unit_cube(MPI.COMM_WORLD, n, n, n, dolfinx.mesh.CellType.tetrahedron)
    V = dolfinx.fem.functionspace(
        msh, basix.ufl.element(basix.ElementFamily.iso, "tetrahedron", 1, shape=(3,))
    )
    u = dolfinx.fem.Function(V)

    def field(x):
        return np.vstack([x[0] ** 2, x[1] * x[2], np.zeros_like(x[0])])

    u.interpolate(field)
    pts, wts = child_quadrature()
    dx = ufl.dx(
        metadata={"quadrature_rule": "custom", "quadrature_points": pts, "quadrature_weights": wts}
    )
    energy = dolfinx.fem.form(ufl.inner(ufl.grad(u), ufl.grad(u)) * dx)
    value = msh.comm.allreduce(dolfinx.fem.assemble_scalar(energy), op=MPI.SUM)

    # Independent: the same piecewise-linear interpolant built child by child in numpy.
    ch = _children_brute_force(msh)  # (nc, 8, 4, 3)
    vals = np.stack(field(ch.reshape(-1, 3).T), axis=1).reshape(*ch.shape[:3], 3)
    edges = ch[:, :, 1:, :] - ch[:, :, :1, :]  # (nc, 8, 3, 3): rows are edge vectors
    dvals = vals[:, :, 1:, :] - vals[:, :, :1, :]  # (nc, 8, 3, 3)
    grad = np.linalg.solve(edges, dvals)  # ∇u (row: d/dx_i) per child
    vol = np.abs(np.linalg.det(edges)) / 6.0
    expected = msh.comm.allreduce(float(np.sum(vol * np.sum(grad**2, axis=(2, 3)))), op=MPI.SUM)
    assert value == pytest.approx(expected, rel=1e-12)

    # The pitfall the custom rule avoids: FFCx's default rule for this element is not exact.
    default = dolfinx.fem.form(ufl.inner(ufl.grad(u), ufl.grad(u)) * ufl.dx)
    wrong = msh.comm.allreduce(dolfinx.fem.assemble_scalar(default), op=MPI.SUM)
    assert abs(wrong - expected) > 1e-6 * expected


def test_locate_child_is_deterministic_on_shared_faces():
    from fenicsx_mpm.subdivision import child_barycentric, locate_child

    rng = np.random.default_rng(3)
    xi = rng.dirichlet(np.ones(4), size=2000)[:, 1:]
    children = locate_child(xi)
    lam = child_barycentric(xi)[np.arange(xi.shape[0]), children]
    assert np.all(lam >= -1e-12)  # the child returned contains the point
    # Points on the octahedron's diagonal lie on faces of several inner children: the
    # answer is the lowest of them, whatever the round-off.
    centroid = np.full((1, 3), 0.25)
    for eps in [0.0, 1e-15, -1e-15, 3e-14]:
        assert locate_child(centroid + eps)[0] == locate_child(centroid)[0]
    inside = np.flatnonzero(child_barycentric(centroid)[0].min(axis=1) > -1e-12)
    assert locate_child(centroid)[0] == inside.min()
