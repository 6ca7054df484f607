"""Material points as a structure of arrays.

A :class:`ParticleSet` holds, for the particles owned by this MPI rank, every
per-point quantity of the analysis as one numpy array each; nothing is stored
per particle as a Python object. Generation rules live in
:mod:`fenicsx_mpm.generation`.
"""

from dataclasses import dataclass, field, fields

import numpy as np

__all__ = ["ParticleSet"]


# Shape of one particle's entry of each field, and the fields holding integers.
_TRAILING: dict[str, tuple[int, ...]] = {
    "x": (3,),
    "volume0": (),
    "mass": (),
    "cell": (),
    "xi": (3,),
    "child": (),
    "gid": (),
    "material": (),
    "volume": (),
    "F": (3, 3),
    "be": (3, 3),
    "tau": (3, 3),
    "eps_p": (),
    "strength": (),
}
_INTEGER = ("cell", "child", "gid", "material")


@dataclass
class ParticleSet:
    """The material points owned by this rank.

    Attributes:
        x: Current positions, ``shape=(n, 3)``.
        volume0: Initial volumes, ``shape=(n,)``.
        volume: Current volumes, ``det(F) * volume0`` (updated by each step's ``det ΔF̄``),
            ``shape=(n,)``.
        mass: Masses, ``shape=(n,)``.
        F: Deformation gradients, ``shape=(n, 3, 3)``.
        be: Elastic left Cauchy–Green tensors bᵉ, ``shape=(n, 3, 3)``.
        tau: Kirchhoff stresses, ``shape=(n, 3, 3)``.
        eps_p: Accumulated plastic multiplier (equivalent plastic strain measure), ``shape=(n,)``.
        cell: Local index of the parent cell holding each particle, ``shape=(n,)``.
        child: Index 0..7 of the linear child of the parent, ``shape=(n,)``.
        xi: Reference coordinates in the parent cell, ``shape=(n, 3)``.
        material: Material id, ``shape=(n,)``.
        gid: Global particle id, stable through the analysis, ``shape=(n,)``.
        strength: The particle's own strength, as a multiple of its material's (ρ_y of a
            von Mises material; 1 by default): soils whose strength varies with depth, a
            weaker interface layer, ``shape=(n,)``.

    Raises:
        ValueError: If an array does not have the shape above (``n`` the rows of ``x``) or
            ``cell``, ``child``, ``gid`` or ``material`` is not an integer array.

    Note:
        ``cell == -1`` means "no cell": the particle is outside the mesh.
    """

    x: np.ndarray
    volume0: np.ndarray
    mass: np.ndarray
    cell: np.ndarray
    xi: np.ndarray
    child: np.ndarray
    gid: np.ndarray
    material: np.ndarray = field(default=None)  # type: ignore[assignment]
    volume: np.ndarray = field(default=None)  # type: ignore[assignment]
    F: np.ndarray = field(default=None)  # type: ignore[assignment]
    be: np.ndarray = field(default=None)  # type: ignore[assignment]
    tau: np.ndarray = field(default=None)  # type: ignore[assignment]
    eps_p: np.ndarray = field(default=None)  # type: ignore[assignment]
    strength: np.ndarray = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if not isinstance(self.x, np.ndarray) or self.x.ndim != 2 or self.x.shape[1] != 3:
            raise ValueError(f"ParticleSet.x must have shape (n, 3), got {np.shape(self.x)}")
        n = self.x.shape[0]
        eye = np.broadcast_to(np.eye(3), (n, 3, 3))
        defaults = {
            "material": lambda: np.zeros(n, dtype=np.int32),
            "volume": lambda: self.volume0.copy(),
            "F": lambda: eye.copy(),
            "be": lambda: eye.copy(),
            "tau": lambda: np.zeros((n, 3, 3)),
            "eps_p": lambda: np.zeros(n),
            "strength": lambda: np.ones(n),
        }
        for name, make in defaults.items():
            if getattr(self, name) is None:
                setattr(self, name, make())
        for f in fields(self):
            a = getattr(self, f.name)
            shape = (n, *_TRAILING[f.name])
            if not isinstance(a, np.ndarray) or a.shape != shape:
                raise ValueError(
                    f"ParticleSet.{f.name} must have shape {shape} (n = {n} rows of x), got "
                    f"{np.shape(a)}"
                )
            if f.name in _INTEGER and not (np.issubdtype(a.dtype, np.integer) or a.size == 0):
                raise ValueError(f"ParticleSet.{f.name} must be integer, got dtype {a.dtype}")

    def __len__(self) -> int:
        return self.x.shape[0]

    @property
    def J(self) -> np.ndarray:
        """Volume ratios ``volume / volume0`` (``det F`` in exact arithmetic), ``shape=(n,)``.

        The volume is updated by each step's ``det ΔF̄``, so the ratio stays exact where a
        strongly stretched ``F`` has lost its determinant to round-off.
        """
        return self.volume / self.volume0

    def take(self, index: np.ndarray) -> "ParticleSet":
        """A new set with the rows ``index`` (a boolean mask or integer indices) of every array."""
        return ParticleSet(**{f.name: getattr(self, f.name)[index].copy() for f in fields(self)})

    def copy(self) -> "ParticleSet":
        """A deep copy (used to restore the last converged state)."""
        return ParticleSet(**{f.name: getattr(self, f.name).copy() for f in fields(self)})

    @staticmethod
    def concatenate(sets: "list[ParticleSet]") -> "ParticleSet":
        """Join particle sets row-wise (e.g. after particles migrate between ranks)."""
        return ParticleSet(
            **{
                f.name: np.concatenate([getattr(s, f.name) for s in sets])
                for f in fields(ParticleSet)
            }
        )

    def arrays(self) -> dict[str, np.ndarray]:
        """All arrays by name (for migration between ranks and output)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}
