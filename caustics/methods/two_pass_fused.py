"""The two passes fused into one compute dispatch (``two-pass-fused``): no intermediate in memory.

``two-pass-compute`` writes ``N = 2R+1`` partial sums per pixel (Pass 1) and reads
them back (Pass 2): ``8 N`` bytes per pixel through memory, 84 MB a frame at
1024^2, R = 7, where the frame needs only the heights in and the map out.  Here a
work group owns a tile of ``TX x TY`` output pixels, runs Pass 1 for the
``TY + 2R`` texel rows that reach it (the tile's rows plus a halo of ``R`` above and
below) with their beams staged in shared memory, and adds every partial sum straight
into a shared accumulator of the output row it belongs to; Pass 2 is the sum of
``S`` such accumulators (one per slab of invocations, so none is ever written by two
invocations).  The arithmetic of each product is Pass 1's, so the map is the same
``N x N`` gather (:func:`caustics.beams.gather_oracle`) up to float rounding; only
the order of the sums differs.

Pass 1's tent in y, ``max(0, 1 - |dy - jo - cy|)``, is nonzero for at most two
offsets ``jo``; ``two-pass-compute`` evaluates all ``N`` (``N^2`` per pixel), this
shader only those two (``~N`` per pixel).  The price of fusing is the halo: each
tile redoes Pass 1 for ``2R`` rows its neighbours also do, ``(TY + 2R) / TY`` times
the Pass 1 work, so tiles are as tall as shared memory allows
(:func:`choose_tile`); where no tile fits, the method refuses with the limit.

Beams are read one of two ways (``Tile.staged``): staged, each slab copying its row's
``TX + 2R`` beams into shared memory once per tile (a GPU's default: one texture read
per beam per tile instead of ``N``), or direct, each invocation fetching its ``N``
from the texture (llvmpipe's default: measured 1.5x faster there, where a shared-memory
access costs more than a texel fetch; reports/benchmarks/NOTES.md).

Forms (option ``form``: ``--form`` on the command line, a sweep axis ``form``).  Two first:  *rows* is the above.  *scatter*
(the default where the context has ``GL_NV_shader_atomic_float``) goes one step further:
each texel's x tent is nonzero for at most two pixel columns too, so a texel adds to
at most four pixels of the ``N x N`` sum; a group owning a ``T x T`` tile visits the
``(T + 2R)^2`` texels whose window reaches it, refracts each (the pre-pass's code,
``optics.glsl``: no beam texture either) and adds its four products, the two-pass's tents
within its window, into the tile's accumulator with shared-memory
float atomics (``two_pass_fused_scatter.comp.glsl``).  ``((T + 2R) / T)^2`` texel visits
per pixel instead of ``~2N``, and only the heights in and the map out through memory.
The sums' order differs from the two-pass, and on a GPU between runs (atomics), so maps
agree to float rounding, not bit for bit.  ``tile = "TxL"`` forces its tile
(``T`` pixels per edge, ``L x L`` invocations); ``stage_heights = true`` stages the
region's heights in shared memory first (one texture fetch a texel instead of the five of the
slope stencil; 1.5x slower on llvmpipe and 1.4-1.5x on an H100 at 1024^2, R = 7, so not the default);
``height_reads = "gather"`` (the default) reads the stencil with two ``textureGather`` of the repeating
texture at the texel's unwrapped index (no wrapped indices, so the region loops step plain integers):
0.81-0.88 of the five fetches' time on llvmpipe at 512^2, R = 3-31
(``reports/benchmarks/fused-scatter-options-llvmpipe.csv``) and 0.90-0.99 on an H100 at
512^2-4096^2, R = 3-31 (``height-reads-h100/fused-forms-gpu.csv``); ``"fetch"`` keeps the five ``texelFetch``es.
``region = "culled"`` visits only the 8 x 8 blocks of the region whose beams can land in the tile:
a bounds pass first stores, per block, the offsets (pixel - texel) its beams can add to within the window
(``two_pass_fused_bounds.comp.glsl``; each beam's two pixels widened by one before the window clamps them, so a
floor that two compilations round differently drops nothing), and each group lists the blocks that reach its
tile before visiting their texels.  The same products, fewer texels where the beams move less than R, and far
fewer where they move further (they leave the window and add nothing): for the benchmark's scene at R = 31 1.4
texels a pixel at 512^2 and 1.1 at 4096^2 against the region's 3.9, 0.02-0.21 at 4096^2 and R = 3-15 against
1.2-2.2 (``reports/benchmarks/visits/culled-visits.csv``).  ``bounds = "interval"`` (auto) makes each block's
range from the box of its texels' heights and slopes refracted once with interval arithmetic: 0.3-3.4% more
texels visited than ``"refract"``, each texel refracted (the exact union), and the faster pass on both
renderers.  On a GPU the pass has an invocation two columns of a block, which reads them and their outer
neighbours with B + 2 gathers (rows in pairs) instead of two a texel; a block's four invocations are joined by
clustered subgroup operations where the driver shows its clusters (:func:`subgroup_join`), and a group takes
four rows of blocks in turn by intervals at 2048^2 and up (:func:`bounds_rows`).  By intervals the pass went
from 0.084 ms (two gathers a texel) to 0.037 at 4096^2 on an H100 (``bounds-probe-h100/``,
``session13/``); staging the group's heights in shared memory instead took 1.7-3.6x as long as the paired reads
and went.  The pass also flags the tiles its blocks reach, so that the scatter dispatch stores a tile no block
reaches as zeros before building any block list.
Where it pays (``auto``, :func:`culled_for`): on a GPU from 4096^2, 0.62-0.83 of the whole region's frame on an
H100 at R = 3-31 (at R = 3 the bounds pass 0.048 ms, the scatter dispatch 0.051, frame after frame), and on
llvmpipe from R = 31, where the whole region's halo is largest (0.89-0.93 at 512^2-1024^2; llvmpipe's default form
there is the texel form, :func:`form_for`, so this is the scatter form asked for); at 1024^2-2048^2
it is 1.0-1.8x slower on the H100, and on llvmpipe 1.3-1.7x slower at R = 3-15 (its bounds pass is serial
there, a block an invocation) (``fused-region-gpu-h100.csv``, ``region-llvmpipe/``).

A third form, *texel* (``form = "texel"``, float atomics too), moves the scatter
form's halo from the input to the output: a group owns a ``T x T`` tile of *texels*, refracts
each exactly once, and adds the same four products to the map (cleared first, in the frame)
with image float atomics, either gathered first in a shared accumulator over the
``(T + 2R)^2`` pixels the tile's windows reach (one atomic per nonzero entry;
``accumulator = "shared"``) or each product its own atomic (``global``: no shared memory, a cost
that grows with R only as beams that the window admits add more products; the default,
:func:`default_shared`), into a map its frame clears first (:meth:`GLMethod.clear_map`).  On
llvmpipe (512^2) the texel form with map atomics is 1.3x slower than the scatter form at R = 3
(image atomics cost more there than refracting a 1.2x halo), level at R = 15 and 1.45x faster at
R = 31 (``reports/benchmarks/fused-forms-llvmpipe.csv``), so llvmpipe's default form is chosen
by R (:func:`form_for`): scatter up to R = 15, texel from R = 16.  On a GPU it is the candidate
for the large-R halo; on an H100 (its map cleared by a dispatch, not by the framebuffer's clear,
which had made it 1.9-8.9x slower) it takes 0.97-1.6x the scatter form's frame with map atomics
(512^2-4096^2, R = 3-31; 0.97 and 0.99 at 2048^2, R = 7 and 512^2, R = 31:
``reports/benchmarks/session14/call9-h100/``), so the scatter form stays the GPU's
(``two_pass_fused_texel.comp.glsl``).

Shared memory per group (rows): ``2 S (TX + 2R) 16`` bytes of staged beams (two buffers, so
one barrier per row; none when direct) and ``4 S TY TX`` of accumulators, against
``GL_MAX_COMPUTE_SHARED_MEMORY_SIZE`` (queried; 32 KiB, the GL 4.3 minimum, where the
query is unavailable).  ``tile = "TXxTYxS"`` forces a tile and
``fetch = "staged" | "direct"`` the beam reads (tile sweeps on a GPU).

The options are :class:`FusedOptions`; each names the form it belongs to, and one given for
another form is refused (an option that would be silently ignored is a wrong benchmark row).
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from ..errors import InputError
from ..gl import is_software
from .base import FLOAT_ATOMICS, ComputePrepass, MethodParams, max_shared_bytes, register
from .options import MethodOptions


@dataclass(frozen=True)
class FusedOptions(MethodOptions):
    """two-pass-fused's options (``--form``, ``--accumulator``, ... on the command line; sweep axes by these names)."""
    form: Literal["auto", "scatter", "texel", "rows"] = "auto"
    """scatter: a group per map tile refracts every texel reaching it; texel: each texel refracted once, its products added to the map; rows: Pass 1 rows in shared memory; auto: by context and R"""
    accumulator: Literal["auto", "shared", "global"] = "auto"
    """texel form: products gathered in a shared accumulator first, or each its own map atomic; auto: map atomics (measured faster on llvmpipe and an H100)"""
    stage_heights: bool = False
    """scatter form: stage the region's heights in shared memory first (else fetched from the texture)"""
    region: Literal["auto", "window", "culled"] = "auto"
    """scatter form: visit every texel whose window reaches the tile, or only the 8 x 8 blocks whose beams can land in it (a bounds pass first); auto: culled on a GPU from 4096^2 and on llvmpipe from R = 31, else the whole region (as measured on an H100 and llvmpipe)"""
    bounds: Literal["auto", "refract", "interval"] = "auto"
    """culled region: each block's range from its texels each refracted, or from the box of their heights and slopes refracted once by interval arithmetic; auto: interval (the faster pass on llvmpipe and an H100, slightly looser)"""
    empty_tiles: Literal["auto", "store", "clear"] = "auto"
    """culled region: the tiles no block reaches stored as zeros by the scatter dispatch, or the map cleared first (a dispatch of its own) and those tiles left alone; auto: store"""
    height_reads: Literal["auto", "fetch", "gather"] = "auto"
    """scatter form, heights not staged: each texel's stencil from five texelFetches or two textureGathers of the repeating texture (no index wraps); auto: gather (measured faster on llvmpipe and an H100)"""
    fetch: Literal["auto", "staged", "direct"] = "auto"
    """rows form: beams staged in shared memory or fetched from the texture; auto: staged on a GPU"""
    tile: str | None = None
    """a forced tile: TxL (scatter, texel: T pixels or texels per edge, L x L invocations) or TXxTYxS (rows); none: chosen for the context and R"""

    def check(self) -> None:
        # An option of another form would be ignored without a word: refused instead.  With form auto
        # each is allowed and pins the form it belongs to (FORM_OPTIONS).
        asked = self.form_options_given()
        forms = set(asked.values())
        if self.form != "auto" and forms - {self.form}:
            name = next(n for n, f in asked.items() if f != self.form)
            raise InputError(f"{name}: an option of the {asked[name]} form, not of form {self.form}")
        if len(forms) > 1:
            given = sorted([*asked, *(["tile"] if self.tile is not None else [])])
            raise InputError(f"{' and '.join(given)}: options of different forms ({', '.join(sorted(forms))})")
        if self.bounds != "auto" and self.region != "culled":
            raise InputError(f"bounds={self.bounds}: the culled region's bounds pass (region=culled)")
        if self.empty_tiles != "auto" and self.region != "culled":
            raise InputError(f"empty_tiles={self.empty_tiles}: the culled region's empty tiles (region=culled)")
        if self.stage_heights and self.region == "culled":
            raise InputError("region=culled and stage_heights: the staged heights are the whole region's")
        if self.stage_heights and self.height_reads != "auto":
            raise InputError(f"height_reads={self.height_reads} and stage_heights: staged heights are read from shared memory")
        if self.tile is not None:
            parse_any_tile(self.tile, self.pinned_form())

    def form_options_given(self) -> dict[str, str]:
        """The form-specific options set away from their default, each with the form it belongs to."""
        return {n: form for n, (form, default) in FORM_OPTIONS.items() if getattr(self, n) != default}

    def pinned_form(self) -> str | None:
        """The form these options ask for: ``form``; else the form of the other options given; else, for a
        tile alone, the form its sizes say (:func:`tile_form`); None: auto."""
        if self.form != "auto":
            return self.form
        asked = self.form_options_given()
        if asked:
            return next(iter(asked.values()))
        return tile_form(self.tile) if self.tile is not None else None


