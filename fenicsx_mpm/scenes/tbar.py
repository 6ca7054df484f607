"""The T-bar scene: a rough cylinder dragged sideways through undrained clay (plane strain).

A rigid cylinder of diameter ``D`` (axis ``z``) is dragged along ``x`` through a slab of
weightless von Mises soil one element layer thick (the meshes of
:mod:`fenicsx_mpm.tbar_mesh`, tagged by :data:`~fenicsx_mpm.tbar_mesh.TBAR_TAGS`). The
cylinder's nodes follow its motion exactly (a rough surface,
:func:`~fenicsx_mpm.boundary.prescribed_motion`), the outer sides are fixed and the front
and back faces are rollers ``u_z = 0`` (plane strain). The mesh moves with a
:class:`~fenicsx_mpm.motion.ZonedGrid` along ``x``: the slab ``|x − x_c| ≤ w`` holding the
cylinder moves with it, the zone ahead is compressed and the one behind extended.

In plane strain, von Mises with ``c_u = ρ_y / √2`` is Tresca, and the limit drag force of
a deeply embedded rough cylinder is exact (Randolph & Houlsby 1984, lower and upper bounds
coinciding): ``F = N c_u D L`` with ``N = 2π + 4√2 = 11.94`` (:data:`N_ROUGH`); a smooth
one has ``N = 9.14`` (:data:`N_SMOOTH`).

This module is shared by the T-bar demo and its test.
"""

from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.fem

from fenicsx_mpm.boundary import DisplacementBC, fixed, prescribed_motion
from fenicsx_mpm.io import PARTICLE_FIELDS, MeshWriter, ParticleWriter
from fenicsx_mpm.motion import RigidBodyMotion
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.projection import project_dg0, project_p1
from fenicsx_mpm.tbar_mesh import TBAR_TAGS

N_ROUGH = 2.0 * np.pi + 4.0 * np.sqrt(2.0)
"""Randolph & Houlsby's (1984) exact bearing factor of a rough cylinder, 11.94."""
N_SMOOTH = 9.14
"""Their factor of a smooth cylinder."""
DIRECTION = np.array([1.0, 0.0, 0.0])
"""The direction the cylinder is dragged in."""


def increments(travel: float, step: float, early_step: float, early_travel: float) -> np.ndarray:
    """Advance of each load step (in D): ``early_step`` up to ``early_travel``, then ``step``.

    The last step is shortened so that the advances add up to ``travel`` exactly.

    Returns:
        The advances, ``shape=(steps,)``.
    """
    done, out = 0.0, []
    while done < travel - 1e-12 * travel:
        d = early_step if done < early_travel - 1e-12 else step
        d = min(d, travel - done)
        out.append(d)
        done += d
    return np.array(out)


def cylinder_body() -> RigidBodyMotion:
    """The cylinder's motion: a translation along :data:`DIRECTION` (its axis for the grid).

    The rates are set per step by :func:`set_advance`.
    """
    return RigidBodyMotion(DIRECTION, (0.0, 0.0, 0.0), name="cylinder")


def set_advance(body: RigidBodyMotion, advance: float) -> None:
    """Make the next steps drag the cylinder by ``advance`` (a length) each."""
    body.translation_per_step = advance * DIRECTION


def tbar_bcs(
    V: dolfinx.fem.FunctionSpace, facet_tags, body: RigidBodyMotion
) -> list[DisplacementBC]:
    """The T-bar's conditions: the rough cylinder, the fixed outer sides, the rollers.

    ``"cylinder"`` (its nodes follow ``body``; its ``axial_forces`` entry is the drag
    force along :data:`DIRECTION`), ``"outer"`` (fixed), ``"front"`` and ``"back"``
    (``u_z = 0``).
    """
    return [
        prescribed_motion(V, facet_tags.find(TBAR_TAGS["cylinder"]), body, name="cylinder"),
        fixed(V, facet_tags.find(TBAR_TAGS["outer"]), name="outer"),
        fixed(V, facet_tags.find(TBAR_TAGS["front"]), components=[2], name="front"),
        fixed(V, facet_tags.find(TBAR_TAGS["back"]), components=[2], name="back"),
    ]


def soil_totals(p: ParticleSet, comm: MPI.Comm) -> np.ndarray:
    """Total particle volume and mass, and the particle count, summed over the ranks."""
    local = np.array([p.volume.sum(), p.mass.sum(), len(p)], dtype=float)
    return comm.allreduce(local, op=MPI.SUM)


def plateau(N: np.ndarray, travel: np.ndarray, start: float, exact: float = N_ROUGH) -> dict:
    """Range of N from the travel ``start`` (in D) on, and whether it stays within ±3 %.

    Args:
        N: The factor after each step, from 0.
        travel: The travel after each step (in D), from 0.
        start: Where the plateau is judged from (in D).
        exact: The reference factor.
    """
    late = np.asarray(N)[np.asarray(travel)[: len(N)] >= start - 1e-12]
    if not late.size:
        return {"plateau_from": start, "plateau_min": None, "plateau_max": None,
                "plateau_mean": None, "within_3pct": False}  # fmt: skip
    return {
        "plateau_from": start,
        "plateau_min": float(late.min()),
        "plateau_max": float(late.max()),
        "plateau_mean": float(late.mean()),
        "within_3pct": bool(np.all(np.abs(late / exact - 1.0) <= 0.03)),
    }


