"""Progressive rendering: K >= 16 independent passes -> per-pixel mean and standard error.

Two ways to stop:

* a sample budget: ``spp`` samples per pixel in total, split as evenly as
  possible over ``passes`` passes (the first ``spp % passes`` get one more);
* a target relative standard error, either of the pixels (``target_of =
  'pixels'``, the default: the RMS over pixels of the per-pixel standard error
  divided by the tile mean, i.e. the typical pixel's error relative to the mean
  level; a relative error per pixel would be dominated by the darkest pixels of
  a caustic) or of the tile mean (``'tile'``: ``stderr(tile mean) / tile mean``).
  All passes then have the same size (about 2^18 samples, at most ``spp / passes`` per
  pixel): a first round of ``passes``, then as many more as the measured error
  says are needed (error ~ 1/sqrt(passes) for i.i.d. passes, whatever the
  estimator's convergence within a pass), until the target is met or ``spp`` is
  spent.  Equal passes keep the standard error exact even for the photon loop,
  whose stratified passes converge faster than 1/sqrt(samples).

Passes are combined by :class:`caustics.stats.PassAccumulator`.  Pass
``k`` uses seeds hashed from ``(seed, k, launch)`` alone, so a render that is
interrupted and resumed from its checkpoint gives the same numbers as one that
ran through.  Each pass is split into launches below Mitsuba's per-pass limits
(see ``estimators.LAUNCH_CAP``).
"""
from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from caustics.errors import InputError
from caustics.outputs import atomic_path
from caustics.stats import PassAccumulator

MIN_PASSES = 16
TARGET_OF = ("tile", "pixels")


@dataclass
class ProgressiveResult:
    mean: np.ndarray
    stderr: np.ndarray
    passes: int
    pass_spp: list
    samples: int                 # samples per pixel, all passes
    tile_mean: float
    tile_stderr: float
    rel_stderr_tile: float
    rel_stderr_pixels: float
    stopped_by: str              # 'spp' (budget spent as planned), 'target', 'budget' (target not reached)
    seconds: float               # time spent in passes (this run and resumed ones)
    resumed_passes: int = 0
    paired: dict | None = None   # with a paired estimator: its mean/stderr and the paired difference
    extrapolation: dict | None = None  # with a companion mesh: the per-pixel correction and its stderr


def plan_budget(spp: int, passes: int) -> list[int]:
    base, extra = divmod(int(spp), int(passes))
    return [base + (1 if k < extra else 0) for k in range(passes)]


def rel_errors(acc: PassAccumulator, tile: PassAccumulator) -> tuple[float, float]:
    m = float(tile.mean)
    if tile.count < 2 or m == 0:
        return math.inf, math.inf
    return float(tile.stderr) / abs(m), float(np.sqrt(np.mean(acc.stderr ** 2))) / abs(m)


def validate(spp: int, passes: int, target: float | None, target_of: str) -> None:
    if isinstance(spp, bool) or not isinstance(spp, (int, np.integer)) or spp <= 0:
        raise InputError(f"--spp: must be a positive integer, got {spp!r}")
    if isinstance(passes, bool) or not isinstance(passes, (int, np.integer)) or passes < MIN_PASSES:
        raise InputError(f"--passes: must be an integer >= {MIN_PASSES} (independent passes give the error bars), got {passes!r}")
    if spp < passes:
        raise InputError(f"--spp: {spp} is fewer than one sample per pixel in each of the {passes} passes")
    if target is not None:
        if isinstance(target, bool) or not isinstance(target, (int, float)) or not math.isfinite(target) or not 0 < target < 1:
            raise InputError(f"--target-error: must be a relative standard error in (0, 1), got {target!r}")
    if target_of not in TARGET_OF:
        raise InputError(f"--target-of: must be one of {', '.join(TARGET_OF)}, got {target_of!r}")


class _Checkpoint:
    """Finished passes on disk (npz, replaced atomically after every pass)."""

    def __init__(self, path: Path | None, key: str):
        self.path = Path(path) if path else None
        self.key = key

    def load(self):
        if self.path is None or not self.path.is_file():
            return None
        try:
            with np.load(self.path, allow_pickle=False) as z:
                st = {k: z[k] for k in z.files}
            if str(st["key"]) != self.key:
                return None
            return st
        except Exception as e:  # a damaged checkpoint is not data: start over
            print(f"caustics reference: warning: ignoring unreadable checkpoint {self.path} ({type(e).__name__})",
                  file=sys.stderr)
            return None

    def save(self, arrays: dict) -> None:
        if self.path is None:
            return
        with atomic_path(self.path, suffix=".npz") as tmp:
            np.savez(tmp, key=np.array(self.key), **arrays)

    def remove(self) -> None:
        if self.path is not None:
            self.path.unlink(missing_ok=True)


def _pack(prefix: str, acc: PassAccumulator) -> dict:
    if acc.count == 0:
        return {}
    return {f"{prefix}{k}": v for k, v in acc.state().items()}


def _unpack(prefix: str, st: dict) -> PassAccumulator:
    keys = {k[len(prefix):]: v for k, v in st.items() if k.startswith(prefix)}
    return PassAccumulator.from_state(keys) if keys else PassAccumulator()


