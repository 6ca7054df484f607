"""The pile's elastic response by plain DOLFINx FE, and its helix's reactions face by face.

:func:`elastic_reactions` solves one increment of a pile's rigid motion in linear-elastic
soil with DOLFINx alone (no particles, no moving grid): the rough pile's nodes move with
the increment, the wall and the base are fixed, the ground is free and the air holds
nothing. In the MPM's own space (vector P1-iso-P2 with the exact rule at the child
centroids) it is the independent check of an installation's first step; in P2 on finer
meshes it gives the elastic answer converged with the mesh.

:func:`helix_face_groups` sorts a helix's nodes into its bottom and top faces, its rim and
its leading and trailing end faces, so that a reaction can be split where it acts;
:func:`face_traction_split` splits a helix's reactions into the shear, the pressure on the
plate (which does no work when the plate moves along itself) and the end faces' bearing.
"""

import math
from collections.abc import Callable

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import ufl

from fenicsx_mpm.forms import iso_element
from fenicsx_mpm.pile_mesh import PileGeometry
from fenicsx_mpm.subdivision import child_quadrature

__all__ = [
    "HELIX_FACES",
    "elastic_reactions",
    "face_resultants",
    "face_traction_split",
    "helicoid_normals",
    "helix_face_groups",
]

HELIX_FACES = ("bottom", "top", "rim", "leading_end", "trailing_end")
"""The groups of :func:`helix_face_groups`, in the order of their indices."""


def helix_face_groups(X: np.ndarray, geometry: PileGeometry, k: int = 0) -> np.ndarray:
    """Index in :data:`HELIX_FACES` of each node of helix ``k``, from its initial position.

    The plate rises counter-clockwise from ``θ = 0``, where both its end faces lie in the
    half-plane ``y = 0, x > 0``: the lower one leads (installation turns the pile
    clockwise), the upper one trails. A point within ``t / 20`` of an end face or of the rim
    (the chords of a faceted rim sag less) counts for it, then one on an edge between two
    groups for the end face; any other point for the nearer face.

    Args:
        X: Initial positions of the helix's nodes (or of its facets' centroids),
            ``shape=(m, 3)``.
        geometry: The pile.
        k: Which helix.
    """
    g = geometry
    z0, t, rise = g.helix_bottoms()[k], g.plate_thickness, g.pitch / (2 * math.pi)
    tol = 0.05 * t
    r = np.hypot(X[:, 0], X[:, 1])
    theta = np.mod(np.arctan2(X[:, 1], X[:, 0]), 2 * math.pi)
    # Height above the bottom face, on the turn of θ that puts the point on the plate (a
    # point just below θ = 2π may belong to the plate's start).
    above = X[:, 2] - (z0 + rise * theta)
    wrapped = X[:, 2] - (z0 + rise * (theta - 2 * math.pi))
    above = np.where(np.abs(wrapped - 0.5 * t) < np.abs(above - 0.5 * t), wrapped, above)
    groups = np.where(above < 0.5 * t, 0, 1)
    groups = np.where(np.abs(r - g.helix_radius) < tol, 2, groups)
    end_plane = (np.abs(X[:, 1]) < tol) & (X[:, 0] > 0.0)
    for index, bottom in ((3, z0), (4, z0 + g.pitch)):
        on_end = end_plane & (X[:, 2] > bottom - tol) & (X[:, 2] < bottom + t + tol)
        groups = np.where(on_end, index, groups)
    return groups


def face_resultants(
    x: np.ndarray, f: np.ndarray, groups: np.ndarray, centre: np.ndarray, comm: MPI.Comm
) -> dict[str, tuple[float, float]]:
    """Driving torque and downward force of each face group (collective).

    Args:
        x: Current positions of the nodes (owned ones only), ``shape=(m, 3)``.
        f: The force the pile puts on the soil at them, ``shape=(m, 3)``.
        groups: :func:`helix_face_groups` of the nodes.
        centre: A point of the pile's axis (the z axis) now.
        comm: The communicator.
    """
    local = np.zeros((len(HELIX_FACES), 2))
    for i in range(len(HELIX_FACES)):
        sel = groups == i
        m = np.cross(x[sel] - centre, f[sel]).sum(axis=0)
        local[i] = -m[2], -f[sel, 2].sum()
    total = comm.allreduce(local, op=MPI.SUM)
    return {name: (float(total[i, 0]), float(total[i, 1])) for i, name in enumerate(HELIX_FACES)}


