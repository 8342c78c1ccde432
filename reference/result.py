"""The one result type of every reference estimator: Mitsuba's (photon, ptracer) and the noise-free one."""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class ReferenceResult:
    """A reference caustic map and what is known about its error.

    A Monte Carlo reference (``photon``, ``ptracer``) has ``stderr``, its standard error
    from the spread of ``passes`` independent passes (``dof = passes - 1``).  The
    noise-free reference (``stratified``) has no noise (``stderr`` None, ``dof`` inf, as
    :mod:`caustics.stats` marks an exact term) but a discretisation error: ``error``, a
    per-pixel bound where it was refined until converged, ``converged`` whether it met
    its tolerance, and ``flags``, the model-validity checks
    (:class:`reference.stratified.ValidityFlags`).
    """
    mean: np.ndarray              # [i, j] float64 (i = y index, row 0 at y = 0), units of E_perp
    stderr: np.ndarray | None     # [i, j] Monte Carlo standard error of mean (None: noise-free)
    attributes: dict              # EXR header attributes (str -> str, or JSON-able values)
    estimator: str
    samples: int = 0              # samples (photons) per pixel over all passes; noise-free: sub-beams per texel
    passes: int = 0               # independent passes (0: noise-free)
    seed: int = 0
    variant: str = ""             # Mitsuba variant ("" for the noise-free estimator)
    mesh_density: int = 0         # water-mesh vertices per tile edge (0: the continuous surface)
    from_cache: bool = False
    path: Path | None = None      # the cache file, if stored
    seconds: float = 0.0          # render time (0 when read from the cache)
    bias: dict | None = None      # discretisation-bias estimate, when computed
    error: np.ndarray | None = None   # noise-free: per-pixel bound of |mean - converged value|
    converged: bool | None = None     # noise-free: whether the refinement met its tolerance
    flags: object | None = None       # noise-free: ValidityFlags of the model checks

    @property
    def dof(self) -> float:
        """Degrees of freedom of ``stderr`` (passes - 1; inf for a noise-free map)."""
        return math.inf if self.stderr is None else self.passes - 1

    @property
    def valid(self) -> bool | None:
        """Whether the scene lies inside the model (noise-free references check it; None: not checked)."""
        return None if self.flags is None else self.flags.valid

    @property
    def tile_mean(self) -> float:
        return float(self.attributes.get("tile_mean", np.mean(self.mean)))

    @property
    def tile_stderr(self) -> float:
        return float(self.attributes["tile_stderr"])

    def channels(self) -> dict:
        """The map's EXR channels: ``Y``, and ``Y_stderr`` and ``Y_error`` where they are known."""
        out = {"Y": self.mean}
        if self.stderr is not None:
            out["Y_stderr"] = self.stderr
        if self.error is not None:
            out["Y_error"] = self.error
        return out

    def write(self, path) -> None:
        """Write as ``caustics reference`` does: the channels above and the header."""
        from caustics.exr import write_exr
        write_exr(path, self.channels(), self.attributes)
