"""Material points generated at quadrature points of the parent cells.

Particles are created at the points of a quadrature rule on every selected
*owned* parent cell of a DOLFINx tetrahedral mesh, carrying the rule's weight
times ``|det J|`` as their volume, so each rank holds the particles of its own
cells and the particle volumes integrate the body exactly. The rule is given by
name (:func:`particle_rule`) or as ``(points, weights)`` on the basix
reference tetrahedron.

Named rules:

* ``"degree-N"``: basix's default rule of degree ``N``
  (``basix.make_quadrature(CellType.tetrahedron, N)``). In basix 0.11 the
  defaults of degree 3, 7 and 8 have negative weights and those of degree 4, 5
  and 7 put points on the cell boundary; both are refused (a negative volume is
  not a material point; a boundary point would stack particles of neighbouring
  cells at one position). Degrees 0, 1, 2, 6 and ≥ 9 are accepted.
* ``"xg-N"``: basix's Xiao–Gimbutas rule of degree ``N`` (1..15): positive
  weights, interior points, few points.
* ``"gj-N"``: basix's collapsed Gauss–Jacobi rule of degree ``N``: positive
  weights, interior points, ``(N // 2 + 1)³`` points.
* ``"paper11"``: 11 equal-weight points per parent, orbits 1 + 4 + 6, degree 3
  (see :func:`paper11_rule`).
* ``"child-centroid"``: one point at each child centroid with the child's
  volume (:func:`fenicsx_mpm.subdivision.child_quadrature`), so particle ``k``
  of a cell lies in child ``k``.
* ``"children-<rule>"``, e.g. ``"children-degree-2"``: another named rule
  mapped into each of the 8 children (``8 m`` points, every child holding ``m``).
  More points per child keep the children occupied once particles stream through
  the mesh (fewer children emptied or doubled by cell crossing).
"""

import functools
import re
from collections.abc import Callable, Sequence

from mpi4py import MPI

import numpy as np

import basix
import dolfinx

from fenicsx_mpm.meshes import check_cells
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.subdivision import (
    CHILD_NODES,
    REFERENCE_NODES,
    check_parent_mesh,
    child_barycentric,
    child_quadrature,
    locate_child,
)

__all__ = ["RULE_NAMES", "create_particles", "paper11_rule", "particle_rule", "split_ties"]

RULE_NAMES: tuple[str, ...] = (
    "degree-N",
    "xg-N",
    "gj-N",
    "paper11",
    "child-centroid",
    "children-<rule>",
    "<rule>-split",
)


def split_ties(
    points: np.ndarray, weights: np.ndarray, *, tol: float = 1e-12, nudge: float = 1e-8
) -> tuple[np.ndarray, np.ndarray]:
    """Share every rule point that lies on a face or edge shared by children between them.

    A point in ``k`` children (within ``tol`` in barycentric coordinates) becomes ``k``
    points, each with weight ``w / k``, moved ``nudge`` of the way toward the centroid of
    its own child, so that its child is unambiguous. The paper's 11-point rule has 7 such
    points; giving each to one child leaves an inner child empty, and the particles then
    no longer integrate the children exactly.

    Args:
        points: Reference points ``shape=(m, 3)``.
        weights: Weights ``shape=(m,)``.
        tol: Barycentric tolerance for "on the boundary of a child".
        nudge: Fraction of the way to the child's centroid each copy is moved.

    Returns:
        The split rule: points ``shape=(m', 3)`` and weights ``shape=(m',)`` (same sum).
    """
    inside = child_barycentric(points).min(axis=2) >= -tol  # (m, 8)
    rows, children = np.nonzero(inside)
    share = weights[rows] / inside.sum(axis=1)[rows]
    centroids = child_quadrature()[0]
    moved = points[rows] + nudge * (centroids[children] - points[rows])
    if not np.array_equal(locate_child(moved), children):  # pragma: no cover - geometry check
        raise RuntimeError("split_ties: a split point is not in its own child")
    return moved, share


"""The rule names :func:`particle_rule` understands (``N`` an integer degree)."""

