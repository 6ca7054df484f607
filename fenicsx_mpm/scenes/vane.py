"""The vane shear scene (paper Fig. 5, Griffiths & Lane's set-up): loading, references, output.

A cruciform vane of radius ``R_V`` and height ``HEIGHT`` turns about the z axis in a
cylinder of soil of radius ``R_OUT`` (the meshes of :func:`fenicsx_mpm.meshes.load_vane_mesh`,
tagged by :data:`~fenicsx_mpm.meshes.VANE_TAGS`). The outer surface is fixed, top and
bottom are rollers and the blade surfaces turn rigidly; the mesh turns with the blade
(:class:`~fenicsx_mpm.motion.RigidRotation`, whose body, a
:class:`~fenicsx_mpm.motion.RigidBodyMotion`, also drives the blade's boundary condition, so
the rotation is stated once). With smooth ends the limit torque is that of the cylinder
swept by the blade tips at shear strength ``c_u`` (:func:`torque_limit`); a rigid cylinder
in the elastic annulus gives the initial stiffness (:func:`rigid_cylinder_stiffness`).

This module is shared by the vane demos and the benchmarks, so that they turn the same vane.
"""

from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.fem

from fenicsx_mpm.boundary import DisplacementBC, fixed, prescribed_motion, prescribed_rotation
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.io import PARTICLE_FIELDS, MeshWriter, ParticleWriter, offscreen_pyvista
from fenicsx_mpm.linear_solver import NAMED_SOLVERS
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.meshes import VANE_TAGS
from fenicsx_mpm.motion import RigidBodyMotion
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.projection import project_dg0, project_p1
from fenicsx_mpm.vtkhdf import MeshVTKHDFWriter, ParticleVTKHDFWriter

R_V = 0.05
"""Vane radius (m), the unit of the committed vane meshes."""
HEIGHT = R_V
"""Vane height (m)."""
R_OUT = 3.0 * R_V
"""Radius of the soil cylinder (m)."""
AXIS = np.array([0.0, 0.0, 1.0])
"""The axis the vane turns about."""
CENTRE = np.zeros(3)
"""A point of the axis."""
E, NU, RHO_Y = 1e8, 0.3, np.sqrt(3.0) * 1e4
"""The clay of the paper: Young's modulus (Pa), Poisson's ratio, ρ_y = √2 c_u (Pa)."""

SOLVERS = NAMED_SOLVERS
"""PETSc options of the demos' ``--solver`` choices (``None``: the problem's default)."""

PROFILE_EDGES = np.linspace(0.5, 2.0, 76) * R_V
"""Radial bins of :func:`plastic_profile`, 0.02 r_v wide from 0.5 r_v to 2 r_v."""


def torque_limit(material: HenckyVonMises) -> float:
    """The limit torque 2π r_v² H c_u of a vane with smooth ends (N m)."""
    return 2.0 * np.pi * R_V**2 * HEIGHT * material.c_u


def rigid_cylinder_stiffness(material: HenckyVonMises) -> float:
    """Torque per rotation of a rigid cylinder r_v in the annulus r_v ≤ r ≤ R_OUT (N m/rad).

    With the outer surface fixed, ``u_θ = A r + B / r`` and ``τ_rθ = −2 μ B / r²``, so
    ``T / θ = 4π μ H / (1/r_v² − 1/R²)``.
    """
    return 4.0 * np.pi * material.mu * HEIGHT / (1.0 / R_V**2 - 1.0 / R_OUT**2)


def increments(steps: int, dtheta: float, dtheta_late: float, late_after: int) -> np.ndarray:
    """Rotation of each load step: ``late_after`` steps of ``dtheta``, then ``dtheta_late``.

    Returns:
        The increments (rad), ``shape=(steps,)``.
    """
    out = np.full(steps, dtheta)
    out[late_after:] = dtheta_late
    return out


def soil_particles(msh: dolfinx.mesh.Mesh, cell_tags, rule: str) -> ParticleSet:
    """Particles of a rule in the soil cells of a vane mesh."""
    return create_particles(msh, rule, cell_tags=cell_tags, tags=VANE_TAGS["soil"])


