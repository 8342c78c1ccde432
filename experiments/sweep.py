"""Sweep files (TOML) -> a resolved :class:`Sweep` -> a list of :class:`Cell`.

A sweep file::

    [sweep]
    name = "default"
    repeats = 5                 # timed frames per cell (one warm-up frame is dropped)
    memory_budget = "4GiB"
    # cross_cells = true        # every explicit cell under every combination of the axes
    # one_radius_unwindowed = true   # scatter, mesh-warp (R has no effect) at the first R of a case only

    [scene]                     # the base scene: exactly a scene file's tables
    surface = { size = 1.0, resolution = 64, depth = 0.25, ior = 1.333 }
    surface.waves = [{ amplitude = 0.002, cycles = [1, 0] }]
    light = { zenith = 0.0 }

    [reference]                 # what every cell is compared with
    estimator = "photon"        # photon | ptracer (Mitsuba) | stratified (noise-free)
    spp = 256                   # Mitsuba: samples (photons) per pixel over all passes
    seed = 0
    supersample = 8             # stratified: sub-beams per texel edge; also the bright/dark mask source
    # target_error = 0.01, mesh_density = 256, passes = 16

    [axes]                      # full factorial over these (values are lists)
    radius = [0, 1, 2, 4, 8]
    frequency = [1, 2, 4]

    [[cells]]                   # or/also: explicit cells, each merged over the axes' first values

Axis names: ``radius`` (int or "auto"), ``weight``, ``method``, ``energy_fraction`` (method side,
defaults :data:`caustics.methods.DEFAULTS`); the options of the sweep's methods by field name
(their ``Options`` dataclass: mesh-warp's ``mesh_grid``, ``fold``, ``mesh_surface``, ``coverage``,
``max_gain``), each reaching the cells of the methods that have it and ignored by the others;
``method`` takes registered names, installed packages' entry points and ``package.module:Class``;
``resolution``, ``depth``, ``ior``, ``size``, ``time``, ``zenith``, ``azimuth`` (scene fields); ``frequency`` (an integer factor multiplying every
base wave's ``cycles``: with one base wave of cycles [1, 0] it is the cycles per
tile), ``amplitude`` (the first wave's amplitude, the others keep their ratio to
it), ``spectrum_seed`` and ``rms_height`` (for a ``spectrum`` base surface); and
any dotted path into the scene such as ``surface.waves.1.amplitude``.

Animation (an axis or a cell's keys): ``frames = N`` turns a cell into a sequence of
``N`` cells, ``frame = 0 .. N-1``, frame ``k`` at ``time = time + k / fps``;
``fps`` (default 30) is the frame rate.  ``period_frames = P`` scales the tile (size,
depth and every amplitude by one factor, so the caustic in pixels is unchanged)
until the waves' period under the dispersion relation is exactly ``P`` frames: every
wave must then share one ``|cycles|`` (one frequency), the motion repeats every ``P``
frames, and frames ``k`` and ``k + P`` share one reference (references are keyed by
the surface at that instant: each wave's phase at ``time``, not ``time`` itself).
"""
from __future__ import annotations

import copy
import functools
import hashlib
import itertools
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from caustics.errors import InputError, load_toml
from caustics.methods import DEFAULTS, resolve_method
from caustics.methods.options import build_options, format_bytes, option_fields
from caustics.scene import Scene, SceneError, scene_from_dict

METHOD_AXES = {"radius", "weight", "method", "energy_fraction"}   # and the options of the sweep's methods
SCENE_AXES = {"resolution": ("surface", "resolution"), "depth": ("surface", "depth"), "ior": ("surface", "ior"),
              "size": ("surface", "size"), "time": ("surface", "time"),
              "zenith": ("light", "zenith"), "azimuth": ("light", "azimuth"),
              "spectrum_seed": ("surface", "spectrum", "seed"), "rms_height": ("surface", "spectrum", "rms_height")}
