"""Mixed integration (``integration="mixed"``): filled inside the body, particles at its surface.

Known answers, each the smallest case that can fail:

* the decision itself: on a box mesh with particles in part of it, a parent is filled
  exactly when it is enclosed (every parent sharing a vertex with it holds particles,
  found here by brute force over the vertices) or holds at least ``FILL_FRACTION`` of its
  volume; the same on every rank (compared by original cell index);
* the column under self-weight with a reset grid at load 0.3 (particles cross cells,
  the top is a free surface): σ_yy = −ρ₀ g (l₀ − Y) exactly; the error falls at least at
  first order under refinement, where standard integration's grows;
* a pre-stressed, yielded block with free faces translated rigidly through a reset grid
  by whole parents per step: the stress is unchanged (1e-8), F and F̄;
* the column without crossing (load 0.01): standard integration's error to 1 %; the
  homogeneous uniaxial stretch and one small-strain step against DOLFINx FE are
  parametrised over the integration in ``test_problem.py``;
* the tangent after crossing, with filled and unfilled parents side by side: a Taylor
  test (rate 2), F and F̄.
"""

from mpi4py import MPI

import numpy as np
import pytest
from test_large_rotation import assert_taylor_rate_two

import dolfinx

from fenicsx_mpm.boundary import fixed, prescribed, prescribed_displacement
from fenicsx_mpm.forms import iso_element
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.problem import MPMProblem
from fenicsx_mpm.scenes.column import Column, refinement_study
from fenicsx_mpm.step_assembly import FILL_FRACTION, filled_parents


def _box(n, lengths):
    return dolfinx.mesh.create_box(
        MPI.COMM_WORLD, [[0.0, 0.0, 0.0], list(lengths)], list(n), dolfinx.mesh.CellType.tetrahedron
    )


def _gathered(comm, keys, values):
    keys, values = np.concatenate(comm.allgather(keys)), np.concatenate(comm.allgather(values))
    order = np.argsort(keys)
    return keys[order], values[order]


# --------------------------------------------------------------------------- the decision
def test_mixed_fills_enclosed_or_nearly_full_parents_on_every_rank():
    """Against a brute-force vertex neighbourhood of the whole mesh, on every rank."""
    comm = MPI.COMM_WORLD
    msh = _box((4, 4, 4), (1.0, 1.0, 1.0))
    # Particles below a slanted plane: a free surface cutting parents at all fractions.
    p = create_particles(msh, "degree-2")
    p = p.take(np.flatnonzero(p.x[:, 2] < 0.55 + 0.2 * p.x[:, 0]))
    V = dolfinx.fem.functionspace(msh, iso_element())
    cells = np.unique(p.cell).astype(np.int32)
    held = np.bincount(p.cell, weights=p.volume, minlength=msh.topology.index_map(3).size_local)
    x = msh.geometry.x[msh.geometry.dofmaps[0][cells]]
    volume = np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 6.0
    got = filled_parents("mixed", V, cells, held[cells], volume)

    # Brute force over the global mesh: vertices (original input numbering) of each cell.
    imap = msh.topology.index_map(3)
    gcell = msh.topology.original_cell_index[: imap.size_local]
    gvert = msh.geometry.input_global_indices[msh.geometry.dofmaps[0][: imap.size_local]]
    has = np.zeros(imap.size_local, dtype=bool)
    has[cells] = True
    all_cells, all_has = _gathered(comm, gcell, has)
    _, all_vert = _gathered(comm, gcell, gvert)
    empty_vertices = np.unique(all_vert[~all_has])
    enclosed = ~np.isin(gvert[cells], empty_vertices).any(axis=1)
    expected = enclosed | (held[cells] >= FILL_FRACTION * volume)
    assert np.array_equal(got, expected)
    # The premise: all three kinds occur (enclosed, filled by the fraction, not filled).
    kinds = [enclosed, ~enclosed & expected, ~expected]
    counts = comm.allreduce(np.array([np.count_nonzero(k) for k in kinds]), op=MPI.SUM)
    assert np.all(counts > 0), counts
    assert filled_parents("particles", V, cells, held[cells], volume).sum() == 0
    assert filled_parents("filled", V, cells, held[cells], volume).all()
    with pytest.raises(ValueError, match="unknown integration"):
        filled_parents("gauss", V, cells, held[cells], volume)
    assert all_cells.size == imap.size_global