class TbarWriter:
    """XDMF series of a T-bar run: the moving mesh and the particles.

    The mesh file holds the grid displacement and, projected from the particles, the
    displacement ``u`` (P1), ``eps_p`` and ``von_mises`` (DG0), its nodes moved by the grid
    displacement (the zoned mesh); the particle file holds the particle fields with ``u``.

    Args:
        mesh_file: The mesh series (``.xdmf``).
        particle_file: The particle series (``.xdmf``).
        msh: The T-bar mesh.
        particles: The particles in their initial positions (``u`` is measured from them).
    """

    def __init__(self, mesh_file: Path, particle_file: Path, msh, particles: ParticleSet):
        comm = msh.comm
        self.msh = msh
        self.X0 = np.empty((comm.allreduce(len(particles)), 3))  # by global id
        self.X0[np.concatenate(comm.allgather(particles.gid))] = np.concatenate(
            comm.allgather(particles.x)
        )
        self.mesh = MeshWriter(mesh_file, msh, moving=True)
        self.cloud = ParticleWriter(comm, particle_file)
        self.grid_u = None

    def write(self, prob, travel: float) -> None:
        """Write the state of ``prob`` at ``travel`` (in D, the series' time; collective)."""
        msh, p = self.msh, prob.particles
        if self.grid_u is None:
            self.grid_u = dolfinx.fem.Function(prob.V, name="grid_displacement")
        self.grid_u.x.array[:] = prob.forms.Ug.x.array
        u_p = p.x - self.X0[p.gid]
        fields = [
            self.grid_u,
            project_p1(msh, p, u_p, name="u"),
            project_dg0(msh, p, p.eps_p, name="eps_p"),
            project_dg0(msh, p, PARTICLE_FIELDS["von_mises"](p), name="von_mises"),
        ]
        self.mesh.write(travel, fields, displacement=self.grid_u)
        self.cloud.write(travel, p, extra={"u": u_p})


def section_slab(p: ParticleSet, comm: MPI.Comm) -> np.ndarray | None:
    """x, y and eps_p of every particle, on rank 0 (``shape=(n, 3)``; ``None`` elsewhere)."""
    rows = comm.gather(np.column_stack([p.x[:, :2], p.eps_p]), root=0)
    return np.concatenate(rows) if comm.rank == 0 else None


def n_figure(
    path: str | Path,
    travel: list[float],
    curves: dict[str, list[float]],
    title: str,
    *,
    slab: np.ndarray | None = None,
    centre: float = 0.0,
    diameter: float = 1.0,
) -> None:
    """A PNG of N against travel (with 11.94 ± 3 % and 9.14) and, if given, eps_p around it.

    Rank 0 only; skipped with a message if matplotlib is missing.

    Args:
        path: The PNG file.
        travel: The travel after each step (in D), from 0.
        curves: ``{label: N after each step, from 0}``.
        title: Title of the N panel.
        slab: :func:`section_slab` at the end (rank 0), or ``None``.
        centre: The cylinder's centre x at the end (a length).
        diameter: D.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print(f"matplotlib missing: no {Path(path).name}", flush=True)
        return
    panels = 2 if slab is not None else 1
    fig, axes = plt.subplots(1, panels, figsize=(5.5 * panels + 0.5, 4.2), squeeze=False)
    ax = axes[0, 0]
    for label, N in curves.items():
        ax.plot(travel[: len(N)], N, ".-", ms=3, label=label)
    ax.axhline(N_ROUGH, color="k", ls="--", lw=1, label=f"rough, exact: {N_ROUGH:.2f}")
    ax.axhspan(0.97 * N_ROUGH, 1.03 * N_ROUGH, color="grey", alpha=0.25, label="± 3 %")
    ax.axhline(N_SMOOTH, color="grey", ls=":", lw=1, label=f"smooth: {N_SMOOTH:.2f}")
    ax.set(xlabel="travel / D", ylabel="N = F / (c_u D L)", ylim=(0, 1.2 * N_ROUGH))
    ax.set_title(title, fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    if slab is not None:
        bx = axes[0, 1]
        x = (slab[:, 0] - centre) / diameter
        y = slab[:, 1] / diameter
        near = (np.abs(x) < 2.5) & (np.abs(y) < 2.0)
        vmax = float(np.percentile(slab[near, 2], 99)) if near.any() else 1.0
        sc = bx.scatter(x[near], y[near], c=slab[near, 2], s=0.3, cmap="viridis", vmin=0,
                        vmax=vmax or 1.0)  # fmt: skip
        bx.add_patch(plt.Circle((0, 0), 0.5, fill=False, color="r", lw=0.8))
        bx.set(aspect="equal", xlim=(-2.5, 2.5), ylim=(-2.0, 2.0))
        bx.set(xlabel="(x − x_c) / D", ylabel="y / D")
        bx.set_title(f"eps_p of the particles at travel {travel[-1]:.2f} D", fontsize=10)
        fig.colorbar(sc, ax=bx, label="eps_p", shrink=0.85)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
