"""Load-step control: the solver chooses the size of each step on the way to a target.

Sizes are multiples of the problem's nominal load step (the increments its boundary
conditions, structures and loads prescribe per step; ``MPMProblem.solve_step(size)``
scales them all). A :class:`StepController` proposes the next size from how the last step
went; :func:`solve_to` takes steps until their sizes add up to the target, the last one
trimmed to land on it.

* :class:`FixedSteps`: a hand-built schedule of sizes (repeated at its last entry).
* :class:`AdaptiveSteps`: grows the step while Newton converges in few solves and the
  children's strain per step stays under a bound, and shrinks it, before a step fails,
  when either is exceeded; after a step that had to be cut it continues from the size
  that converged. Optionally it tries a larger step after a run of steps whose solves sat
  in the band (where they hardly depend on the step, a step once shrunk would otherwise
  stay small). Every choice is recorded with its reason.
"""

from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from fenicsx_mpm.motion import is_finite_number

__all__ = ["AdaptiveSteps", "FixedSteps", "StepChoice", "StepController", "reason_of", "solve_to"]


@dataclass(frozen=True)
class StepChoice:
    """A step's size and why it was chosen.

    Attributes:
        size: The size, in nominal load steps.
        reason: ``"initial"``, ``"schedule"``, ``"grow"`` (few Newton solves), ``"keep"``,
            ``"probe"`` (larger after a run of kept steps), ``"newton"`` (too many solves),
            ``"strain"`` (the strain bound), ``"cut"`` (the last step was cut),
            ``"max"``/``"min"`` (a bound), ``"finish"`` (the last two steps share what is
            left), ``"target"`` (trimmed to land on the target).
    """

    size: float
    reason: str


class StepController(ABC):
    """Proposes the size of the next load step from the steps taken so far.

    Attributes:
        shares_last_steps: Whether :func:`solve_to` may split what is left between the
            last two steps rather than end on a sliver (not for a schedule, whose sizes
            are the user's).
    """

    shares_last_steps = False

    @abstractmethod
    def propose(self) -> StepChoice:
        """The next step's size (before trimming to the target)."""

    @abstractmethod
    def accept(self, result) -> None:
        """Take note of a converged :class:`~fenicsx_mpm.problem.StepResult`."""

    def state(self) -> dict:
        """What the controller needs to continue after a restart (JSON-serialisable)."""
        return {}

    def set_state(self, state: dict) -> None:  # noqa: B027  (optional hook)
        """Continue from :meth:`state`."""


class FixedSteps(StepController):
    """A given schedule of sizes, repeating the last one.

    Args:
        sizes: The sizes of the steps in order, each > 0.
    """

    def __init__(self, sizes: Sequence[float]):
        sizes = [float(s) for s in sizes]
        if not sizes or not all(np.isfinite(s) and s > 0 for s in sizes):
            raise ValueError(f"FixedSteps: sizes must be finite and > 0, got {sizes!r}")
        self.sizes, self.taken = sizes, 0

    def propose(self) -> StepChoice:  # noqa: D102
        return StepChoice(self.sizes[min(self.taken, len(self.sizes) - 1)], "schedule")

    def accept(self, result) -> None:  # noqa: D102
        self.taken += 1

    def state(self) -> dict:  # noqa: D102
        return {"taken": self.taken}

    def set_state(self, state: dict) -> None:  # noqa: D102
        self.taken = int(state["taken"])


