"""Walking search against DOLFINx's bounding-box locator on box meshes.

For each mesh size, N particles are put at random points of random cells and
moved by a random displacement of length up to one cell size h = 1/n (points
leaving the unit cube are mirrored back in). Their new cells are found

* by the walk from the previous cell (``fenicsx_mpm.search``): with a warm
  pull-back cache (every load step after the first; best of three), with a
  cold cache (``clear_cache()`` first: the first load step, or after the mesh
  geometry changed; best of three), and the very first call after
  ``create_search`` (also pays for fresh memory of the process),
* by DOLFINx: ``bb_tree`` + ``compute_collisions_points`` +
  ``compute_colliding_cells`` (the tree build included, as the tree must be
  rebuilt whenever the mesh moves),
* and, timed apart, by ``determine_point_ownership``.

A mismatch is a point whose two answers differ and whose walk cell does not
contain it within 1e-9 in barycentric coordinates. Run serially::

    .venv/bin/python bench/search.py --quick --out out/bench_search.json

Keys per size: cells, particles, walk_s (warm), walk_cold_s, walk_first_s,
table_s (``create_search``: neighbour table and cache allocation), dolfinx_s,
ownership_s, speedup (dolfinx_s / walk_s), speedup_cold, speedup_first,
us_per_particle (warm walk), us_per_particle_cold, dolfinx_us_per_particle,
the CPU (process) times walk_cpu_s, walk_cold_cpu_s, dolfinx_cpu_s and
speedup_cpu (robust when other jobs share the cores), mean_steps, max_steps,
num_fallback, differ (points where the two answers differ: points on shared
faces) and mismatches.
"""

import argparse
import json
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

import dolfinx
import dolfinx.geometry
import dolfinx.mesh

from fenicsx_mpm.search import create_search


def _points(msh, n_side, num, rng):
    nc = msh.topology.index_map(3).size_local
    v = msh.geometry.x[msh.geometry.dofmaps[0][:nc, :4]]
    start = rng.integers(0, nc, num).astype(np.int32)
    bary = rng.dirichlet(np.ones(4), num)
    x = np.einsum("nk,nkd->nd", bary, v[start])
    h = 1.0 / n_side
    d = rng.normal(size=(num, 3))
    d *= (h * rng.uniform(0.0, 1.0, num) ** (1.0 / 3.0) / np.linalg.norm(d, axis=1))[:, None]
    x += d
    x = np.where(x < 0.0, -x, x)
    x = np.where(x > 1.0, 2.0 - x, x)
    return x, start, v


def _contains(v, cells, x, tol=1e-9):
    vc = v[cells]
    J = np.transpose(vc[:, 1:] - vc[:, :1], (0, 2, 1))
    xi = np.linalg.solve(J, (x - vc[:, 0])[:, :, None])[:, :, 0]
    lam = np.concatenate([1.0 - xi.sum(axis=1, keepdims=True), xi], axis=1)
    return lam.min(axis=1) >= -tol


def _timed(f):
    """Wall-clock and CPU (process) time of ``f()``, and its value."""
    w, c = time.perf_counter(), time.process_time()
    value = f()
    return (time.perf_counter() - w, time.process_time() - c), value


