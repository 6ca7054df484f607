"""A long run: hundreds of load steps of the vane on a small mesh, memory and PETSc objects.

The vane shear set-up (Griffiths & Lane material, F̄, grid turning with the blade, the
walking search in the mesh's frame, migration under MPI) on a layered mesh of 360 parents,
turned by ``--dtheta`` per step for ``--steps`` steps. Every step the resident memory (RSS,
``VmRSS`` of ``/proc/self/status``, largest over the ranks) is sampled; every
``--count-every`` steps the PETSc objects alive (creations minus destructions by type,
from PETSc's own log, ``PETSc.Log.view``) are counted. Reported: the RSS growth per 100
steps (least-squares slope after the first 10 % of the steps), the PETSc objects alive at
each count, and the length of ``MPMProblem.search_statistics``, which keeps the
``SearchResult`` (with its per-particle arrays) of the last ``SEARCH_LOG_LENGTH`` steps.

With ``--clear-search-log`` that list is emptied after every step, which separates its
growth from anything else.

    python bench/long_run.py --quick --out out/long_run_quick.json      # 60 steps, ~30 s
    python bench/long_run.py --out out/long_run.json                    # 300 steps
    python bench/long_run.py --clear-search-log --out out/long_run_cleared.json
"""

import argparse
import json
import re
import tempfile
import time
from pathlib import Path

from mpi4py import MPI
from petsc4py import PETSc

import numpy as np

from fenicsx_mpm import (
    HenckyVonMises,
    MPMProblem,
    RigidRotation,
    StepResult,
    create_particles,
    fixed,
    prescribed_rotation,
)
from fenicsx_mpm.meshes import VANE_TAGS, create_layered_vane_mesh

TINY_VANE = {
    "first_layer": 0.03,
    "growth": 1.6,
    "layers": 2,
    "n_arc": 2,
    "n_z": 1,
    "inner_size": 1.0,
    "outer_size": 2.5,
}
"""A layered vane mesh of 360 parents (``create_layered_vane_mesh`` arguments)."""
AXIS, CENTRE = (0.0, 0.0, 1.0), (0.0, 0.0, 0.0)


