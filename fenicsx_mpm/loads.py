"""Surface loads on mesh facets: tractions and pressures, ramped over the load steps.

A :class:`SurfaceLoad` acts on a set of exterior facets of the mesh where the body's
boundary lies on them (a grid that follows the body, or a face that the grid keeps on the
body's boundary). Each load step adds ``per_step`` to the load so far (a cut step the same
fraction of it), and the nodal forces of the total load enter the out-of-balance force.

The nodal forces are exact for the P1-iso-P2 space: every facet is the union of its 4
sub-triangles (vertices and edge midpoints), on each of which the basis is linear, so a
uniform load ``q`` over a sub-triangle of area ``A`` gives ``q A / 3`` at each of its
three nodes.

* :func:`traction`: a dead load, force per unit area of the *initial* facets in a fixed
  direction (a nominal traction); the nodal forces do not depend on the motion.
* :func:`pressure`: a normal pressure on the facets as the grid stands at the start of
  each (sub)step (positive towards the body). The area and normal are those of the
  step's start, so over a step in which the loaded face turns or stretches the load lags
  by the step's change of geometry (an error of first order in the step size, and none
  while the face keeps its area and orientation).
"""

from collections.abc import Sequence
from dataclasses import dataclass, field

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.fem
import dolfinx.la
import dolfinx.mesh

from fenicsx_mpm.motion import check_vector, is_finite_number

__all__ = ["SurfaceLoad", "pressure", "traction"]

# The iso element's nodes: 4 vertices, then the midpoints of basix's edges in order.
_EDGES = [(2, 3), (1, 3), (1, 2), (0, 3), (0, 2), (0, 1)]


def _mid(a: int, b: int) -> int:
    return 4 + _EDGES.index((min(a, b), max(a, b)))


