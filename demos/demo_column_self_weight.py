# %% [markdown]
# # Elastic column under its own weight: finite strain, standard MPM, refinement
#
# A column of height l₀ and square cross-section w × w, Hencky elasticity with
# ν = 0, rollers on its four sides (u_x = 0 on the x faces, u_z = 0 on the z
# faces), the base y = 0 held (u_y = 0) and gravity −g along y, applied in
# ``--steps`` equal increments. The grid is reset after every load step
# (standard MPM, ``mesh_motion="reset"``), so the particles move through a
# fixed mesh and cross cells as the column shortens. The mesh reaches above
# the column's top: only the cells holding particles take part.
#
# **The exact solution.** With ν = 0 and no lateral strain the problem is one
# dimensional. A slice at initial height Y carries the weight of everything
# above it, ρ₀ g (l₀ − Y) per unit *reference* area; the lateral stretches are
# 1, so the current area equals the reference area, and the Cauchy stress is
#
# $$ \sigma_{yy}(Y) = -\rho_0 g\,(l_0 - Y), $$
#
# exactly, at any strain: it does not depend on the material. The stretch
# follows from Hencky's law, τ_yy = J σ_yy = λ σ_yy = E ln λ, and the current
# height from integrating λ over Y. The demo compares the particles' Cauchy
# stress σ_yy = τ_yy / J, at their *initial* heights Y, with this formula.
#
# **Error and refinement.** The error norm is the relative particle L² norm
# e = (Σ_p V₀_p (σ_p − σ(Y_p))²)^{1/2} / (Σ_p V₀_p σ(Y_p)²)^{1/2}. The stress
# is constant on each child (the displacement is linear there), so the best
# a piecewise-constant field does against a linear one is O(h) in L², which is
# the expected rate on a mesh of parents of size h. Particles that have crossed
# cells integrate the children inexactly (the cell-crossing error of MPM),
# which can spoil the rate; the study measures it. h is the parent edge along
# y, l₀ / N with N in ``--refinements``.
#
# Run: ``python demos/demo_column_self_weight.py`` (N = 2, 4, 8), ``--paper``
# (N = 2, 4, 8, 16), under MPI with ``mpiexec -n 2``.
#
# Output in ``--out`` (default ``out/column_self_weight``):
#
# * ``summary.json``: ``parameters``; per formulation (``F``, ``Fbar``): ``h``
#   (list), ``error`` (list, the norm above), ``rate`` (least-squares slope of
#   log e against log h), ``rates`` (between successive meshes), ``max_abs_error``
#   (largest |σ_p − σ(Y_p)| / ρ₀ g l₀ per mesh), ``crossed`` (fraction of
#   particles not in their initial cell at the end, per mesh), ``top_displacement``
#   (mean final u_y of the particles in the top layer of children vs
#   ``top_displacement_exact``), ``newton_iterations`` (per mesh, per step),
#   ``failed_at_step`` (per mesh, ``null`` if every step converged); ``error``: why
#   the demo failed (a refused argument or the first run that stopped), ``null`` if
#   it did not; a failed demo exits with status 1 and that reason on stderr.
# * ``column_<F|Fbar>_particles.xdmf``: particles of the finest mesh per load step.
# * ``sigma_yy.png`` (σ_yy against Y on the finest mesh, particles and exact line)
#   and ``convergence.png`` (e against h, with the slope-1 guide).

# %%
import argparse
import time
from pathlib import Path
from typing import NoReturn

from mpi4py import MPI

import numpy as np

import dolfinx

from fenicsx_mpm.boundary import fixed
from fenicsx_mpm.generation import create_particles, particle_rule
from fenicsx_mpm.io import ParticleWriter, check_writable_folder, exit_failed, write_json
from fenicsx_mpm.materials import HenckyElastic
from fenicsx_mpm.problem import ConvergenceError, MPMProblem

# %%
parser = argparse.ArgumentParser(
    description="Elastic column under self-weight: MPM refinement study",
    formatter_class=argparse.ArgumentDefaultsHelpFormatter,
)
parser.add_argument("--height", type=float, default=1.0, help="column height l₀")
parser.add_argument("--width", type=float, default=0.25, help="column width w")
parser.add_argument("--E", type=float, default=1.0e3, help="Young's modulus")
parser.add_argument("--rho", type=float, default=1.0, help="initial density ρ₀")
parser.add_argument(
    "--load",
    type=float,
    default=0.3,
    help="ρ₀ g l₀ / E: the base strain measure; sets g",
)
parser.add_argument(
    "--small-load",
    type=float,
    default=0.01,
    help="ρ₀ g l₀ / E of the second study, small enough that no particle crosses (0: skip)",
)
parser.add_argument("--steps", type=int, default=4, help="load steps (gravity ramped)")
parser.add_argument("--refinements", type=int, nargs="+", default=[2, 4, 8], help="N = l₀ / h")
parser.add_argument("--rule", default="child-centroid", help="particle rule")
parser.add_argument("--formulation", choices=["F", "Fbar", "both"], default="both")
parser.add_argument("--paper", action="store_true", help="N = 2, 4, 8, 16")
parser.add_argument("--no-progress", action="store_true", help="no progress bar")
parser.add_argument("--out", type=Path, default=Path("out/column_self_weight"))
args = parser.parse_args()
if args.paper:
    args.refinements = [2, 4, 8, 16]
