"""Uniaxial stretch of the five-tet cube (paper Figs. 3-4): the scene and its studies.

A cube of five 10-node tetrahedra, rollers on x = 0, y = 0, z = 0, the top face y = edge
pulled up by ``du`` per load step, the mesh following the body. With ν = 0 the answer is
uniaxial: τ₂₂ = E ln λ until yield at τ_y = √(3/2) ρ_y, then τ_y (:func:`analytical_tau22`).
:class:`StretchRun` is one analysis with per-step statistics of τ₂₂ over the particles;
:func:`rule_comparison` repeats it for other particle rules and :func:`paper_claim` checks
the paper's statements about Fig. 4.
"""

from collections.abc import Callable
from pathlib import Path

from mpi4py import MPI

import numpy as np

from fenicsx_mpm.boundary import fixed, prescribed_displacement
from fenicsx_mpm.generation import create_particles
from fenicsx_mpm.io import offscreen_pyvista
from fenicsx_mpm.materials import HenckyVonMises
from fenicsx_mpm.meshes import create_five_tet_cube, cube_boundary_facets
from fenicsx_mpm.migration import LostParticlesError
from fenicsx_mpm.particles import ParticleSet
from fenicsx_mpm.problem import ConvergenceError, MPMProblem
from fenicsx_mpm.step_control import FixedSteps, StepController, reason_of, solve_to
from fenicsx_mpm.subdivision import CHILD_NODES


def analytical_tau22(stretch: np.ndarray, material: HenckyVonMises) -> np.ndarray:
    """τ₂₂ of the homogeneous uniaxial stretch with ν = 0, ``shape`` of ``stretch``."""
    return np.minimum(material.E * np.log(stretch), material.tau_y)


def stretch_yield(material: HenckyVonMises) -> float:
    """The stretch λ_y = exp(τ_y / E) at which the cube yields."""
    return float(np.exp(material.tau_y / material.E))


def _gather(comm: MPI.Comm, a: np.ndarray) -> np.ndarray | None:
    """Concatenate a per-particle array on rank 0 of ``comm`` (``None`` elsewhere)."""
    parts = comm.gather(np.asarray(a), root=0)
    return np.concatenate(parts) if comm.rank == 0 else None


def occupancy(p: ParticleSet, comm: MPI.Comm) -> list[int]:
    """Particles in each of the 8 children of the first parent held (on rank 0; [] elsewhere)."""
    counts = None
    if len(p):
        first = p.cell == p.cell.min()
        counts = np.bincount(p.child[first], minlength=8)
    counts = comm.gather(counts, root=0)
    if comm.rank == 0:
        return [int(c) for c in next(c for c in counts if c is not None)]
    return []


