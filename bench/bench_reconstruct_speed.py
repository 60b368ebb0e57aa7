"""Speed and memory of the fit, side by side in one run (issues 2 and 14).

1. System matrix: fast `assemble` vs the direct per-function quadrature `assemble_direct`, paper
   basis L = K = 16 (2176 functions), 64 x 128 environment, 10,000 pixels. The direct reference is
   timed on a pixel subset (rows are independent, so its cost is exactly linear in pixels) and
   scaled; both are compared on that subset (max |fast - direct|).
2. Solvers, time to a 1e-6 relative objective on the same A, b (one channel of a real fit system):
   SpaRSA (matrix and normal-equation input), scikit-learn Lasso, celer, skglm and FISTA (below).
   f* is the best objective of tight reference runs and of every run; each solver is run with
   tightening tolerances until within 1e-6 of f* (reported) or one run exceeds --solver-budget.
1b. Issue 14: the compiled paper rows beside the numpy rows they replaced (``paper``; the
   baseline timed on --baseline-pixels and scaled), equality, fraction of the measured peak.
3. `rig reconstruct` end to end on a 512 x 512 sphere image (default settings: since issue 14
   every object pixel with the merged quadrature), beside the 10,000-pixel full-quadrature fit
   the default was before, with the novel-lighting error of each.
Peak memory: tracemalloc peak of each step (numpy buffers included). Solver and CLI times come
from untraced runs; their peak memory from a second, traced run of the same setting.

    python bench/bench_reconstruct_speed.py [--pixels 10000] [--direct-pixels 40]
        [--baseline-pixels 2000] [--solver-budget 120] [--skip matrix,paper,solvers,cli]
"""

from __future__ import annotations

import argparse
import tempfile
import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
from _machine import load, machine, peaks

from capture.exr import write_exr
from reconstruct import (
    CookTorrance,
    Gram,
    assemble,
    assemble_direct,
    fit_brdf,
    load_brdf,
    make_basis,
    render,
    render_sphere_normals,
    sparsa,
)
from reconstruct.metrics import novel_lighting_error
from rig.cli import main as rig_main
from rig.pipeline.inputs import read_environment
from sim.environments import make_environment


def timed(fn):
    """(result, wall seconds, CPU seconds of this process), without tracing (tracemalloc slows
    Python-level loops). On a shared machine wall time includes waiting for a core; CPU time
    is the work done (summed over threads)."""
    t, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t, time.process_time() - c


def measured(fn):
    """(result, wall seconds, peak traced MiB); the time includes tracemalloc's overhead."""
    tracemalloc.start()
    t = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return out, dt, peak / 2**20


def sphere_normals(n_pixels: int, rng) -> np.ndarray:
    normals = render_sphere_normals(256).reshape(-1, 3)
    normals = normals[np.linalg.norm(normals, axis=1) > 0.5]
    return normals[np.sort(rng.choice(len(normals), n_pixels, replace=False))]


def fista(A, b, lam, tol, max_iter=200_000):
    """FISTA (Beck & Teboulle 2009) with a constant step 1/L, L = ||A||_2^2; stops when the
    relative change of x falls below tol."""
    L = np.linalg.norm(A, 2) ** 2
    x = np.zeros(A.shape[1])
    y, t = x.copy(), 1.0
    for _ in range(max_iter):
        g = A.T @ (A @ y - b)
        v = y - g / L
        x_new = np.sign(v) * np.maximum(np.abs(v) - lam / L, 0.0)
        t_new = 0.5 * (1 + np.sqrt(1 + 4 * t * t))
        y = x_new + (t - 1) / t_new * (x_new - x)
        done = np.linalg.norm(x_new - x) <= tol * max(np.linalg.norm(x_new), 1e-300)
        x, t = x_new, t_new
        if done:
            break
    return x


