"""Boundary conditions: prescribed displacement increments on mesh-aligned boundaries.

A :class:`DisplacementBC` constrains chosen components of the P1-iso-P2
displacement increment at the nodes of a set of boundary facets. Its
``increment(x, fraction)`` gives the increment of a (part of a) load step at
the nodes' positions at the start of the step: zero for fixed supports and
rollers, a constant for a moved face, a rigid rotation for a vane blade.
Reactions and torques are read from the out-of-balance force at these nodes.
"""

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

import dolfinx
import dolfinx.fem

from fenicsx_mpm.search import RigidMotion

__all__ = [
    "DisplacementBC",
    "fixed",
    "prescribed",
    "prescribed_displacement",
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
    """

    name: str
    nodes: np.ndarray
    components: tuple[int, ...]
    increment: Increment
    axis: np.ndarray | None = None
    centre: np.ndarray | None = None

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


def _nodes_on_facets(V: dolfinx.fem.FunctionSpace, facets: np.ndarray) -> np.ndarray:
    msh = V.mesh
    fdim = msh.topology.dim - 1
    msh.topology.create_connectivity(fdim, msh.topology.dim)
    return dolfinx.fem.locate_dofs_topological(V, fdim, np.asarray(facets, dtype=np.int32))


def _check_components(components: Sequence[int]) -> tuple[int, ...]:
    comps = tuple(sorted(set(int(c) for c in components)))
    if not comps or any(c not in (0, 1, 2) for c in comps):
        raise ValueError(f"components must be a non-empty subset of (0, 1, 2), got {components}")
    return comps


def fixed(
    V: dolfinx.fem.FunctionSpace,
    facets: np.ndarray,
    *,
    components: Sequence[int] = (0, 1, 2),
    name: str = "fixed",
) -> DisplacementBC:
    """Zero increments (a fixed support; one or two components make a roller)."""
    return DisplacementBC(
        name, _nodes_on_facets(V, facets), _check_components(components), lambda x, s: 0.0
    )


def prescribed(
    V: dolfinx.fem.FunctionSpace,
    facets: np.ndarray,
    increment: Increment,
    *,
    components: Sequence[int] = (0, 1, 2),
    name: str = "prescribed",
) -> DisplacementBC:
    """A general prescribed increment ``increment(x, fraction) -> shape=(m, 3)`` at the nodes.

    ``x`` are the nodes' positions at the start of the step and ``fraction`` the part of
    the load step being taken (1 unless the step is cut).
    """
    return DisplacementBC(
        name, _nodes_on_facets(V, facets), _check_components(components), increment
    )


def prescribed_displacement(
    V: dolfinx.fem.FunctionSpace,
    facets: np.ndarray,
    increment_per_step: Sequence[float],
    *,
    components: Sequence[int] = (0, 1, 2),
    name: str = "prescribed",
) -> DisplacementBC:
    """A uniform increment per load step (``shape=(3,)``) on the constrained components."""
    inc = np.asarray(increment_per_step, dtype=np.float64).reshape(3)
    return DisplacementBC(
        name, _nodes_on_facets(V, facets), _check_components(components), lambda x, s: s * inc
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
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    c = np.asarray(centre, dtype=np.float64)

    def increment(x: np.ndarray, s: float) -> np.ndarray:
        R = rotation_matrix(a, s * angle_per_step)
        return (x - c) @ R.T + c - x

    return DisplacementBC(name, _nodes_on_facets(V, facets), (0, 1, 2), increment, a, c)