# Each form's own options: (the form, the value that asks for nothing).  A tile is every form's.
FORM_OPTIONS = {"accumulator": ("texel", "auto"), "stage_heights": ("scatter", False),
                "height_reads": ("scatter", "auto"), "region": ("scatter", "auto"), "bounds": ("scatter", "auto"),
                "empty_tiles": ("scatter", "auto"),
                "fetch": ("rows", "auto")}


@dataclass(frozen=True)
class Tile:
    tx: int        # output columns per group (invocations along x)
    ty: int        # output rows per group
    s: int         # slabs of invocations along y (texel rows processed at once, one accumulator each)
    staged: bool = True   # beams staged in shared memory (else each invocation fetches its N from the texture)
    form = "rows"

    @property
    def invocations(self) -> int:
        return self.tx * self.s

    def shared_bytes(self, radius: int) -> int:
        beams = 2 * self.s * (self.tx + 2 * radius) * 16 if self.staged else 0
        return beams + 4 * self.s * self.ty * self.tx

    def halo_factor(self, radius: int) -> float:
        """Pass 1 work per output pixel relative to computing each texel row once."""
        return (self.ty + 2 * radius) / self.ty

    def __str__(self):
        return f"{self.tx}x{self.ty}x{self.s}" + ("" if self.staged else " direct")


