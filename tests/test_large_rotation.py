"""Particles streaming through a rotating mesh: objectivity, no loss, volume.

A solid cylinder (radius 1, height 0.4, about the z axis) is first stretched
homogeneously past yield (an isochoric stretch along z), then turned rigidly by
``THETA`` per step about its axis while the mesh turns by ``MESH_THETA`` per step
(`RigidRotation`), so the particles move through the mesh at ``THETA − MESH_THETA`` per
step and cross several cells. Every boundary node is prescribed, so the exact solution
of each rotation step is the rigid rotation ``ΔF = R``: the stress must turn with the
body, ``τ_k = R_k τ_1 R_kᵀ``, and nothing else may change (plastic strain, ``J``, each
particle's volume, so the total volume, which an isochoric flow conserves). Checked for F
and F̄, serially and on several ranks (particles also migrate between ranks).

With standard MPM integration (``integration="particles"``) this fails once particles
have crossed: children then hold more or less than their own volume, so the uniform
stress is no longer a discrete equilibrium (the cell-crossing error) and the interior
deforms spuriously. ``integration="filled"`` integrates every child over its whole volume
and keeps the rigid rotation exact; the first test shows the error, the second its
removal.
"""

from mpi4py import MPI

import numpy as np
import pytest

import dolfinx.io

from fenicsx_mpm.boundary import prescribed, prescribed_rotation
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.motion import RigidRotation
from fenicsx_mpm.problem import MPMProblem

THETA, MESH_THETA, STEPS = 0.3, 0.1, 4  # body and mesh rotation per step; rotation steps
STRETCH = 1.0 + 2e-3  # along z, isochoric; yield at about 1 + 5e-4
AXIS, CENTRE = np.array([0.0, 0.0, 1.0]), np.zeros(3)


def cylinder_mesh(comm: MPI.Comm, size: float = 0.22):
    """A gmsh cylinder ``r ≤ 1, 0 ≤ z ≤ 0.4`` of tetrahedra, and its boundary facets."""
    import gmsh

    if comm.rank == 0:
        gmsh.initialize(interruptible=False)
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.option.setNumber("General.NumThreads", 1)
        gmsh.model.add("cylinder")
        gmsh.model.occ.addCylinder(0, 0, 0, 0, 0, 0.4, 1.0)
        gmsh.model.occ.synchronize()
        gmsh.model.addPhysicalGroup(3, [1], 1)
        gmsh.option.setNumber("Mesh.MeshSizeMax", size)
        gmsh.option.setNumber("Mesh.MeshSizeMin", size)
        gmsh.model.mesh.generate(3)
    try:
        data = dolfinx.io.gmsh.model_to_mesh(gmsh.model if comm.rank == 0 else None, comm, 0)
    finally:
        if comm.rank == 0:
            gmsh.finalize()
    msh = data.mesh
    msh.topology.create_connectivity(2, 3)
    facets = dolfinx.mesh.exterior_facet_indices(msh.topology)
    return msh, facets


def by_gid(comm: MPI.Comm, p, *arrays):
    """The arrays of all ranks' particles, ordered by global id."""
    gid = np.concatenate(comm.allgather(p.gid))
    order = np.argsort(gid)
    return [np.concatenate(comm.allgather(a))[order] for a in arrays]


