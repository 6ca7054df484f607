"""Walking-in-triangulation search of material points on a tetrahedral mesh.

Each load step every particle's cell is found by walking from the cell it was
in at the previous step (Wang et al. 2019, Algorithm 1): compute the point's
reference coordinates (ξ, η, ζ) in the current cell; if it is inside, stop;
otherwise step through a *visible* face into the neighbour across it:

* ξ + η + ζ > 1: the face opposite vertex 0 is visible,
* ξ < 0: the face opposite vertex 1,
* η < 0: the face opposite vertex 2,
* ζ < 0: the face opposite vertex 3.

Of the visible faces the walk takes the one with the most negative barycentric
coordinate (λ0 = 1 − ξ − η − ζ, λ1 = ξ, λ2 = η, λ3 = ζ), the lowest face index
on ties, so the path is deterministic. The neighbour table ``NE`` is built
once from DOLFINx's topology (:func:`build_neighbour_table`), and the affine
pull-back of a cell is computed the first time the walk visits it and kept.

The walk is vectorised over all particles at once: an iteration handles every
particle still walking. Particles that do not settle within ``max_steps``
steps (a cycle on a badly shaped mesh, a very long jump) or that leave the
local mesh are handed to DOLFINx's bounding-box locator; only what that
locator cannot place either is reported.

Rigidly moving mesh: if the mesh is at ``x = c + R (X − c) + t`` at the
current step while its DOLFINx geometry holds the initial positions ``X``
(the vane's rotating mesh), pass a :class:`RigidMotion`; the search maps the
particle positions back to the mesh's own frame and walks there, so the cached
pull-backs stay valid and no geometry is touched.

MPI: the walk runs on this rank's local mesh, owned and ghost cells. A
particle found in a ghost cell keeps that (local) cell index, and a particle
that leaves the local mesh through a face between processes is reported in
``off_process``, not as lost; :mod:`fenicsx_mpm.migration` sends both to the
ranks that own them.
"""

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

import dolfinx
import dolfinx.geometry
import dolfinx.la
import dolfinx.mesh

from fenicsx_mpm.subdivision import check_parent_mesh

__all__ = [
    "RigidMotion",
    "SearchResult",
    "WalkingSearch",
    "build_neighbour_table",
    "create_search",
    "face_table",
    "pull_back",
]


def _cell_vertex_table(msh: dolfinx.mesh.Mesh) -> np.ndarray:
    """Geometry node indices of the four vertices of every local cell, ``shape=(nc, 4)``."""
    check_parent_mesh(msh, "walking search")
    return msh.geometry.dofmaps[0][:, :4]


def _facet_opposite(c2v: np.ndarray, c2f: np.ndarray, f2v: np.ndarray) -> np.ndarray:
    """Local vertex of each cell opposite each of its local facets, ``shape=(nc, 4)``."""
    # The vertex not on a facet: the cell's vertex sum minus the facet's.
    opp = c2v.sum(axis=1, dtype=np.int64)[:, None] - f2v.sum(axis=1, dtype=np.int64)[c2f]
    if np.array_equal(opp, c2v):
        # DOLFINx numbers the facets of a tetrahedron as basix does: facet j opposite vertex j.
        return np.broadcast_to(np.arange(4), c2v.shape)
    match = c2v[:, None, :] == opp[:, :, None]  # (nc, facet, vertex)
    opposite = np.argmax(match, axis=2)
    if not match.any(axis=2).all():
        raise RuntimeError("inconsistent cell-facet-vertex connectivity")
    return opposite


def build_neighbour_table(msh: dolfinx.mesh.Mesh) -> np.ndarray:
    """Cell-to-cell neighbour table across faces.

    ``NE[i, j]`` is the local index of the cell sharing with cell ``i`` the
    face opposite its local vertex ``j`` (vertex order of
    ``msh.topology.connectivity(3, 0)``, which equals the geometry dofmap's
    order for affine tetrahedra), or ``-1`` if that face is on the boundary
    of this rank's local mesh (owned and ghost cells).

    Args:
        msh: A tetrahedral mesh.

    Returns:
        ``shape=(num_local_cells_including_ghosts, 4)``, ``dtype=int32``.

    Note:
        ``-1`` means "no cell": a face of the domain boundary or a face
        between this rank's local mesh and another rank's cells.
    """
    return _neighbours(msh)[0]


