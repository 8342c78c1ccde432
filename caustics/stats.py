"""The statistics every comparison in the project uses, in one place.

A Monte Carlo reference is K independent passes (different seeds).  Its mean is
the sample-weighted mean of the passes and its standard error comes from their
spread, so every statistic built on it has K-1 degrees of freedom: with K = 16
the Student-t quantiles are noticeably wider than the normal ones (the
two-sided 99% quantile is 2.95, not 2.58), and a test that used the normal
distribution would reject a correct reference far too often.  Hence:

* :class:`PassAccumulator` -- running per-pixel weighted mean and standard error
  over passes (the estimator behind every ``Y_stderr``);
* :func:`t_quantile`, :func:`welch_dof` -- quantiles and the degrees of freedom
  of a difference of two such estimates (Welch-Satterthwaite);
* :class:`MeanTest` -- one number (a tile mean) against a constant or another
  estimate;
* :class:`PixelTest` -- a map against a reference, pixel by pixel, in the manner
  of Mitsuba 3's rendering regression tests (``mitsuba/python/testing.py``): a
  per-pixel two-sided test, a *stated pass rate* (the fraction of pixels that
  must agree), and a multiple-test correction (Sidak) for the worst pixel.

Each test is a small object: construct it with the data and its tolerances as
named arguments, call :meth:`run` for yes/no, and read ``message`` (and the
per-pixel arrays) to see why.

A test that fails leaves what it saw behind, as Mitsuba's regression tests do, when
``$CAUSTICS_STATS_FAILURES`` (:data:`FAILURE_DIR_ENV`, or the test's ``failure_dir``)
names a folder: a new folder under it per failure (named by ``name``, or by the pytest
test that ran it) with ``numbers.json`` (every number of the verdict and the message)
and, for a :class:`PixelTest` of maps, ``map.exr`` and ``reference.exr`` (``Y`` and
``Y_stderr``), ``z.exr`` (channel ``Y`` the per-pixel t statistic, ``p`` its p-value,
``passed`` 1 or 0) and ``z.png`` (t from -5 to 5, seen from above).  The folder is named
at the end of ``message`` and kept as ``artifacts``.  The test suite sets the variable
to a folder under pytest's temporary directory (``--basetemp``).
"""
from __future__ import annotations

import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats as _st

#: Per-pixel (or per-number) significance level.  1%: with thousands of pixels a
#: few percent of false alarms per pixel are expected anyway; the pass rate
#: below, not this level, decides whether a map agrees.
SIGNIFICANCE_LEVEL = 0.01
#: Fraction of pixels that must pass their own test.  Mitsuba's regression tests
#: use 0.975.  Under the null hypothesis the expected pass rate is
#: ``1 - SIGNIFICANCE_LEVEL = 0.99``; with 1024 independent pixels its standard
#: deviation is 0.003, so 0.975 sits ~5 standard deviations below it (a correct
#: map fails with probability ~1e-6) while a bias of about 2 standard errors in
#: every pixel already fails it.
PIXEL_SUCCESS_RATE = 0.975
#: Family-wise level of the Sidak-corrected check of the worst pixel: the
#: probability that a correct map of n pixels fails it is this, whatever n.
FAMILY_SIGNIFICANCE = 0.01
#: Environment variable naming the folder where failing tests leave their data (unset: nothing is written).
FAILURE_DIR_ENV = "CAUSTICS_STATS_FAILURES"


