"""Motion of the background grid between load steps, and of the rigid structures driving it.

Every grid motion is a :class:`GridMotion`: the problem asks it, at the end of each
converged (sub)step, for a :class:`GridStep` (the new grid displacement ``Ug`` of the
initial mesh, the map from current positions back to the initial mesh for the search and
the migration, and the grid's turn for the Newton predictor), and commits it. The driver
never asks which motion it holds.

* :class:`ResetGrid` (``"reset"``): standard MPM, the grid returns to its initial position
  after every step and the particles are searched for again;
* :class:`FollowBody` (``"follow"``): the grid moves with the body (no search: particles
  keep their cell and reference coordinates), as in the paper's stretch test;
* :class:`RigidGrid`: the grid moves rigidly with a :class:`RigidBodyMotion`, rotation
  about an axis and translation together (a screw motion); :class:`RigidRotation` is the
  rotation alone (the vane's moving mesh);
* :class:`ZonedGrid`: the moving mesh of Beuth (2012) and Jassim et al. (2013) along an
  axis: a slab of the mesh holding the structure moves with it, the zones between it and
  the fixed ends of the mesh are compressed or extended (their nodes moved in proportion
  to their distance from the fixed end), and the whole mesh may also turn about the axis.

Each motion maps every P2 parent affinely (a rigid map, or one that is affine on each
zone with zone boundaries on planes of mesh facets), so the split into 8 children and the
search's cached pull-backs stay valid: particles are found by walking in the initial mesh
after mapping their positions back.

A :class:`RigidBodyMotion` is the prescribed motion of a structure (a vane blade, a pile):
per load step a rotation about its axis through its centre and a translation. The same
object drives the boundary condition on the structure's facets
(:func:`fenicsx_mpm.boundary.prescribed_motion`) and the grid tied to it, so a scene
states the structure's motion once; the problem advances it once per (sub)step.
"""

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fenicsx_mpm.search import RigidMotion

__all__ = [
    "FollowBody",
    "GridMotion",
    "GridStep",
    "MeshMotion",
    "ResetGrid",
    "RigidBodyMotion",
    "RigidGrid",
    "RigidRotation",
    "ZonedGrid",
    "as_mesh_motion",
    "check_vector",
    "is_finite_number",
]


def is_finite_number(value) -> bool:
    """Whether ``value`` is one finite real number (a Python or NumPy scalar, or 0-d array)."""
    try:
        return np.ndim(value) == 0 and bool(np.isfinite(float(value)))
    except (TypeError, ValueError):
        return False


def check_vector(value, what: str, *, nonzero: bool = False) -> np.ndarray:
    """``value`` as a float array of shape (3,), refused unless finite (and non-zero).

    Args:
        value: The vector.
        what: Its name, for the message (e.g. ``"prescribed_rotation: axis"``).
        nonzero: Refuse a vector of zero length (a rotation axis).

    Raises:
        ValueError: If ``value`` is not 3 finite numbers, or is zero with ``nonzero``.
    """
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be 3 numbers, got {value!r}") from None
    if v.shape != (3,):
        raise ValueError(f"{what} must have shape (3,), got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what} must be finite, got {v.tolist()}")
    if nonzero and not np.linalg.norm(v) > 0.0:
        raise ValueError(f"{what} has zero length: a rotation axis needs a direction")
    return v


