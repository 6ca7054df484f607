"""The split of a 10-node (P2) parent tetrahedron into its 8 linear children.

The displacement lives in basix's P1-iso-P2 space: linear on each of 8
children obtained by cutting the parent at its edge midpoints; the inner
octahedron is split along one of its three diagonals. Which diagonal, and in
which order the children come, is basix's choice; this module recovers both
from basix's own exact rule for the iso element (one point at each child
centroid, ``polyset_type=macroedge``) so that child ``k`` here is the child
holding quadrature point ``k`` of :func:`child_quadrature`.
"""

import functools

import numpy as np

import basix
import dolfinx.mesh

__all__ = [
    "CHILD_NODES",
    "REFERENCE_NODES",
    "check_parent_mesh",
    "child_barycentric",
    "child_quadrature",
    "locate_child",
]


def _reference_nodes() -> np.ndarray:
    """The 10 nodes of the iso element: 4 vertices then 6 edge midpoints (basix order)."""
    vertices = basix.geometry(basix.CellType.tetrahedron)
    edges = basix.topology(basix.CellType.tetrahedron)[1]
    mids = [0.5 * (vertices[a] + vertices[b]) for a, b in edges]
    return np.vstack([vertices, mids])


REFERENCE_NODES: np.ndarray = _reference_nodes()
"""Reference coordinates of the 10 iso-element nodes, ``shape=(10, 3)``."""


@functools.cache
def child_quadrature() -> tuple[np.ndarray, np.ndarray]:
    """Basix's exact rule for the iso element: one point at each child centroid.

    Returns:
        Points ``shape=(8, 3)`` and weights ``shape=(8,)`` (1/48 each) on the reference tet.
    """
    pts, wts = basix.make_quadrature(
        basix.CellType.tetrahedron, 1, polyset_type=basix.PolysetType.macroedge
    )
    return np.asarray(pts, dtype=np.float64), np.asarray(wts, dtype=np.float64)


_EDGES = [tuple(sorted(e)) for e in basix.topology(basix.CellType.tetrahedron)[1]]


def _node(a: int, b: int) -> int:
    """Index (0-9) of the node at the midpoint of vertices ``a`` and ``b`` (a == b: vertex)."""
    return a if a == b else 4 + _EDGES.index(tuple(sorted((a, b))))


def _children_for_diagonal(p: tuple[int, int], q: tuple[int, int]) -> list[list[int]]:
    """The 8 children when the octahedron is cut along midpoint(p)–midpoint(q)."""
    corners = [[v] + [_node(v, w) for w in range(4) if w != v] for v in range(4)]
    d0, d1 = _node(*p), _node(*q)
    ring = [n for n in range(4, 10) if n not in (d0, d1)]
    # Order the ring cyclically: consecutive ring nodes share a parent vertex.
    verts = {n: set(_EDGES[n - 4]) for n in ring}
    ordered = [ring[0]]
    while len(ordered) < 4:
        last = ordered[-1]
        nxt = next(n for n in ring if n not in ordered and verts[n] & verts[last])
        ordered.append(nxt)
    inner = [[d0, d1, ordered[i], ordered[(i + 1) % 4]] for i in range(4)]
    return corners + inner


def _orient(child: list[int]) -> list[int]:
    """Reorder a child's nodes so its reference Jacobian has positive determinant."""
    x = REFERENCE_NODES[child]
    if np.linalg.det((x[1:] - x[0]).T) < 0:
        child = [child[0], child[2], child[1], child[3]]
    return child


@functools.cache
def _child_nodes() -> np.ndarray:
    pts, _ = child_quadrature()
    for p, q in [((0, 1), (2, 3)), ((0, 2), (1, 3)), ((0, 3), (1, 2))]:
        children = [_orient(c) for c in _children_for_diagonal(p, q)]
        centroids = np.array([REFERENCE_NODES[c].mean(axis=0) for c in children])
        dist = np.linalg.norm(pts[:, None, :] - centroids[None, :, :], axis=2)
        match = np.argmin(dist, axis=1)
        if np.allclose(dist[np.arange(8), match], 0.0) and len(set(match)) == 8:
            return np.array([children[m] for m in match], dtype=np.int32)
    raise RuntimeError("basix's iso-element rule matches no midpoint subdivision of the tet")


CHILD_NODES: np.ndarray = _child_nodes()
"""Node indices (into :data:`REFERENCE_NODES`) of each child, ``shape=(8, 4)``.

Row ``k`` is the child holding point ``k`` of :func:`child_quadrature`; each row is
positively oriented.
"""


@functools.cache
def _child_inverse_maps() -> tuple[np.ndarray, np.ndarray]:
    """Affine maps reference-parent → child barycentric coordinates (λ1, λ2, λ3)."""
    x = REFERENCE_NODES[CHILD_NODES]  # (8, 4, 3)
    jac = np.transpose(x[:, 1:, :] - x[:, :1, :], (0, 2, 1))  # (8, 3, 3)
    return np.linalg.inv(jac), x[:, 0, :]


def child_barycentric(xi: np.ndarray) -> np.ndarray:
    """Barycentric coordinates of reference points with respect to every child.

    Args:
        xi: Reference coordinates in the parent, ``shape=(n, 3)``.

    Returns:
        ``shape=(n, 8, 4)``; row ``[i, k]`` sums to one and is non-negative when
        point ``i`` lies in child ``k``.
    """
    inv, origin = _child_inverse_maps()
    lam = np.einsum("kij,nkj->nki", inv, xi[:, None, :] - origin[None, :, :])
    return np.concatenate([1.0 - lam.sum(axis=2, keepdims=True), lam], axis=2)


def locate_child(xi: np.ndarray, *, tol: float = 1e-12) -> np.ndarray:
    """Index of the child holding each reference point.

    A point on a face, edge or vertex shared by several children (within ``tol`` in
    barycentric coordinates) goes to the lowest-numbered of them, so the answer does
    not depend on round-off; elsewhere it is the child whose smallest barycentric
    coordinate is largest.

    Args:
        xi: Reference coordinates in the parent, ``shape=(n, 3)``.
        tol: Barycentric tolerance within which children count as tied.

    Returns:
        Child indices in ``0..7``, ``shape=(n,)``.
    """
    lam = child_barycentric(np.atleast_2d(np.asarray(xi, dtype=np.float64)))
    depth = lam.min(axis=2)  # (n, 8): > 0 strictly inside, ≈ 0 on the boundary
    best = depth.max(axis=1, keepdims=True)
    return np.argmax(depth >= best - tol, axis=1).astype(np.int32)


def check_parent_mesh(msh: dolfinx.mesh.Mesh, user: str) -> None:
    """Refuse a mesh that cannot be a mesh of P2 parents.

    Args:
        msh: The mesh.
        user: Who needs the mesh, for the message (e.g. ``"create_particles"``).

    Raises:
        ValueError: Non-tetrahedral cells, a geometry not in 3D, or a non-affine geometry.
    """
    if msh.topology.cell_type != dolfinx.mesh.CellType.tetrahedron:
        raise ValueError(f"{user}: the mesh must be tetrahedral, got {msh.topology.cell_type.name}")
    if msh.geometry.dim != 3:
        raise ValueError(f"{user}: the mesh must lie in 3D space, got dim {msh.geometry.dim}")
    if len(msh.geometry.cmaps) != 1 or msh.geometry.cmaps[0].degree != 1:
        raise ValueError(
            f"{user}: the geometry must be affine (degree 1), this mesh has a coordinate "
            f"element of degree {msh.geometry.cmaps[0].degree}"
        )