def run_size(n_side, num, rng):
    comm = MPI.COMM_WORLD
    msh = dolfinx.mesh.create_unit_cube(comm, n_side, n_side, n_side)
    nc = msh.topology.index_map(3).size_local
    x, start, v = _points(msh, n_side, num, rng)

    (table_s, _), search = _timed(lambda: create_search(msh))
    (first_s, _), first = _timed(lambda: search.locate(x, start))
    cold, warm = [], []
    for _ in range(3):
        search.clear_cache()
        t, res = _timed(lambda: search.locate(x, start))
        cold.append(t)
        t, res = _timed(lambda: search.locate(x, start))
        warm.append(t)
    assert np.array_equal(first.cells, res.cells)
    walk_s, walk_cpu_s = min(warm)
    walk_cold_s, walk_cold_cpu_s = min(cold)

    def dolfinx_locate():
        tree = dolfinx.geometry.bb_tree(msh, 3)
        candidates = dolfinx.geometry.compute_collisions_points(tree, x)
        return dolfinx.geometry.compute_colliding_cells(msh, candidates, x)

    (dolfinx_s, dolfinx_cpu_s), colliding = _timed(dolfinx_locate)
    counts = np.diff(colliding.offsets)
    first_link = np.minimum(colliding.offsets[:-1], max(colliding.array.size - 1, 0))
    dcells = np.where(counts > 0, colliding.array[first_link], -1)
    (ownership_s, _), _ = _timed(lambda: dolfinx.geometry.determine_point_ownership(msh, x, 0.0))

    differ = np.flatnonzero(dcells != res.cells)
    bad = differ[
        (res.cells[differ] < 0) | ~_contains(v, np.maximum(res.cells[differ], 0), x[differ])
    ]
    row = {
        "cells": int(nc),
        "particles": int(num),
        "walk_s": walk_s,
        "walk_cold_s": walk_cold_s,
        "walk_first_s": first_s,
        "table_s": table_s,
        "dolfinx_s": dolfinx_s,
        "ownership_s": ownership_s,
        "speedup": dolfinx_s / walk_s,
        "speedup_cold": dolfinx_s / walk_cold_s,
        "speedup_first": dolfinx_s / first_s,
        "walk_cpu_s": walk_cpu_s,
        "walk_cold_cpu_s": walk_cold_cpu_s,
        "dolfinx_cpu_s": dolfinx_cpu_s,
        "speedup_cpu": dolfinx_cpu_s / walk_cpu_s,
        "us_per_particle": 1e6 * walk_s / num,
        "us_per_particle_cold": 1e6 * walk_cold_s / num,
        "dolfinx_us_per_particle": 1e6 * dolfinx_s / num,
        "mean_steps": res.mean_steps,
        "max_steps": res.max_steps,
        "num_fallback": res.num_fallback,
        "differ": int(differ.size),
        "mismatches": int(bad.size),
    }
    return row


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="meshes up to ~100k cells")
    parser.add_argument("--particles", type=int, default=100_000, help="particles per size")
    parser.add_argument("--sizes", type=int, nargs="*", help="cells per side (overrides the set)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("out/bench_search.json"))
    args = parser.parse_args()
    if MPI.COMM_WORLD.size > 1:
        raise SystemExit("run the benchmark serially")
    sizes = args.sizes or ([12, 17, 26] if args.quick else [12, 17, 26, 37, 55])
    rng = np.random.default_rng(args.seed)
    rows = []
    header = (
        f"{'cells':>8} {'parts':>6} {'walk_s':>7} {'cold_s':>7} {'first_s':>7} {'dlfx_s':>6} "
        f"{'own_s':>6} {'speedup':>7} {'cold_x':>6} {'first_x':>7} {'cpu_x':>6} {'us/pt':>5} "
        f"{'steps':>5} {'max':>3} {'fb':>3} {'mism':>4}"
    )
    print(header, flush=True)
    for n in sizes:
        r = run_size(n, args.particles, rng)
        rows.append(r)
        print(
            f"{r['cells']:8d} {r['particles']:6d} {r['walk_s']:7.4f} {r['walk_cold_s']:7.4f} "
            f"{r['walk_first_s']:7.4f} {r['dolfinx_s']:6.2f} {r['ownership_s']:6.2f} "
            f"{r['speedup']:7.1f} {r['speedup_cold']:6.1f} {r['speedup_first']:7.1f} "
            f"{r['speedup_cpu']:6.1f} {r['us_per_particle']:5.2f} {r['mean_steps']:5.2f} "
            f"{r['max_steps']:3d} {r['num_fallback']:3d} {r['mismatches']:4d}",
            flush=True,
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"dolfinx": dolfinx.__version__, "numpy": np.__version__, "quick": args.quick}
    args.out.write_text(json.dumps({"meta": meta, "sizes": rows}, indent=2))


if __name__ == "__main__":
    main()
