"""The pile's first, elastic increment against a plain DOLFINx FE solve of the same problem.

In a soil too strong to yield, one small step of the installation (the zoned grid, the
rough pile's prescribed screw motion, the fixed wall and base, the free ground and the
empty air layer) is linear elasticity. A plain DOLFINx FE solve in the same vector
P1-iso-P2 space, with basix's exact rule at the child centroids (where the particles are)
and the same boundaries, must give the same reactions on every part of the pile: this
checks the moving mesh, the boundary conditions and the reactions split by part
independently of the MPM's own machinery. It also shows that the vertical force of a
pitch-matched helix in elastic soil is real: the bonded soil is dragged down with the
pile (``demos/SCREW_PILE.md``).
"""

import math

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np
import pytest

import dolfinx
import dolfinx.fem
import dolfinx.fem.petsc
import ufl

from fenicsx_mpm import MPMProblem
from fenicsx_mpm.forms import displacement_space, iso_element
from fenicsx_mpm.pile_mesh import PILE_MESHES, load_pile_mesh
from fenicsx_mpm.scenes import pile
from fenicsx_mpm.subdivision import child_quadrature

DTHETA = 1e-4
"""The step: small enough that the finite-strain terms stay below 1e-4 of the answer."""


def _plain_fe_reactions(msh, cell_tags, facet_tags, g, soil, increment):
    """Driving torque and downward force of each part from linear-elastic FE."""
    tags = g.tags()
    V = dolfinx.fem.functionspace(msh, iso_element())
    pts, wts = child_quadrature()
    rule = {"quadrature_rule": "custom", "quadrature_points": pts, "quadrature_weights": wts}
    dx = ufl.Measure("dx", domain=msh, subdomain_data=cell_tags, metadata=rule)
    mat = soil.material()
    u, v = ufl.TrialFunction(V), ufl.TestFunction(V)

    def sigma(w):
        e = ufl.sym(ufl.grad(w))
        return 2 * mat.mu * e + mat.lmbda * ufl.tr(e) * ufl.Identity(3)

    # The air holds no soil: a zero term over it only puts its nodes in the sparsity
    # pattern, so that their Dirichlet rows get a diagonal.
    zero = dolfinx.fem.Constant(msh, 0.0)
    a = dolfinx.fem.form(
        ufl.inner(sigma(u), ufl.grad(v)) * dx(tags["soil"])
        + zero * ufl.inner(u, v) * dx(tags["air"])
    )

    def facets(names):
        return np.unique(np.concatenate([facet_tags.find(tags[n]) for n in names]))

    parts = ["shaft", *(f"helix_{k}" for k in range(g.num_helices)), "tip"]
    msh.topology.create_connectivity(2, 3)
    pile_nodes = dolfinx.fem.locate_dofs_topological(V, 2, facets(parts))
    wall_nodes = dolfinx.fem.locate_dofs_topological(V, 2, facets(["wall", "base"]))
    dofs = V.dofmap.list
    soil_nodes = np.unique(dofs[cell_tags.find(tags["soil"])])
    air_only = np.setdiff1d(np.unique(dofs[cell_tags.find(tags["air"])]), soil_nodes)
    u_pile, u_zero = dolfinx.fem.Function(V), dolfinx.fem.Function(V)
    u_pile.interpolate(lambda x: increment(x.T).T)
    bcs = [
        dolfinx.fem.dirichletbc(u_pile, pile_nodes),
        dolfinx.fem.dirichletbc(u_zero, wall_nodes),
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
    assert ksp.getConvergedReason() > 0
    uh.x.scatter_forward()
    # The reactions: the internal force of the solution at the pile's nodes.
    r = dolfinx.fem.petsc.assemble_vector(
        dolfinx.fem.form(ufl.inner(sigma(uh), ufl.grad(v)) * dx(tags["soil"]))
    )
    r.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    f_all = r.array.reshape(-1, 3)
    x_all = V.tabulate_dof_coordinates()
    owned = V.dofmap.index_map.size_local
    taken, out = np.zeros(0, dtype=np.int32), {}
    for name in reversed(parts):  # a node on two parts counts for the tip, then a helix
        nodes = dolfinx.fem.locate_dofs_topological(V, 2, facet_tags.find(tags[name]))
        mine = np.setdiff1d(nodes, taken)
        taken = np.union1d(taken, nodes)
        mine = mine[mine < owned]
        f = f_all[mine]
        m = np.cross(x_all[mine], f).sum(axis=0)
        out[name] = msh.comm.allreduce(np.array([-m[2], -f[:, 2].sum()]), op=MPI.SUM)
    return out


@pytest.mark.parametrize("advance_ratio", [1.0, 0.0])
def test_first_elastic_step_matches_plain_fe(advance_ratio):
    comm = MPI.COMM_WORLD
    g = PILE_MESHES["small"]
    msh, cell_tags, facet_tags = load_pile_mesh(comm, "small")
    soil = pile.Soil(c_u=1e4)  # E/c_u = 0.05: elastic
    installation = pile.Installation(rotation=DTHETA, dtheta=DTHETA, advance_ratio=advance_ratio)
    body = pile.pile_body(g, installation)
    V = displacement_space(msh)
    prob = MPMProblem(
        msh,
        pile.soil_particles(msh, cell_tags, facet_tags, g, soil),
        soil.material(),
        V=V,
        bcs=pile.pile_bcs(V, facet_tags, g, body),
        formulation="F",
        mesh_motion=pile.pile_grid(g, body, 0.5),
        integration="mixed",
    )
    parts = pile.PileParts(prob, facet_tags, g)
    increment = lambda x: body.increment(x, 1.0)  # noqa: E731  (before the step commits it)
    fe = _plain_fe_reactions(msh, cell_tags, facet_tags, g, soil, increment)
    result = prob.solve_step()
    assert result.cuts == 0
    torques, forces = parts.resultants(prob)
    scale_t = sum(abs(fe[n][0]) for n in fe)
    scale_f = sum(abs(fe[n][1]) for n in fe)
    for name in fe:
        assert torques[name] == pytest.approx(fe[name][0], abs=5e-4 * scale_t), name
        assert forces[name] == pytest.approx(fe[name][1], abs=5e-4 * scale_f), name
    torque, force = pile.pile_resultants(result)
    assert torque == pytest.approx(sum(v[0] for v in fe.values()), rel=5e-4)
    helix, total = fe["helix_0"][1], sum(v[1] for v in fe.values())
    if advance_ratio == 1.0:
        # Pitch-matched but bonded: the soil stuck to the faces goes down with the pile, so
        # the helix needs most of the pile's downward push (sliding faces would need little).
        assert helix > 0.5 * total > 0.0
    else:
        # Turned in place the helix pulls itself in: an upward force.
        assert helix < 0.0
    assert math.isfinite(force)