def stream(formulation: str, integration: str, steps: int = STEPS):
    """Stretch the cylinder, then turn it ``steps`` times; compare with the rigid rotation.

    Returns:
        Rows, the particle count and the problem. Per rotation step, a row holds the
        largest deviation of τ from ``R τ_1 Rᵀ`` relative to ``max |τ_1|``, of the
        positions from ``R x_1``, of ε_p (relative), of J, and of the total volume
        (relative); the particles that crossed a cell; the particle count.
    """
    comm = MPI.COMM_WORLD
    msh, facets = cylinder_mesh(comm)
    particles = create_particles(msh, "child-centroid")
    n = comm.allreduce(len(particles), op=MPI.SUM)
    material = HenckyVonMises(E=1e3, nu=0.3, rho_y=0.5)  # yield strain ≈ 4e-4
    motion = RigidRotation(axis=AXIS, centre=CENTRE, angle_per_step=0.0)
    prob = MPMProblem(
        msh,
        particles,
        material,
        formulation=formulation,
        mesh_motion=motion,
        integration=integration,
        petsc_options_prefix=f"stream_{formulation}_{integration}_",
    )
    a = STRETCH**-0.5
    stretch = np.diag([a, a, STRETCH]) - np.eye(3)
    prob.set_bcs(
        [prescribed(prob.V, facets, lambda x, f: f * (x - CENTRE) @ stretch.T, name="stretch")]
    )
    prob.solve_step()
    p = prob.particles
    tau1, x1, eps1, J1, vol1 = by_gid(comm, p, p.tau, p.x, p.eps_p, p.J, p.volume)
    assert eps1.min() > 0.0  # every particle yielded: the state carried is plastic

    motion.angle_per_step = MESH_THETA
    prob.set_bcs(
        [
            prescribed_rotation(
                prob.V, facets, axis=AXIS, centre=CENTRE, angle_per_step=THETA, name="turn"
            )
        ]
    )
    rows = []
    imap = msh.topology.index_map(3)
    for k in range(1, steps + 1):
        before = by_gid(comm, prob.particles, imap.local_to_global(prob.particles.cell))[0]
        result = prob.solve_step()
        p = prob.particles
        after = by_gid(comm, p, imap.local_to_global(p.cell))[0]
        assert prob.lost_gids == []
        tau, x, eps, J, vol = by_gid(comm, p, p.tau, p.x, p.eps_p, p.J, p.volume)
        c, s = np.cos(k * THETA), np.sin(k * THETA)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        rows.append(
            {
                "tau": np.abs(tau - R @ tau1 @ R.T).max() / np.abs(tau1).max(),
                "x": np.abs(x - x1 @ R.T).max(),
                "eps_p": np.abs(eps - eps1).max() / eps1.max(),
                "J": np.abs(J - J1).max(),
                "volume": abs(vol.sum() / vol1.sum() - 1.0),
                "crossed": result.particles_crossed,
                "crossed_by_gid": int(np.count_nonzero(after != before)),
                "particles": len(tau),
            }
        )
    return rows, n, prob


@pytest.mark.parametrize("integration", ["filled", "mixed"])  # the body fills the mesh
@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_filled_integration_keeps_the_stress_of_streaming_particles_objective(
    formulation, integration
):
    rows, n, _ = stream(formulation, integration)
    for row in rows:
        assert row["particles"] == n  # none lost
        assert row["tau"] <= 1e-8
        assert row["x"] <= 1e-10
        assert row["eps_p"] <= 1e-9
        assert row["J"] <= 1e-12
        assert row["volume"] <= 1e-12  # an isochoric flow keeps the volume
        assert row["crossed"] == row["crossed_by_gid"]  # the count, against global cells
    # The particles streamed through the mesh: 0.2 rad per step relative to it moves a
    # particle at r = 0.5 by 0.1, about a child; most crossed a cell at every step.
    assert min(row["crossed"] for row in rows) > 0.5 * n, rows


def test_standard_integration_shows_the_cell_crossing_error():
    rows, n, _ = stream("F", "particles", steps=2)
    # The first rotation step starts from particles where they were generated: exact.
    assert rows[0]["tau"] <= 1e-8 and rows[0]["crossed"] > 0.5 * n
    # After they crossed, the children's particle volumes no longer match the children:
    # the stress of the same rigid rotation is off by a large fraction of itself.
    assert rows[1]["tau"] > 0.05, rows[1]
    assert all(row["particles"] == n for row in rows)


@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_filled_integration_tangent_is_consistent_after_crossing(formulation):
    """Taylor test of the tangent once children have been emptied and doubled.

    After two rotation steps (the particles crossed cells; some children hold none, some
    several), the remainder |r(Δu₀ + h d) − r(Δu₀) − h K d| of a plastic increment Δu₀
    must fall as h²: the weights scaled to the children and the centroid points of the
    emptied children are fixed within the step, so K stays the exact derivative.
    """
    comm = MPI.COMM_WORLD
    prob = stream(formulation, "filled", steps=2)[2]
    msh = prob.V.mesh
    p = prob.particles
    held = np.zeros(8 * msh.topology.index_map(3).size_local, dtype=bool)
    held[p.cell * 8 + p.child] = True
    emptied = comm.allreduce(int(np.count_nonzero(~held)), op=MPI.SUM)
    assert emptied > 100, emptied  # the premise: emptied children take part

    x = prob.V.tabulate_dof_coordinates() + prob.forms.Ug.x.array.reshape(-1, 3)
    # Δu₀: an isochoric stretch along z past yield plus a smooth bend; d another field.
    a = STRETCH**-0.5
    du0 = (x @ (np.diag([a, a, STRETCH]) - np.eye(3)).T).ravel()
    du0 += 1e-4 * np.stack([np.sin(3 * x[:, 1]), np.cos(2 * x[:, 0]), x[:, 0] * x[:, 1]], 1).ravel()
    d = np.stack([np.cos(x[:, 2] + x[:, 0]), np.sin(2 * x[:, 1]), x[:, 1] ** 2], 1).ravel()

    assert_taylor_rate_two(prob, du0, d)


