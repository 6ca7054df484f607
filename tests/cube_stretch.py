"""A one-cell cube stretched along y on rollers: the set-up several tests share."""

from mpi4py import MPI

import numpy as np

import dolfinx.mesh

from fenicsx_mpm.boundary import fixed, prescribed_displacement
from fenicsx_mpm.forms import displacement_space


def cube_stretch_setup(edge: float, stretch: float):
    """The cube ``[0, edge]³`` (6 tets), its space, rollers on x = 0, y = 0, z = 0 and the
    top ``y = edge`` moved by ``stretch`` along y (the condition ``"top"``).

    Returns:
        ``(msh, V, bcs)``.
    """
    msh = dolfinx.mesh.create_box(
        MPI.COMM_WORLD, [[0, 0, 0], [edge] * 3], [1, 1, 1], dolfinx.mesh.CellType.tetrahedron
    )
    V = displacement_space(msh)

    def facets(i, value):
        return dolfinx.mesh.locate_entities_boundary(msh, 2, lambda x: np.isclose(x[i], value))

    bcs = [fixed(V, facets(i, 0.0), components=[i], name=f"r{i}") for i in range(3)]
    top = prescribed_displacement(V, facets(1, edge), [0, stretch, 0], components=[1], name="top")
    return msh, V, [*bcs, top]
