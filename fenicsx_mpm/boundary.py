"""Boundary conditions: prescribed displacement increments on mesh-aligned boundaries.

A :class:`DisplacementBC` constrains chosen components of the P1-iso-P2
displacement increment at the nodes of a set of boundary facets. Its
``increment(x, fraction)`` gives the increment of a (part of a) load step at
the nodes' positions at the start of the step: zero for fixed supports and
rollers, a constant for a moved face, a rigid rotation for a vane blade, the
exact finite rigid motion of a structure (:func:`prescribed_motion`, driven by a
:class:`~fenicsx_mpm.motion.RigidBodyMotion` that can drive the grid too).

Every condition reports, from the out-of-balance force at its nodes, its
resultant force and its moment about its reference point (the structure's
current centre, the rotation centre, a point given as ``moment_point``, or the
origin), and conditions with an axis the torque about it and the axial force.
"""

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

import dolfinx
import dolfinx.fem

from fenicsx_mpm.motion import RigidBodyMotion, check_vector, is_finite_number
from fenicsx_mpm.search import RigidMotion

__all__ = [
    "DisplacementBC",
    "fixed",
    "prescribed",
    "prescribed_displacement",
    "prescribed_motion",
    "prescribed_rotation",
    "rotation_matrix",
]

Increment = Callable[[np.ndarray, float], np.ndarray]


def rotation_matrix(axis: Sequence[float], angle: float) -> np.ndarray:
    """Rotation by ``angle`` (radians, right-handed) about ``axis``, ``shape=(3, 3)``."""
    return RigidMotion.about_axis(angle, axis).rotation


@dataclass
class DisplacementBC:
    """Prescribed increments of some displacement components on a set of nodes.

    Attributes:
        name: Label used for its reaction (and torque) in the step results.
        nodes: Local node (block) indices of the iso space, owned and ghost, ``shape=(m,)``.
        components: Constrained components, subset of (0, 1, 2).
        increment: ``increment(x, fraction) -> shape=(m, 3)``: the increment over ``fraction``
            of a load step at node positions ``x`` (``shape=(m, 3)``) at the start of the step.
        axis: Axis of a rotation, for the torque; ``None`` otherwise.
        centre: A point on that axis.
        body: The structure whose motion the nodes follow, or ``None``; its current
            centre is the reference point of the moment.
        moment_point: The point the moment is taken about, if given (otherwise the
            body's current centre, ``centre``, or the origin), ``shape=(3,)``.
    """

    name: str
    nodes: np.ndarray
    components: tuple[int, ...]
    increment: Increment
    axis: np.ndarray | None = None
    centre: np.ndarray | None = None
    body: RigidBodyMotion | None = None
    moment_point: np.ndarray | None = None

    def reference_point(self) -> np.ndarray:
        """The point the moment is taken about, now, ``shape=(3,)``."""
        if self.moment_point is not None:
            return self.moment_point
        if self.body is not None:
            return self.body.current_centre
        return np.zeros(3) if self.centre is None else self.centre

    def on_nodes(self, nodes: np.ndarray) -> "DisplacementBC":
        """The same condition on another node set (e.g. with ghost copies added)."""
        return replace(self, nodes=nodes)

    @property
    def dofs(self) -> np.ndarray:
        """Unrolled local dof indices (node * 3 + component), ``shape=(m * len(components),)``."""
        c = np.asarray(self.components, dtype=np.int64)
        return (self.nodes[:, None].astype(np.int64) * 3 + c[None, :]).ravel()

    def values(self, x: np.ndarray, fraction: float) -> np.ndarray:
        """The prescribed increments at :attr:`dofs`, in the same order."""
        inc = np.asarray(self.increment(x[self.nodes], fraction), dtype=np.float64)
        inc = np.broadcast_to(inc, (self.nodes.size, 3))
        return inc[:, list(self.components)].ravel()


def _nodes_on_facets(V: dolfinx.fem.FunctionSpace, facets: np.ndarray, name: str) -> np.ndarray:
    """Nodes of ``V`` on local ``facets``, which are refused unless local facet indices.

    That the facets select a node on some rank is checked by ``MPMProblem.set_bcs``
    (collectively: one rank may legitimately hold none of them).
    """
    msh = V.mesh
    fdim = msh.topology.dim - 1
    msh.topology.create_entities(fdim)
    imap = msh.topology.index_map(fdim)
    num_local = imap.size_local + imap.num_ghosts
    f = np.asarray(facets)
    if f.ndim != 1 or (f.size and not np.issubdtype(f.dtype, np.integer)):
        raise ValueError(
            f"boundary condition {name!r}: facets must be a 1D array of local facet indices, "
            f"got shape {f.shape} and dtype {f.dtype}"
        )
    if f.size and (f.min() < 0 or f.max() >= num_local):
        raise ValueError(
            f"boundary condition {name!r}: facet indices must be in [0, {num_local}), got "
            f"[{f.min()}, {f.max()}]"
        )
    msh.topology.create_connectivity(fdim, msh.topology.dim)
    return dolfinx.fem.locate_dofs_topological(V, fdim, f.astype(np.int32))


