"""A structured tetrahedral annulus about the z axis, for the moving-structure tests.

Radial node layers graded towards the inner wall (a geometric series from a first layer
of ``first`` thickness), ``n_theta`` periodic sectors and ``n_z`` layers in z; each hex
(r, θ, z) is split into the 6 tetrahedra of its main diagonal (Kuhn), which is conforming
across neighbours and across the periodic seam, since every face is split along the
diagonal between its corners of lowest and highest local index.
"""

from itertools import permutations

from mpi4py import MPI

import numpy as np
from scipy.optimize import brentq

import basix.ufl
import dolfinx.mesh

INNER, OUTER, TOP, BOTTOM = 1, 2, 3, 4


def graded_radii(a: float, b: float, n: int, first: float) -> np.ndarray:
    """``n + 1`` radii from ``a`` to ``b``, the layers growing geometrically from ``first``."""
    if n * first >= b - a:
        return np.linspace(a, b, n + 1)
    q = brentq(lambda q: first * (q**n - 1.0) / (q - 1.0) - (b - a), 1.0 + 1e-9, 100.0)
    r = a + first * (q ** np.arange(n + 1) - 1.0) / (q - 1.0)
    r[-1] = b
    return r


def annulus_points_cells(
    a: float, b: float, height: float, n_r: int, n_theta: int, n_z: int, first: float
) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``shape=(num, 3)`` and positively oriented tetrahedra ``shape=(6 n, 4)``."""
    r = graded_radii(a, b, n_r, first)
    theta = 2.0 * np.pi * np.arange(n_theta) / n_theta
    z = np.linspace(0.0, height, n_z + 1)
    R, T, Z = np.meshgrid(r, theta, z, indexing="ij")
    x = np.stack([R * np.cos(T), R * np.sin(T), Z], axis=-1).reshape(-1, 3)

    def vid(i, j, k):
        return (i * n_theta + j % n_theta) * (n_z + 1) + k

    i, j, k = np.meshgrid(np.arange(n_r), np.arange(n_theta), np.arange(n_z), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()
    cells = []
    for perm in permutations(range(3)):
        corner = np.zeros((3, i.size), dtype=np.int64)
        verts = [vid(i, j, k)]
        for axis in perm:
            corner[axis] += 1
            verts.append(vid(i + corner[0], j + corner[1], k + corner[2]))
        cells.append(np.stack(verts, axis=1))
    cells = np.concatenate(cells)
    v = x[cells]
    det = np.linalg.det(v[:, 1:] - v[:, :1])
    cells[det < 0] = cells[det < 0][:, [0, 2, 1, 3]]
    return x, cells


def create_annulus(
    comm: MPI.Comm,
    *,
    a: float = 1.0,
    b: float = 3.0,
    height: float = 1.0,
    n_r: int = 8,
    n_theta: int = 32,
    n_z: int = 2,
    first: float = 0.005,
):
    """The annulus ``a ≤ r ≤ b, 0 ≤ z ≤ height`` as a DOLFINx mesh, and its facet tags.

    Returns:
        The mesh and facet tags :data:`INNER`, :data:`OUTER`, :data:`TOP`, :data:`BOTTOM`
        (the inner wall is the polygon through the vertices at ``r = a``).
    """
    if comm.rank == 0:
        x, cells = annulus_points_cells(a, b, height, n_r, n_theta, n_z, first)
    else:
        x, cells = np.zeros((0, 3)), np.zeros((0, 4), dtype=np.int64)
    element = basix.ufl.element("Lagrange", "tetrahedron", 1, shape=(3,))
    msh = dolfinx.mesh.create_mesh(comm, cells, element, x)
    tol = 1e-9 * b
    fdim = msh.topology.dim - 1

    def radius(p):
        return np.hypot(p[0], p[1])

    markers = [
        (INNER, lambda p: np.abs(radius(p) - a) < tol),
        (OUTER, lambda p: np.abs(radius(p) - b) < tol),
        (TOP, lambda p: np.abs(p[2] - height) < tol),
        (BOTTOM, lambda p: np.abs(p[2]) < tol),
    ]
    found = [dolfinx.mesh.locate_entities_boundary(msh, fdim, m) for _, m in markers]
    facets = np.concatenate(found).astype(np.int32)
    labels = [t for t, _ in markers]
    values = np.concatenate(
        [np.full(f.size, t, np.int32) for t, f in zip(labels, found, strict=True)]
    )
    order = np.argsort(facets)
    tags = dolfinx.mesh.meshtags(msh, fdim, facets[order], values[order])
    return msh, tags