# --------------------------------------------------------------------------- column
@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_column_with_crossing_converges_with_mixed_integration(formulation):
    """Load 0.3, reset grid, N = 2, 4, 8: the error falls at first order or better.

    Standard integration's error grows on the same meshes (the cell-crossing error):
    checked too, as the premise.
    """
    comm = MPI.COMM_WORLD
    column = Column(1.0, 0.25, 1e3, 1.0, "child-centroid", 4)

    def study(integration):
        res, _, failures = refinement_study(
            comm,
            column,
            0.3,
            [formulation],
            [2, 4, 8],
            log=lambda s: None,
            integration=integration,
        )
        assert failures == []
        return comm.bcast(res.get(formulation), root=0)

    mixed, standard = study("mixed"), study("particles")
    assert min(mixed["crossed"][1:]) > 0.6  # the premise: most particles crossed
    assert mixed["rate"] > 1.0 and min(mixed["rates"]) > 0.8, mixed
    assert mixed["error"][-1] < 0.025, mixed["error"]
    assert standard["error"][-1] > standard["error"][0], standard["error"]


def test_column_without_crossing_is_unchanged_by_mixed_integration():
    """Load 0.01 (no particle leaves its child): mixed gives standard MPM's first-order
    error to within 1 % of itself (a filled parent takes the grid's volume where standard
    MPM takes the particles', which differ by the elastic strain)."""
    comm = MPI.COMM_WORLD
    column = Column(1.0, 0.25, 1e3, 1.0, "child-centroid", 2)
    errors = {}
    for integration in ("particles", "mixed"):
        res, _, failures = refinement_study(
            comm, column, 0.01, ["F"], [2, 4], log=lambda s: None, integration=integration
        )
        assert failures == []
        errors[integration] = np.array(comm.bcast(res.get("F", {}).get("error"), root=0))
    np.testing.assert_allclose(errors["mixed"], errors["particles"], rtol=1e-2)
    assert errors["mixed"][1] < 0.6 * errors["mixed"][0]  # first order


# --------------------------------------------------------------------------- translation
H = 0.25  # parent cube edge of the translation test


def _translated_block(formulation, integration, steps=3):
    """Pre-stress a block, then translate it rigidly by one parent cube per step.

    The mesh is 8 × 3 × 3 cubes of edge ``H``; the block fills the first 3 cubes along x
    and the whole cross-section. Step 1 compresses it between rollers on the y and z walls
    (u_x = 0 on x = 0) past yield: a homogeneous state with σ_xx = 0, so its faces
    x = const are free. Then the walls carry it along x by ``H`` per step (reset grid):
    its free faces move through the mesh, a void opens behind it and every particle
    crosses a cell at every step. The exact answer is ΔF = I: nothing but the positions
    changes. The moves are whole parents because only then do the particles fill the
    children of the parents at the free faces again: in between, those parents are partly
    void, keep their particles' volumes and carry standard MPM's crossing error (moved by
    half a parent, 84 % of τ in the second step, as with standard integration; filled
    integration stays exact there, the void half carrying the block's traction-free state).
    """
    comm = MPI.COMM_WORLD
    msh = _box((8, 3, 3), (8 * H, 3 * H, 3 * H))
    p = create_particles(msh, "child-centroid", predicate=lambda x: x[0] < 3 * H)
    material = HenckyVonMises(E=1e3, nu=0.3, rho_y=0.5)  # yield strain ≈ 4e-4
    prob = MPMProblem(
        msh,
        p,
        material,
        formulation=formulation,
        mesh_motion="reset",
        integration=integration,
        petsc_options_prefix=f"translate_{formulation}_{integration}_",
    )
    fdim = msh.topology.dim - 1

    def facets(where):
        return dolfinx.mesh.locate_entities_boundary(msh, fdim, where)

    side = 3 * H
    ywalls = facets(lambda x: np.isclose(x[1], 0.0) | np.isclose(x[1], side))
    zwalls = facets(lambda x: np.isclose(x[2], 0.0) | np.isclose(x[2], side))
    strain = -2e-3
    prob.set_bcs(
        [
            prescribed(prob.V, ywalls, lambda x, f: f * strain * x, components=[1], name="y"),
            prescribed(prob.V, zwalls, lambda x, f: f * strain * x, components=[2], name="z"),
            fixed(prob.V, facets(lambda x: np.isclose(x[0], 0.0)), components=[0], name="x0"),
        ]
    )
    prob.solve_step()
    q = prob.particles
    ref = _gathered(comm, q.gid, np.c_[q.tau.reshape(-1, 9), q.eps_p, q.J, q.x])[1]
    assert ref[:, 9].min() > 0.0  # every particle yielded

    walls = np.concatenate([ywalls, zwalls])
    shift = np.array([H, 0.0, 0.0])
    prob.set_bcs([prescribed(prob.V, walls, lambda x, f: f * shift + 0.0 * x, name="carry")])
    rows = []
    for k in range(1, steps + 1):
        result = prob.solve_step()
        q = prob.particles
        now = _gathered(comm, q.gid, np.c_[q.tau.reshape(-1, 9), q.eps_p, q.J, q.x])[1]
        scale = np.abs(ref[:, :9]).max()
        rows.append(
            {
                "tau": np.abs(now[:, :9] - ref[:, :9]).max() / scale,
                "eps_p": np.abs(now[:, 9] - ref[:, 9]).max() / ref[:, 9].max(),
                "J": np.abs(now[:, 10] - ref[:, 10]).max(),
                "x": np.abs(now[:, 11:] - ref[:, 11:] - k * shift).max(),
                "crossed": result.particles_crossed,
                "particles": len(now),
            }
        )
    return rows, len(ref), prob


