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

__all__ = ["MeshMotion", "RigidRotation", "as_mesh_motion"]


@dataclass
class RigidRotation:
    """The grid rotates by ``angle_per_step`` about ``axis`` through ``centre`` each step.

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
