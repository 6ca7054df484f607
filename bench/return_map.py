"""Cost of the Hencky–von Mises return map per particle, with and without its tangent.

Random increments ΔF = I + s·N(0, 1) from bᵉ = I at n points; s = 0.15 leaves most points
elastic, s = 0.6 makes most plastic. Best of 3 per case. Not a timed test.

    python bench/return_map.py --quick --out out/return_map_quick.json
    python bench/return_map.py --out out/return_map.json
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

from fenicsx_mpm.materials import HenckyVonMises


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="10 000 points instead of 100 000")
    parser.add_argument("--out", type=Path, default=Path("out/return_map.json"))
    args = parser.parse_args()
    n = 10_000 if args.quick else 100_000
    material = HenckyVonMises(E=1e3, nu=0.3, rho_y=400.0)
    rng = np.random.default_rng(0)
    be, eps_p = np.broadcast_to(np.eye(3), (n, 3, 3)).copy(), np.zeros(n)
    rows = []
    for scale in (0.15, 0.6):
        dF = np.eye(3) + scale * rng.standard_normal((n, 3, 3))
        dF[np.linalg.det(dF) <= 0] = np.eye(3)  # keep every increment admissible
        for tangent in (True, False):
            best = np.inf
            for _ in range(3):
                start = time.perf_counter()
                update = material.update(dF, be, eps_p, tangent=tangent)
                best = min(best, time.perf_counter() - start)
            row = {
                "particles": n,
                "scale": scale,
                "plastic_fraction": float(update.plastic.mean()),
                "tangent": tangent,
                "us_per_particle": best / n * 1e6,
            }
            rows.append(row)
            print(json.dumps(row))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"runs": rows}, indent=2))


if __name__ == "__main__":
    main()