@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_translated_prestressed_block_keeps_its_stress_with_mixed_integration(formulation):
    rows, n, _ = _translated_block(formulation, "mixed")
    for row in rows:
        assert row["particles"] == n and row["crossed"] == n, row  # all crossed, none lost
        assert row["tau"] <= 1e-8, row
        assert row["eps_p"] <= 1e-8, row
        assert row["J"] <= 1e-12, row
        assert row["x"] <= 1e-10, row


# --------------------------------------------------------------------------- tangent
@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_mixed_integration_tangent_is_consistent_after_crossing(formulation):
    """Taylor test with filled and unfilled parents side by side, after crossing.

    The block of the translation test is carried by a whole cube and then by 0.4 of one,
    so its free faces lie inside parents (kept at their particles' volumes) while inside
    it children have been emptied and doubled (filled). At a plastic increment Δu₀ the
    remainder |r(Δu₀ + h d) − r(Δu₀) − h K d| must fall as h².
    """
    comm = MPI.COMM_WORLD
    _, _, prob = _translated_block(formulation, "mixed", steps=1)
    msh = prob.V.mesh
    shift = np.array([0.4 * H, 0.0, 0.0])
    fdim = msh.topology.dim - 1
    side = 3 * H
    walls = dolfinx.mesh.locate_entities_boundary(
        msh,
        fdim,
        lambda x: (
            np.isclose(x[1], 0.0)
            | np.isclose(x[1], side)
            | np.isclose(x[2], 0.0)
            | np.isclose(x[2], side)
        ),
    )
    prob.set_bcs([prescribed(prob.V, walls, lambda x, f: f * shift + 0.0 * x, name="carry")])
    prob.solve_step()

    # The premise: both kinds of parent, and emptied children in filled ones.
    p = prob.particles
    cells = np.unique(p.cell).astype(np.int32)
    x = msh.geometry.x[msh.geometry.dofmaps[0][cells]]
    volume = np.abs(np.linalg.det(x[:, 1:] - x[:, :1])) / 6.0
    held = np.bincount(np.searchsorted(cells, p.cell), weights=p.volume, minlength=cells.size)
    fill = filled_parents("mixed", prob.V, cells, held, volume)
    children = np.zeros((cells.size, 8), dtype=bool)
    children[np.searchsorted(cells, p.cell), p.child] = True
    counts = np.array([fill.sum(), (~fill).sum(), (~children[fill]).sum()])
    counts = comm.allreduce(counts, op=MPI.SUM)
    assert np.all(counts > 0), counts

    xn = prob.V.tabulate_dof_coordinates()
    # Δu₀: a further compression in y past yield plus a smooth field; d another field.
    du0 = (xn * np.array([0.0, -2e-3, 0.0])).ravel()
    du0 += (
        1e-4
        * np.stack([np.sin(3 * xn[:, 1]), np.cos(2 * xn[:, 0]), xn[:, 0] * xn[:, 1]], 1).ravel()
    )
    d = np.stack([np.cos(xn[:, 2] + xn[:, 0]), np.sin(2 * xn[:, 1]), xn[:, 1] ** 2], 1).ravel()

    assert_taylor_rate_two(prob, du0, d)