_REF_VOLUME = 1.0 / 6.0
_INSIDE_TOL = 1e-12

Rule = str | tuple[np.ndarray, np.ndarray]


@functools.cache
def paper11_rule() -> tuple[np.ndarray, np.ndarray]:
    """The 11-point, equal-weight, fully symmetric rule of polynomial degree 3.

    The paper places 11 material points in each 10-node parent. The classical
    11-point rule of this symmetry (Keast, degree 4) has a negative centroid
    weight. Within the family of orbits 1 + 4 + 6 — the centroid, the 4 points
    with barycentrics ``(a, a, a, 1 − 3a)`` and the 6 points ``(b, b, c, c)``,
    ``c = ½ − b`` — the degree-4 moment equations have that single solution
    (``a = 1/14``, ``b ≈ 0.1006``, centroid weight ``−0.01316``), so no member
    with positive weights reaches degree 4. Degree 3 leaves two free
    parameters; this rule takes the unique member with *equal* weights
    (particles of equal volume and mass), which has a closed form:

    ``a = ¼ − (11/3840)^(1/3) ≈ 0.107979``,
    ``b = ¼ − sqrt(11/160 − 2 (11/3840)^(2/3)) ≈ 0.081448``, ``c = ½ − b``,
    every weight ``1/66`` (the reference volume ``1/6`` over 11).

    It integrates every polynomial of degree ≤ 3 exactly, and all points are
    strictly inside the parent. The 4 points ``(a, a, a, 1 − 3a)`` lie strictly
    inside the 4 corner children (``1 − 3a > ½``). The centroid and the 6
    points ``(b, b, c, c)`` lie on the segments joining opposite edge midpoints,
    i.e. on the octahedron's diagonals: on the edge or faces shared by the
    inner children, whatever diagonal basix cuts along. This holds for every
    member of the family, so no member puts a point strictly inside each of the
    8 children; :func:`~fenicsx_mpm.subdivision.locate_child` assigns these 7
    points to inner children by its deterministic tie-break.

    Returns:
        Points ``shape=(11, 3)`` and weights ``shape=(11,)`` on the reference tet.
    """
    t = (11.0 / 3840.0) ** (1.0 / 3.0)
    a = 0.25 - t
    b = 0.25 - np.sqrt(11.0 / 160.0 - 2.0 * t * t)
    c = 0.5 - b
    bary = [[0.25, 0.25, 0.25, 0.25]]
    for k in range(4):
        lam = [a, a, a, a]
        lam[k] = 1.0 - 3.0 * a
        bary.append(lam)
    for i, j in [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]:
        lam = [c, c, c, c]
        lam[i] = lam[j] = b
        bary.append(lam)
    points = np.array(bary)[:, 1:]  # basix reference coordinates are (λ1, λ2, λ3)
    return points, np.full(11, _REF_VOLUME / 11.0)


def _barycentric(points: np.ndarray) -> np.ndarray:
    return np.hstack([1.0 - points.sum(axis=1, keepdims=True), points])


def _validate_rule(
    points: np.ndarray, weights: np.ndarray, name: str
) -> tuple[np.ndarray, np.ndarray]:
    points = np.asarray(points, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"rule {name}: points must have shape (m, 3), got {points.shape}")
    if weights.shape != (points.shape[0],):
        raise ValueError(
            f"rule {name}: weights must have shape ({points.shape[0]},), got {weights.shape}"
        )
    if points.shape[0] == 0:
        raise ValueError(f"rule {name} has no points")
    if not (np.all(np.isfinite(points)) and np.all(np.isfinite(weights))):
        raise ValueError(f"rule {name} has non-finite points or weights")
    if np.any(weights <= 0.0):
        raise ValueError(
            f"rule {name} has non-positive weights (min {weights.min():.6g}): a particle "
            "volume must be positive"
        )
    lam_min = _barycentric(points).min(axis=1)
    if np.any(lam_min < -_INSIDE_TOL):
        raise ValueError(
            f"rule {name} has points outside the reference tetrahedron "
            f"(smallest barycentric coordinate {lam_min.min():.3g})"
        )
    total = weights.sum()
    if abs(total - _REF_VOLUME) > 1e-10 * _REF_VOLUME:
        raise ValueError(
            f"rule {name}: weights sum to {total:.16g}, not the reference volume 1/6, so "
            "particle volumes would not add up to the cell volume"
        )
    return points, weights