def _sub_triangles() -> np.ndarray:
    """Per facet (opposite vertex j): its 4 sub-triangles as cell-local nodes, (4, 4, 3)."""
    out = np.empty((4, 4, 3), dtype=np.int64)
    for j in range(4):
        a, b, c = (v for v in range(4) if v != j)
        ab, bc, ca = _mid(a, b), _mid(b, c), _mid(c, a)
        out[j] = [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
    return out


_SUB_TRIANGLES = _sub_triangles()


@dataclass
class SurfaceLoad:
    """A traction or pressure on exterior facets, accumulated over the load steps.

    Attributes:
        name: Label of the load.
        kind: ``"traction"`` or ``"pressure"``.
        per_step: Increment of the load per step: a traction vector, ``shape=(3,)``, or a
            pressure, ``shape=()``.
        triangles: Local nodes of the owned facets' sub-triangles, ``shape=(m, 3)``.
        inner: For each sub-triangle, the local node of the opposite vertex of its cell
            (on the body's side), ``shape=(m,)``.
        total: The load applied so far (same shape as ``per_step``).
    """

    name: str
    kind: str
    per_step: np.ndarray
    triangles: np.ndarray
    inner: np.ndarray
    total: np.ndarray = field(default=None)  # type: ignore[assignment]
    _initial_area: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.total is None:
            self.total = np.zeros_like(self.per_step)

    def _area_vectors(self, x: np.ndarray) -> np.ndarray:
        """Outward (away from the body) area vector of each sub-triangle, ``shape=(m, 3)``."""
        t = x[self.triangles]
        n = 0.5 * np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        inward = np.einsum("mi,mi->m", n, x[self.inner] - t[:, 0]) > 0.0
        n[inward] *= -1.0
        return n

    def nodal_forces(self, X: np.ndarray, x: np.ndarray, fraction: float) -> np.ndarray:
        """Nodal forces of the load after ``fraction`` of the next step, ``shape=(n * 3,)``.

        On this rank's facets; the caller sums them over ranks.

        Args:
            X: Initial node positions, ``shape=(num_nodes, 3)``.
            x: Node positions at the start of the step, ``shape=(num_nodes, 3)``.
            fraction: The part of the load step.
        """
        value = self.total + fraction * self.per_step
        if self.kind == "traction":
            if self._initial_area is None:
                self._initial_area = np.linalg.norm(self._area_vectors(X), axis=1)
            q = self._initial_area[:, None] * value[None, :] / 3.0
        else:
            q = -float(value) * self._area_vectors(x) / 3.0
        dofs = self.triangles[:, :, None] * 3 + np.arange(3)  # (m, 3 nodes, 3 components)
        forces = np.broadcast_to(q[:, None, :], dofs.shape)
        return np.bincount(dofs.ravel(), forces.ravel(), minlength=X.shape[0] * 3)

    def commit(self, fraction: float) -> None:
        """Add ``fraction`` of the step's increment to the load (once per (sub)step)."""
        self.total = self.total + fraction * self.per_step

    def state(self) -> dict:
        """The load so far (JSON-serialisable)."""
        return {"total": np.asarray(self.total, dtype=np.float64).tolist()}

    def set_state(self, state: dict) -> None:
        """Set the load so far (from :meth:`state`)."""
        self.total = np.asarray(state["total"], dtype=np.float64).reshape(self.per_step.shape)


def _facet_triangles(
    V: dolfinx.fem.FunctionSpace, facets: np.ndarray, name: str
) -> tuple[np.ndarray, np.ndarray]:
    msh = V.mesh
    tdim = msh.topology.dim
    msh.topology.create_connectivity(tdim - 1, tdim)
    msh.topology.create_connectivity(tdim, tdim - 1)
    imap = msh.topology.index_map(tdim - 1)
    f = np.asarray(facets)
    if f.ndim != 1 or (f.size and not np.issubdtype(f.dtype, np.integer)):
        raise ValueError(f"load {name!r}: facets must be a 1D array of local facet indices")
    if f.size and (f.min() < 0 or f.max() >= imap.size_local + imap.num_ghosts):
        raise ValueError(f"load {name!r}: facet indices out of range")
    f = np.unique(f[f < imap.size_local]).astype(np.int32)  # each facet by its owner
    f2c, c2f = msh.topology.connectivity(tdim - 1, tdim), msh.topology.connectivity(tdim, tdim - 1)
    # Interior facets (two cells, on this rank or across ranks) are refused on every rank.
    exterior = dolfinx.mesh.exterior_facet_indices(msh.topology)
    bad = msh.comm.allreduce(int(np.count_nonzero(~np.isin(f, exterior))), op=MPI.SUM)
    if bad:
        raise ValueError(
            f"load {name!r}: {bad} facets are not on the boundary of the mesh (loads act on "
            "exterior facets)"
        )
    cells = f2c.array[f2c.offsets[f]]
    c2f_rows = c2f.array.reshape(-1, 4)[cells]
    local = np.argmax(c2f_rows == f[:, None], axis=1)  # facet j is opposite vertex j
    nodes = V.dofmap.list[cells]  # (m, 10)
    sub = _SUB_TRIANGLES[local]  # (m, 4, 3) cell-local
    triangles = nodes[np.arange(local.size)[:, None, None], sub].reshape(-1, 3)
    inner = np.repeat(nodes[np.arange(local.size), local], 4)
    return triangles.astype(np.int64), inner.astype(np.int64)


def traction(
    V: dolfinx.fem.FunctionSpace,
    facets: np.ndarray,
    per_step: Sequence[float],
    *,
    name: str = "traction",
) -> SurfaceLoad:
    """A dead traction: ``per_step`` more force per unit initial area at every step.

    Raises:
        ValueError: If ``per_step`` is not 3 finite numbers, or a facet is not exterior.
    """
    value = check_vector(per_step, f"load {name!r}: per_step")
    return SurfaceLoad(name, "traction", value, *_facet_triangles(V, facets, name))


def pressure(
    V: dolfinx.fem.FunctionSpace,
    facets: np.ndarray,
    per_step: float,
    *,
    name: str = "pressure",
) -> SurfaceLoad:
    """A normal pressure growing by ``per_step`` each step (positive pushes on the body).

    Raises:
        ValueError: If ``per_step`` is not a finite number, or a facet is not exterior.
    """
    if not is_finite_number(per_step):
        raise ValueError(f"load {name!r}: per_step must be a finite number, got {per_step!r}")
    return SurfaceLoad(
        name, "pressure", np.asarray(float(per_step)), *_facet_triangles(V, facets, name)
    )


def assemble_loads(
    loads: Sequence[SurfaceLoad],
    V: dolfinx.fem.FunctionSpace,
    X: np.ndarray,
    x: np.ndarray,
    fraction: float,
) -> np.ndarray | None:
    """The loads' nodal forces summed over ranks on the local nodes (ghosts included).

    Collective. Returns ``None`` without loads.
    """
    if not loads:
        return None
    vec = dolfinx.la.vector(V.dofmap.index_map, 3)
    vec.array[:] = sum(load.nodal_forces(X, x, fraction) for load in loads)
    vec.scatter_reverse(dolfinx.la.InsertMode.add)
    vec.scatter_forward()
    return vec.array.copy()