def solvers(A, b, lam):
    from celer import Lasso as CelerLasso
    from skglm import Lasso as SkglmLasso
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.linear_model import Lasso

    n = A.shape[0]

    def sk(tol):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            return (
                Lasso(alpha=lam / n, fit_intercept=False, tol=tol, max_iter=100_000).fit(A, b).coef_
            )

    def ce(tol):
        return (
            CelerLasso(alpha=lam / n, fit_intercept=False, tol=tol, max_iter=1000).fit(A, b).coef_
        )

    def sg(tol):
        return (
            SkglmLasso(alpha=lam / n, fit_intercept=False, tol=tol, max_iter=1000).fit(A, b).coef_
        )

    return {
        "SpaRSA (A, b)": lambda tol: sparsa(A, b, lam=lam, tol=tol, max_iter=100_000).x,
        "SpaRSA (A^T A, A^T b; forming them included)": lambda tol: (
            sparsa(gram=Gram.from_matrix(A, b), lam=lam, tol=tol, max_iter=100_000).x
        ),
        "scikit-learn Lasso": sk,
        "celer": ce,
        "skglm": sg,
        "FISTA": lambda tol: fista(A, b, lam, tol),
    }


def bench_solvers(A, b, lam, label, budget_s):
    """Each solver at tightening tolerances until its objective is within 1e-6 of f*, or a
    single run takes longer than ``budget_s`` (then: not reached). f* is the best objective of
    tight reference runs (SpaRSA and skglm at 1e-12) and of every run seen; a hit is counted
    against the final f*."""

    def obj(x):
        return 0.5 * float(np.sum((A @ x - b) ** 2)) + lam * float(np.sum(np.abs(x)))

    runs = solvers(A, b, lam)
    fstar = min(obj(runs[name](1e-12)) for name in ("SpaRSA (A, b)", "skglm"))
    tols = [1e-2, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-12]
    results = {}
    for name, fn in runs.items():
        results[name] = []
        for tol in tols:
            x, dt, cpu = timed(lambda fn=fn, tol=tol: fn(tol))
            f = obj(x)
            fstar = min(fstar, f)
            results[name].append((tol, f, dt, int(np.count_nonzero(x)), cpu))
            if f <= fstar * (1 + 1e-6) or dt > budget_s:
                break
    print(f"\n{label}: A {A.shape[0]} x {A.shape[1]}, lambda = {lam:.3g}, f* = {fstar:.10g}\n")
    print("| solver | time to 1e-6 rel. objective: wall (s) | CPU (s) | setting | nnz | peak MiB |")
    print("|---|---|---|---|---|---|")
    for name, rs in results.items():
        hit = next((r for r in rs if r[1] <= fstar * (1 + 1e-6)), None)
        if hit is None:
            best = min(rs, key=lambda r: r[1])
            print(f"| {name} | not reached (best {best[1] / fstar - 1:.1e} rel.; last run "
                  f"{rs[-1][2]:.1f} s at tol={rs[-1][0]:g}) | | | | |")  # fmt: skip
        else:
            # peak memory of that setting, in a second (traced) run
            _, _, mem = measured(lambda name=name, tol=hit[0]: runs[name](tol))
            print(
                f"| {name} | {hit[2]:.3f} | {hit[4]:.3f} | tol={hit[0]:g} | {hit[3]} | {mem:.1f} |"
            )


def novel(fitted, truth) -> str:
    """Unscaled relative RMSE of the fit under the three novel environments."""
    errs = [novel_lighting_error(fitted, truth, make_environment(name, 32)).rel_rmse
            for name in ("studio", "overcast", "sunset")]  # fmt: skip
    return " / ".join(f"{e:.2%}" for e in errs)


