"""Motion of the background grid between load steps.

* ``"reset"``: standard MPM, the grid returns to its initial position after every
  step and the particles are searched for again;
* ``"follow"``: the grid moves with the body (no search needed: particles keep
  their cell and reference coordinates), as in the paper's stretch test;
* :class:`RigidRotation`: the grid rotates rigidly about an axis (the vane's
  moving mesh); particles are searched for in the mesh's own frame, so the
  search's cached inverse Jacobians stay valid.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from fenicsx_mpm.search import RigidMotion

__all__ = ["MeshMotion", "RigidRotation", "as_mesh_motion", "check_vector", "is_finite_number"]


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


@dataclass
class RigidRotation:
    """The grid rotates by ``angle_per_step`` about ``axis`` through ``centre`` each step.

    Raises:
        ValueError: If ``axis`` or ``centre`` is not 3 finite numbers, ``axis`` has zero
            length, or an angle is not finite.

    Attributes:
        axis: Rotation axis, ``shape=(3,)``.
        centre: A point on the axis, ``shape=(3,)``.
        angle_per_step: Rotation per load step (radians).
        angle: The grid's current angle from its initial position.
    """

    axis: Sequence[float]
    centre: Sequence[float]
    angle_per_step: float
    angle: float = field(default=0.0)

    def __post_init__(self) -> None:
        self.axis = check_vector(self.axis, "RigidRotation: axis", nonzero=True)
        self.centre = check_vector(self.centre, "RigidRotation: centre")
        for name in ("angle_per_step", "angle"):
            value = getattr(self, name)
            if not is_finite_number(value):
                raise ValueError(f"RigidRotation: {name} must be a finite number, got {value!r}")

    def frame(self, angle: float | None = None) -> RigidMotion:
        """The grid's rigid motion at ``angle`` (default: the current angle), for the search."""
        return RigidMotion.about_axis(
            self.angle if angle is None else angle, self.axis, self.centre
        )

    @property
    def R(self) -> np.ndarray:
        """Current rotation of the grid from its initial position, ``shape=(3, 3)``."""
        return self.frame().rotation

    def grid_displacement(self, X: np.ndarray) -> np.ndarray:
        """Displacement of initial grid points ``X`` (``shape=(n, 3)``) to the current grid."""
        return self.frame().to_current(X) - X


MeshMotion = str | RigidRotation


def as_mesh_motion(motion: MeshMotion) -> MeshMotion:
    """Validate a mesh-motion argument.

    Raises:
        ValueError: For anything but ``"reset"``, ``"follow"`` or a :class:`RigidRotation`.
    """
    if isinstance(motion, RigidRotation) or motion in ("reset", "follow"):
        return motion
    raise ValueError(f"mesh_motion must be 'reset', 'follow' or a RigidRotation, got {motion!r}")
