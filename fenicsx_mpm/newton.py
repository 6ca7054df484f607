"""Newton's method for the displacement increment of one load (sub)step.

Full Newton on the free DOFs with the consistent tangent, started from one of two
predictors, each correction halved while it does not reduce the out-of-balance force.

Predictors:

* **linear**: one solve from Δu = 0 with the tangent of the start-of-step state, the
  prescribed increments lifted into the right-hand side. It keeps a homogeneous problem
  on its homogeneous path, but at a limit load it is a poor guess: at Δu = 0 every
  yielded point answers elastically (its trial state sits on the yield surface), so the
  predictor spreads the increment over the body as if it were elastic, the thin plastic
  band ends up far too stiff and the force is out of balance by ~15 %; Newton then needs
  10–20 damped iterations to move the deformation back into the band.
* **extrapolated**: the converged increment of the previous (sub)step, carried with the
  grid (rotated with a rotating mesh) and scaled to the new prescribed increment, with
  the constrained DOFs set exactly. At a plateau the deformation mode barely changes from
  step to step, so this guess is already within a few per cent and Newton converges in a
  few iterations. It is used only when such an increment exists; a guess that inverts a
  child or gives a non-finite state falls back to the linear predictor.
"""

from dataclasses import dataclass, field

from mpi4py import MPI

import numpy as np

from fenicsx_mpm.linear_solver import FreeDofSolver, LinearSolveError
from fenicsx_mpm.step_assembly import StepFailure, StepSystem

__all__ = ["NewtonHistory", "NewtonOptions", "solve_increment"]


@dataclass(frozen=True)
class NewtonOptions:
    """Tolerances and limits of the Newton iteration.

    Attributes:
        rtol: Tolerance on the normalised out-of-balance force.
        atol: Absolute tolerance on the out-of-balance force (for load-free steps).
        max_iterations: Newton iterations per attempt.
        max_backtracks: How many times the line search may halve a correction
            (0: full Newton steps only).
    """

    rtol: float = 1e-9
    atol: float = 0.0
    max_iterations: int = 25
    max_backtracks: int = 6


@dataclass
class NewtonHistory:
    """Newton iterations of one (sub)step.

    Attributes:
        fraction: Fraction of the load step this attempt covered.
        residuals: Normalised out-of-balance force after the predictor and each Newton solve.
        solves: Linear solves (the linear predictor's included).
        backtracks: Halvings of Newton corrections by the line search.
        evaluations: Residual evaluations (return map and internal force), line-search
            trials included.
        predictor: ``"linear"``, ``"extrapolated"`` or ``"none"`` (no prescribed increment:
            Newton from Δu = 0).
        step_lengths: The multiple of each Newton correction the line search took.
        switches: Points (all ranks) whose return map changed between elastic and plastic
            from one iterate to the next, one entry per residual after the first. Where
            Newton converges only linearly, this shows whether the active set is still
            moving (the tangent is exact between switches, so without switches the
            convergence is quadratic).
        converged: Whether the attempt converged.
        reason: Why it failed, if it did.
    """

    fraction: float
    residuals: list[float] = field(default_factory=list)
    solves: int = 0
    backtracks: int = 0
    evaluations: int = 0
    predictor: str = "linear"
    step_lengths: list[float] = field(default_factory=list)
    switches: list[int] = field(default_factory=list)
    converged: bool = False
    reason: str = ""