@dataclass(frozen=True)
class ScatterTile:
    t: int         # output pixels per tile edge (a T x T tile per group)
    l: int         # invocations per edge (L x L per group)
    staged: bool = False   # the region's heights staged in shared memory (one fetch a texel instead of five)
    gathered: bool = False  # each texel's stencil from two textureGathers (GATHER_HEIGHTS) instead of five fetches
    cull_cap: int = 0       # region culled (REGION_CULLED): room for this many blocks in its list; 0: not culled
    interval: bool = False  # culled: the bounds pass's ranges by interval arithmetic (BOUNDS_INTERVAL)
    cleared: bool = False   # culled: the map cleared before the scatter dispatch, its empty tiles not stored (MAP_CLEARED)
    form = "scatter"

    @property
    def culled(self) -> bool:
        return self.cull_cap > 0

    @property
    def invocations(self) -> int:
        return self.l * self.l

    def shared_bytes(self, radius: int) -> int:
        heights = 4 * (self.t + 2 * radius + 2) ** 2 if self.staged else 0
        blocks = 16 * self.cull_cap + 4 if self.culled else 0      # the culled region's block list and count
        return heights + blocks + 4 * (self.t + 2) * (self.t + 3)   # accumulator with a one-pixel border, odd rows (banks)

    def halo_factor(self, radius: int) -> float:
        """Texels refracted per output pixel (each once per tile whose windows it reaches)."""
        return ((self.t + 2 * radius) / self.t) ** 2

    def column_lane_use(self, radius: int) -> float:
        """The share of lane steps that have a texel when each invocation takes every L-th column of the
        W = T + 2R wide region: W over W rounded up to a multiple of L."""
        w = self.t + 2 * radius
        return w / (-(-w // self.l) * self.l)

    def list_lanes(self, radius: int) -> bool:
        """Whether the region is dealt out as one list (shader define LIST_LANES) rather than by columns:
        where the columns would leave over a tenth of the lane steps idle.  On an H100 (512^2-4096^2,
        64 x 32 tile) the list took 0.82-0.92 of the columns' time at R = 3 and 7 (column use 0.73 and 0.81)
        and 0.99-1.09 at R = 15 and 31 (use 0.98), where it only adds a division and a wrap per texel."""
        return self.column_lane_use(radius) < LIST_LANES_BELOW

    def __str__(self):
        return (f"scatter {self.t}x{self.l}" + (" staged" if self.staged else "") + (" gathered" if self.gathered else "")
                + (" culled" if self.culled else "") + (" interval" if self.culled and self.interval else "")
                + (" cleared" if self.culled and self.cleared else ""))


@dataclass(frozen=True)
class TexelTile:
    t: int         # texels per tile edge (a T x T tile of texels per group, each refracted once)
    l: int         # invocations per edge (L x L per group)
    shared: bool = True   # products gathered in a shared accumulator first (else each is a map atomic)
    form = "texel"

    @property
    def invocations(self) -> int:
        return self.l * self.l

    def shared_bytes(self, radius: int) -> int:
        w = self.t + 2 * radius
        return 4 * w * (w + 1) if self.shared else 0

    def halo_factor(self, radius: int) -> float:
        """Accumulator entries flushed per texel (shared), or 1: each texel is refracted once."""
        return ((self.t + 2 * radius) / self.t) ** 2 if self.shared else 1.0

    def __str__(self):
        return f"texel {self.t}x{self.l} " + ("shared" if self.shared else "global")


CANDIDATES = tuple(Tile(tx, ty, s) for tx in (32, 16, 8) for s in (8, 4, 2, 1) for ty in (128, 64, 32, 16, 8, 4, 2, 1)
                   if ty >= s or ty == 1 and s == 1)


def choose_tile(radius: int, shared_limit: int, min_threads: int, max_threads: int = 1024,
                staged: bool = True, many_threads: bool = True) -> Tile | None:
    """The tile with the least halo work that fits ``shared_limit`` bytes with >= ``min_threads`` invocations.

    Ties go to more invocations (``many_threads``: a GPU hides latency with them) or to
    fewer slabs (llvmpipe runs a group on one core: a smaller accumulator stays in its
    cache), then to wider tiles.  If no tile has ``min_threads`` invocations, the same
    choice among those that fit at all; None if none fits.
    """
    tiles = CANDIDATES if staged else [replace(t, staged=False) for t in CANDIDATES]
    fits = [t for t in tiles if t.shared_bytes(radius) <= shared_limit and t.tx * t.s <= max_threads]
    for pool in ([t for t in fits if t.tx * t.s >= min_threads], fits):
        if pool:
            return min(pool, key=lambda t: (t.halo_factor(radius), -t.tx * t.s if many_threads else t.s, -t.tx))
    return None


def parse_tile(text: str, staged: bool = True) -> Tile:
    try:
        tx, ty, s = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"tile '{text}': the rows form expects TXxTYxS, e.g. 32x32x4") from None
    if min(tx, ty, s) < 1:
        raise InputError(f"tile '{text}': every size must be >= 1")
    return Tile(tx, ty, s, staged)


def parse_scatter_tile(text: str, form: str = "scatter") -> ScatterTile | TexelTile:
    try:
        t, l = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"tile '{text}': the {form} form expects TxL, e.g. 32x16") from None
    if min(t, l) < 1:
        raise InputError(f"tile '{text}': every size must be >= 1")
    return ScatterTile(t, l) if form == "scatter" else TexelTile(t, l)