# --------------------------------------------------------------------------- enclosed voids
def _global_faces(msh):
    """Original index, global vertices and centroid of every cell of the mesh, on every rank."""
    comm, imap = msh.comm, msh.topology.index_map(3)
    owned = imap.size_local
    dofs = msh.geometry.dofmaps[0][:owned]
    gcell = msh.topology.original_cell_index[:owned]
    gvert = np.sort(msh.geometry.input_global_indices[dofs], axis=1)
    centre = msh.geometry.x[dofs].mean(axis=1)
    keys, rows = _gathered(comm, gcell, np.c_[gvert, centre])
    return keys, rows[:, :4].astype(np.int64), rows[:, 4:]


def _brute_force_voids(vertices, on_wall, empty, material):
    """Every empty cell that held material and whose face-connected group of such cells
    has only outer faces bordering a cell with particles or a wall (``on_wall(face)``)."""
    faces = {}
    for c, v in enumerate(vertices):
        for k in range(4):
            faces.setdefault(tuple(np.delete(v, k)), []).append(c)
    outer = [[] for _ in vertices]  # per cell: the neighbour across each face, or the face
    for face, cells in faces.items():
        for c in cells:
            outer[c].append(sum(cells) - c if len(cells) == 2 else face)
    candidate = empty & material
    seen, voids = set(), set()
    for start in np.flatnonzero(candidate):
        if start in seen:
            continue
        group, todo, closed = {start}, [start], True
        while todo:  # the group, face by face
            for n in outer[todo.pop()]:
                if isinstance(n, tuple):
                    closed &= on_wall(n)
                elif candidate[n]:
                    if n not in group:
                        group.add(n)
                        todo.append(n)
                else:
                    closed &= not empty[n]
        seen |= group
        if closed:
            voids |= group
    return voids


def test_enclosed_voids_are_the_groups_of_empty_parents_inside_the_material():
    """Against a brute-force face graph of the whole mesh.

    A 6³ box (1296 parents) with walls (displacement conditions) on all sides but the
    top. Emptied: one interior parent (a void), two face neighbours (a void), a group of
    nine (a void: size does not matter), two parents that held no material at the start
    (not a void: a cavity of the model, not a hole left by streaming), and the top layer
    (a free surface: its group reaches the top, not a wall). The voids are exactly the
    first twelve parents, on any number of ranks (the groups may be split between them).
    """
    from fenicsx_mpm.search import face_table
    from fenicsx_mpm.step_assembly import enclosed_voids, void_states, wall_faces

    comm = MPI.COMM_WORLD
    msh = _box((6, 6, 6), (1.0, 1.0, 1.0))
    keys, vertices, centres = _global_faces(msh)
    interior = np.all((centres > 0.17) & (centres < 0.66), axis=1)

    def nearest(point):
        d = np.linalg.norm(centres - point, axis=1)
        d[~interior] = np.inf
        return int(np.argmin(d))

    def group(start, size):
        cells = [nearest(start)]
        while len(cells) < size:
            grow = [c for c in np.flatnonzero(interior) if c not in cells]
            grow = [
                c
                for c in grow
                if any(np.intersect1d(vertices[c], vertices[f]).size == 3 for f in cells)
            ]
            cells.append(min(grow))
        return cells

    one, two, nine = (
        group([0.2, 0.2, 0.3], 1),
        group([0.6, 0.2, 0.3], 2),
        group([0.25, 0.6, 0.4], 9),
    )
    cavity = group([0.6, 0.6, 0.25], 2)
    top = centres[:, 2] > 5.0 / 6.0
    empty, material = top.copy(), np.ones(len(keys), dtype=bool)
    empty[[*one, *two, *nine, *cavity]] = True
    material[cavity] = False

    # Walls: every boundary plane but z = 1, by the vertices' coordinates.
    X = np.zeros((vertices.max() + 1, 3))
    gx = msh.geometry.x[: msh.geometry.index_map().size_local]
    gid = msh.geometry.input_global_indices[: msh.geometry.index_map().size_local]
    for g, x in zip(comm.allgather(gid), comm.allgather(gx), strict=True):
        X[g] = x
    held = (np.isclose(X[:, :2], 0.0) | np.isclose(X[:, :2], 1.0)).any(axis=1) | np.isclose(
        X[:, 2], 0.0
    )
    expected = _brute_force_voids(vertices, lambda f: bool(held[list(f)].all()), empty, material)
    assert expected == {*one, *two, *nine}  # the premise: the groups are apart, as intended

    p = create_particles(msh, "child-centroid")
    original = msh.topology.original_cell_index[p.cell]
    was_material = ~np.isin(
        msh.topology.original_cell_index[: msh.topology.index_map(3).size_local], keys[~material]
    )
    p = p.take(np.flatnonzero(~np.isin(original, keys[empty])))
    V = dolfinx.fem.functionspace(msh, iso_element())
    sides = dolfinx.mesh.locate_entities_boundary(msh, 2, lambda x: ~np.isclose(x[2], 1.0))
    bc = fixed(V, sides, name="walls")
    neighbours, exterior = face_table(msh)
    walls = wall_faces(V, exterior, bc.dofs)
    occupied = np.unique(p.cell).astype(np.int32)
    voids = enclosed_voids(msh, occupied, neighbours, walls, was_material)
    found = np.concatenate(comm.allgather(msh.topology.original_cell_index[voids]))
    assert set(np.searchsorted(keys, found).tolist()) == expected
    # Every void gets the state of the particles around its group, inwards across ranks.
    sums, _, has = void_states(msh, p, voids, neighbours)
    assert has.all() and np.all(sums[:, 0] > 0.0)
    np.testing.assert_allclose(sums[:, 1] / sums[:, 0], 1.0, rtol=1e-12)  # V₀ / V at rest