comm = MPI.COMM_WORLD


# %% [markdown]
# Every argument is checked before any work. A refused argument, or a load step that
# does not converge, ends the demo with exit status 1 and one line on stderr saying why;
# ``summary.json`` records the failure (``error``, ``failed_at_step`` per mesh).


# %%
def argument_errors() -> list[str]:
    """What is wrong with the arguments, one message per argument naming it."""
    errors = []

    def need(ok: bool, flag: str, what: str, value) -> None:
        if not ok:
            errors.append(f"{flag} must be {what}, got {value!r}")

    for flag, value in (
        ("--height", args.height),
        ("--width", args.width),
        ("--E", args.E),
        ("--rho", args.rho),
    ):
        need(np.isfinite(value) and value > 0.0, flag, "finite and > 0", value)
    need(
        0.0 < args.load < 1.0 / np.e, "--load", "in (0, 1/e) (no static solution beyond)", args.load
    )
    need(0.0 <= args.small_load < 1.0 / np.e, "--small-load", "in [0, 1/e)", args.small_load)
    need(args.steps >= 1, "--steps", "≥ 1", args.steps)
    need(
        min(args.refinements) >= 1 and len(set(args.refinements)) >= 2,
        "--refinements",
        "two or more distinct N ≥ 1",
        args.refinements,
    )
    try:
        particle_rule(args.rule)
    except ValueError as err:
        errors.append(f"--rule: {err}")
    return errors


def fail(reason: str, summary: dict | None = None) -> NoReturn:
    """End the demo on every rank: summary.json (if given), one line on stderr, status 1."""
    exit_failed(comm, reason, summary=summary, summary_path=args.out / "summary.json", indent=2)


def parameters() -> dict:
    """The run's parameters as recorded in summary.json."""
    return {
        "height": args.height,
        "width": args.width,
        "E": args.E,
        "rho": args.rho,
        "load": args.load,
        "small_load": args.small_load,
        "steps": args.steps,
        "refinements": args.refinements,
        "rule": args.rule,
        "ranks": comm.size,
    }


try:
    check_writable_folder(comm, args.out, "--out")
except ValueError as err:
    fail(str(err))  # no summary.json: there is nowhere to write it
if errors := argument_errors():
    fail("; ".join(errors), {"parameters": parameters()})
l0, w = args.height, args.width
material = HenckyElastic(E=args.E, nu=0.0)
formulations = ["F", "Fbar"] if args.formulation == "both" else [args.formulation]

# %% [markdown]
# ## The exact solution
#
# σ(Y) = −ρ₀ g (l₀ − Y); the stretch solves E ln λ = λ σ (a root in (0, 1] for
# compression; it exists while ρ₀ g l₀ < E/e), and the top moves by
# ∫₀^l₀ (λ(Y) − 1) dY.


# %%
def gravity(load: float) -> float:
    """g for a load ρ₀ g l₀ / E."""
    return load * args.E / (args.rho * l0)


def sigma_exact(Y: np.ndarray, g: float) -> np.ndarray:
    """Cauchy σ_yy at initial height Y, ``shape`` of ``Y``."""
    return -args.rho * g * (l0 - Y)


def stretch_exact(Y: np.ndarray, g: float) -> np.ndarray:
    """λ(Y) from E ln λ = λ σ(Y) by Newton from λ = 1 (f concave and increasing, so the
    iterates step once below the root and then rise to it), ``shape`` of ``Y``."""
    s = sigma_exact(np.asarray(Y, dtype=np.float64), g)
    lam = np.ones_like(s)
    for _ in range(60):
        f, df = args.E * np.log(lam) - lam * s, args.E / lam - s
        lam = np.maximum(lam - f / df, 1e-3)
    return lam


def top_exact(g: float) -> float:
    """Displacement of the column's top, ∫₀^l₀ (λ − 1) dY (Gauss–Legendre, 64 points)."""
    t, wt = np.polynomial.legendre.leggauss(64)
    Y = 0.5 * l0 * (t + 1.0)
    return float(0.5 * l0 * wt @ (stretch_exact(Y, g) - 1.0))