def assert_taylor_rate_two(prob, du0: np.ndarray, d: np.ndarray) -> None:
    """The remainder ‖r(Δu₀ + h d) − r(Δu₀) − h K d‖ falls at rate 2 in h (Taylor test)."""
    comm = prob.comm

    def norm(v):
        return np.sqrt(comm.allreduce(float(v @ v), op=MPI.SUM))

    r0, K, _ = prob.linearisation(du0)
    xv, yv = K.createVecs()
    xv.array[:] = d[: r0.size]
    K.mult(xv, yv)
    Kd = yv.array.copy()
    for obj in (xv, yv, K):
        obj.destroy()
    errors = []
    for h in (1e-5, 5e-6, 2.5e-6, 1.25e-6):
        rh, Kh, _ = prob.linearisation(du0 + h * d)
        Kh.destroy()
        errors.append(norm(rh - r0 - h * Kd))
    rates = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert errors[0] < 5e-2 * 1e-5 * norm(Kd), errors  # the remainder ≪ the first-order term
    assert np.all(rates > 1.9), rates


def test_patch_volumetric_state_gives_each_patch_one_elastic_volume_change():
    """Particles of one parent with different ln Jᵉ (as after crossing) end with the
    patch's volume-weighted mean; their isochoric part, ε_p and volumes are kept and τ is
    Hencky's τ of the new bᵉ (K ln Jᵉ I + 2μ dev ε); a patch already uniform is unchanged."""
    from fenicsx_mpm.particle_update import patch_volumetric_state

    msh = dolfinx.mesh.create_unit_cube(MPI.COMM_SELF, 1, 1, 1, dolfinx.mesh.CellType.tetrahedron)
    p = create_particles(msh, "child-centroid")
    material = HenckyVonMises(E=1e3, nu=0.3, rho_y=1e9)  # elastic: τ from bᵉ alone
    rng = np.random.default_rng(7)
    stretch = np.exp(rng.uniform(-0.02, 0.02, (len(p), 3)))
    p.be = np.einsum("pi,ij->pij", stretch**2, np.eye(3))
    p.be[p.cell == 0] = np.diag([1.01, 0.99, 1.02])  # parent 0: already one state
    p.volume = rng.uniform(0.5, 1.5, len(p)) * p.volume0
    before, volume = p.be.copy(), p.volume.copy()
    patch_volumetric_state(p, {0: material}, msh.topology.index_map(3).size_local)

    ln_je = 0.5 * np.log(np.linalg.det(p.be))
    for c in np.unique(p.cell):
        sel = p.cell == c
        old = 0.5 * np.log(np.linalg.det(before[sel]))
        assert np.allclose(ln_je[sel], np.average(old, weights=volume[sel]), atol=1e-14)
    iso = p.be / np.cbrt(np.linalg.det(p.be))[:, None, None]
    assert np.allclose(iso, before / np.cbrt(np.linalg.det(before))[:, None, None], atol=1e-14)
    assert np.allclose(p.be[p.cell == 0], before[p.cell == 0], rtol=1e-14)
    assert np.array_equal(p.volume, volume)
    eps = 0.5 * np.log(np.einsum("pii->pi", p.be))  # diagonal bᵉ: principal log strains
    tr = eps.sum(axis=1)
    expected = material.K * tr[:, None] + 2 * material.mu * (eps - tr[:, None] / 3)
    assert np.allclose(np.einsum("pii->pi", p.tau), expected, rtol=1e-12, atol=1e-12)