def vane_bcs(
    V: dolfinx.fem.FunctionSpace, facet_tags, blade: RigidBodyMotion | float
) -> list[DisplacementBC]:
    """The vane's boundary conditions, the blade moving with ``blade``.

    Outer surface fixed (``"outer"``), rollers ``u_z = 0`` on top and bottom (``"top"``,
    ``"bottom"``) and the blade turned rigidly about :data:`AXIS` (``"blade"``, whose
    reaction moment is the torque).

    Args:
        V: The problem's displacement space.
        facet_tags: The facet tags of the vane mesh.
        blade: The blade's motion (the grid's body, ``prob.motion.body``, so that blade and
            mesh turn together), or a fixed rotation per step (rad).
    """
    if isinstance(blade, RigidBodyMotion):
        turn = prescribed_motion(V, facet_tags.find(VANE_TAGS["blade"]), blade, name="blade")
    else:
        turn = prescribed_rotation(
            V,
            facet_tags.find(VANE_TAGS["blade"]),
            axis=AXIS,
            centre=CENTRE,
            angle_per_step=blade,
            name="blade",
        )
    return [
        fixed(V, facet_tags.find(VANE_TAGS["outer"]), name="outer"),
        fixed(V, facet_tags.find(VANE_TAGS["top"]), components=[2], name="top"),
        fixed(V, facet_tags.find(VANE_TAGS["bottom"]), components=[2], name="bottom"),
        turn,
    ]


def set_rotation(prob, facet_tags, dtheta: float) -> None:
    """Make the next steps of ``prob`` turn blade and mesh by ``dtheta`` each (collective).

    ``prob.motion`` must be the :class:`~fenicsx_mpm.motion.RigidRotation` of the mesh; the
    blade's condition is tied to its motion the first time, then only the rate changes.
    """
    prob.motion.angle_per_step = dtheta  # the mesh, and the blade with it
    blade = next((bc for bc in prob.bcs if bc.name == "blade"), None)
    if blade is None or blade.body is not prob.motion.body:
        prob.set_bcs(vane_bcs(prob.V, facet_tags, prob.motion.body))


def hand_torque(prob) -> float:
    """Σ (x × f)·e_z over the blade nodes, f the last out-of-balance force (all ranks).

    An independent evaluation of ``result.torques["blade"]`` from the nodal forces.
    """
    blade = next(bc for bc in prob.bcs if bc.name == "blade")
    owned = blade.nodes[blade.nodes < prob.V.dofmap.index_map.size_local]
    x = prob.grid_nodes[owned] - CENTRE
    f = prob.last_out_of_balance.reshape(-1, 3)[owned]
    return prob.comm.allreduce(float(np.sum(np.cross(x, f) @ AXIS)), op=MPI.SUM)


def empty_record() -> dict:
    """The per-step history of a vane run, to be filled by :func:`append_step`.

    ``torque`` (from 0), ``newton_iterations``, ``residuals``, ``cuts``, ``backtracks``
    (line-search halvings) and ``failed`` (why the run stopped, or ``None``).
    """
    keys = ("newton_iterations", "residuals", "cuts", "backtracks")
    return {"torque": [0.0], **{k: [] for k in keys}, "failed": None}


def append_step(record: dict, result) -> float:
    """Append a converged step's :class:`~fenicsx_mpm.problem.StepResult`; its torque."""
    torque = result.torques["blade"]
    record["torque"].append(torque)
    record["newton_iterations"].append(result.iterations)
    record["residuals"].append(result.residuals)
    record["cuts"].append(result.cuts)
    record["backtracks"].append(sum(a.backtracks for a in result.attempts))
    return torque