def face_table(msh: dolfinx.mesh.Mesh) -> tuple[np.ndarray, np.ndarray]:
    """The neighbour table and which of its ``-1`` faces lie on the domain boundary.

    Collective. Returns :func:`build_neighbour_table` and a mask of the same shape,
    ``True`` where a face is on the boundary of the global mesh (not between ranks).
    """
    ne, c2f, opposite = _neighbours(msh)
    return ne, _exterior_faces(msh, ne, c2f, opposite)


def _neighbours(msh: dolfinx.mesh.Mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The neighbour table, the cell-facet table and the vertex opposite each local facet."""
    _cell_vertex_table(msh)
    tdim = 3
    top = msh.topology
    top.create_connectivity(tdim, tdim - 1)
    top.create_connectivity(tdim - 1, tdim)
    top.create_connectivity(tdim - 1, 0)
    nc = top.index_map(tdim).size_local + top.index_map(tdim).num_ghosts
    c2v = top.connectivity(tdim, 0).array.reshape(-1, 4)[:nc]
    c2f = top.connectivity(tdim, tdim - 1).array.reshape(-1, 4)[:nc]
    f2v = top.connectivity(tdim - 1, 0).array.reshape(-1, 3)

    opposite = _facet_opposite(c2v, c2f, f2v)

    f2c = top.connectivity(tdim - 1, tdim)
    offsets = f2c.offsets
    links = f2c.array
    count = np.diff(offsets)
    first = links[offsets[:-1]]
    second = np.where(count > 1, links[np.minimum(offsets[:-1] + 1, links.size - 1)], -1)
    if np.any(count > 2):
        raise RuntimeError("a facet is shared by more than two cells: the mesh is not manifold")

    f = c2f  # (nc, 4)
    own = np.arange(nc, dtype=np.int32)[:, None]
    other = np.where(first[f] == own, second[f], first[f]).astype(np.int32)
    ne = np.full((nc, 4), -1, dtype=np.int32)
    np.put_along_axis(ne, opposite, other, axis=1)
    return ne, c2f, opposite


def _exterior_faces(
    msh: dolfinx.mesh.Mesh, ne: np.ndarray, c2f: np.ndarray, opposite: np.ndarray
) -> np.ndarray:
    """Which local ``-1`` faces of :func:`build_neighbour_table` lie on the domain boundary.

    Collective. Returns ``shape=(nc, 4)`` booleans: ``True`` for a face on the
    boundary of the global mesh, ``False`` for an interior face or a face
    between processes.
    """
    top = msh.topology
    marker = dolfinx.la.vector(top.index_map(2), 1, dtype=np.int32)
    marker.array[:] = 0
    marker.array[dolfinx.mesh.exterior_facet_indices(top)] = 1
    marker.scatter_forward()
    ext = np.zeros(ne.shape, dtype=bool)
    np.put_along_axis(ext, opposite, marker.array[c2f] == 1, axis=1)
    return ext & (ne < 0)


def _affine_maps(v: np.ndarray) -> np.ndarray:
    """Pull-backs ``ξ = K x + b`` of cells with vertex coordinates ``v``.

    Args:
        v: Vertex coordinates in DOLFINx order, ``shape=(m, 4, 3)``.

    Returns:
        ``[K | b]``, ``shape=(m, 3, 4)``.
    """
    x0 = v[:, 0, :]
    # Component-major copies: every operation below runs on contiguous rows.
    d = np.ascontiguousarray((v[:, 1:, :] - x0[:, None, :]).transpose(1, 2, 0))  # (3, 3, m)
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = d  # a, b, c: the columns of J
    # Rows of J⁻¹ are b×c, c×a, a×b over det J.
    k = np.empty((3, 4, v.shape[0]))
    np.subtract(b1 * c2, b2 * c1, out=k[0, 0])
    np.subtract(b2 * c0, b0 * c2, out=k[0, 1])
    np.subtract(b0 * c1, b1 * c0, out=k[0, 2])
    np.subtract(c1 * a2, c2 * a1, out=k[1, 0])
    np.subtract(c2 * a0, c0 * a2, out=k[1, 1])
    np.subtract(c0 * a1, c1 * a0, out=k[1, 2])
    np.subtract(a1 * b2, a2 * b1, out=k[2, 0])
    np.subtract(a2 * b0, a0 * b2, out=k[2, 1])
    np.subtract(a0 * b1, a1 * b0, out=k[2, 2])
    det = a0 * k[0, 0] + a1 * k[0, 1] + a2 * k[0, 2]
    if np.any(det == 0.0):
        raise RuntimeError(f"{np.count_nonzero(det == 0.0)} degenerate (zero-volume) cells")
    k[:, :3] /= det
    x0t = np.ascontiguousarray(x0.T)
    k[:, 3] = -(k[:, 0] * x0t[0] + k[:, 1] * x0t[1] + k[:, 2] * x0t[2])
    k = k.transpose(2, 0, 1)
    return k


def _apply(k: np.ndarray, X: np.ndarray) -> np.ndarray:
    """``ξ = K X + b`` row by row, ``k`` of ``shape=(n, 3, 4)``, ``X`` of ``shape=(n, 3)``."""
    Xh = np.empty((X.shape[0], 4))
    Xh[:, :3] = X
    Xh[:, 3] = 1.0
    return np.einsum("nij,nj->ni", k, Xh)


def pull_back(msh: dolfinx.mesh.Mesh, X: npt.ArrayLike, cells: npt.ArrayLike) -> np.ndarray:
    """Reference coordinates of points in given local cells.

    Args:
        msh: A tetrahedral mesh with affine geometry.
        X: Points in the mesh's own frame, ``shape=(n, 3)``.
        cells: Local cell indices (owned or ghost), ``shape=(n,)``.

    Returns:
        ``ξ`` with ``X = x0 + J ξ``, ``J = [x1 − x0, x2 − x0, x3 − x0]`` of the
        cell's geometry nodes in DOLFINx order, ``shape=(n, 3)``; the same
        arithmetic as :meth:`WalkingSearch.locate`.
    """
    vertices = _cell_vertex_table(msh)
    cells = np.asarray(cells, dtype=np.int32)
    X = np.asarray(X, dtype=np.float64).reshape(-1, 3)
    if cells.size == 0:
        return np.empty((0, 3))
    return _apply(_affine_maps(msh.geometry.x[vertices[cells]]), X)


@dataclass(frozen=True)
class RigidMotion:
    """A rigid motion of the mesh: current position ``x = c + R (X − c) + t``.

    Attributes:
        rotation: Rotation matrix ``R``, ``shape=(3, 3)``.
        centre: Centre of rotation ``c``, ``shape=(3,)``.
        translation: Translation ``t`` applied after the rotation, ``shape=(3,)``.
    """

    rotation: np.ndarray
    centre: np.ndarray = field(default_factory=lambda: np.zeros(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=np.float64)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-12):
            raise ValueError("RigidMotion.rotation must be an orthogonal 3×3 matrix")
        object.__setattr__(self, "rotation", r)
        object.__setattr__(self, "centre", np.asarray(self.centre, dtype=np.float64).reshape(3))
        object.__setattr__(
            self, "translation", np.asarray(self.translation, dtype=np.float64).reshape(3)
        )

    @staticmethod
    def about_axis(
        angle: float,
        axis: npt.ArrayLike = (0.0, 0.0, 1.0),
        centre: npt.ArrayLike = (0.0, 0.0, 0.0),
    ) -> "RigidMotion":
        """Rotation by ``angle`` (radians, right-handed) about the line through ``centre``."""
        a = np.asarray(axis, dtype=np.float64)
        norm = np.linalg.norm(a)
        if norm == 0.0:
            raise ValueError("rotation axis must be non-zero")
        a = a / norm
        k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        r = np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)
        return RigidMotion(rotation=r, centre=np.asarray(centre, dtype=np.float64))

    def to_mesh_frame(self, x: np.ndarray) -> np.ndarray:
        """Map current positions to the mesh's own frame, ``X = c + Rᵀ (x − c − t)``."""
        return self.centre + (x - self.centre - self.translation) @ self.rotation

    def to_current(self, X: np.ndarray) -> np.ndarray:
        """Map positions in the mesh's own frame to the current frame."""
        return self.centre + (X - self.centre) @ self.rotation.T + self.translation


@dataclass
class SearchResult:
    """Where each point was found.

    Attributes:
        cells: Local cell index of each point (owned or ghost), ``-1`` if not in
            this rank's local mesh, ``shape=(n,)``.
        xi: Reference coordinates in that cell, ``x = x0 + J ξ`` with
            ``J = [x1 − x0, x2 − x0, x3 − x0]`` of the cell's geometry nodes in
            DOLFINx order (in the mesh's own frame), ``nan`` where ``cells`` is
            ``-1``, ``shape=(n, 3)``.
        lost: Indices of points that left the domain through its boundary and
            are in no local cell, ``shape=(num_lost,)``.
        off_process: Indices of points in no local cell that left the local
            mesh through a face between processes (or started without a cell
            on more than one rank): candidates for migration, not lost,
            ``shape=(k,)``.
        mean_steps: Mean number of steps over the walking points.
        max_steps: Largest number of steps of a walking point.
        num_fallback: Number of points handed to DOLFINx's locator.
        num_lost: ``len(lost)``.

    Note:
        ``-1`` in ``cells`` means "no cell".
    """

    cells: np.ndarray
    xi: np.ndarray
    lost: np.ndarray
    off_process: np.ndarray
    mean_steps: float
    max_steps: int
    num_fallback: int
    num_lost: int


class WalkingSearch:
    """Walking search on one mesh, with its neighbour table and pull-back cache.

    Create it with :func:`create_search`. The cache holds, for each local cell
    visited so far, the affine map ``ξ = K x + b`` (``K`` the inverse
    Jacobian) in a ``shape=(nc, 3, 4)`` array and a boolean "computed" mask.

    Attributes:
        msh: The mesh.
        neighbours: The neighbour table of :func:`build_neighbour_table`.
        exterior: Which of its faces lie on the domain boundary (:func:`face_table`).
        tol: Absolute tolerance on barycentric coordinates: a point is in a
            cell when all four are ``>= -tol``.
        max_steps: Step cap per point; points still walking go to the fallback.
    """

    def __init__(self, msh: dolfinx.mesh.Mesh, *, tol: float = 1e-12, max_steps: int = 200):
        if max_steps < 0:
            raise ValueError(f"max_steps must be non-negative, got {max_steps}")
        if tol < 0:
            raise ValueError(f"tol must be non-negative, got {tol}")
        self.msh = msh
        self._vertices = _cell_vertex_table(msh)
        self.neighbours, self.exterior = face_table(msh)
        self._parallel = msh.comm.size > 1
        self.max_steps = int(max_steps)
        self._rel_tol = float(tol)
        self.update_geometry()

    @property
    def num_cells(self) -> int:
        """Number of local cells, owned and ghost."""
        return self.neighbours.shape[0]

    @property
    def num_cached(self) -> int:
        """Number of cells whose pull-back has been computed."""
        return int(np.count_nonzero(self._computed))

    def update_geometry(self) -> None:
        """Forget cached pull-backs and the bounding-box tree (after the mesh geometry moved)."""
        x = self.msh.geometry.x
        nc = self.num_cells
        self._x = x
        # Filled (not just allocated) so that the operating system hands over
        # the pages here, once, rather than page by page during the first walk.
        self._affine = np.full((nc, 3, 4), np.nan)
        self._computed = np.full(nc, False)
        self._stamp = np.full(nc, -1, dtype=np.int32)
        self._tree = None
        # Rounding in ξ grows with |x| / h: scale the relative tolerance by it.
        if nc > 0:
            e = x[self._vertices[:, 1]] - x[self._vertices[:, 0]]
            h = float(np.sqrt((e * e).sum(axis=1).min()))
            size = float(np.abs(x[: self._vertices.max() + 1]).max())
            scale = 1.0 + size / h if h > 0 else 1.0
        else:
            scale = 1.0
        self.tol = self._rel_tol * scale

    def clear_cache(self) -> None:
        """Mark every cached pull-back as not computed (to measure a cold start)."""
        self._computed[:] = False

    def _ensure(self, cells: np.ndarray) -> None:
        """Compute the pull-backs of the cells not yet in the cache."""
        need = ~self._computed.take(cells)
        if not need.any():
            return
        cand = cells[need]
        # Deduplicate without sorting: the last writer of each cell wins.
        stamp = self._stamp
        stamp[cand] = np.arange(cand.size, dtype=np.int32)
        new = cand[stamp.take(cand) == np.arange(cand.size, dtype=np.int32)]
        k = _affine_maps(self._x.take(self._vertices.take(new, axis=0), axis=0))
        self._affine[new] = k
        self._computed[new] = True

    def reference_coordinates(self, X: np.ndarray, cells: np.ndarray) -> np.ndarray:
        """Reference coordinates of points in given cells (mesh frame).

        Args:
            X: Points in the mesh's own frame, ``shape=(n, 3)``.
            cells: Local cell indices, all ``>= 0``, ``shape=(n,)``.

        Returns:
            ``ξ`` with ``X = x0 + J ξ``, ``shape=(n, 3)``.
        """
        cells = np.asarray(cells, dtype=np.int32)
        self._ensure(cells)
        return _apply(self._affine.take(cells, axis=0), np.asarray(X, dtype=np.float64))

    def _tree_locate(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """DOLFINx's locator on the local mesh: cell (or ``-1``) and ξ of each point."""
        n = X.shape[0]
        cells = np.full(n, -1, dtype=np.int32)
        xi = np.full((n, 3), np.nan)
        if n == 0 or self.num_cells == 0:
            return cells, xi
        if self._tree is None:
            self._tree = dolfinx.geometry.bb_tree(self.msh, 3)
        candidates = dolfinx.geometry.compute_collisions_points(self._tree, X)
        colliding = dolfinx.geometry.compute_colliding_cells(self.msh, candidates, X)
        links = colliding.array
        if links.size == 0:
            return cells, xi
        point = np.repeat(np.arange(n), np.diff(colliding.offsets))
        lam_xi = self.reference_coordinates(X[point], links)
        score = np.minimum(lam_xi.min(axis=1), 1.0 - lam_xi.sum(axis=1))
        # Best candidate per point: the one whose smallest barycentric
        # coordinate is largest; ties to the first listed.
        order = np.lexsort((np.arange(point.size), -score, point))
        first = np.ones(order.size, dtype=bool)
        first[1:] = point[order[1:]] != point[order[:-1]]
        best = order[first]
        cells[point[best]] = links[best]
        xi[point[best]] = lam_xi[best]
        return cells, xi

    def locate(
        self,
        x: npt.ArrayLike,
        cells: npt.ArrayLike,
        *,
        motion: RigidMotion | None = None,
    ) -> SearchResult:
        """Find the local cell of every point, walking from the given start cells.

        Args:
            x: Current positions, ``shape=(n, 3)``.
            cells: Start cell of each point (its cell at the previous step),
                ``-1`` for none (DOLFINx's locator is used for those),
                ``shape=(n,)``.
            motion: Current rigid motion of the mesh, if it moves rigidly.

        Returns:
            The cells, reference coordinates and statistics.

        Note:
            ``-1`` in ``cells`` means "no cell". Not collective: ranks may call
            it with different numbers of points. A point handed to the fallback
            goes to the colliding cell (by DOLFINx's own collision tolerance,
            about 1e-6 of the cell size) whose smallest barycentric coordinate
            is largest.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"points must have shape (n, 3), got {x.shape}")
        start = np.asarray(cells)
        n = x.shape[0]
        if start.shape != (n,):
            raise ValueError(f"start cells must have shape ({n},), got {start.shape}")
        if n and (start.max(initial=-1) >= self.num_cells or start.min(initial=0) < -1):
            raise ValueError(f"start cells must be -1 or in [0, {self.num_cells})")
        X = motion.to_mesh_frame(x) if motion is not None else np.ascontiguousarray(x)

        current = start.astype(np.int32, copy=True)
        xi = np.full((n, 3), np.nan)
        steps = np.zeros(n, dtype=np.int32)
        exterior = np.zeros(n, dtype=bool)
        active = np.flatnonzero(current >= 0)
        num_walking = active.size
        pending = [np.flatnonzero(current < 0)]
        tol = self.tol
        ne_flat = self.neighbours.ravel()
        ext_flat = self.exterior.ravel()
        affine = self._affine
        Xh = np.empty((n, 4))  # homogeneous coordinates: ξ = [K | b] [X; 1]
        Xh[:, :3] = X
        Xh[:, 3] = 1.0
        lam = np.empty((n, 4))
        for step in range(self.max_steps + 1):
            m_act = active.size
            if m_act == 0:
                break
            c = current.take(active)
            self._ensure(c)
            lm = lam[:m_act]
            np.einsum("nij,nj->ni", affine.take(c, axis=0), Xh.take(active, axis=0), out=lm[:, 1:])
            lm[:, 0] = 1.0
            lm[:, 0] -= lm[:, 1]
            lm[:, 0] -= lm[:, 2]
            lm[:, 0] -= lm[:, 3]
            face = np.argmin(lm, axis=1)
            flat = face
            flat += np.arange(0, 4 * m_act, 4)
            inside = lm.ravel().take(flat) >= -tol
            done = active[inside]
            xi[done] = lm[inside, 1:]
            steps[done] = step
            out = np.flatnonzero(~inside)
            if out.size == 0:
                break
            moving = active.take(out)
            if step == self.max_steps:
                pending.append(moving)  # step cap: hand over to the fallback
                steps[moving] = step
                break
            key = c.take(out) * 4 + (flat.take(out) - 4 * out)
            nxt = ne_flat.take(key)
            walked_off = nxt < 0
            if walked_off.any():
                left = moving[walked_off]
                exterior[left] = ext_flat.take(key[walked_off])
                steps[left] = step
                pending.append(left)
                stay = ~walked_off
                moving = moving[stay]
                nxt = nxt[stay]
            current[moving] = nxt
            active = moving

        fallback = np.concatenate(pending).astype(np.int64)
        current[fallback] = -1
        if fallback.size:
            fb_cells, fb_xi = self._tree_locate(X[fallback])
            current[fallback] = fb_cells
            xi[fallback] = fb_xi
        missing = np.sort(fallback[current[fallback] < 0])
        # Serially nothing is off-process; in parallel a point is lost here only
        # if it left through the domain boundary (migration checks globally).
        lost_mask = exterior[missing] | (not self._parallel)
        walked = steps[start >= 0]
        return SearchResult(
            cells=current,
            xi=xi,
            lost=missing[lost_mask],
            off_process=missing[~lost_mask],
            mean_steps=float(walked.mean()) if num_walking else 0.0,
            max_steps=int(walked.max()) if num_walking else 0,
            num_fallback=int(fallback.size),
            num_lost=int(np.count_nonzero(lost_mask)),
        )


def create_search(
    msh: dolfinx.mesh.Mesh, *, tol: float = 1e-12, max_steps: int = 200
) -> WalkingSearch:
    """Create a walking search on a tetrahedral mesh.

    Collective (the domain boundary is identified across ranks).

    Args:
        msh: A tetrahedral mesh with affine geometry.
        tol: Relative tolerance on barycentric coordinates; it is scaled by
            ``1 + max|x| / h_min`` of the local mesh to cover rounding, and a
            point is accepted by the first cell of its walk in which every
            barycentric coordinate is ``>= -tol`` (so points on faces, edges
            and vertices get one containing cell, deterministically).
        max_steps: Step cap per point; points that have not settled by then
            (cycles, very long jumps) are located by DOLFINx's locator.

    Returns:
        The search object.
    """
    return WalkingSearch(msh, tol=tol, max_steps=max_steps)