def _point(point: Sequence[float] | None, name: str) -> np.ndarray | None:
    if point is None:
        return None
    return check_vector(point, f"boundary condition {name!r}: moment_point")


def _check_components(components: Sequence[int], name: str) -> tuple[int, ...]:
    try:
        comps = tuple(sorted(set(int(c) for c in components)))
    except (TypeError, ValueError):
        comps = ()
    if not comps or any(c not in (0, 1, 2) for c in comps):
        raise ValueError(
            f"boundary condition {name!r}: components must be a non-empty subset of "
            f"(0, 1, 2), got {components!r}"
        )
    return comps


def fixed(
    V: dolfinx.fem.FunctionSpace,
    facets: np.ndarray,
    *,
    components: Sequence[int] = (0, 1, 2),
    name: str = "fixed",
    moment_point: Sequence[float] | None = None,
) -> DisplacementBC:
    """Zero increments (a fixed support; one or two components make a roller)."""
    return DisplacementBC(
        name,
        _nodes_on_facets(V, facets, name),
        _check_components(components, name),
        lambda x, s: 0.0,
        moment_point=_point(moment_point, name),
    )


def prescribed(
    V: dolfinx.fem.FunctionSpace,
    facets: np.ndarray,
    increment: Increment,
    *,
    components: Sequence[int] = (0, 1, 2),
    name: str = "prescribed",
    moment_point: Sequence[float] | None = None,
) -> DisplacementBC:
    """A general prescribed increment ``increment(x, fraction) -> shape=(m, 3)`` at the nodes.

    ``x`` are the nodes' positions at the start of the step and ``fraction`` the part of
    the load step being taken (1 unless the step is cut).
    """
    if not callable(increment):
        raise ValueError(
            f"boundary condition {name!r}: increment must be a function increment(x, "
            f"fraction), got {increment!r}"
        )
    return DisplacementBC(
        name,
        _nodes_on_facets(V, facets, name),
        _check_components(components, name),
        increment,
        moment_point=_point(moment_point, name),
    )


def prescribed_displacement(
    V: dolfinx.fem.FunctionSpace,
    facets: np.ndarray,
    increment_per_step: Sequence[float],
    *,
    components: Sequence[int] = (0, 1, 2),
    name: str = "prescribed",
    moment_point: Sequence[float] | None = None,
) -> DisplacementBC:
    """A uniform increment per load step (``shape=(3,)``) on the constrained components."""
    inc = check_vector(increment_per_step, f"boundary condition {name!r}: increment_per_step")
    return DisplacementBC(
        name,
        _nodes_on_facets(V, facets, name),
        _check_components(components, name),
        lambda x, s: s * inc,
        moment_point=_point(moment_point, name),
    )


def prescribed_rotation(
    V: dolfinx.fem.FunctionSpace,
    facets: np.ndarray,
    *,
    axis: Sequence[float],
    centre: Sequence[float],
    angle_per_step: float,
    name: str = "rotation",
) -> DisplacementBC:
    """A rigid rotation of the nodes by ``angle_per_step`` per load step (all components)."""
    what = f"boundary condition {name!r}:"
    a = check_vector(axis, f"{what} axis", nonzero=True)
    a = a / np.linalg.norm(a)
    c = check_vector(centre, f"{what} centre")
    if not is_finite_number(angle_per_step):
        raise ValueError(f"{what} angle_per_step must be a finite number, got {angle_per_step!r}")

    def increment(x: np.ndarray, s: float) -> np.ndarray:
        R = rotation_matrix(a, s * angle_per_step)
        return (x - c) @ R.T + c - x

    return DisplacementBC(name, _nodes_on_facets(V, facets, name), (0, 1, 2), increment, a, c)


def prescribed_motion(
    V: dolfinx.fem.FunctionSpace,
    facets: np.ndarray,
    body: RigidBodyMotion,
    *,
    name: str = "structure",
) -> DisplacementBC:
    """The nodes move with a rigid structure (all components): a rough surface.

    The increment is the exact finite rigid motion of the (sub)step (rotation about the
    structure's current axis and translation, :meth:`RigidBodyMotion.increment`), not its
    linearisation. Give the same ``body`` to the grid (:class:`~fenicsx_mpm.motion.RigidGrid`
    or :class:`~fenicsx_mpm.motion.ZonedGrid`) to move the mesh with the structure; change
    its ``angle_per_step`` and ``translation_per_step`` between steps to change both. The
    moment is reported about the structure's current centre, the torque and axial force
    about its axis.

    Raises:
        ValueError: If ``body`` is not a :class:`~fenicsx_mpm.motion.RigidBodyMotion`.
    """
    if not isinstance(body, RigidBodyMotion):
        raise ValueError(
            f"boundary condition {name!r}: body must be a RigidBodyMotion, got {body!r}"
        )
    return DisplacementBC(
        name,
        _nodes_on_facets(V, facets, name),
        (0, 1, 2),
        body.increment,
        axis=body.axis,
        centre=body.centre,
        body=body,
    )
