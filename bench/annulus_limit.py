"""Limit torque of a rigid cylinder turned in an annulus: how F and F̄ approach 2π r² H c_u.

The vane shear test without the blade's corners: a full soil annulus r_v ≤ r ≤ 3 r_v of
height H = r_v (Griffiths & Lane material: E = 1e8 Pa, ν = 0.3, ρ_y = √3·10⁴ Pa), the inner
surface turned rigidly, the outer fixed, smooth ends; the grid turns with the inner cylinder.
The exact limit torque is T_lim = 2π r_v² H c_u: the soil fails on the cylinder r = r_v.
The mesh is structured in (r, θ, z) with radial grading toward r_v, so the size of the
first layer of children — the width of the discrete shear band — is set directly.

Writes, per mesh and formulation: the first-layer child size, the torque ratio T/T_lim per
step, Newton solves and step cuts. Not a timed test: a measurement of accuracy.

    python bench/annulus_limit.py --quick --out out/annulus_quick.json
    python bench/annulus_limit.py --out out/annulus.json
"""

import argparse
import json
import time
from pathlib import Path

from mpi4py import MPI

import numpy as np

import basix.ufl
import dolfinx

from fenicsx_mpm import (
    HenckyVonMises,
    MPMProblem,
    RigidRotation,
    create_particles,
    fixed,
    prescribed_rotation,
)

R_V = 0.05


def annulus_mesh(comm, n_r, n_theta, grading, *, r_v=R_V, outer=3.0, n_z=1):
    """Hexahedra of a graded (r, θ, z) grid, each split into 6 tetrahedra; θ wraps round."""
    R, H = outer * r_v, r_v
    r = r_v + (R - r_v) * np.linspace(0.0, 1.0, n_r + 1) ** grading
    t = np.linspace(0.0, 2 * np.pi, n_theta + 1)[:-1]
    z = np.linspace(0.0, H, n_z + 1)
    ii, jj, kk = np.meshgrid(
        np.arange(n_r + 1), np.arange(n_theta), np.arange(n_z + 1), indexing="ij"
    )
    x = np.stack([r[ii] * np.cos(t[jj]), r[ii] * np.sin(t[jj]), z[kk]], axis=-1).reshape(-1, 3)

    def node(i, j, k):
        return (i * n_theta + j % n_theta) * (n_z + 1) + k

    i, j, k = (
        a.ravel()
        for a in np.meshgrid(np.arange(n_r), np.arange(n_theta), np.arange(n_z), indexing="ij")
    )
    hexv = [node(i + a, j + b, k + c) for c in (0, 1) for b in (0, 1) for a in (0, 1)]
    split = [(0, 1, 3, 7), (0, 1, 5, 7), (0, 2, 3, 7), (0, 2, 6, 7), (0, 4, 5, 7), (0, 4, 6, 7)]
    cells = np.concatenate([np.stack([hexv[q] for q in tet], axis=1) for tet in split])
    if comm.rank != 0:
        x, cells = np.zeros((0, 3)), np.zeros((0, 4), dtype=np.int64)
    element = basix.ufl.element("Lagrange", "tetrahedron", 1, shape=(3,))
    msh = dolfinx.mesh.create_mesh(comm, cells.astype(np.int64), element, x)
    return msh, (r[1] - r[0]) / 2.0  # first-layer child size (radial)


def run(n_r, n_theta, grading, formulation, steps, dtheta):
    comm = MPI.COMM_WORLD
    msh, h_child = annulus_mesh(comm, n_r, n_theta, grading)
    mat = HenckyVonMises(E=1e8, nu=0.3, rho_y=np.sqrt(3.0) * 1e4)
    t_lim = 2 * np.pi * R_V**2 * R_V * mat.c_u
    motion = RigidRotation(axis=(0, 0, 1), centre=(0, 0, 0), angle_per_step=dtheta)
    prob = MPMProblem(
        msh,
        create_particles(msh, "child-centroid"),
        mat,
        formulation=formulation,
        mesh_motion=motion,
    )
    V, fdim = prob.V, msh.topology.dim - 1

    def on(where):
        return dolfinx.mesh.locate_entities_boundary(msh, fdim, where)

    def radius(x):
        return np.hypot(x[0], x[1])

    prob.set_bcs(
        [
            fixed(V, on(lambda x: np.isclose(radius(x), 3 * R_V, rtol=1e-6)), name="outer"),
            fixed(
                V,
                on(lambda x: np.isclose(x[2], 0.0) | np.isclose(x[2], R_V)),
                components=[2],
                name="ends",
            ),
            prescribed_rotation(
                V,
                on(lambda x: np.isclose(radius(x), R_V, rtol=1e-6)),
                axis=(0, 0, 1),
                centre=(0, 0, 0),
                angle_per_step=dtheta,
                name="inner",
            ),
        ]
    )
    start = time.perf_counter()
    ratios, solves, cuts = [], [], []
    for _ in range(steps):
        result = prob.solve_step()
        ratios.append(result.torques["inner"] / t_lim)
        solves.append(result.iterations)
        cuts.append(result.cuts)
    return {
        "n_r": n_r,
        "n_theta": n_theta,
        "grading": grading,
        "formulation": formulation,
        "cells": msh.topology.index_map(3).size_global,
        "h_child_over_rv": h_child / R_V,
        "dtheta": dtheta,
        "rotation": [dtheta * (s + 1) for s in range(steps)],
        "torque_ratio": ratios,
        "newton_solves": solves,
        "cuts": cuts,
        "seconds": time.perf_counter() - start,
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="two meshes, few steps")
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--dtheta", type=float, default=1e-4)
    parser.add_argument("--out", type=Path, default=Path("out/annulus_limit.json"))
    args = parser.parse_args()
    meshes = (
        [(4, 24, 1.0), (6, 24, 2.0)] if args.quick else [(4, 24, 1.0), (6, 24, 2.0), (8, 32, 2.5)]
    )
    steps = args.steps or (4 if args.quick else 8)
    rows = []
    for n_r, n_theta, grading in meshes:
        for formulation in ("F", "Fbar"):
            row = run(n_r, n_theta, grading, formulation, steps, args.dtheta)
            rows.append(row)
            if MPI.COMM_WORLD.rank == 0:
                print(
                    f"{formulation:4s} child {row['h_child_over_rv']:.3f} r_v: T/T_lim "
                    + " ".join(f"{x:.4f}" for x in row["torque_ratio"])
                    + f"  ({row['seconds']:.0f} s, cuts {sum(row['cuts'])})",
                    flush=True,
                )
    if MPI.COMM_WORLD.rank == 0:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"runs": rows}, indent=2))


if __name__ == "__main__":
    main()