def sigma_rtheta(p: ParticleSet) -> np.ndarray:
    """Cauchy shear stress σ_rθ = e_r · (τ / J) e_θ at the particles, ``shape=(n,)``."""
    r = np.hypot(p.x[:, 0], p.x[:, 1])
    er = np.zeros_like(p.x)
    er[:, :2] = p.x[:, :2] / np.maximum(r, 1e-300)[:, None]
    et = np.stack([-er[:, 1], er[:, 0], np.zeros(len(p))], axis=1)
    return np.einsum("ni,nij,nj->n", er, p.tau, et) / p.J


def von_mises(p: ParticleSet) -> np.ndarray:
    """√(3/2) ‖dev σ‖ of the Cauchy stress at the particles, ``shape=(n,)``."""
    return PARTICLE_FIELDS["von_mises"](p)


def plastic_profile(
    p: ParticleSet, comm: MPI.Comm, edges: np.ndarray = PROFILE_EDGES
) -> np.ndarray:
    """Volume-weighted mean eps_p of the particles in radial bins (collective).

    Args:
        p: The particles (this rank's).
        comm: The communicator the particles are spread over.
        edges: Bin edges in r (m), ``shape=(m + 1,)``.

    Returns:
        The mean per bin (0 in an empty bin), the same on every rank, ``shape=(m,)``.
    """
    r = np.hypot(p.x[:, 0], p.x[:, 1])
    vol = np.histogram(r, edges, weights=p.volume)[0]
    eps = np.histogram(r, edges, weights=p.volume * p.eps_p)[0]
    vol, eps = comm.allreduce(vol, op=MPI.SUM), comm.allreduce(eps, op=MPI.SUM)
    return np.divide(eps, vol, out=np.zeros_like(eps), where=vol > 0)


def profile_centres(edges: np.ndarray = PROFILE_EDGES) -> np.ndarray:
    """Centres of the bins of :func:`plastic_profile` in units of r_v, ``shape=(m,)``."""
    return 0.5 * (edges[1:] + edges[:-1]) / R_V


def failure_radius(profile: np.ndarray, edges: np.ndarray = PROFILE_EDGES) -> float | None:
    """The radius (in r_v) of the peak of a plastic profile (``None`` if nothing yielded)."""
    return float(profile_centres(edges)[np.argmax(profile)]) if profile.max() > 0 else None


class VaneWriter:
    """XDMF (and VTKHDF) series of a vane run: the mesh in its turned position and the particles.

    The mesh file holds the grid displacement and, projected from the particles, the
    displacement ``u`` (P1), ``eps_p``, ``von_mises`` and ``sigma_rtheta`` (DG0), its nodes
    moved by the grid displacement (the mesh turned with the blade); the particle file holds
    the particle fields with ``u`` and ``sigma_rtheta``. With ``vtkhdf`` the same series are
    also written as ``.vtkhdf`` files beside them (:mod:`fenicsx_mpm.vtkhdf`, read by
    ParaView's own VTKHDF reader).

    Args:
        mesh_file: The mesh series (``.xdmf``).
        particle_file: The particle series (``.xdmf``).
        msh: The vane mesh.
        particles: The particles in their initial positions (``u`` is measured from them).
        vtkhdf: Also write ``<name>.vtkhdf`` beside each ``.xdmf`` file.
    """

    def __init__(
        self, mesh_file: Path, particle_file: Path, msh, particles: ParticleSet, *, vtkhdf=False
    ):
        comm = msh.comm
        self.msh = msh
        self.X0 = np.empty((comm.allreduce(len(particles)), 3))  # by global id
        self.X0[np.concatenate(comm.allgather(particles.gid))] = np.concatenate(
            comm.allgather(particles.x)
        )
        self.meshes = [MeshWriter(mesh_file, msh, moving=True)]
        self.clouds = [ParticleWriter(comm, particle_file)]
        if vtkhdf:
            self.meshes.append(
                MeshVTKHDFWriter(Path(mesh_file).with_suffix(".vtkhdf"), msh, moving=True)
            )
            self.clouds.append(
                ParticleVTKHDFWriter(comm, Path(particle_file).with_suffix(".vtkhdf"))
            )
        self.grid_u = None

    def write(self, prob) -> None:
        """Write the state of ``prob`` at its current rotation (collective)."""
        msh, p = self.msh, prob.particles
        if self.grid_u is None:
            self.grid_u = dolfinx.fem.Function(prob.V, name="grid_displacement")
        self.grid_u.x.array[:] = prob.forms.Ug.x.array
        u_p, s_rt = p.x - self.X0[p.gid], sigma_rtheta(p)
        fields = [
            self.grid_u,
            project_p1(msh, p, u_p, name="u"),
            project_dg0(msh, p, p.eps_p, name="eps_p"),
            project_dg0(msh, p, von_mises(p), name="von_mises"),
            project_dg0(msh, p, s_rt, name="sigma_rtheta"),
        ]
        for writer in self.meshes:
            writer.write(prob.motion.angle, fields, displacement=self.grid_u)
        for writer in self.clouds:
            writer.write(prob.motion.angle, p, extra={"u": u_p, "sigma_rtheta": s_rt})