def solve_increment(
    system: StepSystem,
    solver: FreeDofSolver,
    options: NewtonOptions,
    history: NewtonHistory,
    guess: np.ndarray | None = None,
) -> None:
    """Find Δu (``system.du``) that balances the (sub)step; ``system`` then holds its state.

    Args:
        system: The (sub)step's discrete system.
        solver: Linear solver on the free DOFs.
        options: Tolerances and limits.
        history: Filled with the iterations.
        guess: Extrapolated increment on the local DOFs, or ``None`` for the linear predictor.

    Raises:
        StepFailure: If Newton does not converge (the caller may cut the step).
    """
    prescribed = system.comm.allreduce(bool(np.any(system.du_bc != 0.0)), op=MPI.LOR)
    if not prescribed:  # a load-driven step: Newton from Δu = 0
        history.predictor = "none"
    evaluated = prescribed and _start_from(system, guess, history)
    lift = prescribed and not evaluated
    if not evaluated:
        system.clear_increment()
    alpha = 0.5  # the step length the line search accepted last (the first trial is 1)
    plastic = None  # which points were plastic at the last iterate
    try:
        for it in range(options.max_iterations + 2):
            first = lift and it == 0
            if not evaluated:
                _evaluate(system, history)
            if not first:
                rnorm, norm = system.residual_norms()
                history.residuals.append(norm)
                if not np.isfinite(norm):
                    raise StepFailure("non-finite out-of-balance force")
                plastic = _count_switches(system, history, plastic)
                if norm <= options.rtol or rnorm <= options.atol:
                    history.converged = True
                    return
                if len(history.residuals) > options.max_iterations:
                    raise StepFailure(
                        f"no convergence in {options.max_iterations} iterations "
                        f"(residual {norm:.3e})"
                    )
            system.assemble_tangent()
            if first:
                rhs = system.lifted_rhs()
                system.set_increment(system.du_bc)
                system.add_correction(_solve(system, solver, rhs))
                evaluated = False
            else:
                delta = _solve(system, solver, -system.r[system.free])
                halvings, alpha = _line_search(system, history, delta, norm, options, alpha)
                history.backtracks += halvings
                history.step_lengths.append(alpha)
                evaluated = True
            history.solves += 1
    except StepFailure as err:
        history.reason = str(err)
        raise
    finally:
        solver.release()


def _start_from(system: StepSystem, guess: np.ndarray | None, history: NewtonHistory) -> bool:
    """Set Δu to the extrapolated guess and evaluate it; False if there is none or it fails."""
    if guess is None:
        history.predictor = "linear"
        return False
    system.set_increment(guess)
    try:
        _evaluate(system, history)
    except StepFailure:
        history.predictor = "linear"
        return False
    history.predictor = "extrapolated"
    return True


def _count_switches(
    system: StepSystem, history: NewtonHistory, before: np.ndarray | None
) -> np.ndarray:
    """Record how many points changed between elastic and plastic since ``before``."""
    now = system.plastic_points()
    if before is not None:
        local = int(np.count_nonzero(now != before))
        history.switches.append(system.comm.allreduce(local, op=MPI.SUM))
    return now


def _evaluate(system: StepSystem, history: NewtonHistory) -> None:
    history.evaluations += 1
    system.evaluate()


def _solve(system: StepSystem, solver: FreeDofSolver, rhs: np.ndarray) -> np.ndarray:
    """Solve with the tangent on the free DOFs (its block refilled in place)."""
    with system.timings.measure("solve"):
        solver.set_operator(system.K, system.is_free, system.free, system.grid_nodes)
        try:
            return solver.solve(rhs)
        except LinearSolveError as err:
            raise StepFailure(str(err)) from err


def _line_search(
    system: StepSystem,
    history: NewtonHistory,
    delta: np.ndarray,
    norm0: float,
    options: NewtonOptions,
    alpha_last: float,
) -> tuple[int, float]:
    """Add a Newton correction, halved until the out-of-balance force decreases.

    Near a limit load the perfectly plastic tangent is nearly singular across a thin band,
    and the full correction can overshoot so far that Newton never recovers. The
    correction is halved while the normalised out-of-balance force is not below ``norm0``,
    its value before the correction (at most ``options.max_backtracks`` times; the last
    trial is kept). The first trial is twice the step length accepted last (at most the
    full correction): where the band needs damped steps it needs them for several
    iterations, and trying the full correction each time costs an evaluation per halving;
    the trial doubles with every accepted one, so the full correction returns within a few
    iterations and the quadratic convergence near the solution is kept. On exit ``system``
    holds the evaluation at the new Δu.

    Returns:
        How many times the correction was halved, and the step length taken.
    """
    alpha = system.add_correction(delta, min(1.0, 2.0 * alpha_last))
    halvings = 0
    while True:
        try:
            _evaluate(system, history)
            norm = system.residual_norms()[1]
        except StepFailure:
            if halvings >= options.max_backtracks:
                raise
            norm = np.inf
        if norm < norm0 or halvings >= options.max_backtracks:
            return halvings, alpha
        halvings += 1
        system.add_correction(delta, -0.5 * alpha, max_halvings=0)
        alpha *= 0.5