def _basix_rule(kind: str, degree: int) -> tuple[np.ndarray, np.ndarray]:
    qtype = {
        "degree": basix.QuadratureType.default,
        "xg": basix.QuadratureType.xiao_gimbutas,
        "gj": basix.QuadratureType.gauss_jacobi,
    }[kind]
    if kind == "xg" and not 1 <= degree <= 15:
        raise ValueError(
            f"rule 'xg-{degree}': basix has Xiao–Gimbutas tetrahedron rules of degree 1..15"
        )
    pts, wts = basix.make_quadrature(basix.CellType.tetrahedron, degree, rule=qtype)
    pts = np.asarray(pts, dtype=np.float64)
    wts = np.asarray(wts, dtype=np.float64)
    name = f"'{kind}-{degree}'"
    if np.any(wts <= 0.0):
        raise ValueError(
            f"rule {name}: basix's rule of degree {degree} has negative weights "
            f"(min {wts.min():.6g}); use 'xg-{max(degree, 1)}' (Xiao–Gimbutas) instead"
        )
    if np.any(_barycentric(pts).min(axis=1) < _INSIDE_TOL):
        raise ValueError(
            f"rule {name}: basix's rule of degree {degree} has points on the cell boundary, "
            "which would stack particles of neighbouring cells at one position; use "
            f"'xg-{max(degree, 1)}' (Xiao–Gimbutas) instead"
        )
    return _validate_rule(pts, wts, name)


def particle_rule(rule: Rule) -> tuple[np.ndarray, np.ndarray]:
    """The quadrature rule on the reference tetrahedron that places particles in a cell.

    Args:
        rule: A name (``"degree-N"``, ``"xg-N"``, ``"gj-N"``, ``"paper11"``,
            ``"child-centroid"``; see the module docstring; a suffix ``"-split"``, e.g.
            ``"paper11-split"``, applies :func:`split_ties`) or a custom
            ``(points, weights)`` tuple with points ``shape=(m, 3)`` in basix
            reference coordinates and weights ``shape=(m,)``.

    Returns:
        Points ``shape=(m, 3)`` and weights ``shape=(m,)``; the weights are positive
        and sum to the reference volume 1/6.

    Raises:
        ValueError: Unknown name; a rule with a non-positive weight, a point outside
            the reference tetrahedron (tolerance 1e-12 in barycentric coordinates),
            or weights that do not sum to 1/6; a named basix rule with points on the
            cell boundary.
    """
    if isinstance(rule, str):
        if rule.endswith("-split"):
            return split_ties(*particle_rule(rule.removesuffix("-split")))
        if rule == "paper11":
            return tuple(a.copy() for a in paper11_rule())  # type: ignore[return-value]
        if rule == "child-centroid":
            return tuple(a.copy() for a in child_quadrature())  # type: ignore[return-value]
        if rule.startswith("children-"):
            return _in_children(*particle_rule(rule.removeprefix("children-")), rule)
        m = re.fullmatch(r"(degree|xg|gj)-(\d+)", rule)
        if m is None:
            raise ValueError(f"unknown particle rule {rule!r}; known rules: {RULE_NAMES}")
        return _basix_rule(m.group(1), int(m.group(2)))
    if isinstance(rule, Sequence) and len(rule) == 2:
        return _validate_rule(rule[0], rule[1], "(custom)")
    raise ValueError(
        f"a particle rule is a name {RULE_NAMES} or a (points, weights) tuple, got {type(rule)}"
    )