def tile_form(text: str) -> str:
    """The form a tile given alone (form auto) belongs to: rows for TXxTYxS, else scatter."""
    return "rows" if text.lower().count("x") == 2 else "scatter"


def parse_any_tile(text: str, form: str):
    """``text`` as the tile of ``form``."""
    return parse_tile(text) if form == "rows" else parse_scatter_tile(text, form)


# llvmpipe: the scatter form while its input halo is at most this many texels a pixel, the texel form
# with map atomics (a cost flat in R) beyond.  Measured at 512^2 with the 64-pixel tile (frame ms,
# scatter / texel-global; fused-forms-llvmpipe.csv and a run at R = 9-18): R = 7 8.6 / 9.7, R = 12
# 9.0 / 9.7, R = 15 9.7 / 9.7 (halo 2.16), R = 18 10.5 / 9.7, R = 31 14.1 / 9.7.
SOFTWARE_SCATTER_HALO = 2.2


def form_for(ctx, radius: int | None = None, options: FusedOptions | None = None) -> str:
    """The form ``options`` ask for (``form``, or the form of the other options given; a tile alone,
    the scatter form's, or the rows form's where it has three sizes); otherwise scatter where the
    context has float atomics, else rows, and on llvmpipe the texel form where the scatter form's
    halo at this R exceeds SOFTWARE_SCATTER_HALO (on a GPU scatter, the measured default)."""
    o = options or FusedOptions()
    has_atomics = FLOAT_ATOMICS in ctx.extensions
    forced = o.pinned_form()
    if forced is not None:
        if forced != "rows" and not has_atomics:
            raise InputError(f"two-pass-fused: form {forced} needs {FLOAT_ATOMICS}, which this context "
                             f"({ctx.info['GL_RENDERER']}) lacks")
        return forced
    if not has_atomics:
        return "rows"
    if radius is not None and is_software(ctx):
        t = SOFTWARE_SCATTER_TILE.t
        if ((t + 2 * radius) / t) ** 2 > SOFTWARE_SCATTER_HALO:
            return "texel"
    return "scatter"


SOFTWARE_SCATTER_TILE = ScatterTile(64, 8)
GPU_SCATTER_TILE = ScatterTile(64, 32)
LIST_LANES_BELOW = 0.9
# GPU tiles by resolution, from sweeps of the scatter form's tiles (32, 64, 80, 96, 104 pixels by 32 x 32
# invocations) at 512^2-4096^2 and R = 3-31 on an H100 (reports/benchmarks/fused-tiles-h100/): 64 pixels
# unless that makes fewer than GPU_MIN_GROUPS groups (512^2: 64 groups for the H100's 132 SMs; 32 pixels,
# 256 groups, took 0.75-0.97 of the time at every R in three calls).  96 pixels (halo 2.7 texels a pixel
# at R = 31 against 3.9) took 0.98-1.05 of the 64-pixel tile's time at R = 31 and 1.11-1.24x longer at
# R <= 15 (1024^2-4096^2) with the final shader, so no R uses it.
GPU_MIN_GROUPS = 120


# The culled region's GPU tile up to GPU_CULLED_SMALL_TILE_TO (R): 32 pixels by 16 x 16 invocations, four times
# the groups of a quarter the size.  At 4096^2 on an H100 with lead frames (reports/benchmarks/session14/call4-h100,
# call5-h100, two calls): 0.97 / 0.96 / 0.93-0.94 of the 64 x 32 tile's frame at R = 3 / 7 / 15, and 1.10x at R = 31,
# where 64 x 32 stays (of 32x8, 24x8, 16x8, 32x24, 40x16, 48x16, 48x24, 64x16, 96x32 none was faster at any R).
GPU_CULLED_SMALL_TILE = ScatterTile(32, 16)
GPU_CULLED_SMALL_TILE_TO = 15