def helicoid_normals(x: np.ndarray, pitch: float) -> np.ndarray:
    """Unit normals, pointing up, of the right-handed helicoids of ``pitch`` through ``x``.

    A helicoid ``z − p θ / 2π = const`` about the ``z`` axis has the normal
    ``e_z − p / (2π r) e_θ`` at radius ``r``, whatever its level and how far it has turned,
    so the normal of a plate that has turned and advanced is read from where its nodes are.

    Args:
        x: Points off the axis, ``shape=(m, 3)``.
        pitch: The rise per turn (``0``: flat, the normal is ``e_z``).
    """
    r, e_theta = _radius_and_e_theta(x)
    n = -(pitch / (2 * math.pi * r))[:, None] * e_theta
    n[:, 2] += 1.0
    return n / np.linalg.norm(n, axis=1)[:, None]


def _radius_and_e_theta(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance from the ``z`` axis and the unit vector ``e_θ`` at points off it."""
    r = np.hypot(x[:, 0], x[:, 1])
    return r, np.column_stack([-x[:, 1] / r, x[:, 0] / r, np.zeros(len(x))])


def face_traction_split(
    x: np.ndarray,
    f: np.ndarray,
    groups: np.ndarray,
    centre: np.ndarray,
    comm: MPI.Comm,
    pitch: float,
) -> dict[str, tuple[float, float]]:
    """Driving torque and downward force of a helix, split by what carries them (collective).

    Each node's reaction is split into its part normal to the surface it is on and its part
    in that surface. On the faces and the rim (and the edges between them) the surface is
    the plate's helicoid: the normal part is the **pressure** on the plate. (A rim node's
    own normal is radial and carries neither torque nor force, but a vertical shear on the
    rim, at most ``c_u 2π R t`` for a band as thin as the rim, is counted here too, since
    the face and the rim share the edge nodes.) In a screw motion along the plate
    itself (the advance ratio 1) every node moves within the helicoid, so the pressure does
    no work, ``T + F p / 2π = 0``, and the rigid–plastic decomposition, which prices slip,
    leaves it free. On the end faces (half-planes through the axis) the normal part is the
    **bearing** of the leading and trailing edges: torque only. What is left is the
    **shear**, which the decomposition's faces', rim's and edges' terms estimate, and which
    yield bounds: at most ``c_u`` on any plane, so at most ``c_u p (R − r_s)`` down on each
    face.

    Args:
        x: Current positions of the helix's nodes (owned ones only), ``shape=(m, 3)``.
        f: The force the pile puts on the soil at them, ``shape=(m, 3)``.
        groups: :func:`helix_face_groups` of the nodes.
        centre: A point of the pile's axis (the z axis) now.
        comm: The communicator.
        pitch: The plate's pitch.

    Returns:
        ``shear``, ``pressure`` and ``bearing``: ``(torque, force)`` of the helix.
    """
    on_ends = groups >= HELIX_FACES.index("leading_end")
    n = np.where(on_ends[:, None], _radius_and_e_theta(x)[1], helicoid_normals(x, pitch))
    normal = np.sum(f * n, axis=1)[:, None] * n
    pieces = {
        "shear": f - normal,
        "pressure": np.where(on_ends[:, None], 0.0, normal),
        "bearing": np.where(on_ends[:, None], normal, 0.0),
    }
    local = np.zeros((len(pieces), 2))
    for i, part in enumerate(pieces.values()):
        m = np.cross(x - centre, part).sum(axis=0)
        local[i] = -m[2], -part[:, 2].sum()
    total = comm.allreduce(local, op=MPI.SUM)
    return {name: (float(total[i, 0]), float(total[i, 1])) for i, name in enumerate(pieces)}


def elastic_reactions(
    msh: dolfinx.mesh.Mesh,
    cell_tags,
    facet_tags,
    geometry: PileGeometry,
    E: float,
    nu: float,
    increment: Callable[[np.ndarray], np.ndarray],
    space: str = "iso",
) -> dict[str, dict]:
    """One increment of the pile's motion in linear-elastic soil, by plain DOLFINx FE.

    Args:
        msh: A pile mesh (:func:`~fenicsx_mpm.pile_mesh.load_pile_mesh`).
        cell_tags: Its cell tags (``soil``, ``air``).
        facet_tags: Its facet tags.
        geometry: Its pile.
        E: The soil's Young's modulus.
        nu: Its Poisson's ratio.
        increment: The pile's displacement at points ``shape=(m, 3)`` → ``shape=(m, 3)``.
        space: ``"iso"`` (the MPM's vector P1-iso-P2 with the child-centroid rule) or
            ``"P1"``, ``"P2"``, ``"P3"`` (Lagrange, exact quadrature).

    Returns:
        ``parts``: driving torque and downward force of each part (``shaft``,
        ``helix_<k>``, ``tip``; a node on two parts counts for the tip, then a helix), and
        ``helix_faces``: those of each face group of each helix (:func:`helix_face_groups`).
    """
    tags = geometry.tags()
    mu, lmbda = E / (2 * (1 + nu)), E * nu / ((1 + nu) * (1 - 2 * nu))
    if space == "iso":
        V = dolfinx.fem.functionspace(msh, iso_element())
        pts, wts = child_quadrature()
        rule = {"quadrature_rule": "custom", "quadrature_points": pts, "quadrature_weights": wts}
    elif space in ("P1", "P2", "P3"):
        V, rule = dolfinx.fem.functionspace(msh, ("Lagrange", int(space[1]), (3,))), {}
    else:
        raise ValueError(
            f"elastic_reactions: space must be 'iso', 'P1', 'P2' or 'P3', got {space!r}"
        )
    dx = ufl.Measure("dx", domain=msh, subdomain_data=cell_tags, metadata=rule)
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)

    def sigma(w):
        e = ufl.sym(ufl.grad(w))
        return 2 * mu * e + lmbda * ufl.tr(e) * ufl.Identity(3)

    # The air holds no soil: a zero term over it only puts its nodes in the sparsity
    # pattern, so that their Dirichlet rows get a diagonal.
    zero = dolfinx.fem.Constant(msh, 0.0)
    a = dolfinx.fem.form(
        ufl.inner(sigma(u), ufl.grad(v)) * dx(tags["soil"])
        + zero * ufl.inner(u, v) * dx(tags["air"])
    )
    parts = ["shaft", *(f"helix_{k}" for k in range(int(geometry.num_helices))), "tip"]
    msh.topology.create_connectivity(2, 3)

    def nodes_on(names):
        facets = np.unique(np.concatenate([facet_tags.find(tags[n]) for n in names]))
        return dolfinx.fem.locate_dofs_topological(V, 2, facets.astype(np.int32))

    cell_nodes = V.dofmap.list
    soil_nodes = np.unique(cell_nodes[cell_tags.find(tags["soil"])])
    air_only = np.setdiff1d(np.unique(cell_nodes[cell_tags.find(tags["air"])]), soil_nodes)
    u_pile, u_zero = dolfinx.fem.Function(V), dolfinx.fem.Function(V)
    u_pile.interpolate(lambda x: np.asarray(increment(x.T)).T)
    bcs = [
        dolfinx.fem.dirichletbc(u_pile, nodes_on(parts)),
        dolfinx.fem.dirichletbc(u_zero, nodes_on(["wall", "base"])),
        dolfinx.fem.dirichletbc(u_zero, air_only.astype(np.int32)),
    ]
    A = dolfinx.fem.petsc.assemble_matrix(a, bcs=bcs)
    A.assemble()
    b = dolfinx.fem.Function(V)
    dolfinx.fem.petsc.apply_lifting(b.x.petsc_vec, [a], [bcs])
    b.x.petsc_vec.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    dolfinx.fem.petsc.set_bc(b.x.petsc_vec, bcs)
    ksp = PETSc.KSP().create(msh.comm)
    ksp.setOperators(A)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.getPC().setFactorSolverType("mumps")
    uh = dolfinx.fem.Function(V)
    ksp.solve(b.x.petsc_vec, uh.x.petsc_vec)
    if ksp.getConvergedReason() <= 0:
        raise RuntimeError(f"elastic_reactions: the LU solve failed ({ksp.getConvergedReason()})")
    uh.x.scatter_forward()
    # The reactions: the solution's internal force at the pile's nodes.
    r = dolfinx.fem.petsc.assemble_vector(
        dolfinx.fem.form(ufl.inner(sigma(uh), ufl.grad(v)) * dx(tags["soil"]))
    )
    r.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    f_all = r.array.reshape(-1, 3)
    x_all = V.tabulate_dof_coordinates()
    owned = V.dofmap.index_map.size_local
    centre = np.zeros(3)
    taken, out = np.zeros(0, dtype=np.int32), {"parts": {}, "helix_faces": {}}
    for name in reversed(parts):
        nodes = nodes_on([name])
        mine = np.setdiff1d(nodes, taken)
        taken = np.union1d(taken, nodes)
        mine = mine[mine < owned]
        x, f = x_all[mine], f_all[mine]
        m = np.cross(x - centre, f).sum(axis=0)
        total = msh.comm.allreduce(np.array([-m[2], -f[:, 2].sum()]), op=MPI.SUM)
        out["parts"][name] = (float(total[0]), float(total[1]))
        if name.startswith("helix_"):
            k = int(name.split("_")[1])
            groups = helix_face_groups(x, geometry, k)
            out["helix_faces"][name] = face_resultants(x, f, groups, centre, msh.comm)
    out["parts"] = {n: out["parts"][n] for n in parts}
    return out