DERIVED_AXES = {"frequency", "amplitude"}
ANIMATION_AXES = {"frames", "frame", "fps", "period_frames"}   # see the module docstring
DEFAULT_FPS = 30.0
MAX_FRAMES = 4096
REFERENCE_KEYS = {"estimator", "spp", "seed", "supersample", "target_error", "mesh_density", "passes", "variant"}
ESTIMATORS = ("photon", "ptracer", "stratified")
MAX_SUPERSAMPLE = 64      # sub-beams per texel edge of the noise-free reference (its cost grows as s^2)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_axis_value(name: str, v) -> None:
    """One method-side or derived axis value (scene fields are checked by the scene itself)."""
    from caustics.methods import resolve_method
    where = f"axis '{name}' = {v!r}"
    if name == "method":
        try:
            resolve_method(v)
        except InputError as e:
            raise InputError(f"{where}: {e}") from None
    elif name == "radius":
        if not (v == "auto" or (_is_int(v) and v >= 0)):
            raise InputError(f"{where}: expected an integer >= 0 or \"auto\"")
    elif name == "weight":
        if v not in ("physical", "unit"):
            raise InputError(f"{where}: expected \"physical\" or \"unit\"")
    elif name == "energy_fraction":
        if not (_is_number(v) and 0 < v <= 1):
            raise InputError(f"{where}: expected a number in (0, 1]")
    elif name == "frequency":
        if not (_is_int(v) and v != 0):
            raise InputError(f"{where}: expected a non-zero integer (a factor on every base wave's cycles)")
    elif name == "amplitude":
        if not _is_number(v):
            raise InputError(f"{where}: expected a finite number (metres)")
    elif name == "frames":
        if not (_is_int(v) and 1 <= v <= MAX_FRAMES):
            raise InputError(f"{where}: expected an integer number of frames in [1, {MAX_FRAMES}]")
    elif name in ("frame", "period_frames"):
        if not (_is_int(v) and v >= (0 if name == "frame" else 2)):
            raise InputError(f"{where}: expected an integer >= {0 if name == 'frame' else 2}")
    elif name == "fps":
        if not (_is_number(v) and v > 0):
            raise InputError(f"{where}: expected a frame rate > 0 (frames per second)")


def _check_reference(spec: "ReferenceSpec") -> None:
    """Every field of [reference], by type and range, before any cell runs."""
    if spec.estimator not in ESTIMATORS:
        raise InputError(f"reference.estimator: expected one of {ESTIMATORS}, got {spec.estimator!r}")
    for key in ("spp", "seed", "supersample", "passes"):
        if not _is_int(getattr(spec, key)):
            raise InputError(f"reference.{key}: expected an integer, got {getattr(spec, key)!r}")
    if spec.seed < 0:
        raise InputError(f"reference.seed: must be >= 0, got {spec.seed}")
    if not 1 <= spec.supersample <= MAX_SUPERSAMPLE:
        raise InputError(f"reference.supersample: must be in [1, {MAX_SUPERSAMPLE}] sub-beams per texel edge, "
                         f"got {spec.supersample}")
    if spec.spp <= 0:
        raise InputError(f"reference.spp: must be > 0, got {spec.spp}")
    if spec.target_error is not None and not _is_number(spec.target_error):
        raise InputError(f"reference.target_error: expected a number, got {spec.target_error!r}")
    if spec.mesh_density is not None and not (_is_int(spec.mesh_density) and 2 <= spec.mesh_density <= 16384):
        raise InputError(f"reference.mesh_density: expected an integer in [2, 16384], got {spec.mesh_density!r}")
    if spec.variant is not None:
        from reference.variants import ALLOWED
        if spec.variant not in ALLOWED:
            raise InputError(f"reference.variant: unknown {spec.variant!r} (known: {', '.join(ALLOWED)})")
    if spec.estimator != "stratified":
        from reference.progressive import validate
        try:
            validate(spec.spp, spec.passes, spec.target_error, "pixels")
        except InputError as e:
            raise InputError(f"reference ({spec.estimator}): {str(e).replace('--', '')}")


def _check_name(name) -> str:
    """The run's name is a folder under runs/: one plain path component."""
    if (not isinstance(name, str) or not name.strip() or name in (".", "..") or "/" in name or "\\" in name
            or "\0" in name):
        raise InputError(f"sweep.name: {name!r} must be a plain folder name (no '/', not '.' or '..'): "
                         "the run folder is runs/<name>")
    return name


@dataclass(frozen=True)
class ReferenceSpec:
    estimator: str = "stratified"
    spp: int = 256
    seed: int = 0
    supersample: int = 8
    target_error: float | None = None
    mesh_density: int | None = None
    passes: int = 16
    variant: str | None = None

    def to_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if v is not None}


@dataclass
class Cell:
    cell_id: str
    values: dict            # axis -> value, as in the sweep
    scene: Scene
    method: str
    radius: object          # int or "auto"
    weight: str
    energy_fraction: float
    options: dict = field(default_factory=dict)   # the method's own options set by the cell's axes (render() keywords)

    def reference_key(self, ref: ReferenceSpec) -> str:
        """Cells that differ only in method parameters share a reference, and so do the frames of
        an animation whose surfaces coincide (periodic motion: frame k and frame k + period)."""
        h = hashlib.sha256((surface_identity(self.scene) + json.dumps(ref.to_dict(), sort_keys=True)).encode())
        return h.hexdigest()[:16]


