"""The command-line contract the demos share: argument checks, failure, checkpoints, restart.

A demo checks every argument before any work and names what is wrong (``--flag must be
..., got ...``); a refused input or a failed run ends it with exit status 1, one line on
stderr and a ``summary.json`` recording the failure; a long demo checkpoints every K steps
into ``OUT/checkpoint_<formulation>`` and continues from them with ``--restart``. This
module holds that machinery once, so that each demo keeps only its physics.

Typical use::

    run = DemoRun(MPI.COMM_WORLD, args.out)
    errors = ArgumentErrors()
    errors.positive("--E", args.E)
    errors.rule("--rule", args.rule)
    run.check_input(errors, lambda reason: {"parameters": ..., "failed": reason})
    restarts = run.find_restarts(args.restart, ["F", "Fbar"], args.steps)
"""

import argparse
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, NoReturn

from mpi4py import MPI

import numpy as np

from fenicsx_mpm.checkpoint import CheckpointError, find_checkpoint, read_manifest
from fenicsx_mpm.generation import particle_rule
from fenicsx_mpm.io import check_writable_folder, exit_failed
from fenicsx_mpm.step_control import AdaptiveSteps

Refused = Callable[[str], dict[str, Any] | None] | None
"""Makes the summary.json of an input refused for a reason (``None``: write none)."""


class ArgumentErrors(list):
    """What is wrong with a demo's arguments: one message per argument, naming it."""

    def need(self, ok: bool, flag: str, what: str, value: Any) -> None:
        """Record ``<flag> must be <what>, got <value>`` unless ``ok``."""
        if not ok:
            self.append(f"{flag} must be {what}, got {value!r}")

    def positive(self, flag: str, value: float) -> None:
        """The value must be a finite number > 0."""
        self.need(bool(np.isfinite(value)) and value > 0.0, flag, "finite and > 0", value)

    def at_least(self, flag: str, value: int, low: int) -> None:
        """The (integer) value must be ≥ ``low``."""
        self.need(value >= low, flag, f"≥ {low}", value)

    def rule(self, flag: str, rule: str) -> None:
        """The particle rule must be one :func:`~fenicsx_mpm.generation.particle_rule` knows."""
        try:
            particle_rule(rule)
        except ValueError as err:
            self.append(f"{flag}: {err}")

    def restart_folder(self, path: Path | None) -> None:
        """``--restart`` (if given) must be a folder."""
        if path is not None and not path.is_dir():
            self.append(f"--restart must be a folder of checkpoints, got {str(path)!r}")


def add_checkpoint_arguments(parser: argparse.ArgumentParser, runs: str = "runs") -> None:
    """Add ``--checkpoint-every K`` and ``--restart PATH`` to a demo's parser.

    Args:
        parser: The demo's parser.
        runs: What is checkpointed, for the help text (e.g. ``"main runs"``).
    """
    parser.add_argument(
        "--checkpoint-every",
        type=int,
        default=0,
        metavar="K",
        help=f"checkpoint the {runs} every K steps and at the last, in "
        "OUT/checkpoint_<F|Fbar> (0: never)",
    )
    parser.add_argument(
        "--restart",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"continue the {runs} from the checkpoints in PATH (a previous OUT, or one "
        "checkpoint folder) up to --steps in all; a formulation without one starts afresh",
    )


STEP_CONTROLS = ("schedule", "adaptive")
"""``--step-control``: the demo's own steps, or steps chosen by the solver."""


def add_step_control_arguments(
    parser: argparse.ArgumentParser,
    *,
    default: str = "schedule",
    target_solves: int = 4,
    max_solves: int | None = None,
    schedule: str = "the demo's steps",
) -> None:
    """Add ``--step-control``, ``--target-solves``, ``--max-solves``, ``--max-strain``.

    With ``--step-control adaptive`` an :class:`~fenicsx_mpm.step_control.AdaptiveSteps`
    chooses each step's size (:func:`adaptive_steps`); the demo gives it the first, the
    smallest and the largest size.

    Args:
        parser: The demo's parser.
        default: The default of ``--step-control``.
        target_solves: The default of ``--target-solves``.
        max_solves: The default of ``--max-solves`` (``None``: ``--target-solves``).
        schedule: What ``schedule`` means in this demo, for the help text.
    """
    add = parser.add_argument
    add("--step-control", choices=STEP_CONTROLS, default=default,
        help=f"schedule: {schedule}; adaptive: the solver chooses each step "
        "(fenicsx_mpm.step_control.AdaptiveSteps)")  # fmt: skip
    add("--target-solves", type=int, default=target_solves,
        help="adaptive: Newton solves per step aimed at (fewer grow the step)")  # fmt: skip
    add("--max-solves", type=int, default=max_solves,
        help="adaptive: more Newton solves shrink the step (none: --target-solves)")  # fmt: skip
    add("--max-strain", type=float, default=0.0,
        help="adaptive: bound on the children's strain per step (0: none)")  # fmt: skip


def check_step_control(errors: "ArgumentErrors", args: argparse.Namespace) -> None:
    """Check the arguments of :func:`add_step_control_arguments`."""
    errors.at_least("--target-solves", args.target_solves, 1)
    if args.max_solves is not None:
        errors.at_least("--max-solves", args.max_solves, args.target_solves)
    ok = bool(np.isfinite(args.max_strain)) and args.max_strain >= 0.0
    errors.need(ok, "--max-strain", "finite and ≥ 0", args.max_strain)