class StretchRun:
    """One stretch of the cube with one formulation and particle rule.

    Args:
        comm: The communicator of the mesh.
        material: The cube's material.
        formulation: ``"F"`` or ``"Fbar"``.
        rule: A particle rule of :func:`~fenicsx_mpm.generation.create_particles`.
        edge: The cube's edge.
        du: Top displacement per load step.
        rtol: Newton tolerance.

    Attributes:
        prob: The :class:`~fenicsx_mpm.problem.MPMProblem`.
        steps: One dict per converged step (rank 0; ``[]`` elsewhere): ``step``, ``load``
            (nominal load steps applied so far: ``u / du``), ``size``, ``reason`` (why the step
            has its size), ``stretch``,
            ``tau22_mean``, ``_min``, ``_max``, ``_q25``, ``_q75``, ``tau22_weighted``
            (Σ V₀ τ₂₂ / Σ V₀), ``tau22_analytical``, ``reaction_top``, ``newton_iterations``,
            ``cuts``, ``residuals``.
        snapshots: ``{"start"|"end": (child nodes (m, 12), positions, τ₂₂)}`` on rank 0.
    """

    def __init__(
        self,
        comm: MPI.Comm,
        material: HenckyVonMises,
        formulation: str,
        rule: str,
        *,
        edge: float,
        du: float,
        rtol: float,
    ):
        self.comm, self.material, self.edge, self.du = comm, material, edge, du
        self.label = f"{formulation}/{rule}"
        msh = create_five_tet_cube(comm, edge=edge)
        particles = create_particles(msh, rule)
        self.prob = prob = MPMProblem(
            msh, particles, material, formulation=formulation, mesh_motion="follow", rtol=rtol
        )
        faces = cube_boundary_facets(msh, edge=edge)
        prob.set_bcs(
            [
                fixed(prob.V, faces["x0"], components=[0], name="x0"),
                fixed(prob.V, faces["y0"], components=[1], name="y0"),
                fixed(prob.V, faces["z0"], components=[2], name="z0"),
                prescribed_displacement(
                    prob.V, faces["y1"], [0.0, du, 0.0], components=[1], name="top"
                ),
            ]
        )
        self.snapshots = {"start": self._snapshot(np.zeros(len(particles)))}
        self.steps: list[dict] = []
        self.load = 0.0  # nominal load steps applied (a step of size s applies s du)
        self.failed_at_step: int | None = None
        self.failure: str | None = None

    def _snapshot(self, tau22: np.ndarray) -> tuple:
        """Children's nodes, particle positions and τ₂₂, gathered on rank 0."""
        prob = self.prob
        ncells = prob.msh.topology.index_map(3).size_local
        nodes = prob.V.dofmap.list[:ncells][:, CHILD_NODES].reshape(-1, 4)
        children = _gather(self.comm, prob.grid_nodes[nodes].reshape(-1, 12))
        return children, _gather(self.comm, prob.particles.x), _gather(self.comm, tau22)

    def restore(self, folder: Path) -> dict:
        """Continue from a checkpoint; returns its ``user_data`` (``{"steps", "load"}``).

        A checkpoint without ``load`` was written with steps of ``du``.
        """
        history = self.prob.restore(folder)
        self.steps = history["steps"] if self.comm.rank == 0 else []
        self.load = float(history.get("load", self.prob.step_index))  # older: unit steps
        return history

    def record(self, result) -> None:
        """Append the statistics of τ₂₂ after a converged step (collective)."""
        self.load += result.size
        p = self.prob.particles
        tau22, v0 = _gather(self.comm, p.tau[:, 1, 1]), _gather(self.comm, p.volume0)
        if self.comm.rank != 0:
            return
        stretch = 1.0 + self.load * self.du / self.edge
        q25, q75 = np.percentile(tau22, [25, 75])
        self.steps.append(
            {
                "step": result.step,
                "load": self.load,
                "size": result.size,
                "reason": reason_of(result) or "schedule",
                "stretch": stretch,
                "tau22_mean": float(tau22.mean()),
                "tau22_min": float(tau22.min()),
                "tau22_max": float(tau22.max()),
                "tau22_q25": float(q25),
                "tau22_q75": float(q75),
                "tau22_weighted": float(v0 @ tau22 / v0.sum()),
                "tau22_analytical": float(analytical_tau22(np.array(stretch), self.material)),
                "reaction_top": float(result.reactions["top"][1]),
                "newton_iterations": int(result.iterations),
                "cuts": int(result.cuts),
                "residuals": [float(r) for r in result.residuals],
            }
        )

    def solve(
        self,
        steps: float,
        *,
        callback: Callable | None = None,
        progress: bool = False,
        controller: StepController | None = None,
    ) -> None:
        """Load up to ``steps`` nominal load steps in all, then ``callback(result)`` after each.

        Args:
            steps: The total load, in nominal steps (the top moved by ``steps du``).
            callback: Called with each converged step's result.
            progress: Show a progress bar.
            controller: Chooses the steps' sizes (default: steps of ``du``).

        A step that does not converge (or loses particles) ends the run: it is recorded in
        ``failed_at_step`` and ``failure``, not raised.
        """

        def after(result, choice) -> None:
            self.record(result)
            if callback is not None:
                callback(result)

        controller = controller or FixedSteps([1.0])
        try:
            if steps - self.load > 1e-9 * steps:
                solve_to(
                    self.prob, steps, controller, start=self.load, callback=after,
                    progress=progress,
                )  # fmt: skip
        except (ConvergenceError, LostParticlesError) as err:
            self.failed_at_step = getattr(err, "step", self.prob.step_index + 1)
            self.failure = f"{self.label}: {err}"
            if self.comm.rank == 0:
                print(self.failure, flush=True)
        self.snapshots["end"] = self._snapshot(self.prob.particles.tau[:, 1, 1])

    def statistics(self) -> dict:
        """The run's record in summary.json (rank 0; ``{}`` elsewhere).

        ``steps``, ``max_rel_error_mean`` (of the mean against analytical, over all steps),
        ``max_rel_error_mean_plastic``, ``spread`` (max − min per step), ``converged_steps``,
        ``failed_at_step``, ``failure``, ``num_particles``.
        """
        if self.comm.rank != 0:
            return {}
        steps = self.steps
        mean = np.array([s["tau22_mean"] for s in steps])
        ref = np.array([s["tau22_analytical"] for s in steps])
        lam_y = stretch_yield(self.material)
        plastic = np.array([s["stretch"] > lam_y for s in steps], dtype=bool)
        rel = np.abs(mean - ref) / np.abs(ref) if steps else np.array([])
        return {
            "steps": steps,
            "max_rel_error_mean": float(rel.max()) if rel.size else None,
            "max_rel_error_mean_plastic": float(rel[plastic].max()) if plastic.any() else None,
            "spread": [s["tau22_max"] - s["tau22_min"] for s in steps],
            "converged_steps": len(steps),
            "failed_at_step": self.failed_at_step,
            "failure": self.failure,
            "num_particles": int(self.snapshots["start"][1].shape[0]),
        }


