"""Elastic column under its own weight: the scene, its exact solution and refinement study.

A column of height l₀ and cross-section w × w, Hencky elastic with ν = 0, rollers on its
four sides, the base held and gravity −g along y ramped over the load steps, with the grid
reset after every step (standard MPM), so particles cross cells as the column shortens.
A slice at initial height Y carries the weight above it per unit reference area, and with
no lateral strain the current area is the reference area, so σ_yy(Y) = −ρ₀ g (l₀ − Y)
exactly, at any strain (:meth:`Column.sigma_exact`).
"""

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx

from fenicsx_mpm.boundary import fixed
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.io import ParticleWriter
from fenicsx_mpm.materials import HenckyElastic
from fenicsx_mpm.problem import ConvergenceError, MPMProblem
from fenicsx_mpm.step_control import FixedSteps, StepController, solve_to


@dataclass(frozen=True)
class Column:
    """The column: its size, material, particle rule and load steps.

    Args:
        height: l₀.
        width: w.
        E: Young's modulus (ν = 0).
        rho: Initial density ρ₀.
        rule: The particle rule.
        steps: Load steps over which gravity is ramped.
    """

    height: float
    width: float
    E: float
    rho: float
    rule: str
    steps: int

    def gravity(self, load: float) -> float:
        """G for a load ρ₀ g l₀ / E."""
        return load * self.E / (self.rho * self.height)

    def sigma_exact(self, Y: np.ndarray, g: float) -> np.ndarray:
        """Cauchy σ_yy at initial height Y, ``shape`` of ``Y``."""
        return -self.rho * g * (self.height - Y)

    def stretch_exact(self, Y: np.ndarray, g: float) -> np.ndarray:
        """λ(Y) from E ln λ = λ σ(Y), ``shape`` of ``Y``.

        Newton from λ = 1: f is concave and increasing, so the iterates step once below the
        root and then rise to it; the root in (0, 1] exists while ρ₀ g l₀ < E / e.
        """
        s = self.sigma_exact(np.asarray(Y, dtype=np.float64), g)
        lam = np.ones_like(s)
        for _ in range(60):
            f, df = self.E * np.log(lam) - lam * s, self.E / lam - s
            lam = np.maximum(lam - f / df, 1e-3)
        return lam

    def top_exact(self, g: float) -> float:
        """Displacement of the top, ∫₀^l₀ (λ − 1) dY (Gauss–Legendre, 64 points)."""
        t, wt = np.polynomial.legendre.leggauss(64)
        Y = 0.5 * self.height * (t + 1.0)
        return float(0.5 * self.height * wt @ (self.stretch_exact(Y, g) - 1.0))


def _gather(comm: MPI.Comm, a: np.ndarray) -> np.ndarray | None:
    parts = comm.gather(np.asarray(a), root=0)
    return np.concatenate(parts) if comm.rank == 0 else None


def run_column(
    comm: MPI.Comm,
    column: Column,
    formulation: str,
    N: int,
    g: float,
    *,
    particle_file: Path | None = None,
    integration: str = "particles",
    step_control: Callable[[], StepController] | None = None,
) -> tuple[dict, str | None]:
    """One analysis on a mesh of parents of edge h = l₀ / N along y.

    A box [0, w] × [0, l₀ + 2h] × [0, w] with max(1, round(w/h)) parents across, particles
    in the cells below l₀ only; gravity ramped on by g/n per nominal load step (n =
    ``column.steps``): (k/n) g after step k, or in the steps a controller chooses.

    Args:
        comm: The communicator of the mesh.
        column: The column.
        formulation: ``"F"`` or ``"Fbar"``.
        N: Parents along the height.
        g: The final gravity.
        particle_file: XDMF series of the particles per load step (``None``: none).
        integration: How the children are integrated (``MPMProblem(integration=...)``).
        step_control: Makes the step controller of the run (default: n steps of g/n).

    Returns:
        On rank 0 the record (``h``, ``error`` (relative particle L² norm of σ_yy against
        exact), ``max_abs_error`` (/ ρ₀ g l₀), ``crossed`` (fraction of particles not in
        their initial cell), ``top_displacement`` (mean u_y of the top layer of children),
        ``newton_iterations``, ``step_sizes`` (in nominal steps), ``step_reasons``,
        ``failed_at_step``, and
        the particles' ``Y`` and ``sigma``),
        ``{}`` elsewhere; and why a step failed, or ``None``.
    """
    l0, w = column.height, column.width
    h = l0 / N
    nxz = max(1, round(w / h))
    msh = dolfinx.mesh.create_box(
        comm,
        [[0.0, 0.0, 0.0], [w, l0 + 2 * h, w]],
        [nxz, N + 2, nxz],
        dolfinx.mesh.CellType.tetrahedron,
    )
    p = create_particles(msh, column.rule, predicate=lambda x: x[1] < l0, density=column.rho)
    Y0, gid0 = p.x[:, 1].copy(), p.gid.copy()
    cell0 = msh.topology.original_cell_index[p.cell]  # a rank-independent cell id
    material = HenckyElastic(E=column.E, nu=0.0)
    prob = MPMProblem(
        msh,
        p,
        material,
        formulation=formulation,
        mesh_motion="reset",
        integration=integration,
        gravity_per_step=[0.0, -g / column.steps, 0.0],
    )

    def facets(where):
        return dolfinx.mesh.locate_entities_boundary(msh, msh.topology.dim - 1, where)

    prob.set_bcs(
        [
            fixed(
                prob.V,
                facets(lambda x: np.isclose(x[0], 0.0) | np.isclose(x[0], w)),
                components=[0],
                name="x",
            ),
            fixed(
                prob.V,
                facets(lambda x: np.isclose(x[2], 0.0) | np.isclose(x[2], w)),
                components=[2],
                name="z",
            ),
            fixed(prob.V, facets(lambda x: np.isclose(x[1], 0.0)), components=[1], name="base"),
        ]
    )
    writer = ParticleWriter(comm, particle_file) if particle_file is not None else None
    if writer is not None:
        writer.write(0.0, prob.particles)
    iterations, sizes, reasons, failed, failure = [], [], [], None, None

    def step_done(result, choice) -> None:
        iterations.append(result.iterations)
        sizes.append(result.size)
        reasons.append(choice.reason)
        if writer is not None:
            writer.write(float(np.sum(sizes)) / column.steps, prob.particles)

    controller = step_control() if step_control is not None else FixedSteps([1.0])
    try:
        solve_to(prob, column.steps, controller, callback=step_done, progress=False)
    except ConvergenceError as err:
        failed, failure = len(iterations) + 1, f"{formulation}, N = {N}: {err}"
        if comm.rank == 0:
            print(failure)
    if writer is not None:
        writer.close()

    # Particles may have changed rank: match them to their initial heights by global id.
    q = prob.particles
    gid, Y0, cell0 = _gather(comm, gid0), _gather(comm, Y0), _gather(comm, cell0)
    data = {
        "gid": _gather(comm, q.gid),
        "sigma": _gather(comm, q.tau[:, 1, 1] / q.J),
        "x": _gather(comm, q.x),
        "v0": _gather(comm, q.volume0),
        "cell": _gather(comm, msh.topology.original_cell_index[q.cell]),
    }
    if comm.rank != 0:
        return {}, failure
    order, back = np.argsort(gid), np.argsort(data["gid"])
    Y, c0 = Y0[order], cell0[order]
    sig, x, v0, c1 = (data[k][back] for k in ("sigma", "x", "v0", "cell"))
    ref = column.sigma_exact(Y, g)
    top = Y > l0 - h / 2  # the top layer of children
    return {
        "h": h,
        "error": float(np.sqrt(v0 @ (sig - ref) ** 2 / (v0 @ ref**2))),
        "max_abs_error": float(np.abs(sig - ref).max() / (column.rho * g * l0)),
        "crossed": float(np.mean(c1 != c0)),
        "top_displacement": float(np.mean(x[top, 1] - Y[top])),
        "newton_iterations": iterations,
        "step_sizes": sizes,
        "step_reasons": reasons,
        "failed_at_step": failed,
        "Y": Y,
        "sigma": sig,
    }, failure