def paper_side_by_side(normals, env, baseline_pixels: int) -> None:
    """Issue 14: the compiled paper rows beside the numpy rows they replaced (the baseline on a
    pixel subset, scaled: rows are independent), untraced, with the machine's peak."""
    from _machine import peaks

    from reconstruct.system import _assemble_paper, _assemble_paper_numpy, _prepare

    flops, _ = peaks()
    basis = make_basis("paper", n_bands=16, n_cosines=16)
    K, L = basis.n_cosines, basis.n_bands
    P = normals.shape[0]
    n, v, d, w = _prepare(normals, None, env, None, None)
    sub = slice(0, min(P, baseline_pixels))
    lit = float(np.mean(np.sum(n @ d.T > 0, axis=1)))
    work = 2.0 * K * L * w.shape[1] * lit  # multiply-adds of the moments per pixel, x2
    _assemble_paper(basis, n[:8], v[:8], d, w, np.float64, None)  # compiled before timing
    A, t_new, c_new = timed(lambda: _assemble_paper(basis, n, v, d, w, np.float64, None))
    B, t_old, c_old = timed(lambda: _assemble_paper_numpy(basis, n[sub], v[sub], d, w,
                                                          np.float64, None))  # fmt: skip
    err = float(np.max(np.abs(A[:, sub] - B)) / np.max(np.abs(B)))
    k = P / (sub.stop - sub.start)
    print(f"\nIssue 14: paper basis L=K=16 ({basis.n_functions} functions), {P} pixels, "
          f"{d.shape[0]} lit texels ({lit:.0f} above each pixel's horizon on average), float64; "
          f"{load()}; measured peak {flops / 1e9:.1f} GFLOP/s\n")  # fmt: skip
    print("| assembly | wall (s) | CPU (s) | moment flops / (wall x peak) | note |")
    print("|---|---|---|---|---|")
    print(f"| before: numpy rows | {t_old * k:.1f} | {c_old * k:.1f} | "
          f"{work * P / (t_old * k * flops):.1%} | {sub.stop} pixels timed, x {k:.1f} |")  # fmt: skip
    print(f"| compiled rows (`assemble`) | {t_new:.2f} | {c_new:.2f} | "
          f"{work * P / (t_new * flops):.1%} | all {P} pixels |")  # fmt: skip
    print(f"| speed-up | {t_old * k / t_new:.1f}x | | | max abs difference / max |A| on the "
          f"subset: {err:.1e} |", flush=True)  # fmt: skip


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pixels", type=int, default=10_000)
    ap.add_argument("--direct-pixels", type=int, default=40)
    ap.add_argument("--baseline-pixels", type=int, default=2000,
                    help="pixels the numpy paper rows (issue 14 baseline) are timed on")  # fmt: skip
    ap.add_argument("--env-height", type=int, default=64)
    ap.add_argument("--solver-budget", type=float, default=120.0,
                    help="seconds: a solver whose single run takes longer stops tightening")  # fmt: skip
    ap.add_argument("--skip", default="",
                    help="comma list of parts to skip: matrix,paper,solvers,cli")  # fmt: skip
    args = ap.parse_args(argv)
    skip = set(filter(None, args.skip.split(",")))
    rng = np.random.default_rng(0)
    env = make_environment("sunny", height=args.env_height, seed=0)
    print(f"machine: {machine()}")
    normals = sphere_normals(args.pixels, rng)
    if "matrix" not in skip:
        basis = make_basis("paper", n_bands=16, n_cosines=16)
        sub = normals[: args.direct_pixels]
        A, t_fast, m_fast = measured(lambda: assemble(basis, normals, None, env))
        As, t_fs, _ = measured(lambda: assemble(basis, sub, None, env))
        Ad, t_dir, m_dir = measured(lambda: assemble_direct(basis, sub, None, env))
        err = float(np.max(np.abs(As - Ad)) / np.max(np.abs(Ad)))
        scale = args.pixels / args.direct_pixels
        del A
        print(f"\nSystem matrix, paper basis L=K=16 ({basis.n_functions} functions), "
              f"{args.env_height}x{2 * args.env_height} map, {args.pixels} pixels, float64\n")  # fmt: skip
        print("| assembly | time (s) | peak MiB | note |")
        print("|---|---|---|---|")
        print(f"| fast `assemble` | {t_fast:.2f} | {m_fast:.0f} | output A itself is "
              f"{3 * args.pixels * basis.n_functions * 8 / 2**20:.0f} MiB |")  # fmt: skip
        print(f"| direct `assemble_direct` | {t_dir * scale:.1f} (extrapolated) | {m_dir:.0f} | "
              f"measured {t_dir:.2f} s on {args.direct_pixels} pixels x {scale:.0f} |")  # fmt: skip
        print(f"| speed-up | {t_dir * scale / t_fast:.0f}x | | on the subset: "
              f"{t_dir / t_fs:.0f}x; max rel. difference {err:.1e} |")  # fmt: skip
        hd = make_basis("halfdiff")
        _, t_h, m_h = measured(lambda: assemble(hd, normals, None, env))
        _, t_hd, _ = measured(lambda: assemble_direct(hd, sub, None, env))
        print(f"| halfdiff ({hd.n_functions} functions) fast | {t_h:.2f} | {m_h:.0f} | direct "
              f"{t_hd * scale:.1f} s extrapolated ({t_hd * scale / t_h:.0f}x) |")  # fmt: skip
    if "paper" not in skip:
        paper_side_by_side(normals, env, args.baseline_pixels)
    if "solvers" not in skip:
        img_normals = normals[:4000]
        truth = CookTorrance((0.3, 0.15, 0.1), (0.5, 0.5, 0.5), 0.2, "none")
        b = render(truth, img_normals, env)[:, 1]
        for basis in (make_basis("halfdiff"), make_basis("paper", n_bands=8, n_cosines=8)):
            A = assemble(basis, img_normals, None, env)[1]
            lam = 1e-3 * float(np.max(np.abs(A.T @ b)))
            bench_solvers(
                A,
                b,
                lam,
                f"Solvers, {basis.name} basis (green channel of a fit)",
                args.solver_budget,
            )
    if "cli" not in skip:
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp)
            n512 = render_sphere_normals(512)
            truth = CookTorrance((0.3, 0.15, 0.1), (0.5, 0.5, 0.5), 0.2, "none")
            img = render(truth, n512, env, reflectance_map=False)
            big = make_environment("sunny", height=256, seed=0)
            write_exr(d / "normals.exr", n512)
            write_exr(d / "image.exr", img)
            write_exr(d / "env.exr", np.asarray(big.radiance, np.float32))
            argv = ["reconstruct", "--image", str(d / "image.exr"), "--normals",
                    str(d / "normals.exr"), "--env", str(d / "env.exr"), "--out", str(d / "m.npz"),
                    "--progress", "none"]  # fmt: skip
            print("\n`rig reconstruct` end to end, 512x512 sphere image (205,892 object pixels), "
                  f"256x512 map (--env-height 64, --lambda auto); {load()}\n")  # fmt: skip
            flops_peak, _ = peaks()

            def fraction(fit, t):  # the normal equations alone: 2 P J^2 flops, a lower bound
                J = fit.basis.n_functions
                return f"{2.0 * fit.settings['pixels'] * J**2 / (t * flops_peak):.2%}"

            print(f"measured peak {flops_peak / 1e9:.1f} GFLOP/s (float64 matmul)\n")
            print("| run | exit | pixels fitted | wall (s) | CPU (s) | novel-lighting error "
                  "studio / overcast / sunset (unscaled) | peak MiB | A^T A flops / (wall x peak) |")  # fmt: skip
            print("|---|---|---|---|---|---|---|---|")
            coarse = read_environment(str(d / "env.exr"), 64)
            old, t, cpu = timed(lambda: fit_brdf(img, n512, coarse, pixels=10_000, rng=0))
            print(f"| before issue 14: 10,000 random pixels, full quadrature (`fit_brdf` as the "
                  f"CLI called it) | | 10000 | {t:.1f} | {cpu:.1f} | {novel(old, truth)} | | "
                  f"{fraction(old, t)} |",
                  flush=True)  # fmt: skip
            rc, t, cpu = timed(lambda: rig_main(argv))
            new = load_brdf(d / "m.npz")
            print(f"| rig reconstruct default (untraced) | {rc} | {new.settings['pixels']} | "
                  f"{t:.1f} | {cpu:.1f} | {novel(new, truth)} | | {fraction(new, t)} |", flush=True)  # fmt: skip
            q = new.settings.get("quadrature", {})
            rc, t, mem = measured(lambda: rig_main(argv))  # peak memory: a second, traced run
            print(f"| rig reconstruct default (tracemalloc) | {rc} | | {t:.1f} | | | {mem:.0f} | |")
            print(f"\nHow the fit assembled its rows (the BRDF file's settings): {q}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