def gpu_scatter_tile(resolution: int | None, radius: int | None = None, culled: bool = False) -> ScatterTile:
    """The GPU's scatter tile for this resolution (and, culled, R) before any shared-memory limit (see above)."""
    if culled and radius is not None and radius <= GPU_CULLED_SMALL_TILE_TO:
        return GPU_CULLED_SMALL_TILE
    if resolution is not None and (-(-resolution // GPU_SCATTER_TILE.t)) ** 2 < GPU_MIN_GROUPS:
        return ScatterTile(32, 32)
    return GPU_SCATTER_TILE


CULL_BLOCK = 8   # texels per edge of the culled region's blocks (two_pass_fused_bounds.comp.glsl's B)
SERIAL_GROUP = 8  # llvmpipe's bounds pass: G x G blocks a group, an invocation a block (SERIAL_BLOCKS)
BOUNDS_LANES = 256                            # a GPU's bounds pass: invocations a group (COLUMNS)
BOUNDS_CLUSTER = CULL_BLOCK // 2              # ... an invocation two columns of a block: B / 2 invocations a block
ROW_GROUP = BOUNDS_LANES // BOUNDS_CLUSTER    # ... blocks side by side a group (BG)


def block_id(u, n: int, b: int = CULL_BLOCK):
    """The linear index of the block holding unwrapped texel ``u`` (int or array): period p, block k within
    it, p nb + k; the blocks a region meets along an axis are consecutive in it (the scatter shader's)."""
    return u // n * -(-n // b) + (u % n) // b


SUBGROUP_EXTENSION = "GL_KHR_shader_subgroup"
_subgroup_join: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def subgroup_join(ctx) -> bool:
    """Whether this context's bounds pass joins a block's columns with clustered subgroup min and max
    (CLUSTER_JOIN): where the driver has GL_KHR_shader_subgroup, compiles its clustered operations, and forms a
    COLUMNS-wide group's clusters of BOUNDS_CLUSTER (a block's invocations) from consecutive invocations, as a dispatch of
    subgroup_clusters.comp.glsl shows (GL promises no such layout).  Asked once per context.  llvmpipe has no
    subgroup operations: its bounds pass is the serial layout anyway."""
    if ctx not in _subgroup_join:
        _subgroup_join[ctx] = SUBGROUP_EXTENSION in ctx.extensions and _clusters_are_columns(ctx)
    return _subgroup_join[ctx]


def _clusters_are_columns(ctx) -> bool:
    from .base import shader_source
    columns, groups, c = BOUNDS_LANES, 4, BOUNDS_CLUSTER
    try:
        cs = ctx.compute_shader(shader_source("subgroup_clusters.comp.glsl", {"COLUMNS": columns, "CLUSTER": c}))
    except Exception:                   # the driver lacks the clustered operations: a compile error
        return False
    buf = ctx.buffer(reserve=8 * columns * groups)
    try:
        buf.bind_to_storage_buffer(0)
        cs.run(groups)
        ctx.memory_barrier()
        got = np.frombuffer(buf.read(), dtype=np.int32).reshape(groups, columns, 2)
    except Exception:                   # the check itself failed on this driver: the shared-memory join
        return False
    finally:
        buf.release()
        cs.release()
    lane = np.arange(columns)
    return bool(np.all(got[..., 0] == lane - lane % c) and np.all(got[..., 1] == lane - lane % c + c - 1))


def bounds_rows(blocks: int, interval: bool) -> int:
    """Rows of blocks a GPU's bounds group takes (ROWS): BOUNDS_CLUSTER by intervals where that still leaves
    2 GPU_MIN_GROUPS groups (2048^2 and up), else one (two_pass_fused_bounds.comp.glsl says what was measured)."""
    many = -(-blocks // ROW_GROUP) * -(-blocks // BOUNDS_CLUSTER) >= 2 * GPU_MIN_GROUPS
    return BOUNDS_CLUSTER if interval and many else 1


def bounds_groups(blocks: int, by_rows: bool, rows: int = 1) -> tuple[int, int]:
    """The bounds pass's work groups for ``blocks`` x ``blocks`` blocks: ROW_GROUP blocks of a row by ``rows`` rows
    of blocks a group (a GPU's form: an invocation two columns of a block, a block row after another), or
    SERIAL_GROUP x SERIAL_GROUP blocks (llvmpipe's: an invocation a block)."""
    return (-(-blocks // ROW_GROUP), -(-blocks // rows)) if by_rows else (-(-blocks // SERIAL_GROUP),) * 2


def culled_blocks(resolution: int | None, w: int, b: int = CULL_BLOCK) -> int:
    """The most blocks a region of ``w`` texels per edge meets along one axis, over every place it can start
    on an n-texel map (blocks of ``b``, the last one partial where ``b`` does not divide n; a region wider
    than the map meets a block once per period).  Without a resolution: a bound for any n >= b."""
    if resolution is None:
        return 2 * -(-w // b) + 1
    r = np.arange(resolution)
    return int(np.max(block_id(r + w - 1, resolution, b) - block_id(r, resolution, b) + 1))


def with_cull(tile: ScatterTile, radius: int, resolution: int | None, culled: bool) -> ScatterTile:
    """``tile`` with room for the culled region's block list (its square of :func:`culled_blocks`), or without."""
    cap = culled_blocks(resolution, tile.t + 2 * radius) ** 2 if culled else 0
    return replace(tile, cull_cap=cap)


def base_scatter_tile(ctx, radius: int, resolution: int | None, culled: bool) -> ScatterTile:
    """The scatter tile the context's rule picks, before any limit: llvmpipe's, or the GPU's by resolution and
    (culled) R."""
    return SOFTWARE_SCATTER_TILE if is_software(ctx) else gpu_scatter_tile(resolution, radius, culled)


def scatter_tile_for(ctx, radius: int, shared_limit: int, max_threads: int, staged: bool = False,
                     resolution: int | None = None, culled: bool = False) -> ScatterTile:
    """llvmpipe: 64 x 64 pixels by 8 x 8 invocations: it runs a group on one core and pays for halo
    texels, not for idle lanes (measured: reports/benchmarks/NOTES.md).  A GPU: 32 x 32 invocations on
    a tile of 32 or 64 pixels by resolution, or (culled, R up to GPU_CULLED_SMALL_TILE_TO) 16 x 16 on 32 pixels
    (:func:`gpu_scatter_tile`).  Halved while over
    ``shared_limit`` at this R (staged heights grow with it) or ``max_threads``."""
    tile = with_cull(replace(base_scatter_tile(ctx, radius, resolution, culled), staged=staged), radius, resolution,
                     culled)
    while tile.shared_bytes(radius) > shared_limit and tile.t > 1:
        tile = with_cull(ScatterTile(tile.t // 2, min(tile.l, tile.t // 2), staged), radius, resolution, culled)
    while tile.invocations > max_threads and tile.l > 1:
        tile = replace(tile, l=tile.l // 2)
    return tile


def default_shared(ctx, tile: TexelTile, radius: int, shared_limit: int) -> bool:
    """The texel form's accumulator where none is asked for: map atomics on every context, measured faster at every
    R on llvmpipe (512^2: 8.1 / 9.7 / 9.8 / 9.7 ms at R = 3 / 7 / 15 / 31 against 8.5 / 10.8 / 12.7 / 35.4 through
    the accumulator) and in 14 of 16 cells on an H100 (512^2-4096^2, R = 3-31, with the map cleared by a dispatch:
    0.27-0.96 of the accumulator's frame; 1.04 and 1.11x at R = 7 and 512^2, 1024^2;
    reports/benchmarks/session14/call9-h100/fused-forms-gpu.csv)."""
    return False


def texel_tile_for(ctx, radius: int, shared_limit: int, max_threads: int, shared: bool | None) -> TexelTile:
    """The texel form's tile: 32 x 32 texels by 16 x 16 invocations (8 x 8 on llvmpipe, one core a group),
    its accumulator as ``shared`` says or else :func:`default_shared`.  Asked for (``shared`` True), the
    accumulator's tile halves down to 16 texels to fit."""
    l = 8 if is_software(ctx) else 16
    while l * l > max_threads and l > 1:
        l //= 2
    tile = TexelTile(32, l, shared is not False)
    if shared is None:
        return replace(tile, shared=default_shared(ctx, tile, radius, shared_limit))
    if shared:
        while tile.shared_bytes(radius) > shared_limit and tile.t > 16:
            tile = replace(tile, t=tile.t // 2, l=min(l, tile.t // 2))
    return tile


# The culled region pays on a GPU from this resolution on (region auto): on an H100, frame after frame, the culled
# frame is 0.68 / 0.63 / 0.62 / 0.83 of the whole region's at R = 3 / 7 / 15 / 31 at 4096^2, 1.00-1.31x at 2048^2 and
# 1.32-1.84x at 1024^2 (reports/benchmarks/fused-region-gpu-h100.csv, session 14's call 7).
CULLED_FROM = 4096
# On llvmpipe it pays from this radius on, where the whole region's halo is largest (3.9 texels a pixel at R = 31):
# the culled frame 0.93 / 0.89 of the whole region's at 512^2 / 1024^2, R = 31, and 1.30 / 1.27 at R = 15 (IQRs
# 2-3%; 1.45-1.69 at 512^2, R = 3-15; reports/benchmarks/region-llvmpipe/culled-region-*-llvmpipe.csv).  (With
# form auto llvmpipe takes the texel form from R = 16 on: this is for the scatter form asked for.)
SOFTWARE_CULLED_FROM_RADIUS = 31


def culled_for(ctx, options: FusedOptions, resolution: int | None, radius: int) -> bool:
    """Whether the scatter form visits only the blocks whose beams can reach the tile (``region``): asked for, or
    by default where the heights are not staged (staged heights are the whole region's) on a GPU at
    :data:`CULLED_FROM` and above, on llvmpipe at :data:`SOFTWARE_CULLED_FROM_RADIUS` and above."""
    if options.region != "auto":
        return options.region == "culled"
    if options.stage_heights:
        return False
    if is_software(ctx):
        return radius >= SOFTWARE_CULLED_FROM_RADIUS
    return resolution is not None and resolution >= CULLED_FROM


def gathered_for(options: FusedOptions) -> bool:
    """Whether the scatter form reads each texel's stencil with two textureGathers (``height_reads``): unless
    fetches are asked for or the heights are staged.  Gathering took 0.81-0.88 of the five fetches' time on
    llvmpipe (512^2, R = 3-31) and 0.90-0.99 on an H100 (512^2-4096^2, R = 3-31): the repeating texture is
    sampled at unwrapped indices, so no index is wrapped and the two gathers replace five fetches."""
    return not options.stage_heights and options.height_reads != "fetch"


def staged_for(ctx, fetch: str = "auto") -> bool:
    """Stage beams in shared memory on a GPU; on llvmpipe texelFetch is the cheaper access (measured,
    reports/benchmarks/NOTES.md).  ``fetch`` (staged | direct) overrides."""
    return (not is_software(ctx)) if fetch == "auto" else fetch == "staged"


def refuse_if_over(tile, label: str, radius: int, limit: int, max_threads: int) -> None:
    """One line naming ``label`` where ``tile`` needs more shared memory or invocations than the context has."""
    if tile.shared_bytes(radius) > limit or tile.invocations > max_threads:
        raise InputError(f"{label}: needs {tile.shared_bytes(radius)} bytes of shared memory at R={radius} and "
                         f"{tile.invocations} invocations; this context allows {limit} "
                         f"(GL_MAX_COMPUTE_SHARED_MEMORY_SIZE) and {max_threads}")


def min_threads_for(ctx) -> int:
    """A GPU hides shared-memory latency with many invocations per group; llvmpipe runs a group on one core."""
    return 32 if is_software(ctx) else 128


@register("two-pass-fused")
class TwoPassFused(ComputePrepass):
    Options = FusedOptions

    @classmethod
    def tile_for(cls, ctx, radius: int, options: FusedOptions | None = None,
                 resolution: int | None = None) -> Tile | ScatterTile | TexelTile:
        o = options or FusedOptions()
        limit = max_shared_bytes(ctx)
        max_threads = int(ctx.info.get("GL_MAX_COMPUTE_WORK_GROUP_INVOCATIONS", 1024))
        form = form_for(ctx, radius, o)
        forced = o.tile
        if form in ("texel", "scatter"):
            extra = ""
            if form == "texel":
                shared = {"shared": True, "global": False}.get(o.accumulator)
                if forced:
                    tile = parse_scatter_tile(forced, "texel")
                    tile = replace(tile, shared=default_shared(ctx, tile, radius, limit) if shared is None else shared)
                else:
                    tile = texel_tile_for(ctx, radius, limit, max_threads, shared)
            else:
                # Heights fetched, staged (stage_heights) or gathered (height_reads); the region visited
                # whole or by the blocks whose beams can reach the tile (region).
                staged = o.stage_heights
                culled = culled_for(ctx, o, resolution, radius)
                choose = lambda cull: (with_cull(replace(parse_scatter_tile(forced), staged=staged), radius, resolution, cull)
                                       if forced else scatter_tile_for(ctx, radius, limit, max_threads, staged, resolution, cull))
                tile = choose(culled)
                if culled and o.region == "auto":
                    # Culling by default was measured at its own rule's tile: where the block list's room would
                    # shrink the tile or not fit at all (a window of hundreds of texels), the whole region.
                    shrunk = not forced and tile.t < base_scatter_tile(ctx, radius, resolution, True).t
                    if shrunk or tile.shared_bytes(radius) > limit:
                        culled, tile = False, choose(False)
                tile = replace(tile, gathered=gathered_for(o), interval=culled and o.bounds != "refract",
                               cleared=culled and o.empty_tiles == "clear")
                extra = " with staged heights" if staged else ""
            what = f"tile {tile.t}x{tile.l}" if forced else f"two-pass-fused ({tile})"
            refuse_if_over(tile, what + extra, radius, limit, max_threads)
            return tile
        staged = staged_for(ctx, o.fetch)
        if forced:
            tile = parse_tile(forced, staged)
            refuse_if_over(tile, f"tile {tile}", radius, limit, max_threads)
            return tile
        tile = choose_tile(radius, limit, min_threads_for(ctx), max_threads, staged, many_threads=not is_software(ctx))
        if tile is None:
            smallest = min((replace(t, staged=staged) for t in CANDIDATES), key=lambda t: t.shared_bytes(radius))
            raise InputError(f"two-pass-fused: R={radius} needs at least {smallest.shared_bytes(radius)} bytes of shared "
                             f"memory per work group, over this context's GL_MAX_COMPUTE_SHARED_MEMORY_SIZE {limit}")
        return tile

    @classmethod
    def check_fits(cls, ctx, resolution, params):
        super().check_fits(ctx, resolution, params)   # the GL version, texture size and budget first
        cls.tile_for(ctx, params.radius, cls.options_of(params), resolution)

    def __init__(self, ctx, resolution, params: MethodParams):
        super().__init__(ctx, resolution, params)
        R = params.radius
        self.tile = self.tile_for(ctx, R, self.options, resolution)
        t = self.tile
        # The scatter form refracts in the fused dispatch itself: the frame has no pre-pass (the
        # pre-pass shader stays for read_beams, i.e. tests and statistics).
        self.scatter = isinstance(t, (ScatterTile, TexelTile))
        self.uses_prepass = not self.scatter
        # The texel form adds into the map, so its frame clears it first.
        self.clears_map = isinstance(t, TexelTile)
        # The culled region with empty_tiles = clear: the map cleared in the frame, its empty tiles then not stored.
        self.clears_empty_tiles = isinstance(t, ScatterTile) and t.culled and t.cleared
        if self.scatter:
            if self.clears_map:
                flags = ["SHARED_ACCUM"] if t.shared else []
            else:
                flags = (["STAGE_HEIGHTS"] if t.staged else []) + (["LIST_LANES"] if t.list_lanes(R) else []) + (
                    ["GATHER_HEIGHTS"] if t.gathered else [])
            source = "two_pass_fused_texel.comp.glsl" if self.clears_map else "two_pass_fused_scatter.comp.glsl"
            defines = {"R": R, "T": t.t, "L": t.l, **dict.fromkeys(flags), **self._prepass_defines()}
            tiles = self.groups(t.t)            # a work group a tile
            if not self.clears_map and t.culled:
                # The culled region's bounds pass: per 8 x 8 block, where its beams can add to.
                # MAP_N: the map's size as a constant (the block list's indices divide by it).
                defines.update({"REGION_CULLED": None, "B": CULL_BLOCK, "CAP": t.cull_cap, "MAP_N": resolution,
                                **({"MAP_CLEARED": None} if t.cleared else {})})
                self.bounds_blocks = -(-resolution // CULL_BLOCK)
                # On a GPU an invocation two columns of a block, ROW_GROUP blocks by bounds_rows rows a group; on
                # llvmpipe an invocation a block, 8 x 8 blocks a group (4096 groups of 64 texels at 512^2 took
                # longer than refracting the map twice over there).
                columns = not is_software(ctx)
                self.cluster_join = columns and subgroup_join(ctx)
                self.bounds_cs = ctx.compute_shader(self.shader("two_pass_fused_bounds.comp.glsl",
                                                                self.bounds_defines(columns)))
                self.bounds_groups = bounds_groups(self.bounds_blocks, columns, self.bounds_rows)
                self.bounds_tex = ctx.texture((self.bounds_blocks,) * 2, 4, dtype="i4")
                self.bounds_tex.filter = (ctx.NEAREST, ctx.NEAREST)
                # The tiles some block reaches, as the number of the frame that flagged them (frames count from 1;
                # before any bounds pass, u_frame's 0 matches every tile: all listed, which is never wrong).
                self.tile_flags = ctx.texture(tiles, 1, dtype="i4", data=np.zeros(tiles[::-1], dtype=np.int32).tobytes())
                self.frame_id = 0
            self.fused_shader = (source, defines)
            self.fused_groups = tiles
        else:
            defines = {"R": R, "TX": t.tx, "TY": t.ty, "S": t.s, **({} if t.staged else {"DIRECT_FETCH": None})}
            self.fused_shader = ("two_pass_fused.comp.glsl", defines)
            self.fused_groups = self.groups(t.tx, t.ty)
        # (file, defines) of the fused dispatch: kept for scripts/gpu_pass_probe.py, which compiles versions of it.
        self.fused_cs = ctx.compute_shader(self.shader(*self.fused_shader))

    cluster_join = False    # the bounds pass's columns joined by clustered subgroup operations (subgroup_join)

    @property
    def bounds_rows(self) -> int:
        """Rows of blocks a group of the GPU's bounds pass takes (bounds_rows)."""
        return bounds_rows(self.bounds_blocks, self.tile.interval)

    @property
    def config(self) -> str:
        return f"tile {self.tile}" + (" subgroup-join" if self.culled and self.cluster_join else "")

    def bounds_defines(self, columns: bool) -> dict:
        """The culled region's bounds pass's defines for this tile: an invocation two columns of a block
        (``columns``, a GPU's layout) or an invocation a block (llvmpipe's)."""
        t = self.tile
        grouping = ({"COLUMNS": BOUNDS_LANES, "ROWS": self.bounds_rows} if columns
                    else {"SERIAL_BLOCKS": None, "G": SERIAL_GROUP})
        flags = (["GATHER_HEIGHTS"] if t.gathered else []) + (["BOUNDS_INTERVAL"] if t.interval else []) + (
            ["CLUSTER_JOIN"] if columns and self.cluster_join else [])
        return {"R": self.params.radius, "B": CULL_BLOCK, "TILE": t.t, **grouping, **dict.fromkeys(flags),
                **self._prepass_defines()}

    @property
    def culled(self) -> bool:
        return isinstance(self.tile, ScatterTile) and self.tile.culled

    def set_scene(self, scene):
        super().set_scene(scene)
        for cs in [self.fused_cs] + ([self.bounds_cs] if self.culled else []):
            self.set_optics_uniforms(cs, scene)
            cs["u_centre"].value = self.centre

    def culled_visits(self, flagged: bool = True) -> float:
        """Texels the scatter dispatch of the last frame visited per map pixel with the culled region: the
        blocks each tile lists (the shader's test, on the bounds pass's output) times their texels, in the tiles
        the bounds pass flagged (``flagged``; False: in every tile, as if each built its list)."""
        return float(self.culled_tile_visits(flagged).sum()) / (self.n * self.n)

    def culled_tile_visits(self, flagged: bool = True) -> np.ndarray:
        """Texels each tile (rows of tiles by columns) visits with the culled region, as culled_visits counts them:
        0 where the tile keeps no block, and (``flagged``) where the bounds pass did not flag it: the scatter
        shader then stores its zeros and leaves.  (A flag is a block reaching one of the tile's pixels on the map;
        the list's test also keeps a block that reaches only the cells of a partial last tile beyond the map,
        which are never stored: such a tile may list blocks and not be flagged.)"""
        n, t, r, b, nb = self.n, self.tile.t, self.params.radius, CULL_BLOCK, self.bounds_blocks
        w = t + 2 * r
        bounds = np.frombuffer(self.bounds_tex.read(), dtype=np.int32).reshape(nb, nb, 4)   # [block y, block x]

        def axis(origin, g):
            """The blocks met along one axis: unwrapped start, wrapped index, texels."""
            ids = np.arange(block_id(origin, n, b), block_id(origin + w - 1, n, b) + 1)
            period, index = ids // nb, ids % nb
            return period * n + index * b - g, index, np.minimum(b, n - index * b)

        visited = np.zeros(self.fused_groups[::-1], dtype=np.int64)
        for gy in range(0, n, t):
            sy, iy, ny = axis(gy - self.centre[1] - r, gy)
            for gx in range(0, n, t):
                sx, ix, nx = axis(gx - self.centre[0] - r, gx)
                o = bounds[iy[:, None], ix[None, :]]
                kept = ((sx[None, :] + o[..., 0] < t) & (sx[None, :] + nx[None, :] - 1 + o[..., 2] >= 0)
                        & (sy[:, None] + o[..., 1] < t) & (sy[:, None] + ny[:, None] - 1 + o[..., 3] >= 0))
                visited[gy // t, gx // t] = int(np.sum(kept * nx[None, :] * ny[:, None]))
        return visited * self.read_tile_flags() if flagged else visited

    def bounds(self):
        self.frame_id += 1                  # this frame's tiles flagged with it (the scatter dispatch compares)
        for cs in (self.bounds_cs, self.fused_cs):
            if "u_frame" in cs:
                cs["u_frame"].value = self.frame_id
        self.height_tex.use(0)
        self.bounds_tex.bind_to_image(1, read=False, write=True)
        self.tile_flags.bind_to_image(2, read=False, write=True)
        self.bounds_cs.run(*self.bounds_groups)
        self.ctx.memory_barrier()

    def read_tile_flags(self) -> np.ndarray:
        """Which tiles the last bounds pass flagged (rows of tiles by columns): those some block's range reaches."""
        return np.frombuffer(self.tile_flags.read(), dtype=np.int32).reshape(self.fused_groups[::-1]) == self.frame_id

    def fused(self):
        (self.height_tex if self.scatter else self.beam_tex).use(0)
        if self.culled:
            self.bounds_tex.use(1)
            self.tile_flags.bind_to_image(2, read=True, write=False)
        if self.clears_map or self.clears_empty_tiles:
            # Part of the frame: the texel form adds its products to the map; the culled region with
            # empty_tiles = clear leaves its empty tiles' zeros to this clear.
            self.clear_map()
        self.map_tex.bind_to_image(0, read=self.clears_map, write=True)
        self.fused_cs.run(*self.fused_groups)
        self.ctx.memory_barrier()

    def passes(self):
        return ([("bounds", self.bounds)] if self.culled else []) + [("fused", self.fused)]

    def traffic(self):
        n2 = self.n * self.n
        if self.culled:
            nb2 = 16 * self.bounds_blocks ** 2
            clear = self.map_clear_traffic() if self.clears_empty_tiles else []
            return [("bounds", 4 * n2, nb2)] + clear + [("fused", 4 * n2 + nb2, 4 * n2)]
        if self.scatter:
            return (self.map_clear_traffic() if self.clears_map else []) + [("fused", 4 * n2, 4 * n2)]
        return super().traffic() + [("fused", 16 * n2, 4 * n2)]

    def gl_objects(self):
        return [self.fused_cs] + ([self.bounds_cs, self.bounds_tex, self.tile_flags] if self.culled else []) + super().gl_objects()
