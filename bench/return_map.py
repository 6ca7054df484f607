"""Cost of the Hencky–von Mises return map per particle, with and without its tangent.

Random increments ΔF = I + s·N(0, 1) from bᵉ = I at n points; s = 0.15 leaves most points
elastic, s = 0.6 makes most plastic. Times the compiled kernel behind
``HenckyVonMises.update`` and the vectorised numpy reference it replaced, single-threaded,
best of ``--repeats`` per case after a warm-up call (which compiles the kernel, or loads it
from numba's cache). Not a timed test.

    python bench/return_map.py --quick --out out/return_map_quick.json
    python bench/return_map.py --out out/return_map.json
"""

import os

# Single-threaded like one MPI rank per core; must be set before numpy loads its BLAS.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse
import json
import time
from pathlib import Path

import numpy as np

from fenicsx_mpm.materials import HenckyVonMises, _hencky_von_mises_numpy


def best_time(fn, repeats, *args):
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - start)
    return best


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="10 000 points instead of 100 000")
    parser.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    parser.add_argument("--out", type=Path, default=Path("out/return_map.json"))
    args = parser.parse_args()
    n = 10_000 if args.quick else 100_000
    material = HenckyVonMises(E=1e3, nu=0.3, rho_y=400.0)
    mu, K, rho_y = material.mu, material.K, material.rho_y
    implementations = {
        "kernel": lambda dF, be, eps_p, tangent: material.update(dF, be, eps_p, tangent=tangent),
        "numpy": lambda dF, be, eps_p, tangent: _hencky_von_mises_numpy(
            dF, be, eps_p, mu, K, rho_y, tangent
        ),
    }
    rng = np.random.default_rng(0)
    be, eps_p = np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), np.zeros(n)
    start = time.perf_counter()
    material.update(be[:1], be[:1], eps_p[:1])  # compiles, or loads the cached kernel
    first_call = time.perf_counter() - start
    print(json.dumps({"first_call_s": first_call}))
    rows = []
    for scale in (0.15, 0.6):
        dF = np.eye(3) + scale * rng.standard_normal((n, 3, 3))
        dF[np.linalg.det(dF) <= 0] = np.eye(3)  # keep every increment admissible
        for name, update in implementations.items():
            for tangent in (True, False):
                result = update(dF, be, eps_p, tangent)  # warm-up
                seconds = best_time(update, args.repeats, dF, be, eps_p, tangent)
                row = {
                    "implementation": name,
                    "particles": n,
                    "scale": scale,
                    "plastic_fraction": float(result.plastic.mean()),
                    "tangent": tangent,
                    "us_per_particle": seconds / n * 1e6,
                }
                rows.append(row)
                print(json.dumps(row))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    summary = {"first_call_s": first_call, "repeats": args.repeats, "runs": rows}
    args.out.write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
