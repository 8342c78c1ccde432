"""The reference's error against samples per pixel on one focusing scene, noise and bias apart.

    python -m experiments.reference_convergence [--out reports/reference] [--quick]

The scene is the focusing test scene of tests/test_reference_peaks.py (three crossing waves,
oblique sun, 64^2, peaks ~10x the mean).  For each estimator set-up and budget it renders a
reference and compares it with the noise-free map converged far below the noise:

* ``rms_error``: RMS over pixels of (reference - noise-free), relative to the tile mean;
* ``rms_stderr``: RMS of the stated ``Y_stderr`` (the noise term);
* ``rms_bias``: ``sqrt(max(rms_error^2 - rms_stderr^2, 0))``, the part of the error the
  error bars do not explain (the bias term);
* ``within_2se``, ``within_3se``: the fractions of pixels inside 2 and 3 standard errors.

Set-ups: the photon loop as shipped (128 vertices per shortest wavelength, mesh 690 here, each pass
extrapolated with its half-density companion, 345), the same at the previous default of 64 per
wavelength (345 with 172: its extrapolated map keeps a bias of ~4e-4 of the mean, the mesh
lattice's aliasing, reference/README.md), the raw mesh at 32 per wavelength (173, no
extrapolation), and ptracer as shipped.  Writes ``convergence.csv`` and ``convergence.png``.

The noise-free map is the footprint deposit at 256 x 256 sub-beams per texel: the doubling
criterion of ``converged_reference`` (a conservative 3x3 bound) does not reach 7.5e-6 there, but
the map moves by 3.0e-6 RMS of the mean (4.5e-5 at the worst pixel) from 256 to 512.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np


def focusing_scene(size: float = 1.0):
    """Three crossing waves under an oblique sun, 64^2: caustic peaks ~10.5x the tile mean, every texel
    facing the sun (the model holds).  Lengths scale with ``size``, so the map is the same at any size."""
    from caustics.scene import scene_from_dict
    return scene_from_dict({"surface": {
        "size": size, "resolution": 64, "depth": 0.25 * size, "ior": 1.333,
        "waves": [{"amplitude": 0.012 * size, "cycles": [3, 1]},
                  {"amplitude": 0.008 * size, "cycles": [-1, 4], "phase": 0.7},
                  {"amplitude": 0.006 * size, "cycles": [5, -2], "phase": 2.1}]},
        "light": {"zenith": 35.0, "azimuth": 20.0}})


SETUPS = {
    "photon (shipped)": dict(estimator="photon"),
    "photon, 64/wavelength + companion (old default)": dict(estimator="photon", mesh_density=345),
    "photon, raw mesh 32/wavelength": dict(estimator="photon", mesh_density=173, mesh_extrapolation=False),
    "ptracer (shipped)": dict(estimator="ptracer"),
}
BUDGETS = {"photon": [64, 256, 1024, 4096, 16384, 65536], "ptracer": [256, 1024, 4096]}


def measure(quick: bool = False):
    import pandas as pd
    from reference import get_reference
    from reference.stratified import converged_reference
    scene = focusing_scene()
    # Refined towards 1e-5 of the tile mean; it stops at 256 sub-beams per texel (2^28 in all), within
    # ~3e-6 RMS of the continuous surface's map: far below the smallest noise here (2.6e-4, 65536 spp).
    truth = converged_reference(scene, 1e-5 * 0.75, start=16)
    mu = float(truth.mean.mean())
    rows = []
    for name, kw in SETUPS.items():
        budgets = BUDGETS[kw["estimator"]]
        if quick:
            budgets = budgets[:2]
        for spp in budgets:
            r = get_reference(scene, spp=spp, seed=11, cache=False, progress=False, **kw)
            e = r.mean - truth.mean
            z = np.abs(e) / np.sqrt(r.stderr ** 2 + truth.error ** 2)
            err = math.sqrt(float(np.mean(e * e))) / mu
            se = math.sqrt(float(np.mean(r.stderr ** 2))) / mu
            rows.append({"setup": name, "estimator": r.estimator, "spp": spp, "mesh_density": r.mesh_density,
                         "rms_error": err, "rms_stderr": se, "rms_bias": math.sqrt(max(err * err - se * se, 0.0)),
                         "max_error": float(np.max(np.abs(e))) / mu, "within_2se": float(np.mean(z < 2)),
                         "within_3se": float(np.mean(z < 3)), "seconds": r.seconds,
                         "noise_free_supersample": truth.attributes["method_parameters"]["supersample"]})
            print(rows[-1], file=sys.stderr, flush=True)
    return pd.DataFrame(rows)


def plot(df, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    fig, axes = plt.subplots(1, 2, figsize=(11, 5), constrained_layout=True)
    colours = dict(zip(SETUPS, ["tab:blue", "tab:orange", "tab:red", "tab:green"]))
    for name, g in df.groupby("setup", sort=False):
        c = colours.get(name, "k")
        axes[0].loglog(g.spp, g.rms_stderr, "o-", color=c, label=name)
        # A bias of 0 (the error is all noise) has no place on a log axis: a gap, not a point.
        axes[0].loglog(g.spp, np.where(g.rms_bias > 0, g.rms_bias, np.nan), "s--", color=c)
        axes[1].semilogx(g.spp, 100 * g.within_2se, "o-", color=c)
        axes[1].semilogx(g.spp, 100 * g.within_3se, "s--", color=c)
    axes[0].set(xlabel="samples per pixel", ylabel="RMS over pixels / tile mean",
                title="Error on a focusing scene (64^2, peaks 10x the mean)\n"
                      "solid: noise (stated stderr), dashed: bias (unexplained)")
    axes[1].axhline(93.6, color="grey", lw=0.8)
    axes[1].axhline(99.1, color="grey", lw=0.8)
    axes[1].set(xlabel="samples per pixel", ylabel="% of pixels", ylim=(40, 101),
                title="Coverage, solid: within 2 s.e., dashed: within 3\n(grey: the t-law's 93.6% and 99.1%)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    handles = [Line2D([], [], color=colours.get(n, "k"), lw=2) for n in df.setup.unique()]
    fig.legend(handles, list(df.setup.unique()), loc="outside lower center", ncol=2, fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="reports/reference")
    p.add_argument("--quick", action="store_true", help="the first two budgets of each set-up only")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    df = measure(a.quick)
    df.to_csv(out / "convergence.csv", index=False)
    plot(df, out / "convergence.png")
    print(out / "convergence.png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