def _check_number(value, what: str) -> float:
    if not is_finite_number(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    return RigidMotion.about_axis(angle, axis).rotation


# ---------------------------------------------------------------------- the structure
class RigidBodyMotion:
    """The prescribed rigid motion of a structure, load step by load step.

    In each load step the structure turns by ``angle_per_step`` (radians, right-handed)
    about ``axis`` through its current centre and translates by ``translation_per_step``;
    a cut step takes the same fraction of both. Rotation alone and translation alone are
    the special cases of zero translation or zero angle; a translation along the axis
    makes a screw motion (advance per turn ``2π |t| / |angle|``).

    Args:
        axis: Rotation axis, ``shape=(3,)`` (normalised here).
        centre: A point on the axis in the initial position, ``shape=(3,)``.
        angle_per_step: Rotation per load step (radians).
        translation_per_step: Translation per load step, ``shape=(3,)``.
        angle: The rotation done so far (radians).
        translation: The translation done so far, ``shape=(3,)``.

    Raises:
        ValueError: If a vector is not 3 finite numbers, ``axis`` has zero length, or an
            angle is not finite.

    Attributes:
        angle_per_step, translation_per_step: The rates, changed between steps at will.
        angle, translation: The motion done so far (the structure's current pose).
    """

    def __init__(
        self,
        axis: Sequence[float] = (0.0, 0.0, 1.0),
        centre: Sequence[float] = (0.0, 0.0, 0.0),
        *,
        angle_per_step: float = 0.0,
        translation_per_step: Sequence[float] = (0.0, 0.0, 0.0),
        angle: float = 0.0,
        translation: Sequence[float] = (0.0, 0.0, 0.0),
        name: str = "RigidBodyMotion",
    ):
        a = check_vector(axis, f"{name}: axis", nonzero=True)
        self.axis = a / np.linalg.norm(a)
        self.centre = check_vector(centre, f"{name}: centre")
        self._name = name
        self.angle_per_step = angle_per_step
        self.translation_per_step = translation_per_step
        self.angle = _check_number(angle, f"{name}: angle")
        self.translation = check_vector(translation, f"{name}: translation")

    @property
    def angle_per_step(self) -> float:
        """Rotation per load step (radians)."""
        return self._angle_per_step

    @angle_per_step.setter
    def angle_per_step(self, value: float) -> None:
        self._angle_per_step = _check_number(value, f"{self._name}: angle_per_step")

    @property
    def translation_per_step(self) -> np.ndarray:
        """Translation per load step, ``shape=(3,)``."""
        return self._translation_per_step

    @translation_per_step.setter
    def translation_per_step(self, value: Sequence[float]) -> None:
        self._translation_per_step = check_vector(value, f"{self._name}: translation_per_step")

    @property
    def current_centre(self) -> np.ndarray:
        """The point of the axis that started at ``centre``, now, ``shape=(3,)``."""
        return self.centre + self.translation

    def pose(self, fraction: float = 0.0) -> RigidMotion:
        """Initial → current positions after ``fraction`` of the next load step."""
        return RigidMotion(
            rotation=_rotation(self.axis, self.angle + fraction * self.angle_per_step),
            centre=self.centre,
            translation=self.translation + fraction * self.translation_per_step,
        )

    def step_rotation(self, fraction: float) -> np.ndarray:
        """The turn over ``fraction`` of the next load step, ``shape=(3, 3)``."""
        return _rotation(self.axis, fraction * self.angle_per_step)

    def increment(self, x: np.ndarray, fraction: float) -> np.ndarray:
        """Exact displacement of points ``x`` (current, ``shape=(m, 3)``) over ``fraction``.

        The finite rigid increment, not its linearisation: about the current axis
        ``x' = c + t + R(fΔθ) (x − c − t) + f Δt``.
        """
        c = self.current_centre
        R = self.step_rotation(fraction)
        return (x - c) @ R.T + c + fraction * self.translation_per_step - x

    def commit(self, fraction: float) -> None:
        """Take ``fraction`` of the load step's motion (the problem calls it once per step)."""
        self.angle += fraction * self.angle_per_step
        self.translation = self.translation + fraction * self.translation_per_step

    def state(self) -> dict[str, Any]:
        """The motion done so far (JSON-serialisable)."""
        return {"angle": float(self.angle), "translation": [float(v) for v in self.translation]}

    def set_state(self, state: dict[str, Any]) -> None:
        """Set the motion done so far (from :meth:`state`)."""
        self.angle = float(state["angle"])
        self.translation = np.asarray(state["translation"], dtype=np.float64).reshape(3)

    def settings(self) -> dict[str, Any]:
        """What a problem continuing from a checkpoint must share (axis, centre, rates)."""
        return {
            "axis": [float(v) for v in self.axis],
            "centre": [float(v) for v in self.centre],
            "angle_per_step": float(self.angle_per_step),
            "translation_per_step": [float(v) for v in self.translation_per_step],
        }


# ---------------------------------------------------------------------- grid motions
@dataclass(frozen=True)
class GridStep:
    """The grid at the end of a converged (sub)step, before it is committed.

    Attributes:
        Ug: Grid displacement of the initial nodes, ``shape=(num_nodes * 3,)``.
        to_mesh: Maps current positions (``shape=(n, 3)``) to the initial mesh, where the
            search walks; ``None`` if the particles keep their cells (the grid follows
            them).
        turn: The grid's rotation over the (sub)step, ``shape=(3, 3)``, or ``None``: the
            previous increment is carried with it to start the next step's Newton.
    """

    Ug: np.ndarray
    to_mesh: Any
    turn: np.ndarray | None


class GridMotion(ABC):
    """How the background grid moves from one load step to the next.

    A motion is bound once to the problem's mesh and initial nodes (:meth:`bind`, which
    refuses a motion the mesh cannot take); then, at every converged (sub)step,
    :meth:`step` gives the grid's new position and :meth:`commit` takes it.
    """

    kind: str = ""

    def bind(self, msh, X_nodes: np.ndarray) -> None:  # noqa: B027  (optional hook)
        """Check the motion against the mesh (collective); refuse what it cannot take.

        Args:
            msh: The mesh of P2 parents.
            X_nodes: Initial positions of the grid nodes (owned and ghost),
                ``shape=(num_nodes, 3)``.
        """

    def check_step(self, fraction: float) -> None:  # noqa: B027  (optional hook)
        """Refuse, before any work, a (sub)step the grid cannot take (a zone squeezed flat).

        Raises:
            ValueError: Naming what the step would do to the mesh.
        """

    @property
    def locates_particles(self) -> bool:
        """Whether the particles are found by the search after each step."""
        return True

    @abstractmethod
    def step(self, X_nodes: np.ndarray, Ug: np.ndarray, du: np.ndarray, fraction: float):
        """The grid at the end of a converged (sub)step covering ``fraction`` of a step.

        Args:
            X_nodes: Initial node positions, ``shape=(num_nodes, 3)``.
            Ug: Grid displacement at the start of the (sub)step, ``shape=(num_nodes * 3,)``.
            du: The converged increment, ``shape=(num_nodes * 3,)``.
            fraction: The part of the load step taken.

        Returns:
            A :class:`GridStep`.
        """

    def commit(self, step: GridStep) -> None:  # noqa: B027  (optional hook)
        """Take the (sub)step's motion into the motion's state."""

    def bodies(self) -> list[RigidBodyMotion]:
        """The structures whose motion this grid follows (advanced by the problem)."""
        return []

    def state(self) -> dict[str, Any]:
        """The state to checkpoint (JSON-serialisable)."""
        return {}

    def set_state(self, state: dict[str, Any]) -> None:  # noqa: B027  (optional hook)
        """Restore a state from :meth:`state`."""

    def settings(self) -> dict[str, Any]:
        """What a problem continuing from a checkpoint must share."""
        return {"kind": self.kind}


class ResetGrid(GridMotion):
    """Standard MPM: the grid returns to its initial position after every step."""

    kind = "reset"

    def step(self, X_nodes, Ug, du, fraction):  # noqa: D102
        return GridStep(np.zeros_like(Ug), _identity, None)


class FollowBody(GridMotion):
    """The grid moves with the body: its nodes take the converged increment."""

    kind = "follow"

    @property
    def locates_particles(self) -> bool:  # noqa: D102
        return False

    def step(self, X_nodes, Ug, du, fraction):  # noqa: D102
        return GridStep(Ug + du, None, None)


def _identity(x: np.ndarray) -> np.ndarray:
    return x


class RigidGrid(GridMotion):
    """The grid moves rigidly with a structure: its rotation and translation together.

    Args:
        body: The structure's motion (shared with its boundary condition).
    """

    kind = "rigid"

    def __init__(self, body: RigidBodyMotion):
        if not isinstance(body, RigidBodyMotion):
            raise ValueError(f"RigidGrid: body must be a RigidBodyMotion, got {body!r}")
        self.body = body

    def step(self, X_nodes, Ug, du, fraction):  # noqa: D102
        pose = self.body.pose(fraction)
        turn = self.body.step_rotation(fraction) if self.body.angle_per_step else None
        return GridStep((pose.to_current(X_nodes) - X_nodes).ravel(), pose.to_mesh_frame, turn)

    def bodies(self) -> list[RigidBodyMotion]:  # noqa: D102
        return [self.body]

    def settings(self) -> dict[str, Any]:  # noqa: D102
        return {"kind": self.kind, **self.body.settings()}

    # The grid's pose, for pictures and writers.
    @property
    def R(self) -> np.ndarray:
        """Current rotation of the grid from its initial position, ``shape=(3, 3)``."""
        return _rotation(self.body.axis, self.body.angle)

    def frame(self, angle: float | None = None) -> RigidMotion:
        """The grid's rigid motion now (or at ``angle``, the translation as now)."""
        pose = self.body.pose()
        if angle is None:
            return pose
        return RigidMotion(_rotation(self.body.axis, angle), pose.centre, pose.translation)

    def grid_displacement(self, X: np.ndarray) -> np.ndarray:
        """Displacement of initial grid points ``X`` (``shape=(n, 3)``) to the current grid."""
        return self.frame().to_current(X) - X


class RigidRotation(RigidGrid):
    """The grid rotates by ``angle_per_step`` about ``axis`` through ``centre`` each step.

    A :class:`RigidGrid` whose structure only turns; ``angle_per_step`` and ``angle`` are
    those of its :attr:`body`.

    Raises:
        ValueError: If ``axis`` or ``centre`` is not 3 finite numbers, ``axis`` has zero
            length, or an angle is not finite.
    """

    kind = "rotation"

    def __init__(
        self,
        axis: Sequence[float],
        centre: Sequence[float],
        angle_per_step: float,
        angle: float = 0.0,
    ):
        super().__init__(
            RigidBodyMotion(
                axis, centre, angle_per_step=angle_per_step, angle=angle, name="RigidRotation"
            )
        )
        self._axis = check_vector(axis, "RigidRotation: axis", nonzero=True)

    @property
    def axis(self) -> np.ndarray:
        """The rotation axis as given, ``shape=(3,)``."""
        return self._axis

    @property
    def centre(self) -> np.ndarray:
        """A point on the axis, ``shape=(3,)``."""
        return self.body.centre

    @property
    def angle_per_step(self) -> float:
        """Rotation per load step (radians)."""
        return self.body.angle_per_step

    @angle_per_step.setter
    def angle_per_step(self, value: float) -> None:
        self.body.angle_per_step = value

    @property
    def angle(self) -> float:
        """The grid's current angle from its initial position."""
        return self.body.angle

    @angle.setter
    def angle(self, value: float) -> None:
        self.body.angle = _check_number(value, "RigidRotation: angle")

    def settings(self) -> dict[str, Any]:  # noqa: D102
        b = self.body.settings()
        return {"kind": self.kind, **{k: b[k] for k in ("axis", "centre", "angle_per_step")}}


class ZonedGrid(GridMotion):
    """A moving mesh along an axis: a slab moves with the structure, zones take up the rest.

    Along the axis ``e`` of the structure's motion, with ``ζ = (X − c)·e`` measured from
    its centre ``c`` in the initial mesh, the grid is split by planes normal to ``e``:

    * the **structure zone** ``ζ_lo ≤ ζ ≤ ζ_hi`` moves with the structure's advance ``d``
      (its translation along ``e``);
    * the zones ``ζ_min ≤ ζ ≤ ζ_lo`` and ``ζ_hi ≤ ζ ≤ ζ_max`` between it and the fixed ends
      move in proportion to the distance from their fixed end, so the one ahead of the
      structure is compressed and the one behind it extended (Beuth 2012; Jassim et al.
      2013); beyond ``ζ_min`` and ``ζ_max`` the grid does not advance;
    * the whole grid also turns with the structure about its axis (a rotation about ``e``
      commutes with a stretch along it).

    So the grid's current position is ``x = c + R(θ) (X − c) + s(ζ) e``, with ``s``
    piecewise linear in ``ζ``. Every parent lies in one zone (its boundaries must be
    planes of mesh facets, checked by :meth:`bind`), so every parent is mapped affinely.

    Args:
        body: The structure's motion; its translation must be along its axis.
        structure: ``(ζ_lo, ζ_hi)``, the slab moving with the structure.
        ends: ``(ζ_min, ζ_max)``, the fixed ends of the compressing and extending zones
            (default: the mesh's extent along the axis).
        max_compression: The largest relative shortening of a zone along the axis
            (default 0.5: a parent may shrink to half its height); a step that would
            compress more is refused before it is taken.

    Raises:
        ValueError: If the structure zone is empty, a zone has no length, or
            ``max_compression`` is not in (0, 1).
    """

    kind = "zoned"

    def __init__(
        self,
        body: RigidBodyMotion,
        structure: Sequence[float],
        *,
        ends: Sequence[float] | None = None,
        max_compression: float = 0.5,
    ):
        if not isinstance(body, RigidBodyMotion):
            raise ValueError(f"ZonedGrid: body must be a RigidBodyMotion, got {body!r}")
        self.body = body
        lo, hi = (_check_number(z, "ZonedGrid: structure") for z in structure)
        if not hi > lo:
            raise ValueError(
                f"ZonedGrid: structure must be (ζ_lo, ζ_hi) with ζ_hi > ζ_lo, got "
                f"{tuple(structure)}"
            )
        self.structure = (lo, hi)
        self.ends = None
        if ends is not None:
            self.ends = tuple(_check_number(z, "ZonedGrid: ends") for z in ends)
        if not (is_finite_number(max_compression) and 0.0 < max_compression < 1.0):
            raise ValueError(
                f"ZonedGrid: max_compression must be in (0, 1), got {max_compression!r}"
            )
        self.max_compression = float(max_compression)
        self._check_ends()

    def _check_ends(self) -> None:
        if self.ends is None:
            return
        lo, hi = self.structure
        zmin, zmax = self.ends
        if not (zmin < lo and hi < zmax):
            raise ValueError(
                f"ZonedGrid: the fixed ends {self.ends} must lie outside the structure zone "
                f"{self.structure} (ζ_min < ζ_lo and ζ_hi < ζ_max): a zone has no length"
            )

    def _zeta(self, X: np.ndarray) -> np.ndarray:
        return (X - self.body.centre) @ self.body.axis

    def bind(self, msh, X_nodes):  # noqa: D102
        from mpi4py import MPI

        comm = msh.comm
        zeta = self._zeta(msh.geometry.x)
        if self.ends is None:
            self.ends = (
                comm.allreduce(float(zeta.min(initial=np.inf)), op=MPI.MIN),
                comm.allreduce(float(zeta.max(initial=-np.inf)), op=MPI.MAX),
            )
            self._check_ends()
        # Every parent within one zone: no cell may straddle a zone plane.
        ncells = msh.topology.index_map(3).size_local
        cz = zeta[msh.geometry.dofmaps[0][:ncells]]
        span = float(np.ptp(zeta)) if zeta.size else 1.0
        tol = 1e-9 * max(span, 1.0)
        for label, z in (
            ("ζ_min", self.ends[0]),
            ("ζ_lo", self.structure[0]),
            ("ζ_hi", self.structure[1]),
            ("ζ_max", self.ends[1]),
        ):
            straddle = np.count_nonzero((cz.min(axis=1) < z - tol) & (cz.max(axis=1) > z + tol))
            straddle = comm.allreduce(int(straddle), op=MPI.SUM)
            if straddle:
                point = self.body.centre + z * self.body.axis
                raise ValueError(
                    f"ZonedGrid: the zone plane {label} = {z:g} (through "
                    f"{np.round(point, 12).tolist()}, normal {self.body.axis.tolist()}) does "
                    f"not lie on mesh facets: {straddle} cells straddle it"
                )
        off = np.linalg.norm(
            self.body.translation_per_step
            - (self.body.translation_per_step @ self.body.axis) * self.body.axis
        )
        if off > 1e-12 * max(1.0, np.linalg.norm(self.body.translation_per_step)):
            raise ValueError("ZonedGrid: the structure's translation must be along its axis")

    def _advance(self, fraction: float) -> float:
        b = self.body
        t = b.translation + fraction * b.translation_per_step
        if np.linalg.norm(t - (t @ b.axis) * b.axis) > 1e-12 * max(1.0, np.linalg.norm(t)):
            raise ValueError("ZonedGrid: the structure's translation must be along its axis")
        return float(t @ b.axis)

    def _knots(self, d: float) -> tuple[np.ndarray, np.ndarray]:
        """Initial and current ζ of the zone planes at advance ``d``."""
        zmin, zmax = self.ends
        lo, hi = self.structure
        initial = np.array([zmin, lo, hi, zmax])
        return initial, initial + np.array([0.0, d, d, 0.0])

    def stretches(self, fraction: float = 0.0) -> tuple[float, float]:
        """Length ratios (current / initial) of the zones below and above the structure."""
        initial, current = self._knots(self._advance(fraction))
        lengths0, lengths = np.diff(initial), np.diff(current)
        return float(lengths[0] / lengths0[0]), float(lengths[2] / lengths0[2])

    def check_step(self, fraction):  # noqa: D102
        lower, upper = self.stretches(fraction)
        for label, ratio in (("below ζ_lo", lower), ("above ζ_hi", upper)):
            if ratio < 1.0 - self.max_compression:
                raise ValueError(
                    f"ZonedGrid: the step would compress the zone {label} to {ratio:.3g} of "
                    f"its length, beyond max_compression = {self.max_compression:g} (remesh, "
                    "or place the structure zone further from the fixed end)"
                )

    def _pose(self, fraction: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rotation and the zone planes' initial and current ζ after ``fraction`` of a step."""
        b = self.body
        R = _rotation(b.axis, b.angle + fraction * b.angle_per_step)
        return (R, *self._knots(self._advance(fraction)))

    def _to_current(self, X: np.ndarray, pose) -> np.ndarray:
        R, initial, current = pose
        c, e = self.body.centre, self.body.axis
        zeta = (X - c) @ e
        return c + (X - c) @ R.T + (np.interp(zeta, initial, current) - zeta)[:, None] * e

    def _to_mesh(self, x: np.ndarray, pose) -> np.ndarray:
        R, initial, current = pose
        c, e = self.body.centre, self.body.axis
        y = x - c
        zeta_now = y @ e
        zeta0 = np.interp(zeta_now, current, initial)  # s is monotone: invert piecewise
        return c + (y - (zeta_now - zeta0)[:, None] * e) @ R

    def map_to_current(self, X: np.ndarray, fraction: float = 0.0) -> np.ndarray:
        """Initial positions ``X`` (``shape=(n, 3)``) → current grid positions."""
        return self._to_current(X, self._pose(fraction))

    def map_to_mesh(self, x: np.ndarray, fraction: float = 0.0) -> np.ndarray:
        """Current positions ``x`` (``shape=(n, 3)``) → initial mesh (the inverse map)."""
        return self._to_mesh(x, self._pose(fraction))

    def step(self, X_nodes, Ug, du, fraction):  # noqa: D102
        b = self.body
        turn = b.step_rotation(fraction) if b.angle_per_step else None
        pose = self._pose(fraction)  # frozen: the map stays that of this step after commit
        Ug_new = (self._to_current(X_nodes, pose) - X_nodes).ravel()
        return GridStep(Ug_new, lambda x: self._to_mesh(x, pose), turn)

    def bodies(self) -> list[RigidBodyMotion]:  # noqa: D102
        return [self.body]

    def settings(self) -> dict[str, Any]:  # noqa: D102
        return {
            "kind": self.kind,
            **self.body.settings(),
            "structure": [float(z) for z in self.structure],
            "ends": None if self.ends is None else [float(z) for z in self.ends],
            "max_compression": self.max_compression,
        }


MeshMotion = str | GridMotion

_NAMED = {"reset": ResetGrid, "follow": FollowBody}


def as_mesh_motion(motion: MeshMotion) -> GridMotion:
    """The grid motion named or given (``"reset"``, ``"follow"`` or a :class:`GridMotion`).

    Raises:
        ValueError: For anything else.
    """
    if isinstance(motion, GridMotion):
        return motion
    if isinstance(motion, str) and motion in _NAMED:
        return _NAMED[motion]()
    raise ValueError(
        f"mesh_motion must be 'reset', 'follow' or a RigidRotation (or another GridMotion: "
        f"RigidGrid, ZonedGrid), got {motion!r}"
    )