RUN_LISTS = ("newton_iterations", "step_sizes", "step_reasons")


def refinement_study(
    comm: MPI.Comm,
    column: Column,
    load: float,
    formulations: list[str],
    refinements: list[int],
    *,
    particle_file: Callable[[str], Path] | None = None,
    log: Callable[[str], None] = print,
    integration: str = "particles",
    step_control: Callable[[], StepController] | None = None,
) -> tuple[dict, dict, list[str]]:
    """The column at one load on every mesh of ``refinements``, for each formulation.

    Args:
        comm: The communicator of the meshes.
        column: The column.
        load: ρ₀ g l₀ / E.
        formulations: ``"F"`` and/or ``"Fbar"``.
        refinements: N = l₀ / h of each mesh.
        particle_file: The particle XDMF file of the finest mesh per formulation
            (``None``: none).
        log: Prints a line per run (on rank 0).
        integration: How the children are integrated (``MPMProblem(integration=...)``).
        step_control: Makes each run's step controller (default: ``column.steps`` steps).

    Returns:
        On rank 0 ``{formulation: {h, error, rate (least-squares slope of log e against
        log h), rates (between successive meshes), max_abs_error, crossed,
        top_displacement, newton_iterations, step_sizes, step_reasons, failed_at_step}, "g",
        "top_displacement_exact"}``
        (``{}`` elsewhere); the finest run per formulation; the failures, in order.
    """
    g = column.gravity(load)
    results, finest, failures = {}, {}, []
    for form in formulations:
        runs = []
        for N in refinements:
            file = particle_file(form) if particle_file and N == max(refinements) else None
            rec, failure = run_column(
                comm, column, form, N, g, particle_file=file, integration=integration,
                step_control=step_control,
            )  # fmt: skip
            runs.append(rec)
            failures += [failure] if failure else []
            if comm.rank == 0:
                log(
                    f"load {load:g} {form:5s} N = {N:3d}: error {rec['error']:.3e}, "
                    f"crossed {rec['crossed']:.2f}, Newton {rec['newton_iterations']}"
                )
        if comm.rank != 0:
            continue
        h = np.array([r["h"] for r in runs])
        e = np.array([r["error"] for r in runs])
        results[form] = {
            "h": h.tolist(),
            "error": e.tolist(),
            "rate": float(np.polyfit(np.log(h), np.log(e), 1)[0]) if len(h) > 1 else None,
            "rates": (np.log(e[:-1] / e[1:]) / np.log(h[:-1] / h[1:])).tolist(),
            **{
                k: [r[k] for r in runs]
                for k in (*("max_abs_error", "crossed", "top_displacement"), *RUN_LISTS)
            },
            "failed_at_step": [r["failed_at_step"] for r in runs],
        }
        finest[form] = runs[-1]
    if comm.rank == 0:
        results["g"] = g
        results["top_displacement_exact"] = column.top_exact(g)
    return results, finest, failures