def adaptive_steps(
    args: argparse.Namespace, *, initial: float, min_size: float, max_size: float
) -> AdaptiveSteps:
    """The controller of ``--step-control adaptive``, sizes in nominal load steps."""
    return AdaptiveSteps(
        initial=initial,
        min_size=min_size,
        max_size=max_size,
        target_solves=args.target_solves,
        max_solves=args.max_solves,
        max_strain=args.max_strain or None,
    )


class DemoRun:
    """One run of a demo: its output folder, its failure exit and its checkpoints.

    Args:
        comm: The communicator of the run (every method is collective on it).
        out: The output folder (``--out``); ``summary.json`` is written there.
        indent: Indentation of ``summary.json``.
    """

    def __init__(self, comm: MPI.Comm, out: Path, *, indent: int | None = 1):
        self.comm = comm
        self.out = Path(out)
        self.indent = indent
        self.restart: Path | None = None
        self.checkpoint_every = 0

    @property
    def rank0(self) -> bool:
        """Whether this is rank 0 (which writes summaries and plots)."""
        return self.comm.rank == 0

    def log(self, *items: Any) -> None:
        """Print on rank 0 only, at once."""
        if self.rank0:
            print(*items, flush=True)

    def fail(self, reason: str, summary: dict[str, Any] | None = None) -> NoReturn:
        """End the demo on every rank: summary.json (if given), one line on stderr, status 1."""
        exit_failed(
            self.comm,
            reason,
            summary=summary,
            summary_path=self.out / "summary.json",
            indent=self.indent,
        )

    def refuse(self, reason: str, refused: Refused) -> NoReturn:
        """Fail for a refused input, with the summary ``refused`` makes of it (if any)."""
        self.fail(reason, None if refused is None else refused(reason))

    def check_input(self, errors: Iterable[str], refused: Refused) -> None:
        """Refuse an unwritable ``--out`` (no summary: nowhere to write it) or bad arguments.

        Args:
            errors: The messages of what is wrong (e.g. an :class:`ArgumentErrors`).
            refused: Makes the summary.json of the refusal from its reason.
        """
        try:
            check_writable_folder(self.comm, self.out, "--out")
        except ValueError as err:
            self.fail(str(err))
        if errors := list(errors):
            self.refuse("; ".join(errors), refused)

    def find_restarts(
        self,
        restart: Path | None,
        formulations: Iterable[str],
        steps: int,
        refused: Refused = None,
        *,
        checkpoint_every: int = 0,
    ) -> dict[str, int]:
        """The step each formulation's checkpoint in ``restart`` was written after.

        Args:
            restart: ``--restart`` (``None``: no restart, an empty dict).
            formulations: The formulations run.
            steps: ``--steps``, the total a restart continues to.
            refused: Makes the summary.json of a refused restart.
            checkpoint_every: ``--checkpoint-every`` (0: no checkpoints).

        Returns:
            ``{formulation: step}`` for those with a checkpoint.

        Note:
            Fails the demo if a checkpoint is unreadable, none is found or one lies
            beyond ``steps``.
        """
        self.restart, self.checkpoint_every = restart, checkpoint_every
        formulations = list(formulations)
        restarts: dict[str, int] = {}
        try:
            for form in formulations:
                if (folder := self.restart_folder(form)) is not None:
                    restarts[form] = read_manifest(folder, self.comm)["step"]
        except CheckpointError as err:
            self.refuse(f"--restart: {err}", refused)
        if restart is not None and not restarts:
            self.refuse(
                f"--restart: no checkpoint of {' or '.join(formulations)} in {str(restart)!r}",
                refused,
            )
        if beyond := {f: k for f, k in restarts.items() if k > steps}:
            self.refuse(
                f"--restart: the checkpoints are at steps {beyond}, beyond --steps {steps}",
                refused,
            )
        return restarts

    def restart_folder(self, formulation: str) -> Path | None:
        """The checkpoint of a formulation in ``--restart``, or ``None``."""
        if self.restart is None:
            return None
        return find_checkpoint(self.restart, formulation, self.comm)

    def checkpoint_folder(self, formulation: str) -> Path | None:
        """Where a formulation's run checkpoints (``None`` without ``--checkpoint-every``)."""
        return self.out / f"checkpoint_{formulation}" if self.checkpoint_every > 0 else None

    def checkpoint_due(self, step: int, last: int) -> bool:
        """Whether to checkpoint after ``step``: every K steps and after the ``last``."""
        k = self.checkpoint_every
        return k > 0 and (step % k == 0 or step == last)

    def restart_record(self, formulations: Iterable[str], restarts: dict[str, int]) -> dict:
        """The ``restarted_from`` and ``checkpoints`` entries of summary.json."""
        formulations = list(formulations)
        folders = {f: self.checkpoint_folder(f) for f in formulations}
        return {
            "restarted_from": {f: restarts.get(f) for f in formulations},
            "checkpoints": {f: None if p is None else str(p) for f, p in folders.items()},
        }
