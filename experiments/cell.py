"""One unit of a sweep's work, as an engine runs it: a cell's reference, or the cell itself.

Both take ``(sweep_dict, values, run_dir)``, plain data an engine can send to another
process, and write only into the run folder (:mod:`experiments.run_folder`):

* :func:`build_reference` renders (or takes from the cache) the reference of one
  cell's scene, and for a Mitsuba reference its noise-free check;
* :func:`run_cell` renders the cell's method, compares it with the reference and
  writes its map and then its row (:mod:`experiments.rows`).  A cell that fails is
  recorded as a failed row; it never raises.

The ``*_job`` forms take the three arguments as one tuple (an engine's ``map``).
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from caustics.outputs import atomic_write_text

from . import rows
from .run_folder import (RUN_DIGEST, channels_digest, map_path, mask_path, reference_info_path, reference_intact,
                         reference_path, row_path)
from .sweep import Sweep, sweep_from_dict

_SWEEPS: dict = {}


def sweep_of(sweep_dict: dict) -> Sweep:
    """The sweep a cell belongs to, parsed once per process (parsing checks every cell, and a cell
    of a long animated sweep would otherwise re-check all of them)."""
    key = json.dumps(sweep_dict, sort_keys=True, default=str)
    sw = _SWEEPS.get(key)
    if sw is None:
        if len(_SWEEPS) > 8:
            _SWEEPS.clear()
        sw = _SWEEPS[key] = sweep_from_dict(sweep_dict)
    return sw


def build_reference(sweep_dict: dict, values: dict, run_dir: str) -> dict:
    """Render (or fetch from the cache) the reference of one cell's scene into the run folder."""
    from caustics.exr import write_exr
    from caustics.provenance import scene_attributes
    from .references import noise_free_reference, reference_for

    sweep = sweep_of(sweep_dict)
    cell = sweep.make_cell(values)
    run_dir = Path(run_dir)
    key = cell.reference_key(sweep.reference)
    t0 = time.perf_counter()
    out = reference_path(run_dir, key)
    if not reference_intact(out):
        ref = reference_for(cell.scene, sweep.reference)
        chans = ref.channels()
        write_exr(out, chans, {**scene_attributes(cell.scene), **ref.attributes, RUN_DIGEST: channels_digest(chans)})
    mp = mask_path(run_dir, key)
    if sweep.reference.estimator != "stratified" and not reference_intact(mp):
        # The noise-free map of the continuous surface, converged to a fraction of this
        # reference's own noise: the check of the reference (validation) and the mask source.
        from caustics.exr import read_exr
        from .references import NOISE_FREE_FRACTION_OF_STDERR
        se = read_exr(out).channels["Y_stderr"]
        nf = noise_free_reference(cell.scene, sweep.reference.supersample,
                                  tolerance=NOISE_FREE_FRACTION_OF_STDERR * se)
        chans = nf.channels()
        write_exr(mp, chans, {**scene_attributes(cell.scene), **nf.attributes, RUN_DIGEST: channels_digest(chans)})
    info = {"key": key, "wall_s": time.perf_counter() - t0, "estimator": sweep.reference.estimator}
    side = reference_info_path(run_dir, key)
    if not side.exists():  # the first build's time is the reference's cost; cache hits don't overwrite it
        atomic_write_text(side, json.dumps(info))
    return info


def run_cell(sweep_dict: dict, values: dict, run_dir: str) -> dict:
    """Render one cell's method, compare with its reference, write its maps and row."""
    from caustics.exr import read_exr, write_exr
    from caustics.metrics import compare_maps
    from caustics.provenance import map_attributes
    from caustics.render import render
    from caustics.render_cli import parse_bytes

    sweep = sweep_of(sweep_dict)
    cell = sweep.make_cell(values)
    run_dir = Path(run_dir)
    row = rows.base_row(sweep, cell)
    row["started"] = rows.now()
    try:
        radius = cell.radius
        if radius == "auto":
            from caustics.auto_radius import auto_radius
            a = auto_radius(cell.scene, fraction=cell.energy_fraction, weight=cell.weight,
                            memory_budget=parse_bytes(sweep.memory_budget), method=cell.method)
            radius = a["radius"]
            row["auto_fraction_predicted"] = a["fraction_predicted"]
        row["radius_used"] = int(radius)
        t0 = time.perf_counter()
        # An animation is timed on its first frame; later frames are rendered once after the warm-up.
        repeats = sweep.repeats if int(cell.values.get("frame", 0)) == 0 else 1
        res = render(cell.scene, method=cell.method, radius=int(radius), weight=cell.weight,
                     repeats=repeats, memory_budget=parse_bytes(sweep.memory_budget), **cell.options)
        row["method_wall_s"] = time.perf_counter() - t0
        write_exr(map_path(run_dir, cell.cell_id), {"Y": res.map}, map_attributes(cell.scene, res.attributes()))
        row.update(rows.method_columns(res))
        key = cell.reference_key(sweep.reference)
        t1 = time.perf_counter()
        ref_file = reference_path(run_dir, key)
        if not reference_intact(ref_file):
            build_reference(sweep_dict, values, str(run_dir))
        ref = read_exr(ref_file)
        nf_file = mask_path(run_dir, key)
        mask = read_exr(nf_file).Y if nf_file.exists() else None
        row["reference_wall_s"] = time.perf_counter() - t1
        side = reference_info_path(run_dir, key)
        if side.exists():
            row["reference_build_s"] = json.loads(side.read_text()).get("wall_s")
        row["reference_source"] = ref.attributes.get("estimator", sweep.reference.estimator)
        row["reference_variant"] = ref.attributes.get("variant", "")
        t2 = time.perf_counter()
        se = ref.channels.get("Y_stderr")
        m = compare_maps(res.map, ref.Y, r_stderr=se, mask=mask,
                         mask_source="noise-free reference" if mask is not None else None)
        row["metrics_wall_s"] = time.perf_counter() - t2
        row.update(rows.comparison_columns(res.map, ref.Y, se, m))
        # The noise-free reference's model-validity checks: the mask's, or the reference's own.
        row.update(rows.model_columns(read_exr(nf_file).attributes if mask is not None else ref.attributes))
        row["status"] = "ok"
    except Exception as e:
        row.update(rows.failure_columns(e))
    row["finished"] = rows.now()
    atomic_write_text(row_path(run_dir, cell.cell_id), rows.row_json(row))
    return row


def build_reference_job(args) -> dict:
    """:func:`build_reference` for an engine: a failure is returned, and the cell that needs it records it."""
    try:
        return build_reference(*args)
    except Exception as e:
        return {"error": f"{type(e).__name__}: {e}"}


def run_cell_job(args) -> dict:
    return run_cell(*args)