# ------------------------------------------------------------------ quantiles
def t_quantile(p: float, dof: float) -> float:
    """Quantile ``p`` of Student's t with ``dof`` degrees of freedom (normal for dof = inf)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"quantile level must be in (0, 1), got {p}")
    if dof is None or not np.isfinite(dof):
        return float(_st.norm.ppf(p))
    if dof <= 0:
        raise ValueError(f"degrees of freedom must be > 0, got {dof}")
    return float(_st.t.ppf(p, dof))


def t_two_sided(level: float, dof: float) -> float:
    """Half-width, in standard errors, of the two-sided ``1 - level`` interval."""
    return t_quantile(1.0 - 0.5 * level, dof)


def two_sided_p(t, dof):
    """Two-sided p-value(s) of t statistic(s) with ``dof`` degrees of freedom (arrays broadcast)."""
    t = np.abs(np.asarray(t, dtype=np.float64))
    dof = np.asarray(dof, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        p_t = 2.0 * _st.t.sf(t, np.where(np.isfinite(dof), dof, 1.0))
        p_n = 2.0 * _st.norm.sf(t)
    return np.where(np.isfinite(dof), p_t, p_n)


def welch_dof(se_a, dof_a, se_b, dof_b):
    """Welch-Satterthwaite degrees of freedom of ``a - b`` (standard errors ``se``, each with its dof).

    ``dof = inf`` marks an exact (or normal) term; a term with zero error contributes nothing.
    """
    va = np.asarray(se_a, dtype=np.float64) ** 2
    vb = np.asarray(se_b, dtype=np.float64) ** 2
    da = np.asarray(dof_a, dtype=np.float64)
    db = np.asarray(dof_b, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = np.where(np.isfinite(da) & (va > 0), va * va / da, 0.0)
        tb = np.where(np.isfinite(db) & (vb > 0), vb * vb / db, 0.0)
        den = ta + tb
        dof = np.where(den > 0, (va + vb) ** 2 / np.where(den > 0, den, 1.0), np.inf)
    return dof


def sidak_level(family_level: float, n: int) -> float:
    """Per-test level that keeps the family-wise error at ``family_level`` over ``n`` independent tests."""
    return 1.0 - (1.0 - family_level) ** (1.0 / max(int(n), 1))


# ------------------------------------------------------------------ accumulation
class PassAccumulator:
    """Per-pixel mean and standard error of K independent passes of (possibly) different sizes.

    Pass ``k`` is the average of ``w_k`` i.i.d. samples (``w_k`` = its samples per
    pixel), so ``Var(x_k) = sigma^2 / w_k``.  The minimum-variance unbiased mean is
    ``sum w_k x_k / W`` with ``W = sum w_k``; ``sigma^2`` is estimated without bias
    by ``sum w_k (x_k - mean)^2 / (K - 1)`` and the standard error of the mean is
    ``sqrt(sigma^2 / W)``.  For equal passes this is the familiar
    ``std(x, ddof=1) / sqrt(K)``.  The sums are kept relative to the first pass
    (float64), so a tiny variance around a large mean does not cancel away.
    """

    def __init__(self, shape=None):
        self.shape = shape
        self.count = 0
        self.weights: list[float] = []
        self._shift = None
        self._s1 = None
        self._s2 = None

    def add(self, values, weight: float = 1.0) -> None:
        x = np.asarray(values, dtype=np.float64)
        if weight <= 0:
            raise ValueError("pass weight must be > 0")
        if self._shift is None:
            self.shape = x.shape
            self._shift = x.copy()
            self._s1 = np.zeros_like(x)
            self._s2 = np.zeros_like(x)
        elif x.shape != self.shape:
            raise ValueError(f"pass of shape {x.shape} does not match {self.shape}")
        d = x - self._shift
        self._s1 += weight * d
        self._s2 += weight * d * d
        self.weights.append(float(weight))
        self.count += 1

    @property
    def total_weight(self) -> float:
        return float(sum(self.weights))

    @property
    def dof(self) -> int:
        return self.count - 1

    @property
    def mean(self) -> np.ndarray:
        return self._shift + self._s1 / self.total_weight

    @property
    def stderr(self) -> np.ndarray:
        if self.count < 2:
            return np.full(self.shape, np.inf)
        W = self.total_weight
        ss = np.maximum(self._s2 - self._s1 * self._s1 / W, 0.0)  # sum w (x - mean)^2
        return np.sqrt(ss / (self.count - 1) / W)

    def state(self) -> dict:
        """Arrays for a checkpoint (np.savez)."""
        return {"acc_shift": self._shift, "acc_s1": self._s1, "acc_s2": self._s2,
                "acc_weights": np.asarray(self.weights, dtype=np.float64)}

    @classmethod
    def from_state(cls, st) -> "PassAccumulator":
        a = cls()
        w = [float(v) for v in np.asarray(st["acc_weights"]).ravel()]
        if w:
            a._shift = np.asarray(st["acc_shift"], dtype=np.float64).copy()
            a._s1 = np.asarray(st["acc_s1"], dtype=np.float64).copy()
            a._s2 = np.asarray(st["acc_s2"], dtype=np.float64).copy()
            a.shape = a._shift.shape
        a.weights = w
        a.count = len(w)
        return a


# ------------------------------------------------------------------ tests
@dataclass
class MeanTest:
    """Is an estimate (mean, stderr with ``dof``) consistent with ``reference`` (± its own stderr)?

    Two-sided t-test at ``significance_level``; ``dof`` is K-1 for K passes.  A
    reference of zero error (a closed form) is the mean-vs-constant test.
    ``rel_tolerance``, when given, additionally requires ``|mean/reference - 1|``
    below it: statistical agreement alone is weak when the error bars are wide.
    """
    mean: float
    stderr: float
    dof: float
    reference: float
    reference_stderr: float = 0.0
    reference_dof: float = math.inf
    significance_level: float = SIGNIFICANCE_LEVEL
    rel_tolerance: float | None = None
    name: str = ""                         # names the failure folder (default: the running test)
    failure_dir: str | Path | None = None  # where a failure is kept (default: $CAUSTICS_STATS_FAILURES)
    t: float = field(init=False, default=float("nan"))
    p_value: float = field(init=False, default=float("nan"))
    message: str = field(init=False, default="")
    artifacts: Path | None = field(init=False, default=None)

    def run(self) -> bool:
        se = math.hypot(self.stderr, self.reference_stderr)
        diff = self.mean - self.reference
        dof = float(welch_dof(self.stderr, self.dof, self.reference_stderr, self.reference_dof))
        if se == 0:
            self.t = 0.0 if diff == 0 else math.copysign(math.inf, diff)
        else:
            self.t = diff / se
        self.p_value = float(two_sided_p(self.t, dof))
        ok = self.p_value > self.significance_level
        rel = diff / self.reference if self.reference else math.inf
        if self.rel_tolerance is not None:
            ok = ok and abs(rel) <= self.rel_tolerance
        self.message = (f"mean {self.mean:.7g} vs {self.reference:.7g}: difference {diff:+.3g} "
                        f"({rel:+.3%}), {self.t:+.2f} standard errors (dof {dof:.1f}), p = {self.p_value:.3g}"
                        + (f", tolerance {self.rel_tolerance:.3%}" if self.rel_tolerance is not None else "")
                        + (" -> agree" if ok else " -> DISAGREE"))
        if not ok:
            _keep_failure(self, {"test": "MeanTest", "passed": False, "mean": self.mean, "stderr": self.stderr,
                                 "dof": self.dof, "reference": self.reference,
                                 "reference_stderr": self.reference_stderr, "reference_dof": self.reference_dof,
                                 "welch_dof": dof, "difference": diff, "relative_difference": rel, "t": self.t,
                                 "p_value": self.p_value, "significance_level": self.significance_level,
                                 "rel_tolerance": self.rel_tolerance, "message": self.message}, {})
        return ok


@dataclass
class PixelTest:
    """A map against a reference, pixel by pixel (after Mitsuba's ``RenderingRegressionTest``).

    Per pixel: Welch's t statistic ``(a - b) / sqrt(se_a^2 + se_b^2 + floor^2)``
    with Welch-Satterthwaite degrees of freedom (``dof_b = inf`` and ``se_b = 0``
    for a constant or noise-free reference) and its two-sided p-value.  The map
    agrees when

    1. at least ``pixel_success_rate`` of the pixels have ``p > significance_level``
       (the stated pass rate; see :data:`PIXEL_SUCCESS_RATE` for why 0.975), and
    2. with ``check_worst`` on, even the worst pixel has ``p`` above the
       Sidak-corrected level ``1 - (1 - family_significance)^(1/n)``: one badly wrong
       pixel is not hidden by thousands of good ones.

    ``stderr_floor`` (absolute, default 0) is added in quadrature: a pixel whose K
    passes all received the same photons has an estimated error of zero, and a
    floor of a small fraction of the mean keeps such pixels from failing on
    float rounding alone.  Pixels where both errors are zero and the values equal
    pass.
    """
    a: np.ndarray
    se_a: np.ndarray
    dof_a: float
    b: np.ndarray | float
    se_b: np.ndarray | float = 0.0
    dof_b: float = math.inf
    significance_level: float = SIGNIFICANCE_LEVEL
    pixel_success_rate: float = PIXEL_SUCCESS_RATE
    family_significance: float = FAMILY_SIGNIFICANCE
    check_worst: bool = True
    stderr_floor: float = 0.0
    name: str = ""                         # names the failure folder (default: the running test)
    failure_dir: str | Path | None = None  # where a failure is kept (default: $CAUSTICS_STATS_FAILURES)
    t: np.ndarray = field(init=False, default=None)
    p_values: np.ndarray = field(init=False, default=None)
    pass_rate: float = field(init=False, default=float("nan"))
    min_p: float = field(init=False, default=float("nan"))
    sidak: float = field(init=False, default=float("nan"))
    message: str = field(init=False, default="")
    artifacts: Path | None = field(init=False, default=None)

    def run(self) -> bool:
        a = np.asarray(self.a, dtype=np.float64)
        b = np.broadcast_to(np.asarray(self.b, dtype=np.float64), a.shape)
        sa = np.broadcast_to(np.asarray(self.se_a, dtype=np.float64), a.shape)
        sb = np.broadcast_to(np.asarray(self.se_b, dtype=np.float64), a.shape)
        se = np.sqrt(sa * sa + sb * sb + self.stderr_floor ** 2)
        dof = welch_dof(sa, self.dof_a, sb, self.dof_b)
        d = a - b
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(se > 0, d / np.where(se > 0, se, 1.0), np.where(d == 0, 0.0, np.inf))
        self.t = t
        self.p_values = two_sided_p(t, dof)
        n = a.size
        passed = self.p_values > self.significance_level
        self.pass_rate = float(np.count_nonzero(passed)) / n
        self.min_p = float(self.p_values.min())
        self.sidak = sidak_level(self.family_significance, n)
        ok_rate = self.pass_rate >= self.pixel_success_rate
        ok_worst = (not self.check_worst) or self.min_p > self.sidak
        worst = np.unravel_index(int(np.argmin(self.p_values)), a.shape)
        self.message = (f"{self.pass_rate:.2%} of {n} pixels pass at p > {self.significance_level:g} "
                        f"(need {self.pixel_success_rate:.1%}, expected {1 - self.significance_level:.0%} "
                        f"if they agree); worst pixel {tuple(int(v) for v in worst)}: t = {float(t[worst]):+.2f}, "
                        f"p = {self.min_p:.3g} vs Sidak level {self.sidak:.3g}"
                        + ("" if self.check_worst else " (not checked)")
                        + (" -> agree" if ok_rate and ok_worst else " -> DISAGREE"))
        if not (ok_rate and ok_worst):
            numbers = {"test": "PixelTest", "passed": False, "pixels": n, "shape": list(a.shape),
                       "pass_rate": self.pass_rate, "pixel_success_rate": self.pixel_success_rate,
                       "significance_level": self.significance_level, "min_p": self.min_p, "sidak_level": self.sidak,
                       "family_significance": self.family_significance, "check_worst": self.check_worst,
                       "worst_pixel": [int(v) for v in worst], "worst_t": float(t[worst]),
                       "dof_a": self.dof_a, "dof_b": self.dof_b, "stderr_floor": self.stderr_floor,
                       "pixels_failed": int(n - np.count_nonzero(passed)), "message": self.message}
            _keep_failure(self, numbers, {"map": (a, sa), "reference": (b, sb),
                                          "z": (t, self.p_values, passed.astype(np.float64))})
        return bool(ok_rate and ok_worst)


# ------------------------------------------------------------------ what a failure leaves behind
def _failure_label(test) -> str:
    if test.name:
        label = test.name
    else:
        current = os.environ.get("PYTEST_CURRENT_TEST", "")
        label = current.rsplit(" ", 1)[0].split("/")[-1] if current else type(test).__name__
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "-", label).strip("-")[:120] or type(test).__name__


def _keep_failure(test, numbers: dict, arrays: dict) -> None:
    """Write a failed test's numbers and maps into a new folder under its failure folder (if one is set)."""
    base = test.failure_dir if test.failure_dir is not None else os.environ.get(FAILURE_DIR_ENV)
    if not base:
        return
    import tempfile
    try:
        Path(base).mkdir(parents=True, exist_ok=True)
        folder = Path(tempfile.mkdtemp(prefix=_failure_label(test) + "-", dir=base))
        (folder / "numbers.json").write_text(json.dumps(numbers, indent=2, default=float) + "\n")
        if arrays and np.ndim(arrays["map"][0]) == 2:
            _write_maps(folder, arrays)
        elif arrays:
            np.savez(folder / "arrays.npz", **{f"{k}_{i}": v for k, vs in arrays.items() for i, v in enumerate(vs)})
    except OSError as e:
        test.message += f" (could not keep the failure's data under {base}: {e})"
        return
    test.artifacts = folder
    test.message += f"; its maps, z-image and numbers: {folder}"


def _write_maps(folder: Path, arrays: dict) -> None:
    from .exr import write_exr
    m, se_m = arrays["map"]
    r, se_r = arrays["reference"]
    t, p, passed = arrays["z"]
    write_exr(folder / "map.exr", {"Y": m, "Y_stderr": se_m})
    write_exr(folder / "reference.exr", {"Y": r, "Y_stderr": se_r})
    # EXR holds +-inf (a pixel whose errors are both zero and whose values differ); the PNG clips.
    write_exr(folder / "z.exr", {"Y": t, "p": p, "passed": passed})
    import matplotlib.image
    matplotlib.image.imsave(folder / "z.png", np.clip(np.nan_to_num(t, nan=0.0), -5, 5)[::-1, :],
                            cmap="RdBu_r", vmin=-5, vmax=5, format="png")