def rss_mb() -> float:
    """Resident memory of this process in MB (Linux ``/proc``; 0 elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return float(line.split()[1]) / 1024.0
    except OSError:
        pass
    return 0.0


_ROW = re.compile(r"^\s*(\S.*?)\s+(\d+)\s+(\d+)\s*$")


def petsc_object_counts(comm: MPI.Comm = MPI.COMM_WORLD) -> dict[str, int]:
    """PETSc objects alive on rank 0, by type: creations minus destructions in PETSc's log.

    Collective. Needs ``PETSc.Log.begin()`` before the objects of interest are created
    (objects created before it are not counted, their destructions are); differences
    between two calls are exact either way. The viewer this call creates is alive during
    the view and destroyed after it, so it counts the same at every call.
    """
    with tempfile.TemporaryDirectory() as folder:
        path = comm.bcast(str(Path(folder) / "log.txt") if comm.rank == 0 else None, root=0)
        viewer = PETSc.Viewer().createASCII(path, comm=comm)
        PETSc.Log.view(viewer)
        viewer.destroy()
        text = Path(path).read_text() if comm.rank == 0 else ""
    counts: dict[str, int] = {}
    if comm.rank == 0:
        table = text.split("Object Type", 1)[1].split("=" * 20, 1)[0]
        for line in table.splitlines()[1:]:
            m = _ROW.match(line)
            if m:
                name = m.group(1)
                counts[name] = counts.get(name, 0) + int(m.group(2)) - int(m.group(3))
    return comm.bcast(counts, root=0)


class Vane:
    """The vane set-up (Griffiths & Lane material, grid turning with the blade) on a mesh.

    Args:
        comm: Communicator.
        mesh: ``(msh, cell_tags, facet_tags)`` of a vane mesh (default: the 360-parent
            layered mesh :data:`TINY_VANE`).
        dtheta: Rotation of the first step.
        nu: Poisson's ratio.
        formulation: ``"F"`` or ``"Fbar"``.
        options: Further arguments of :class:`MPMProblem` (default ``max_iterations=40``).
    """

    def __init__(
        self,
        comm: MPI.Comm,
        *,
        mesh=None,
        dtheta: float = 1e-4,
        nu: float = 0.3,
        formulation: str = "Fbar",
        **options,
    ):
        msh, cell_tags, self.facet_tags = mesh or create_layered_vane_mesh(comm, **TINY_VANE)
        self.rotation = RigidRotation(axis=AXIS, centre=CENTRE, angle_per_step=dtheta)
        self.prob = MPMProblem(
            msh,
            create_particles(msh, "child-centroid", cell_tags=cell_tags, tags=VANE_TAGS["soil"]),
            HenckyVonMises(E=1e8, nu=nu, rho_y=np.sqrt(3.0) * 1e4),
            formulation=formulation,
            mesh_motion=self.rotation,
            **{"max_iterations": 40, "petsc_options_prefix": "vane_", **options},
        )
        self.set_rotation(dtheta)

    def set_rotation(self, dtheta: float) -> None:
        """Turn the blade, and the grid with it, by ``dtheta`` per step from now on."""
        self.rotation.angle_per_step = dtheta
        V, find = self.prob.V, self.facet_tags.find
        self.prob.set_bcs(
            [
                fixed(V, find(VANE_TAGS["outer"]), name="outer"),
                fixed(V, find(VANE_TAGS["top"]), components=[2], name="top"),
                fixed(V, find(VANE_TAGS["bottom"]), components=[2], name="bottom"),
                prescribed_rotation(
                    V,
                    find(VANE_TAGS["blade"]),
                    axis=AXIS,
                    centre=CENTRE,
                    angle_per_step=dtheta,
                    name="blade",
                ),
            ]
        )

    def turn(self, dtheta: float | None = None) -> StepResult:
        """One load step (of ``dtheta`` if given, else of the current rotation per step)."""
        if dtheta is not None and dtheta != self.rotation.angle_per_step:
            self.set_rotation(dtheta)
        return self.prob.solve_step()


def growth_per_100(steps: np.ndarray, values: np.ndarray) -> float:
    """Least-squares slope of ``values`` against ``steps`` after the first 10 %, per 100."""
    keep = steps > steps.max() * 0.1
    if keep.sum() < 2:
        return 0.0
    return float(100.0 * np.polyfit(steps[keep], values[keep], 1)[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--dtheta", type=float, default=2e-5, help="rotation per step (rad)")
    parser.add_argument("--formulation", choices=["F", "Fbar"], default="Fbar")
    parser.add_argument("--count-every", type=int, default=25, help="PETSc counts every k")
    parser.add_argument("--clear-search-log", action="store_true")
    parser.add_argument("--quick", action="store_true", help="60 steps")
    parser.add_argument("--out", type=Path, default=Path("out/long_run.json"))
    args = parser.parse_args()
    if args.quick:
        args.steps = 60
    comm = MPI.COMM_WORLD

    PETSc.Log.begin()
    t0 = time.perf_counter()
    prob = Vane(comm, dtheta=args.dtheta, formulation=args.formulation).prob
    rss, torque, seconds, counts = [], [], [], {}
    counts[0] = petsc_object_counts(comm)
    for step in range(1, args.steps + 1):
        start = time.perf_counter()
        result = prob.solve_step()
        seconds.append(time.perf_counter() - start)
        torque.append(float(result.torques["blade"]))
        if args.clear_search_log:
            prob.search_statistics.clear()
        rss.append(comm.allreduce(rss_mb(), op=MPI.MAX))
        if step % args.count_every == 0 or step == args.steps:
            counts[step] = petsc_object_counts(comm)
    steps = np.arange(1, args.steps + 1)
    alive = {k: sum(v.values()) for k, v in counts.items()}
    first = min(k for k in counts if k > 0)
    report = {
        "steps": args.steps,
        "dtheta": args.dtheta,
        "formulation": args.formulation,
        "ranks": comm.size,
        "parents": int(prob.msh.topology.index_map(3).size_global),
        "particles": int(comm.allreduce(len(prob.particles))),
        "clear_search_log": args.clear_search_log,
        "rss_mb": rss,
        "rss_first_mb": rss[0],
        "rss_last_mb": rss[-1],
        "rss_growth_mb_per_100_steps": growth_per_100(steps, np.asarray(rss)),
        "petsc_objects_alive": {str(k): v for k, v in counts.items()},
        "petsc_alive_total": {str(k): v for k, v in alive.items()},
        "petsc_alive_change_after_first_count": alive[max(counts)] - alive[first],
        "search_statistics_length": len(prob.search_statistics),
        "seconds_per_step": float(np.mean(seconds)),
        "torque_first_last": [torque[0], torque[-1]],
        "run_time_s": time.perf_counter() - t0,
    }
    if comm.rank == 0:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(report, indent=1))
        print(
            f"{args.steps} steps, {report['seconds_per_step']:.2f} s/step: RSS "
            f"{rss[0]:.1f} → {rss[-1]:.1f} MB ({report['rss_growth_mb_per_100_steps']:+.2f} MB "
            f"per 100 steps), PETSc objects alive {alive[first]} → {alive[max(counts)]}, "
            f"search log {report['search_statistics_length']} entries; {args.out}"
        )


if __name__ == "__main__":
    main()