def cell_values(msh: dolfinx.mesh.Mesh, p: ParticleSet, values: np.ndarray) -> np.ndarray:
    """A particle field projected onto the owned cells (DG0), ``shape=(num_owned_cells,)``."""
    f = project_dg0(msh, p, values)
    ncells = msh.topology.index_map(3).size_local
    return f.x.array[f.function_space.dofmap.list[:ncells, 0]]


def section_picture(
    msh: dolfinx.mesh.Mesh,
    values: np.ndarray,
    path: str | Path,
    title: str,
    *,
    rotation: np.ndarray | None = None,
    name: str = "eps_p",
) -> Path | None:
    """A PNG of a cell field on the mid-height section z = H/2, with the circle r = r_v.

    Collective; rank 0 renders with pyvista off-screen. A missing pyvista or display never
    breaks a run: the picture is skipped with a message.

    Args:
        msh: The vane mesh (in its reference position).
        values: The field on this rank's owned cells, ``shape=(num_owned_cells,)``.
        path: The PNG file.
        title: The title drawn on the picture.
        rotation: Rotation of the mesh's current position (e.g. ``prob.motion.R``),
            ``shape=(3, 3)``; ``None`` for the reference position.
        name: The name of the field (its colour bar).

    Returns:
        ``path`` on rank 0 if written, else ``None``.
    """
    ncells = msh.topology.index_map(3).size_local
    x = msh.geometry.x[msh.geometry.dofmaps[0][:ncells]]
    if rotation is not None:
        x = x @ np.asarray(rotation).T
    xs, vs = msh.comm.gather(x, root=0), msh.comm.gather(np.asarray(values), root=0)
    if msh.comm.rank != 0:
        return None
    try:
        pv = offscreen_pyvista()
        points = np.concatenate(xs).reshape(-1, 3)
        cells = np.arange(points.shape[0]).reshape(-1, 4)
        grid = pv.UnstructuredGrid({pv.CellType.TETRA: cells}, points)
        grid.cell_data[name] = np.concatenate(vs)
        section = grid.slice(normal="z", origin=(0.0, 0.0, HEIGHT / 2))
        phi = np.linspace(0.0, 2.0 * np.pi, 200)
        circle = pv.lines_from_points(
            np.stack([R_V * np.cos(phi), R_V * np.sin(phi), np.full_like(phi, HEIGHT)], 1)
        )
        plotter = pv.Plotter(off_screen=True, window_size=(900, 800))
        plotter.add_mesh(section, scalars=name, cmap="viridis", show_edges=False)
        plotter.add_mesh(circle, color="white", line_width=2)
        plotter.add_text(title, font_size=10)
        plotter.view_xy()
        plotter.camera.zoom(1.3)
        plotter.screenshot(str(path))
        plotter.close()
        return Path(path)
    except Exception as err:  # a missing display or pyvista never breaks a run
        print(f"pyvista picture skipped: {err}", flush=True)
        return None