def rule_comparison(
    material: HenckyVonMises,
    rules: list[str],
    formulations: list[str],
    *,
    steps: int | list[float],
    edge: float,
    du: float,
    rtol: float,
) -> dict:
    """The stretch with other particle rules, on rank 0 alone (``{}`` elsewhere).

    The runs take ``steps`` steps of ``du``, or steps of the sizes listed (nominal steps).

    Five cells need no parallelism, and some rules invert children during Newton, a failure
    the solver does not yet agree on across ranks, so the runs use ``MPI.COMM_SELF``.

    Returns:
        ``{rule: {formulation: {max_rel_error_mean, max_spread, final_mean,
        converged_steps}}}``.
    """
    if MPI.COMM_WORLD.rank != 0:
        return {}
    comparison = {}
    for rule in rules:
        comparison[rule] = {}
        for form in formulations:
            run = StretchRun(MPI.COMM_SELF, material, form, rule, edge=edge, du=du, rtol=rtol)
            if isinstance(steps, int):
                run.solve(steps)
            else:
                run.solve(float(np.sum(steps)), controller=FixedSteps(steps))
            stats = run.statistics()
            comparison[rule][form] = {
                "max_rel_error_mean": stats["max_rel_error_mean"],
                "max_spread": max(stats["spread"]) if stats["spread"] else None,
                "final_mean": stats["steps"][-1]["tau22_mean"] if stats["steps"] else None,
                "converged_steps": stats["converged_steps"],
            }
    return comparison


def paper_claim(results: dict, material: HenckyVonMises) -> dict | None:
    """The paper's statements on Fig. 4, checked at every plastic step both runs completed.

    F̄ scatters less than F (``fbar_spread_smaller``, and the steps where it does), and the
    mean of τ₂₂ is within 1 % of the analytical value (``mean_within_1pct`` per formulation).

    Args:
        results: ``{"F": statistics, "Fbar": statistics}`` of :meth:`StretchRun.statistics`.
        material: The cube's material.

    Returns:
        The outcome, or ``None`` unless both formulations were run.
    """
    if set(results) != {"F", "Fbar"}:
        return None
    sF, sB = results["F"]["steps"], results["Fbar"]["steps"]
    lam_y = stretch_yield(material)
    plastic = [k for k in range(min(len(sF), len(sB))) if sF[k]["stretch"] > lam_y]
    spreadF = np.array([results["F"]["spread"][k] for k in plastic])
    spreadB = np.array([results["Fbar"]["spread"][k] for k in plastic])

    def within(steps):
        return all(
            abs(steps[k]["tau22_mean"] - steps[k]["tau22_analytical"])
            <= 0.01 * steps[k]["tau22_analytical"]
            for k in plastic
        )

    return {
        "plastic_steps": [sF[k]["step"] for k in plastic],
        "fbar_spread_smaller": bool(plastic) and bool(np.all(spreadB < spreadF)),
        "fbar_spread_smaller_steps": [
            sF[k]["step"] for k, a, b in zip(plastic, spreadF, spreadB, strict=True) if b < a
        ],
        "mean_within_1pct": {"F": within(sF), "Fbar": within(sB)},
    }


def mesh_particles_picture(path: str | Path, panels: list[tuple[str, tuple]]) -> None:
    """Paper Fig. 3: the children as a wireframe and the particles coloured by τ₂₂.

    Rank 0 only; a missing pyvista or display skips the picture with a message.

    Args:
        path: The PNG file.
        panels: ``(title, snapshot)`` per panel, a snapshot of :attr:`StretchRun.snapshots`.
    """
    try:
        pyvista = offscreen_pyvista()
        clim = [min(s[2].min() for _, s in panels), max(s[2].max() for _, s in panels)]
        plotter = pyvista.Plotter(
            off_screen=True, shape=(1, len(panels)), window_size=(420 * len(panels), 520)
        )
        for i, (title, (tets, x, tau22)) in enumerate(panels):
            plotter.subplot(0, i)
            pts = tets.reshape(-1, 3)
            cells = np.hstack(
                [np.full((tets.shape[0], 1), 4), np.arange(pts.shape[0]).reshape(-1, 4)]
            )
            grid = pyvista.UnstructuredGrid(
                cells.ravel(), np.full(tets.shape[0], pyvista.CellType.TETRA), pts
            )
            plotter.add_mesh(grid, style="wireframe", color="grey", line_width=1)
            cloud = pyvista.PolyData(x)
            cloud["tau22"] = tau22
            plotter.add_mesh(
                cloud,
                scalars="tau22",
                clim=clim,
                point_size=9,
                render_points_as_spheres=True,
                cmap="viridis",
            )
            plotter.add_text(title, font_size=10)
            plotter.view_vector((1.0, 0.5, 1.6), viewup=(0.0, 1.0, 0.0))
            plotter.reset_camera()
        plotter.screenshot(path)
        plotter.close()
    except Exception as err:  # no pyvista or no rendering: the run itself is complete
        print(f"{Path(path).name} not written ({type(err).__name__}: {err})")