class AdaptiveSteps(StepController):
    """Step sizes chosen from Newton's effort and the strain of the last step.

    Near the target, where the proposed step would leave less than itself, the last two
    steps share what is left (``"finish"``, then ``"target"``), so that no run ends on a
    sliver of a step.

    After a converged step of size ``s`` with ``n`` Newton solves and largest child strain
    ``e`` (:attr:`~fenicsx_mpm.problem.StepResult.strain_increment`), the next size is
    ``s · min(f_n, f_e)`` clipped to ``[min_size, max_size]``, with
    ``f_n = growth`` if ``n < target_solves``, ``1`` if ``target_solves ≤ n ≤ max_solves``,
    else ``max(shrink, target_solves / n)``; and ``f_e = 0.9 max_strain / e`` when that is the
    smaller (the strain of a step grows with its size, so the bound is kept without a
    failed attempt). A step that had to be cut continues from the size that converged. A
    step trimmed to land on the target leaves the proposal as it was (unless Newton needed
    too many solves even so), so that a run continued to a further target takes the steps
    it would have taken in one go; so does a step shortened to share the rest.

    With ``probe_after = k``, after ``k`` kept steps in a row the next is ``growth`` times
    larger (``"probe"``). Where particles cross cells at every step Newton's solves hardly
    fall with the step, so a step shrunk once for a hard step would otherwise be kept small
    for the rest of the run. A probe that needs more than ``max_solves`` shrinks as any step
    does, and the next probe waits twice as long (up to ``64 k`` steps); a probe that stays
    in the band or below resets the wait to ``k``.

    Args:
        initial: Size of the first step.
        min_size: Smallest size proposed.
        max_size: Largest size proposed.
        target_solves: Newton solves per step aimed at.
        max_solves: Newton solves per step above which the step shrinks (``None``:
            ``target_solves``). Where the solves per step hardly fall with the step, as when
            particles cross cells at every step, a band between the two keeps the step from
            shrinking for nothing.
        max_strain: Bound on the children's strain per step (``None``: no bound).
        growth: Largest growth factor from one step to the next.
        shrink: Smallest factor when Newton needed too many solves.
        probe_after: Kept steps in a row after which a larger step is tried (``None``:
            never).

    Raises:
        ValueError: For sizes that are not finite and > 0, ``min_size > max_size``,
            ``growth ≤ 1``, ``shrink`` outside (0, 1), ``target_solves < 1``,
            ``max_solves < target_solves``, a ``max_strain ≤ 0`` or ``probe_after < 1``.
    """

    shares_last_steps = True

    def __init__(
        self,
        *,
        initial: float = 1.0,
        min_size: float = 1e-3,
        max_size: float = np.inf,
        target_solves: int = 4,
        max_solves: int | None = None,
        max_strain: float | None = None,
        growth: float = 1.5,
        shrink: float = 0.5,
        probe_after: int | None = None,
    ):
        for name, value in (("initial", initial), ("min_size", min_size)):
            if not (is_finite_number(value) and value > 0):
                raise ValueError(f"AdaptiveSteps: {name} must be finite and > 0, got {value!r}")
        if not (max_size > 0 and max_size >= min_size):
            raise ValueError(f"AdaptiveSteps: max_size must be ≥ min_size, got {max_size!r}")
        if not (is_finite_number(growth) and growth > 1.0):
            raise ValueError(f"AdaptiveSteps: growth must be > 1, got {growth!r}")
        if not (is_finite_number(shrink) and 0.0 < shrink < 1.0):
            raise ValueError(f"AdaptiveSteps: shrink must be in (0, 1), got {shrink!r}")
        if (
            isinstance(target_solves, bool)
            or int(target_solves) != target_solves
            or (target_solves < 1)
        ):
            raise ValueError(f"AdaptiveSteps: target_solves must be ≥ 1, got {target_solves!r}")
        if max_solves is None:
            max_solves = target_solves
        if isinstance(max_solves, bool) or int(max_solves) != max_solves:
            raise ValueError(f"AdaptiveSteps: max_solves must be an integer, got {max_solves!r}")
        if max_solves < target_solves:
            raise ValueError(
                f"AdaptiveSteps: max_solves must be ≥ target_solves, got {max_solves!r}"
            )
        if max_strain is not None and not (is_finite_number(max_strain) and max_strain > 0):
            raise ValueError(f"AdaptiveSteps: max_strain must be > 0, got {max_strain!r}")
        if probe_after is not None and (
            isinstance(probe_after, bool) or int(probe_after) != probe_after or probe_after < 1
        ):
            raise ValueError(f"AdaptiveSteps: probe_after must be ≥ 1, got {probe_after!r}")
        self.probe_after = None if probe_after is None else int(probe_after)
        self._wait = self.probe_after  # kept steps before the next probe
        self._kept = 0  # kept steps in a row
        self.min_size, self.max_size = float(min_size), float(max_size)
        self.target_solves, self.max_strain = int(target_solves), max_strain
        self.max_solves = int(max_solves)
        self.growth, self.shrink = float(growth), float(shrink)
        self._next = StepChoice(self._clip(float(initial)), "initial")

    def _clip(self, size: float) -> float:
        return float(min(max(size, self.min_size), self.max_size))

    def propose(self) -> StepChoice:  # noqa: D102
        return self._next

    def state(self) -> dict:  # noqa: D102
        return {"size": self._next.size, "reason": self._next.reason, "kept": self._kept,
                "wait": self._wait}  # fmt: skip

    def set_state(self, state: dict) -> None:  # noqa: D102
        self._next = StepChoice(float(state["size"]), str(state["reason"]))
        self._kept = int(state.get("kept", 0))
        self._wait = state.get("wait", self.probe_after)

    def accept(self, result) -> None:  # noqa: D102
        size = result.size
        probed = reason_of(result) == "probe"
        if result.cuts:
            converged = [a.fraction for a in result.attempts if a.converged]
            self._after_probe(probed, worked=False)
            self._kept = 0
            self._next = StepChoice(self._clip(min(converged)), "cut")
            return
        n = result.iterations
        trimmed = reason_of(result) in ("target", "finish")
        if trimmed and size < self._next.size and n <= self.max_solves:
            return  # a step trimmed to land on the target says nothing of a full one
        if n < self.target_solves:
            factor, reason = self.growth, "grow"
        elif n <= self.max_solves:
            factor, reason = 1.0, "keep"
        else:
            factor, reason = max(self.shrink, self.target_solves / n), "newton"
        self._after_probe(probed, worked=n <= self.max_solves)
        # The run of kept steps starts after a probe (at the probe's size).
        self._kept = self._kept + 1 if reason == "keep" and not probed else 0
        if reason == "keep" and self._wait is not None and self._kept >= self._wait:
            factor, reason, self._kept = self.growth, "probe", 0
        if self.max_strain is not None and result.strain_increment > 0.0:
            bound = 0.9 * self.max_strain / result.strain_increment
            if bound < factor:
                factor, reason = bound, "strain"
        wanted = size * factor
        clipped = self._clip(wanted)
        if clipped != wanted:
            reason = "max" if clipped < wanted else "min"
        self._next = StepChoice(clipped, reason)

    def _after_probe(self, probed: bool, worked: bool) -> None:
        """Back off after a probe that needed too many solves; reset after one that did not."""
        if probed and self.probe_after is not None:
            self._wait = self.probe_after if worked else min(2 * self._wait, 64 * self.probe_after)


