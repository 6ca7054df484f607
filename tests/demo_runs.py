"""Running demos in subprocesses for the tests (imported by the test modules, not collected).

Demos run with the environment of a headless machine (no ``DISPLAY``), so that a warning of
VTK's X render window shows up in their stderr.
"""

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

from mpi4py import MPI

ROOT = Path(__file__).resolve().parent.parent
DEMOS = ROOT / "demos"
MPIEXEC = Path(sys.executable).parent / "mpiexec"


def _load_bench(name: str):
    """A module of ``bench/`` (its set-ups are shared with the tests)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "bench" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


long_run = _load_bench("long_run")
TINY_VANE = long_run.TINY_VANE  # 360 parents: 8 steps of both formulations in about 4 s


def headless_env(**extra: str) -> dict[str, str]:
    """The environment of a machine without a display, plus ``extra``."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MPLBACKEND"] = "Agg"
    env.update(extra)
    return env


def demo_command(demo: str, out: Path, *args: str, ranks: int = 1) -> list[str]:
    """The command line of a demo run (under ``mpiexec`` for more than one rank)."""
    cmd = [sys.executable, str(DEMOS / demo), "--out", str(out), *args]
    if ranks > 1:
        cmd = [str(MPIEXEC), "-n", str(ranks), *cmd]
    return cmd


def run_demo(
    demo: str, out: Path, *args: str, ranks: int = 1, status: int = 0, timeout: float = 300
) -> tuple[subprocess.CompletedProcess, dict | None]:
    """Run a demo, check its exit status, return the process and its summary.json (or None)."""
    proc = subprocess.run(
        demo_command(demo, out, *args, ranks=ranks),
        capture_output=True,
        text=True,
        timeout=timeout,
        env=headless_env(),
    )
    assert proc.returncode == status, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "bad X server connection" not in proc.stderr, proc.stderr[-2000:]
    summary = out / "summary.json"
    return proc, json.loads(summary.read_text()) if summary.exists() else None


def error_line(proc: subprocess.CompletedProcess, demo: str) -> str:
    """The one line a failed demo writes to stderr (asserting there is exactly one)."""
    lines = [line for line in proc.stderr.splitlines() if line.startswith(f"{demo}: error: ")]
    assert len(lines) == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    return lines[0]


def write_tiny_vane_mesh(path: Path) -> Path:
    """Write the :data:`TINY_VANE` mesh to ``path`` (an .xdmf file) on MPI.COMM_SELF."""
    from fenicsx_mpm.meshes import create_layered_vane_mesh, write_mesh_with_tags

    write_mesh_with_tags(path, *create_layered_vane_mesh(MPI.COMM_SELF, **TINY_VANE))
    return path


KILL_WRAPPER = '''\
"""Run a demo and SIGKILL this process in the middle of load step KILL_AT_STEP."""
import os
import runpy
import signal
import sys

from fenicsx_mpm.linear_solver import FreeDofSolver
from fenicsx_mpm.problem import MPMProblem

kill_at = int(os.environ["KILL_AT_STEP"])
current = {"step": None}
attempt, solve = MPMProblem._attempt, FreeDofSolver.solve


def _attempt(self, *args, **kwargs):
    current["step"] = self.step_index  # the step being taken (counted from 1)
    return attempt(self, *args, **kwargs)


def _solve(self, rhs):
    out = solve(self, rhs)
    if current["step"] == kill_at:  # after the step's first linear solve: mid-Newton
        os.kill(os.getpid(), signal.SIGKILL)
    return out


MPMProblem._attempt, FreeDofSolver.solve = _attempt, _solve
demo = sys.argv[1]
sys.argv = sys.argv[1:]
runpy.run_path(demo, run_name="__main__")
'''


def run_demo_killed(
    demo: str, out: Path, *args: str, kill_at_step: int, ranks: int = 1, timeout: float = 300
) -> subprocess.CompletedProcess:
    """Run a demo that SIGKILLs itself (every rank) in the middle of load step ``kill_at_step``.

    The kill comes after the step's first linear solve, i.e. in the middle of Newton.
    """
    wrapper = out.parent / f"{out.name}_kill_wrapper.py"
    wrapper.write_text(KILL_WRAPPER)
    cmd = demo_command(demo, out, *args, ranks=ranks)
    script = cmd.index(str(DEMOS / demo))
    cmd[script:script] = [str(wrapper)]
    proc = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=headless_env(KILL_AT_STEP=str(kill_at_step)),
    )
    assert proc.returncode != 0, "the run was not killed: " + proc.stdout[-2000:]
    return proc