# %% [markdown]
# ## One analysis
#
# A box mesh [0, w] × [0, H] × [0, w] with square-ish parents of edge h = l₀/N
# along y and max(1, round(w/h)) across, H = l₀ + 2h, particles only in the
# cells below l₀ (the column). Lateral rollers and the base are the only
# boundary conditions; gravity is ramped, ``prob.gravity`` = (k/n) g at step k
# (the solver applies the current total gravity at every step).


# %%
def gather(a: np.ndarray) -> np.ndarray | None:
    parts = comm.gather(np.asarray(a), root=0)
    return np.concatenate(parts) if comm.rank == 0 else None


def run(formulation: str, N: int, g: float, *, write: bool = False) -> dict:
    h = l0 / N
    nxz = max(1, round(w / h))
    msh = dolfinx.mesh.create_box(
        comm,
        [[0.0, 0.0, 0.0], [w, l0 + 2 * h, w]],
        [nxz, N + 2, nxz],
        dolfinx.mesh.CellType.tetrahedron,
    )
    p = create_particles(msh, args.rule, predicate=lambda x: x[1] < l0, density=args.rho)
    Y0 = p.x[:, 1].copy()
    gid0 = p.gid.copy()
    cell0 = msh.topology.original_cell_index[p.cell]  # a rank-independent cell id
    prob = MPMProblem(msh, p, material, formulation=formulation, mesh_motion="reset")
    fdim = msh.topology.dim - 1

    def facets(where):
        return dolfinx.mesh.locate_entities_boundary(msh, fdim, where)

    prob.set_bcs(
        [
            fixed(
                prob.V,
                facets(lambda x: np.isclose(x[0], 0.0) | np.isclose(x[0], w)),
                components=[0],
                name="x",
            ),
            fixed(
                prob.V,
                facets(lambda x: np.isclose(x[2], 0.0) | np.isclose(x[2], w)),
                components=[2],
                name="z",
            ),
            fixed(prob.V, facets(lambda x: np.isclose(x[1], 0.0)), components=[1], name="base"),
        ]
    )
    writer = (
        ParticleWriter(comm, args.out / f"column_{formulation}_particles.xdmf") if write else None
    )
    if writer is not None:
        writer.write(0.0, prob.particles)
    iterations = []
    failed = None
    for k in range(1, args.steps + 1):
        prob.gravity = np.array([0.0, -g * k / args.steps, 0.0])
        try:
            r = prob.solve_step()
        except ConvergenceError as err:
            failed = k
            failures.append(f"{formulation}, N = {N}: {err}")
            if comm.rank == 0:
                print(failures[-1])
            break
        iterations.append(r.iterations)
        if writer is not None:
            writer.write(float(k) / args.steps, prob.particles)
    if writer is not None:
        writer.close()

    # Particles may have changed rank: match them to their initial heights by global id.
    q = prob.particles
    gid, Y0, cell0 = gather(gid0), gather(Y0), gather(cell0)
    data = {
        "gid": gather(q.gid),
        "sigma": gather(q.tau[:, 1, 1] / q.J),
        "x": gather(q.x),
        "v0": gather(q.volume0),
        "cell": gather(msh.topology.original_cell_index[q.cell]),
    }
    if comm.rank != 0:
        return {}
    order, back = np.argsort(gid), np.argsort(data["gid"])
    Y, c0 = Y0[order], cell0[order]
    sig, x, v0, c1 = (data[k][back] for k in ("sigma", "x", "v0", "cell"))
    ref = sigma_exact(Y, g)
    error = float(np.sqrt(v0 @ (sig - ref) ** 2 / (v0 @ ref**2)))
    top = Y > l0 - h / 2  # the top layer of children
    return {
        "h": h,
        "error": error,
        "max_abs_error": float(np.abs(sig - ref).max() / (args.rho * g * l0)),
        "crossed": float(np.mean(c1 != c0)),
        "top_displacement": float(np.mean(x[top, 1] - Y[top])),
        "newton_iterations": iterations,
        "failed_at_step": failed,
        "Y": Y,
        "sigma": sig,
    }


# %% [markdown]
# ## The refinement studies
#
# The same meshes twice: at ``--load`` (default 0.3: the base shortens by about
# 25 % and most particles end in another cell) and at ``--small-load``
# (default 0.01: no particle leaves its child, so the particle rule stays the
# exact per-child rule and the MPM is the finite-element method).