def _in_children(points: np.ndarray, weights: np.ndarray, name: str):
    """A rule of the reference tetrahedron mapped affinely into each of its 8 children."""
    corners = REFERENCE_NODES[CHILD_NODES]  # (8, 4, 3): the children's vertices
    J = np.swapaxes(corners[:, 1:] - corners[:, :1], 1, 2)  # (8, 3, 3)
    mapped = corners[:, 0, None, :] + np.einsum("cij,mj->cmi", J, points)
    scale = np.abs(np.linalg.det(J))  # the children's share of the reference volume (1/8)
    return _validate_rule(mapped.reshape(-1, 3), (scale[:, None] * weights).ravel(), name)


def _per_cell(
    value: float | np.ndarray, cells: np.ndarray, num_owned: int, what: str
) -> np.ndarray:
    """A scalar, or a per-local-cell array, evaluated on ``cells``."""
    arr = np.asarray(value)
    if arr.ndim == 0:
        return np.full(cells.shape[0], arr[()])
    if arr.ndim != 1 or arr.shape[0] < num_owned:
        raise ValueError(
            f"{what} must be a scalar or an array indexed by local cell with at least "
            f"{num_owned} entries, got shape {arr.shape}"
        )
    return arr[cells]


def _select_cells(
    msh: dolfinx.mesh.Mesh,
    cells: np.ndarray | None,
    cell_tags: dolfinx.mesh.MeshTags | None,
    tags: int | Sequence[int] | None,
    predicate: Callable[[np.ndarray], np.ndarray] | None,
) -> np.ndarray:
    """Sorted local indices of the owned cells that get particles."""
    num_owned = msh.topology.index_map(3).size_local
    given = [cells is not None, cell_tags is not None or tags is not None, predicate is not None]
    if sum(given) > 1:
        raise ValueError("give at most one region: cells, cell_tags + tags, or predicate")
    if cells is not None:
        sel = np.asarray(cells)
        if sel.ndim != 1 or (sel.size > 0 and not np.issubdtype(sel.dtype, np.integer)):
            raise ValueError(f"cells must be a 1D array of local cell indices, got {sel.dtype}")
        sel = sel.astype(np.int64)
        if np.any((sel < 0) | (sel >= num_owned)):
            raise ValueError(
                f"cells must be owned local cell indices in [0, {num_owned}); ghost or "
                "out-of-range indices were given"
            )
        if np.unique(sel).size != sel.size:
            raise ValueError("cells contains repeated cell indices")
        sel = np.sort(sel)
    elif cell_tags is not None or tags is not None:
        if cell_tags is None or tags is None:
            raise ValueError("cell_tags and tags must be given together")
        if cell_tags.dim != 3:
            raise ValueError(f"cell_tags must tag cells (dim 3), got dim {cell_tags.dim}")
        values = np.atleast_1d(np.asarray(tags))
        idx = cell_tags.indices[np.isin(cell_tags.values, values)]
        sel = np.unique(idx[idx < num_owned]).astype(np.int64)
    elif predicate is not None:
        # Cell midpoints (vertex means) of the owned cells, shape (3, n) like locate_entities.
        geo = msh.geometry.dofmaps[0][:num_owned]
        mid = msh.geometry.x[geo].mean(axis=1).T
        mask = np.asarray(predicate(mid))
        if mask.shape != (num_owned,):
            raise ValueError(
                f"predicate must return one boolean per cell, shape ({num_owned},), got "
                f"{mask.shape}"
            )
        sel = np.flatnonzero(mask.astype(bool)).astype(np.int64)
    else:
        sel = np.arange(num_owned, dtype=np.int64)
    return sel