@pytest.mark.parametrize("formulation", ["F", "Fbar"])
def test_an_enclosed_void_is_filled_so_a_homogeneous_stretch_stays_exact(formulation):
    """One interior parent emptied of its particles in a stretched box (ν = 0, elastic).

    With filled integration the void is integrated with its neighbours' state, so the
    reaction is the homogeneous one, E ln λ over the current area, to 1e-9. The premise:
    standard integration, which leaves the void out, is off by more than 1e-4.
    """
    comm = MPI.COMM_WORLD
    edge, du = 2.0, 0.2
    msh = dolfinx.mesh.create_box(
        comm, [[0.0] * 3, [edge] * 3], [4] * 3, dolfinx.mesh.CellType.tetrahedron
    )
    keys, _, centres = _global_faces(msh)
    void = keys[np.argmin(np.linalg.norm(centres - 0.75, axis=1))]
    fdim = msh.topology.dim - 1

    def facets(axis, value):
        return dolfinx.mesh.locate_entities_boundary(
            msh, fdim, lambda x: np.isclose(x[axis], value)
        )

    errors = {}
    for integration in ("filled", "particles"):
        p = create_particles(msh, "child-centroid")
        material = HenckyVonMises(E=1e3, nu=0.0, rho_y=1e3)
        prob = MPMProblem(
            msh, p, material, formulation=formulation, mesh_motion="follow",
            integration=integration, petsc_options_prefix=f"void_{formulation}_{integration}_",
        )  # fmt: skip
        # Emptied after the start, as particles streaming away leave a parent.
        prob.particles = p.take(np.flatnonzero(msh.topology.original_cell_index[p.cell] != void))
        V = prob.V
        prob.set_bcs(
            [
                fixed(V, facets(0, 0.0), components=[0], name="x0"),
                fixed(V, facets(1, 0.0), components=[1], name="y0"),
                fixed(V, facets(2, 0.0), components=[2], name="z0"),
                prescribed_displacement(
                    V, facets(1, edge), [0.0, du, 0.0], components=[1], name="top"
                ),
            ]
        )
        result = prob.solve_step()
        lam = 1.0 + du / edge
        exact = 1e3 * np.log(lam) / lam * edge**2  # τ / J on the area edge² (ν = 0: J = λ)
        errors[integration] = abs(result.reactions["top"][1] / exact - 1.0)
    assert errors["filled"] < 1e-9, errors
    assert errors["particles"] > 1e-4, errors