PHASE_DIGITS = 9   # radians: two instants whose phases agree to this are one surface (a miss only costs a rebuild)


def surface_identity(scene: Scene) -> str:
    """The identity of the surface at the scene's instant: an animated scene (``time != 0``) as the
    scene at time 0 with each wave's phase advanced to ``phase - omega * time`` (mod 2 pi, rounded to
    :data:`PHASE_DIGITS`), so two instants a whole number of periods apart have one identity.
    Scenes at time 0 keep their own identity."""
    if scene.time == 0 or not scene.waves:
        return scene.identity()
    from caustics.scene import Wave
    two_pi = 2 * math.pi
    waves = []
    for w in scene.waves:
        ph = round((w.phase - scene.wave_omega(w) * scene.time) % two_pi, PHASE_DIGITS)
        waves.append(Wave(w.amplitude, w.cycles, 0.0 if ph >= round(two_pi, PHASE_DIGITS) else ph))
    return scene.with_(time=0.0, waves=tuple(waves)).identity()


@dataclass
class Sweep:
    name: str
    base_scene: dict
    reference: ReferenceSpec
    axes: dict
    cells: list = field(default_factory=list)   # explicit cells
    repeats: int = 5
    memory_budget: str = format_bytes(DEFAULTS.memory_budget)
    cross_cells: bool = False
    one_radius_unwindowed: bool = False   # methods R does not affect run at the first R of a case only
    source: str = ""

    def to_dict(self) -> dict:
        meta = {"name": self.name, "repeats": self.repeats, "memory_budget": self.memory_budget,
                "cross_cells": self.cross_cells}
        if self.one_radius_unwindowed:
            meta["one_radius_unwindowed"] = True
        return {"sweep": meta,
                "scene": self.base_scene, "reference": self.reference.to_dict(), "axes": self.axes,
                "cells": self.cells}

    def expand(self) -> list[Cell]:
        """Full factorial over ``axes`` plus the explicit ``cells`` (or, with ``cross_cells``,
        every explicit cell crossed with the factorial), in a stable order."""
        names = list(self.axes)
        combos = [dict(zip(names, combo)) for combo in itertools.product(*(self.axes[n] for n in names))]
        assignments = []
        if self.cross_cells:
            # Every explicit cell under every combination of the axes (e.g. each stress case x each method).
            assignments = [{**a, **c} for c in self.cells for a in combos]
        else:
            assignments = list(combos) if names else []
            first = {n: self.axes[n][0] for n in names}
            assignments += [{**first, **c} for c in self.cells]
        if not assignments:
            assignments = [{}]
        # An animated cell (``frames = N``) is N cells, frame 0 .. N-1, in order.
        for a in assignments:
            if "frames" in a:
                check_axis_value("frames", a["frames"])
        assignments = [{**a, "frame": k} if "frames" in a else a
                       for a in assignments for k in range(int(a.get("frames", 1)) if "frames" in a else 1)]
        out, seen = [], set()
        for a in assignments:
            cell = self.make_cell(a)
            if self.one_radius_unwindowed and not resolve_method(cell.method).uses_radius:
                # The same case at another R is the same map: keep the first R only.
                same = json.dumps({k: v for k, v in a.items() if k != "radius"}, sort_keys=True, default=str)
                if same in seen:
                    continue
                seen.add(same)
            if cell.cell_id not in seen:
                seen.add(cell.cell_id)
                out.append(cell)
        return out

    def methods(self) -> list[str]:
        """Every method the sweep names (the axis and the cells), or the default one."""
        return sweep_methods(self.axes, self.cells)

    @functools.cached_property
    def option_axes(self) -> set[str]:
        """The axes the sweep's methods' options add (each method's ``Options`` fields)."""
        return method_option_axes(self.methods())

    def make_cell(self, values: dict) -> Cell:
        scene_dict = copy.deepcopy(self.base_scene)
        method, radius, weight, frac = DEFAULTS.method, DEFAULTS.radius, DEFAULTS.weight, DEFAULTS.energy_fraction
        options = {}
        animation = {}
        option_axes = self.option_axes
        if "method" in values:
            check_axis_value("method", values["method"])
        own = {f.name for f in option_fields(resolve_method(values.get("method", method)).Options)}
        for name, v in values.items():
            check_axis_value(name, v)
            if name in ANIMATION_AXES:
                animation[name] = v
            elif name == "method":
                method = v
            elif name == "radius":
                radius = v
            elif name == "weight":
                weight = v
            elif name == "energy_fraction":
                frac = float(v)
            elif name in option_axes:
                if name in own:     # else another method's option: not this cell's
                    options[name] = v
            elif name in SCENE_AXES:
                _set_path(scene_dict, SCENE_AXES[name], v)
            elif name == "frequency":
                for w in scene_dict["surface"].get("waves", []):
                    if isinstance(w, dict) and isinstance(w.get("cycles"), list):
                        w["cycles"] = [c * v if _is_int(c) else c for c in w["cycles"]]
            elif name == "amplitude":
                waves = scene_dict["surface"].get("waves", [])
                if not waves:
                    raise InputError("axis 'amplitude' needs base waves in [scene]")
                amps = [w.get("amplitude") if isinstance(w, dict) else None for w in waves]
                if not all(_is_number(a) for a in amps):
                    raise InputError("axis 'amplitude': every base wave in [scene] needs a numeric amplitude")
                a0 = float(amps[0])
                for w in waves:
                    w["amplitude"] = float(v) * (float(w["amplitude"]) / a0 if a0 else 1.0)
            elif "." in name:
                _set_path(scene_dict, tuple(int(p) if p.isdigit() else p for p in name.split(".")), v, name)
            else:
                raise InputError(f"axes: unknown axis '{name}'")
        if animation:
            _animate(scene_dict, animation, values)
        if options:
            try:
                build_options(resolve_method(method).Options, options, label=lambda k: f"axis '{k}' = {options[k]!r}")
            except InputError as e:
                raise InputError(f"cell {values}: {e}")
        try:
            scene = scene_from_dict(scene_dict)
        except SceneError as e:
            raise InputError(f"cell {values}: {e}")
        ident = json.dumps({"values": values, "scene": scene.identity()}, sort_keys=True, default=str)
        cell_id = hashlib.sha256(ident.encode()).hexdigest()[:12]
        return Cell(cell_id, dict(values), scene, method, radius, weight, frac, options)


