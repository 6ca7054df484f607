"""Wall-clock time of the parts of a load step, accumulated over a run.

The problem keeps one :class:`Timings` and adds to it as it works; benchmarks read it
(``prob.timings``) to split a step into its parts without a profiler's overhead.
"""

import time
from collections import defaultdict
from contextlib import contextmanager

__all__ = ["Timings"]


class Timings(defaultdict):
    """Seconds by part name, accumulated; :meth:`measure` adds one timed block.

    The parts a load step records (see :mod:`fenicsx_mpm.problem`): ``setup`` (active
    cells, free DOFs, forms and the matrix of a (sub)step), ``kinematics`` (ΔF at the
    children and the F̄ patch average), ``constitutive`` (return map and its tangent),
    ``child_sums`` (particle sums per child), ``tangent_moduli`` (their per-child moduli Â
    and F̄ densities), ``residual_assembly``, ``tangent_assembly`` (for F̄ with its
    condensed patch term, in the same kernel), ``solve`` (the free-DOF sub-matrix refill
    and the KSP), ``particle_update`` (reactions, positions, state), ``search``, ``migration`` and
    ``step`` (the whole load step).
    """

    def __init__(self):
        super().__init__(float)

    @contextmanager
    def measure(self, part: str):
        """Add the wall time of the ``with`` block to ``part``."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self[part] += time.perf_counter() - start

    def reset(self) -> None:
        """Forget everything measured so far."""
        self.clear()