def torque_figure(
    path: str | Path,
    rotation: list[float],
    records: dict[str, dict],
    material: HenckyVonMises,
    title: str,
) -> None:
    """A PNG of torque against rotation (with T_lim and the rigid cylinder) and the profile.

    Rank 0 only; skipped with a message if matplotlib is missing.

    Args:
        path: The PNG file.
        rotation: The rotation after each step, from 0 (rad).
        records: ``{formulation: record}`` with ``torque`` and ``profile`` (over
            :data:`PROFILE_EDGES`).
        material: The soil.
        title: Title of the torque panel.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print(f"matplotlib missing: no {Path(path).name}", flush=True)
        return
    T_lim, k_cyl = torque_limit(material), rigid_cylinder_stiffness(material)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    style = {"F": ("tab:red", "F (unmodified)"), "Fbar": ("tab:blue", "F̄-patch")}
    for f, r in records.items():
        colour, label = style.get(f, (None, f))
        ax.plot(rotation[: len(r["torque"])], r["torque"], "o-", ms=3, color=colour, label=label)
        bx.plot(profile_centres(), r["profile"], color=colour, label=label)
    ax.axhline(T_lim, color="k", ls="--", label=f"2π r_v² H c_u = {T_lim:.2f} N m")
    theta = np.array([0.0, T_lim / k_cyl])
    ax.plot(theta, k_cyl * theta, color="grey", ls=":", label="rigid cylinder")
    ax.set(xlabel="rotation θ (rad)", ylabel="torque T (N m)", title=title)
    ax.legend(loc="lower right")
    bx.axvline(1.0, color="k", ls="--", lw=0.8)
    bx.set(xlabel="r / r_v", ylabel="mean eps_p (volume-weighted)")
    bx.set_title(f"plastic strain at θ = {rotation[-1]:.2e} rad")
    bx.legend()
    for a in (ax, bx):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


def soil_totals(p: ParticleSet, msh: dolfinx.mesh.Mesh, soil_cells: np.ndarray) -> np.ndarray:
    """Total particle volume and mass, and the soil children holding no particle (collective).

    Args:
        p: This rank's particles.
        msh: The vane mesh.
        soil_cells: Local indices of the soil cells (``cell_tags.find(VANE_TAGS["soil"])``).

    Returns:
        ``[volume, mass, empty children]`` summed over the ranks.
    """
    held = np.zeros(8 * msh.topology.index_map(3).size_local, dtype=bool)
    held[p.cell * 8 + p.child] = True
    soil = np.repeat(np.isin(np.arange(held.size // 8), soil_cells), 8)
    local = [p.volume.sum(), p.mass.sum(), np.count_nonzero(soil & ~held)]
    return msh.comm.allreduce(np.array(local, dtype=float), op=MPI.SUM)


def append_large_rotation_step(rec: dict, result, prob, now: np.ndarray, start) -> None:
    """Append a converged step to the record of a large-rotation run (collective).

    Args:
        rec: The record (``torque``, ``newton_solves``, ``step_time``, ``cuts``,
            ``particles_crossed``, ``lost_particles``, ``empty_children``,
            ``volume_change``, ``mass_change``: lists).
        result: The step's :class:`~fenicsx_mpm.problem.StepResult`.
        prob: The problem (its ``lost_gids``).
        now: :func:`soil_totals` after the step.
        start: :func:`soil_totals` at the start of the run.
    """
    rec["torque"].append(result.torques["blade"])
    rec["newton_solves"].append(result.iterations)
    rec["step_time"].append(result.wall_time)
    rec["cuts"].append(result.cuts)
    rec["particles_crossed"].append(result.particles_crossed)
    rec["lost_particles"].append(sum(prob.comm.allreduce(len(g)) for g in prob.lost_gids))
    rec["empty_children"].append(int(now[2]))
    rec["volume_change"].append(float(now[0] / start[0] - 1.0))
    rec["mass_change"].append(float(now[1] / start[1] - 1.0))


def plateau_band(ratio: np.ndarray, rotation: np.ndarray, start: float) -> dict:
    """Range of T / T_lim from the rotation ``start`` on, and whether it stays within ±5 %.

    Args:
        ratio: T / T_lim after each step, from 0.
        rotation: The rotation after each step, from 0 (at least as long as ``ratio``).
        start: The rotation the plateau is judged from.
    """
    late = ratio[np.asarray(rotation[: ratio.size]) >= start]
    lo, hi = (float(late.min()), float(late.max())) if late.size else (None, None)
    within = late.size > 0 and bool(np.all(np.abs(late - 1.0) <= 0.05))
    return {"from_rotation": start, "min": lo, "max": hi, "within_5pct": within}


def mid_height_slab(p: ParticleSet, comm: MPI.Comm = MPI.COMM_WORLD) -> np.ndarray | None:
    """x, y and eps_p of the particles in the middle half of the height, on rank 0.

    Returns:
        ``shape=(m, 3)`` on rank 0 (all ranks' particles), ``None`` elsewhere.
    """
    near = np.abs(p.x[:, 2] - HEIGHT / 2) < 0.25 * HEIGHT
    rows = comm.gather(np.column_stack([p.x[near, :2], p.eps_p[near]]), root=0)
    return np.concatenate(rows) if comm.rank == 0 else None


def large_rotation_figures(
    out: Path, rotation: np.ndarray, records: dict[str, dict], T_lim: float, title: str
) -> dict[str, str]:
    """``torque.png`` and ``section_<formulation>.png`` of a large-rotation run (rank 0).

    Args:
        out: The output folder.
        rotation: The rotation after each step, from 0 (rad).
        records: ``{formulation: record}`` with ``torque``, ``particles_crossed``,
            ``empty_children`` and ``snapshots`` (``[(rotation, slab)]``, slabs from
            :func:`mid_height_slab`).
        T_lim: The limit torque.
        title: Title of the torque panel.

    Returns:
        The names of the section pictures, by formulation.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.2))
    for f, r in records.items():
        n = len(r["torque"])
        ax.plot(rotation[:n], np.array(r["torque"]) / T_lim, ".-", ms=3, label=f)
        bx.plot(rotation[1:n], r["particles_crossed"], ".-", ms=3, label=f"{f}: crossed")
        bx.plot(rotation[:n], r["empty_children"], ":", label=f"{f}: empty children")
    ax.axhspan(0.95, 1.05, color="grey", alpha=0.2, label="T_lim ± 5 %")
    top = max([1.3] + [1.05 * max(r["torque"]) / T_lim for r in records.values()])
    ax.set(xlabel="rotation θ (rad)", ylabel="T / T_lim", ylim=(0, top))
    ax.set_title(title)
    bx.set(xlabel="rotation θ (rad)", ylabel="particles per step", yscale="symlog")
    for a in (ax, bx):
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(Path(out) / "torque.png", dpi=130)
    plt.close(fig)
    names: dict[str, str] = {}
    for f, r in records.items():
        shots = r["snapshots"]
        if not shots:
            continue
        fig, axes = plt.subplots(1, len(shots), figsize=(3.6 * len(shots), 3.6), squeeze=False)
        vmax = max(np.percentile(s[:, 2], 99) for _, s in shots) or 1.0
        for a, (theta, s) in zip(axes[0], shots, strict=True):
            sc = a.scatter(s[:, 0], s[:, 1], c=s[:, 2], s=0.5, cmap="viridis", vmin=0, vmax=vmax)
            a.add_patch(plt.Circle((0, 0), R_V, fill=False, color="r", lw=0.8))
            lim = (-2 * R_V, 2 * R_V)
            a.set(aspect="equal", xlim=lim, ylim=lim, xticks=[], yticks=[])
            a.set_title(f"{f}: θ = {theta:.3g} rad", fontsize=9)
        fig.colorbar(sc, ax=axes[0].tolist(), label="eps_p", shrink=0.8)
        names[f] = f"section_{f}.png"
        fig.savefig(Path(out) / names[f], dpi=130)
        plt.close(fig)
    return names