def sweep_methods(axes: dict, cells: list) -> list[str]:
    """The methods a sweep names, in order, each once (the default method where it names none)."""
    named = list(axes.get("method", [])) + [c["method"] for c in cells if isinstance(c, dict) and "method" in c]
    for m in named:
        check_axis_value("method", m)
    return [m for i, m in enumerate(named) if m not in named[:i]] or [DEFAULTS.method]


def method_option_axes(methods) -> set[str]:
    """The option names of these methods (each method's ``Options`` fields): the axes they add."""
    return {f.name for m in methods for f in option_fields(resolve_method(m).Options)}


def _animate(scene_dict: dict, animation: dict, values: dict) -> None:
    """Frame ``frame`` of an animation at ``fps``: its time, after scaling the tile for ``period_frames``."""
    if "frame" in animation and "frames" in animation and animation["frame"] >= animation["frames"]:
        raise InputError(f"cell {values}: frame {animation['frame']} is beyond frames = {animation['frames']}")
    fps = float(animation.get("fps", DEFAULT_FPS))
    surf = scene_dict.setdefault("surface", {})
    if "period_frames" in animation:
        waves = surf.get("waves")
        if not isinstance(waves, list) or not waves or "heightmap" in surf:
            raise InputError(f"cell {values}: 'period_frames' needs waves in the scene (not a height map or a "
                             "spectrum)")
        try:
            scene = scene_from_dict(copy.deepcopy(scene_dict))
        except SceneError as e:
            raise InputError(f"cell {values}: {e}")
        ks = {round(math.hypot(*w.cycles), 9) for w in scene.waves}
        if len(ks) != 1:
            raise InputError(f"cell {values}: 'period_frames' needs every wave at one |cycles| (one frequency, "
                             f"so the motion repeats); the waves have |cycles| {sorted(ks)}")
        # omega = sqrt(g k tanh(k d)) with k d fixed under a common scale s: omega ~ s^(-1/2).
        period = 2 * math.pi / scene.wave_omega(scene.waves[0])
        scale = (animation["period_frames"] / fps / period) ** 2
        surf["size"] = scene.size * scale
        surf["depth"] = scene.depth * scale
        for w in waves:
            w["amplitude"] = float(w["amplitude"]) * scale
    if "frame" in animation:
        base = surf.get("time", 0.0)
        surf["time"] = (float(base) if _is_number(base) else base) + animation["frame"] / fps