def create_particles(
    msh: dolfinx.mesh.Mesh,
    rule: Rule,
    *,
    cells: np.ndarray | None = None,
    cell_tags: dolfinx.mesh.MeshTags | None = None,
    tags: int | Sequence[int] | None = None,
    predicate: Callable[[np.ndarray], np.ndarray] | None = None,
    density: float | np.ndarray = 1.0,
    material: int | np.ndarray = 0,
) -> ParticleSet:
    """Material points at the quadrature points of the selected owned cells of ``msh``.

    Collective over ``msh.comm``. Particles are ordered cell by cell (ascending
    local cell index), rule point by rule point within a cell.

    Args:
        msh: Tetrahedral mesh with affine (P1) geometry: the mesh of P2 parents.
        rule: Rule name or ``(points, weights)`` on the reference tet (:func:`particle_rule`).
        cells: Local indices of owned cells to fill, ``shape=(k,)``.
        cell_tags: Cell tags; with ``tags``, fill the owned cells carrying any of ``tags``.
        tags: Tag value or values to fill (with ``cell_tags``).
        predicate: ``predicate(x) -> mask``: fill the cells whose vertex mean ``x``
            (``shape=(3, num_owned_cells)``, like ``dolfinx.mesh.locate_entities``)
            gives ``True``.
        density: Initial mass density; a scalar or an array indexed by local cell.
        material: Material id; a scalar or an array indexed by local cell.

    Returns:
        The particles of this rank: ``x`` the physical points, ``volume0 = volume =
        w |det J|``, ``mass = density * volume0``, ``cell``, ``xi`` (reference
        coordinates), ``child`` (:func:`~fenicsx_mpm.subdivision.locate_child`),
        ``gid`` (global ids ``0..N-1``, contiguous per rank in rank order) and
        ``material``.

    Raises:
        ValueError: Non-tetrahedral or non-affine mesh; invalid rule (see
            :func:`particle_rule`); more than one region, an invalid region
            (ghost/out-of-range/repeated cells, tags of other dimension, wrong
            predicate shape) or a region with no cell on any rank; ``density`` or
            ``material`` of the wrong shape; non-positive or non-finite density; degenerate
            or inverted cells (:func:`~fenicsx_mpm.meshes.check_cells`).

    Note:
        Only the selected cells hold particles, so the mesh may be larger than the body.
    """
    check_parent_mesh(msh, "create_particles")
    points, weights = particle_rule(rule)
    check_cells(msh, "create_particles")
    num_owned = msh.topology.index_map(3).size_local
    # Region and per-cell inputs are checked on every rank and refused on all of them
    # together, so a bad input on one rank cannot leave the others waiting in a collective.
    error = None
    try:
        sel = _select_cells(msh, cells, cell_tags, tags, predicate)
        rho = _per_cell(density, sel, num_owned, "density").astype(np.float64)
        if not np.all(np.isfinite(rho) & (rho > 0.0)):
            raise ValueError("density must be finite and positive")
        mat = _per_cell(material, sel, num_owned, "material").astype(np.int32)
    except ValueError as e:
        error = str(e)
    errors = msh.comm.allgather(error)
    if any(e is not None for e in errors):
        rank = next(r for r, e in enumerate(errors) if e is not None)
        raise ValueError(error if error is not None else f"on rank {rank}: {errors[rank]}")
    given = cells is not None or cell_tags is not None or tags is not None or predicate is not None
    if given and msh.comm.allreduce(sel.size, op=MPI.SUM) == 0:
        raise ValueError("the region selects no cell of the mesh")

    m = points.shape[0]
    nodes = msh.geometry.x[msh.geometry.dofmaps[0][sel]].astype(np.float64)  # (k, 4, 3)
    x0 = nodes[:, 0, :]
    jac = np.transpose(nodes[:, 1:, :] - x0[:, None, :], (0, 2, 1))  # columns x1-x0, x2-x0, x3-x0
    detj = np.abs(np.linalg.det(jac))
    x = x0[:, None, :] + np.einsum("kij,qj->kqi", jac, points)

    n = sel.size * m
    offset = msh.comm.exscan(n, op=MPI.SUM)
    offset = 0 if offset is None or msh.comm.rank == 0 else offset
    volume0 = (detj[:, None] * weights[None, :]).reshape(n)
    child = np.tile(locate_child(points), sel.size)
    return ParticleSet(
        x=x.reshape(n, 3),
        volume0=volume0,
        mass=np.repeat(rho, m) * volume0,
        cell=np.repeat(sel, m).astype(np.int32),
        xi=np.tile(points, (sel.size, 1)),
        child=child.astype(np.int32),
        gid=offset + np.arange(n, dtype=np.int64),
        material=np.repeat(mat, m),
    )