def reason_of(result) -> str | None:
    """The reason of the size of a step's result (``None`` if no controller chose it)."""
    return getattr(getattr(result, "choice", None), "reason", None)


def solve_to(
    prob,
    target: float,
    controller: StepController,
    *,
    start: float = 0.0,
    callback: Callable | None = None,
    progress: bool = True,
) -> list:
    """Take steps of the sizes ``controller`` chooses until they add up to ``target``.

    The last step is trimmed to land on the target; with a controller that
    :attr:`~StepController.shares_last_steps`, a proposal that would leave less than itself
    for the last step is halved with it instead.

    Args:
        prob: The :class:`~fenicsx_mpm.problem.MPMProblem`.
        target: The total, in nominal load steps (e.g. with ``angle_per_step = 1e-4``,
            ``target = 5000`` turns by 0.5 rad).
        controller: The step controller.
        start: How much of ``target`` was done before (a restarted run).
        callback: Called with each :class:`~fenicsx_mpm.problem.StepResult` and its
            :class:`StepChoice`.
        progress: Show a progress bar on rank 0 (if tqdm is installed).

    Returns:
        The results of the steps; each has ``size``, and ``choice`` its
        :class:`StepChoice` (the reason for its size).

    Raises:
        ValueError: If ``target`` is not finite and > 0.
        ConvergenceError: As :meth:`~fenicsx_mpm.problem.MPMProblem.solve_step`; the steps
            converged so far are kept in the problem.
    """
    if not (is_finite_number(target) and target > 0):
        raise ValueError(f"solve_to: target must be finite and > 0, got {target!r}")
    bar = None
    if progress and prob.comm.rank == 0:
        try:
            from tqdm import tqdm

            bar = tqdm(total=float(target), initial=float(start), desc="load", leave=False)
        except ImportError:
            bar = None
    done, results = float(start), []
    tail = 1e-9 * target
    while target - done > tail:
        choice = controller.propose()
        remaining = target - done
        if choice.size >= remaining - tail:
            choice = StepChoice(remaining, "target")
        elif controller.shares_last_steps and remaining < 2.0 * choice.size:
            # The proposal would leave a sliver for the last step: the two share what is
            # left. (After a long step, a much shorter one ends where particles that just
            # crossed cells have barely yielded again, and its reading dips.)
            choice = StepChoice(0.5 * remaining, "finish")
        result = prob.solve_step(choice.size)
        result.choice = choice
        controller.accept(result)
        results.append(result)
        done += choice.size
        if callback is not None:
            callback(result, choice)
        if bar is not None:
            bar.update(choice.size)
            bar.set_postfix(size=f"{choice.size:.3g}", newton=result.iterations)
    if bar is not None:
        bar.close()
    return results