def _set_path(d: dict, path: tuple, value, axis: str | None = None):
    """Set ``d[path...] = value``; a path through a missing wave or a non-table is InputError."""
    cur = d
    done = []
    for p in path:
        where = ".".join(str(x) for x in done) or "the scene"
        last = len(done) == len(path) - 1
        if isinstance(p, int):
            if not isinstance(cur, list):
                raise InputError(f"axis '{axis or '.'.join(map(str, path))}': '{where}' is not an array, "
                                 f"cannot index it with {p}")
            if not p < len(cur):
                raise InputError(f"axis '{axis or '.'.join(map(str, path))}': the base scene has {len(cur)} "
                                 f"entr{'y' if len(cur) == 1 else 'ies'} in '{where}' (indices 0..{len(cur) - 1}), "
                                 f"not {p}")
        elif not isinstance(cur, dict):
            raise InputError(f"axis '{axis or '.'.join(map(str, path))}': '{where}' is not a table")
        if last:
            cur[p] = value
            return
        cur = cur[p] if isinstance(p, int) else cur.setdefault(p, {})
        done.append(p)


def preset_path(name: str) -> Path:
    return Path(str(resources.files("experiments").joinpath("presets", f"{name}.toml")))


def preset_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("experiments").joinpath("presets").iterdir()
                  if p.name.endswith(".toml"))


def load_sweep(spec: str | Path) -> Sweep:
    """A preset name (``experiments/presets/NAME.toml``) or a sweep file path."""
    path = Path(spec)
    if not path.suffix and not path.exists():
        path = preset_path(str(spec))
        if not path.exists():
            raise InputError(f"sweep: no preset '{spec}' (presets: {', '.join(preset_names())}) and no such file")
    d = load_toml(path, "sweep file")
    return sweep_from_dict(d, source=str(path))


def sweep_from_dict(d: dict, source: str = "") -> Sweep:
    extra = set(d) - {"sweep", "scene", "reference", "axes", "cells"}
    if extra:
        raise InputError(f"sweep: unknown table '{sorted(extra)[0]}'")
    meta = d.get("sweep", {})
    if not isinstance(meta, dict):
        raise InputError("sweep: expected a table [sweep]")
    bad = set(meta) - {"name", "repeats", "memory_budget", "cross_cells", "one_radius_unwindowed"}
    if bad:
        raise InputError(f"sweep: unknown field '{sorted(bad)[0]}'")
    if "scene" not in d:
        raise InputError("sweep: missing table [scene] (the base scene)")
    ref = d.get("reference", {})
    if not isinstance(ref, dict):
        raise InputError("reference: expected a table [reference]")
    bad = set(ref) - REFERENCE_KEYS
    if bad:
        raise InputError(f"reference: unknown field '{sorted(bad)[0]}'")
    spec = ReferenceSpec(**ref)
    _check_reference(spec)
    if not isinstance(d["scene"], dict):
        raise InputError("scene: expected a table [scene]")
    axes = d.get("axes", {})
    if not isinstance(axes, dict):
        raise InputError("axes: expected a table [axes]")
    for k, v in axes.items():
        if not isinstance(v, list) or not v:
            raise InputError(f"axes.{k}: expected a non-empty list of values")
    cells = d.get("cells", [])
    if not isinstance(cells, list) or not all(isinstance(c, dict) for c in cells):
        raise InputError("cells: expected an array of tables [[cells]]")
    known = METHOD_AXES | set(SCENE_AXES) | DERIVED_AXES | ANIMATION_AXES | method_option_axes(sweep_methods(axes, cells))
    for k in axes:
        if k not in known and "." not in k:
            raise InputError(f"axes: unknown axis '{k}'")
    for i, c in enumerate(cells):
        for k in c:
            if k not in known and "." not in k:
                raise InputError(f"cells[{i}]: unknown axis '{k}'")
    from caustics.render_cli import parse_bytes
    memory_budget = meta.get("memory_budget", format_bytes(DEFAULTS.memory_budget))
    parse_bytes(memory_budget, "sweep.memory_budget")
    cross = meta.get("cross_cells", False)
    if not isinstance(cross, bool):
        raise InputError(f"sweep.cross_cells: expected true or false, got {cross!r}")
    once = meta.get("one_radius_unwindowed", False)
    if not isinstance(once, bool):
        raise InputError(f"sweep.one_radius_unwindowed: expected true or false, got {once!r}")
    repeats = meta.get("repeats", 5)
    if not _is_int(repeats) or repeats < 1:
        raise InputError(f"sweep.repeats: must be an integer >= 1, got {repeats!r}")
    sw = Sweep(name=_check_name(meta.get("name", Path(source).stem or "sweep")), base_scene=d["scene"],
               reference=spec, axes=axes, cells=cells, repeats=repeats, memory_budget=memory_budget,
               cross_cells=cross, one_radius_unwindowed=once, source=source)
    sw.expand()  # validates every cell's scene now, before any work starts
    return sw