# %%
def study(load: float, *, write: bool) -> tuple[dict, dict]:
    g = gravity(load)
    results, finest = {}, {}
    for form in formulations:
        runs = []
        for N in args.refinements:
            runs.append(run(form, N, g, write=write and N == max(args.refinements)))
            if comm.rank == 0:
                rr = runs[-1]
                print(
                    f"load {load:g} {form:5s} N = {N:3d}: error {rr['error']:.3e}, "
                    f"crossed {rr['crossed']:.2f}, Newton {rr['newton_iterations']}"
                )
        if comm.rank != 0:
            continue
        h = np.array([r["h"] for r in runs])
        e = np.array([r["error"] for r in runs])
        results[form] = {
            "h": h.tolist(),
            "error": e.tolist(),
            "rate": float(np.polyfit(np.log(h), np.log(e), 1)[0]) if len(h) > 1 else None,
            "rates": (np.log(e[:-1] / e[1:]) / np.log(h[:-1] / h[1:])).tolist(),
            "max_abs_error": [r["max_abs_error"] for r in runs],
            "crossed": [r["crossed"] for r in runs],
            "top_displacement": [r["top_displacement"] for r in runs],
            "newton_iterations": [r["newton_iterations"] for r in runs],
            "failed_at_step": [r["failed_at_step"] for r in runs],
        }
        finest[form] = runs[-1]
    if comm.rank == 0:
        results["g"] = g
        results["top_displacement_exact"] = top_exact(g)
    return results, finest


t0 = time.perf_counter()
failures: list[str] = []  # every run that stopped at a load step that did not converge
results, finest = study(args.load, write=True)
small = study(args.small_load, write=False)[0] if args.small_load > 0 else None
elapsed = time.perf_counter() - t0

# %% [markdown]
# ## What the numbers say (defaults, measured)
#
# Small load (no particle leaves its child): e = 0.110, 0.047, 0.025 for
# N = 2, 4, 8 with F (0.107, 0.042, 0.023 with F̄), rate 1.07 (1.12); with N = 16
# (``--paper``) 0.0136, rate 1.00 (1.02): first order, as expected of a
# piecewise-constant stress. Large load (0.3): 32 %, 65 % and 85 % of the
# particles end in another parent, the top layer moves by −0.118, −0.122 and
# −0.127 l₀ (exact top: −0.1174 l₀), and the error *grows* under refinement,
# e = 0.125, 0.166, 0.196
# (0.111, 0.141, 0.157 with F̄): the cell-crossing error of standard MPM with
# linear basis functions. A particle's stress comes from the gradient of the
# child it sits in, and once particles have crossed, a child holds a volume of
# particles unrelated to its own volume; the resulting error in the internal
# force does not shrink with h (it grows, as the particles cross more cells).
# Smoother bases (GIMP, B-splines) or a grid that follows the body are the
# usual remedies. F̄ lowers the error by 10–20 % but does not change the trend.

# %% [markdown]
# ## Summary and plots

# %%
if comm.rank == 0:
    summary = {
        "parameters": parameters(),
        **results,
        "small_load_study": small,
        "run_time_s": elapsed,
        "error": failures[0] if failures else None,
    }
    write_json(args.out / "summary.json", summary, indent=2)
    for name, study_results in (("load", results), ("small load", small or {})):
        for form in formulations if study_results else []:
            r = study_results[form]
            errors = ", ".join(f"{x:.2e}" for x in r["error"])
            rate = "n/a" if r["rate"] is None else f"{r['rate']:.2f}"
            print(f"{name:10s} {form:5s} rate {rate} (errors {errors})")
    print(f"summary: {args.out / 'summary.json'} ({elapsed:.1f} s)")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    Ys = np.linspace(0.0, l0, 50)
    ax.plot(Ys, sigma_exact(Ys, results["g"]), "k-", label="exact −ρ₀ g (l₀ − Y)")
    for i, (form, r) in enumerate(finest.items()):
        ax.plot(r["Y"], r["sigma"], ".", ms=3, color=f"C{i}", alpha=0.6, label=f"particles, {form}")
    ax.set_xlabel("initial height Y")
    ax.set_ylabel("Cauchy σ_yy")
    ax.set_title(f"N = {max(args.refinements)}, rule {args.rule}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "sigma_yy.png", dpi=130)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    for i, form in enumerate(formulations):
        r = results[form]
        ax.loglog(r["h"], r["error"], "o-", color=f"C{i}", label=f"{form}, load {args.load:g}")
        if small is not None:
            r = small[form]
            ax.loglog(
                r["h"],
                r["error"],
                "s--",
                color=f"C{i}",
                label=f"{form}, load {args.small_load:g} (rate {r['rate']:.2f})",
            )
    h = np.array(results[formulations[0]]["h"])
    e0 = results[formulations[0]]["error"][0]
    ax.loglog(h, e0 * h / h[0], "k--", lw=0.8, label="slope 1")
    ax.set_xlabel("h")
    ax.set_ylabel("relative L² error of σ_yy")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "convergence.png", dpi=130)
    plt.close(fig)

# %%
if failures:
    fail(failures[0])