def render(estimator, spp: int, seed: int = 0, passes: int = MIN_PASSES, target: float | None = None,
           target_of: str = "pixels", checkpoint: Path | None = None, key: str = "", progress: bool = True,
           paired=None, companion=None) -> ProgressiveResult:
    """Run passes of ``estimator`` until the budget or the target is reached.

    ``paired``: a second estimator run with the same seeds in every pass (the
    mesh-density check): its mean and the paired difference are returned too.

    ``companion``: the same estimator on a coarser mesh (``mesh_density`` m_c < m),
    run with the same seeds in every pass.  The mesh error is of second order in
    the vertex spacing, so each pass is extrapolated to the continuous surface
    (Richardson): ``x = x_m + (x_m - x_c) / ((m / m_c)^2 - 1)``.  Extrapolating per
    pass keeps the passes independent, so the standard error covers the
    correction's own noise; the mean correction is returned (``extrapolation``).
    """
    validate(spp, passes, target, target_of)
    ck = _Checkpoint(checkpoint, key)
    st = ck.load()
    if st is not None:
        planned = [int(v) for v in st["planned"]]
        acc, tile = _unpack("a_", st), _unpack("t_", st)
        acc2, diff, tdiff = _unpack("p_", st), _unpack("d_", st), _unpack("e_", st)
        corr = _unpack("c_", st)
        seconds = float(st["seconds"])
        resumed = acc.count
    else:
        if target is None:
            planned = plan_budget(spp, passes)
        else:
            res = estimator.scene.resolution
            size = max(1, min(spp // passes, math.ceil(2**18 / (res * res))))
            planned = [size] * passes
        acc, tile = PassAccumulator(), PassAccumulator()
        acc2, diff, tdiff = PassAccumulator(), PassAccumulator(), PassAccumulator()
        corr = PassAccumulator()
        seconds, resumed = 0.0, 0
    factor = None
    if companion is not None:
        factor = 1.0 / ((estimator.mesh_density / companion.mesh_density) ** 2 - 1.0)

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=sum(planned), initial=sum(planned[:acc.count]), unit="spp", file=sys.stderr,
                   desc=f"reference {estimator.name} {estimator.scene.resolution}^2", dynamic_ncols=True,
                   leave=False)
    stopped_by = "spp"
    try:
        while True:
            while acc.count < len(planned):
                k = acc.count
                n = planned[k]
                t0 = time.perf_counter()
                img = raw = estimator.run_pass(n, seed, k)
                if paired is not None:
                    img2 = paired.run_pass(n, seed, k)
                if companion is not None:
                    c = factor * (img - companion.run_pass(n, seed, k))
                    corr.add(c, n)
                    img = img + c
                seconds += time.perf_counter() - t0
                acc.add(img, n)
                tile.add(np.array(float(img.mean())), n)
                if paired is not None:
                    acc2.add(img2, n)
                    diff.add(raw - img2, n)
                    tdiff.add(np.array(float(raw.mean() - img2.mean())), n)
                ck.save({"planned": np.asarray(planned), "seconds": np.array(seconds),
                         **_pack("a_", acc), **_pack("t_", tile), **_pack("p_", acc2), **_pack("d_", diff),
                         **_pack("e_", tdiff), **_pack("c_", corr)})
                if bar is not None:
                    e_t, e_p = rel_errors(acc, tile)
                    bar.update(n)
                    bar.set_postfix_str(f"pass {k + 1}/{len(planned)}, rel. stderr tile {e_t:.2e} pixels {e_p:.2e}")
            if target is None:
                break
            e_t, e_p = rel_errors(acc, tile)
            e = e_t if target_of == "tile" else e_p
            if e <= target:
                stopped_by = "target"
                break
            size = planned[-1]
            more = min(math.ceil(len(planned) * ((e / target) ** 2 * 1.05 - 1)), (spp - sum(planned)) // size)
            if more < 1:
                stopped_by = "budget"
                break
            planned += [size] * more
            if bar is not None:
                bar.total = sum(planned)
                bar.refresh()
    finally:
        if bar is not None:
            bar.close()
    e_t, e_p = rel_errors(acc, tile)
    out = ProgressiveResult(mean=acc.mean, stderr=acc.stderr, passes=acc.count, pass_spp=list(planned),
                            samples=int(sum(planned)), tile_mean=float(tile.mean), tile_stderr=float(tile.stderr),
                            rel_stderr_tile=e_t, rel_stderr_pixels=e_p, stopped_by=stopped_by, seconds=seconds,
                            resumed_passes=resumed)
    if paired is not None:
        out.paired = {"mean": acc2.mean, "stderr": acc2.stderr, "diff_mean": diff.mean, "diff_stderr": diff.stderr,
                      "tile_diff": float(tdiff.mean), "tile_diff_stderr": float(tdiff.stderr)}
    if companion is not None:
        out.extrapolation = {"correction": corr.mean, "correction_stderr": corr.stderr,
                             "companion_density": int(companion.mesh_density), "factor": factor}
    return out
