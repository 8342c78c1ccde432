#version 430
#ifdef CLUSTER_JOIN
#extension GL_KHR_shader_subgroup_clustered : require
#endif
// two-pass-fused, scatter form with a culled region (REGION_CULLED in two_pass_fused_scatter.comp.glsl):
// for each B x B block of texels, the range of offsets (pixel - texel, per axis) its beams can add to.
//
// A texel t adds to pixels t + o with o in {floor(d), floor(d) + 1} on each axis, and only where the
// window admits them: o in [c - R, c + R] (c the flat shift u_centre: k = c.x - o.x, jo = o.y - c.y,
// |k|, |jo| <= R), and only with a weight > 0.  The block's offsets are the union of its texels'; the
// scatter dispatch then visits only the blocks whose pixels so bounded reach its tile.  Each texel's
// {floor(d), floor(d) + 1} is widened by one on each side before the window clamps it: this dispatch
// refracts with the same code as the scatter dispatch, but a compiler may contract the two differently,
// and a floor that moves by one must not drop a product (not even at the window's edge).
// A block none of whose beams adds anywhere stores an empty range (lo > hi).
// Defines: R, B (block edge), TILE (the scatter dispatch's tile edge), COLUMNS (invocations a group, B / 2 a block) with ROWS (rows of blocks a group), or SERIAL_BLOCKS with G (below), optionally WEIGHT_UNIT,
// GATHER_HEIGHTS (SERIAL_BLOCKS: each texel's stencil from two textureGathers, as in the scatter dispatch; the
// columns always gather, a column's rows in pairs: the same height values either way) and BOUNDS_INTERVAL
// (the block's range from the box of its texels' heights and slopes, refracted once by interval arithmetic,
// instead of each texel refracted: below), CLUSTER_JOIN (the GPU layout: a block's B / 2 invocations joined by clustered
// subgroup min and max instead of through shared memory and a barrier, where subgroup_join found the clusters
// to be the blocks' columns: 0.91 of the interval pass's time on an H100, reports/benchmarks/bounds-probe-h100/).
#include "common.glsl"
#include "optics.glsl"
#include "tile_flags.glsl"
layout(binding = 0) uniform sampler2D u_height;
layout(rgba32i, binding = 1) writeonly uniform iimage2D u_bounds;   // (lo.x, lo.y, hi.x, hi.y) per block
uniform ivec2 u_centre;
// Every TILE x TILE tile of the map that some block's range reaches, flagged with this frame's number, so that the
// scatter dispatch can store a tile no block reaches as zeros without building its block list (most of a large
// map's tiles at a small R: 94% at 4096^2, R = 3, on the benchmark's scene).  A number, not a flag: no clear a frame.
layout(r32i, binding = 2) writeonly uniform iimage2D u_tile_flags;
uniform int u_frame;
#define EMPTY (1 << 29)
#define EMPTY_RANGE ivec4(EMPTY, EMPTY, -EMPTY, -EMPTY)
#define FACING_SLACK 1.0e-6      // cos_i below which a beam faces away in every compilation (a few ulps of 1)
#if defined(COLUMNS) && (COLUMNS % (B / 2)) != 0
#error "COLUMNS must be a multiple of B / 2: a block's invocations are joined within its group"
#endif
#if defined(COLUMNS) && ROWS != 1 && ROWS != B / 2
#error "ROWS: 1 or B / 2 rows of blocks a group (a block's cluster has B / 2 lanes to keep their joins)"
#endif
#if defined(COLUMNS) && (B % 2) != 0
#error "B must be even: a column's rows are read in pairs"
#endif

// Offsets fl .. fh (floors of the displacement, per axis) widened by one and clamped to the window, or empty.
ivec4 window_range(ivec2 fl, ivec2 fh) {
    ivec2 lo = max(fl - 1, u_centre - R), hi = min(fh + 2, u_centre + R);
    return (lo.x <= hi.x && lo.y <= hi.y) ? ivec4(lo, hi) : EMPTY_RANGE;
}

#ifdef BOUNDS_INTERVAL
// A block's range from intervals: each texel contributes its (height, dh/dx, dh/dy) to the block's box
// [lo, hi], and the box goes through refract_beam's expressions once, each as an interval (the products'
// four corners, the squares' zero, monotone functions at their ends), so the displacement's interval holds
// every texel's displacement whatever the texels' correlations (looser than the texels' own union, never
// narrower).  cos_t and k = eta cos_i - cos_t both grow with cos_i (cos_t >= eta cos_i since eta < 1), so
// their ends are those of cos_i.  The interval is widened by 1e-4 of its size and 0.01 pixel for the float
// rounding of some twenty operations (a few ulps each), and then, as a texel's range, by one pixel.
struct Range { vec3 lo; vec3 hi; };
Range range_empty() { return Range(vec3(3.0e38), vec3(-3.0e38)); }
Range range_from(vec3 s) { return Range(s, s); }
Range range_join(Range a, Range b) { return Range(min(a.lo, b.lo), max(a.hi, b.hi)); }
#ifdef CLUSTER_JOIN
Range cluster_join(Range a) { return Range(subgroupClusteredMin(a.lo, B / 2), subgroupClusteredMax(a.hi, B / 2)); }
#endif

vec2 iv_mul(vec2 a, vec2 b) {
    vec4 p = vec4(a.x * b.x, a.x * b.y, a.y * b.x, a.y * b.y);
    return vec2(min(min(p.x, p.y), min(p.z, p.w)), max(max(p.x, p.y), max(p.z, p.w)));
}
vec2 iv_sq(vec2 a) {
    vec2 q = a * a;
    return vec2(a.x <= 0.0 && a.y >= 0.0 ? 0.0 : min(q.x, q.y), max(q.x, q.y));
}
vec2 iv_scale(vec2 a, float k) { return k >= 0.0 ? a * k : a.yx * k; }

ivec4 block_range(Range r) {
    if (r.lo.x > r.hi.x) return EMPTY_RANGE;                  // no texel (a block outside the map)
    vec2 h = vec2(r.lo.x, r.hi.x), sx = vec2(r.lo.y, r.hi.y), sy = vec2(r.lo.z, r.hi.z);
    vec2 inv_len = inversesqrt((iv_sq(sx) + iv_sq(sy) + 1.0).yx);          // 1 / |N|, N = (-sx, -sy, 1)
    vec2 cos_raw = iv_mul(iv_scale(sx, u_light.x) + iv_scale(sy, u_light.y) - u_light.z, inv_len);
#ifndef WEIGHT_UNIT
    // No normal of the box faces the sun (by more than rounding: a texel at the edge may face it in the scatter
    // dispatch's compilation): no weight.
    if (!(cos_raw.y > -FACING_SLACK)) return EMPTY_RANGE;
#endif
    vec2 cos_i = max(cos_raw, 0.0);
    float eta = 1.0 / u_ior;
    vec2 cos_t = sqrt(max(1.0 - eta * eta * (1.0 - cos_i * cos_i), 0.0));
    vec2 k = eta * cos_i - cos_t;
    vec2 tx = eta * u_light.x + iv_mul(k, iv_mul(-sx.yx, inv_len));
    vec2 ty = eta * u_light.y + iv_mul(k, iv_mul(-sy.yx, inv_len));
    vec2 down = max(-eta * u_light.z - iv_mul(k, inv_len).yx, 1e-12);    // -t.z
    vec2 s = iv_mul(u_depth + h, 1.0 / down.yx);
    vec2 dx = iv_mul(s, tx) / u_texel, dy = iv_mul(s, ty) / u_texel;
    vec2 lo = vec2(dx.x, dy.x), hi = vec2(dx.y, dy.y);
    vec2 margin = 1.0e-4 * (hi - lo) + 1.0e-4 * max(abs(lo), abs(hi)) + 0.01;
    return window_range(ivec2(floor(clamp(lo - margin, -1.0e9, 1.0e9))), ivec2(floor(clamp(hi + margin, -1.0e9, 1.0e9))));
}
#else
// A block's range as the union of its texels' own: each texel refracted with the scatter dispatch's code.
// Each texel's {floor(d), floor(d) + 1} widened by one (window_range) covers a floor that two compilations
// round differently.
struct Range { ivec4 r; };
Range range_empty() { return Range(EMPTY_RANGE); }
Range range_from(vec3 s) {
    vec4 b = refract_beam(s.x, s.yz);
#ifndef WEIGHT_UNIT
    // A texel that faces the sun by less than rounding (no weight here) may face it in the scatter dispatch's
    // compilation, with a weight of that rounding's size: kept.
    if (!(b.z > 0.0) && !(-dot(u_light, normalize(vec3(-s.yz, 1.0))) > -FACING_SLACK)) return range_empty();
#endif
    ivec2 fl = ivec2(floor(clamp(b.xy, -1.0e9, 1.0e9)));
    return Range(window_range(fl, fl));
}
Range range_join(Range a, Range b) { return Range(ivec4(min(a.r.xy, b.r.xy), max(a.r.zw, b.r.zw))); }
#ifdef CLUSTER_JOIN
Range cluster_join(Range a) { return Range(ivec4(subgroupClusteredMin(a.r.xy, B / 2), subgroupClusteredMax(a.r.zw, B / 2))); }
#endif
ivec4 block_range(Range r) { return r.r; }
#endif

// Stores the block's range and flags the tiles it reaches (the scatter dispatch's test of a block against a tile,
// for every tile and every place the block's periods meet it).
void store_block(ivec2 block, ivec4 r, int n) {
    imageStore(u_bounds, block, r);
    if (r.x > r.z || r.y > r.w) return;                     // no beam of the block adds anywhere
    ivec2 t0 = block * B, last = t0 + min(ivec2(B), ivec2(n) - t0) - 1;
    ivec4 tx = tiles_covered(t0.x + r.x, last.x + r.z, n), ty = tiles_covered(t0.y + r.y, last.y + r.w, n);
    for (int a = 0; a < 2; ++a)
        for (int c = 0; c < 2; ++c) {
            ivec2 lo = ivec2(a == 0 ? tx.x : tx.z, c == 0 ? ty.x : ty.z), hi = ivec2(a == 0 ? tx.y : tx.w, c == 0 ? ty.y : ty.w);
            for (int j = lo.y; j <= hi.y; ++j)
                for (int i = lo.x; i <= hi.x; ++i) imageStore(u_tile_flags, ivec2(i, j), ivec4(u_frame));
        }
}

#ifdef SERIAL_BLOCKS
// Texel t's surface (height, slopes), read as the scatter dispatch reads it, and its range.
vec3 surface_of(ivec2 t, int n) {
#ifdef GATHER_HEIGHTS
    return surface_gathered(u_height, t, 1.0 / float(n));
#else
    return surface_texel(u_height, t, n);
#endif
}
Range range_of(ivec2 t, int n) { return range_from(surface_of(t, n)); }

// One invocation a block, its texels in turn (llvmpipe: a group per core costs more than the loop, and
// 8 x 8 invocations a block made 4096 groups at 512^2), G x G blocks a group.
layout(local_size_x = G, local_size_y = G) in;
void main() {
    int n = textureSize(u_height, 0).x;
    ivec2 block = ivec2(gl_GlobalInvocationID.xy);
    ivec2 t0 = block * B;
    if (t0.x >= n || t0.y >= n) return;
    Range range = range_empty();
    for (int j = 0; j < B && t0.y + j < n; ++j)
        for (int i = 0; i < B && t0.x + i < n; ++i) range = range_join(range, range_of(t0 + ivec2(i, j), n));
    store_block(block, block_range(range), n);
}
#else
// A GPU: an invocation two columns of a block (their 2B texels' heights read, then their union in registers), BG
// blocks side by side a group, so a warp's lanes read consecutive texels of a row; a block's B / 2 invocations (its
// cluster) are then joined, by clustered subgroup operations (CLUSTER_JOIN) or through shared memory.  Two columns
// an invocation: the two gathers a pair of rows then hold both columns and their outer neighbours (B + 2 gathers for
// 2B texels, half of one column's; B + 1 for each row of blocks after a group's first, whose gather above is the
// last one below).  A group takes ROWS (1 or B / 2) blocks down each of its columns in turn, and lane
// j of a block's cluster keeps the join of the j-th: with ROWS = B / 2 the block's range (block_range: by intervals,
// some 150 instructions) is worked out by every lane at once, not by one lane in B / 2 while the rest wait (with a
// column an invocation and B rows: 0.96 of the pass's time at 4096^2 on an H100, 0.92 at 2048^2; with a B-th of the
// groups, 1.3x slower at 1024^2, and slower refracting each texel, whose block_range is a copy: ROWS = 1 there).
// (An invocation a texel, a group a block, joined by four shared atomics a texel on the block's four bounds:
// 0.167 ms at 4096^2 on an H100, more than the whole region's frame at R = 3, its 64 lanes contending for each address.)
#define CLUSTER (B / 2)              // invocations a block
#define BG (COLUMNS / CLUSTER)       // blocks a group (COLUMNS: invocations a group, a layout needs a literal)
layout(local_size_x = COLUMNS) in;
#ifndef CLUSTER_JOIN
shared Range s_columns[COLUMNS];
#endif
// The union of texel (x, y)'s range into r, for a texel in the map.
void add_texel(inout Range r, int x, int y, int n, float h, float west, float east, float south, float north) {
    if (x < n && y < n) r = range_join(r, range_from(vec3(h, central_slope_of(west, east, south, north))));
}
void main() {
    int n = textureSize(u_height, 0).x;
    int lane = int(gl_LocalInvocationID.x);
    int x = (int(gl_WorkGroupID.x) * BG + lane / CLUSTER) * B + 2 * (lane % CLUSTER);   // columns x and x + 1
    int first_row = int(gl_WorkGroupID.y) * ROWS;                                        // the group's first row of blocks
    float inv_n = 1.0 / float(n);
    Range mine = range_empty();      // the cluster's join of block row first_row + lane % CLUSTER (lane % CLUSTER < ROWS)
    // Rows y0 - 1 and y0 of both columns: for the next row of blocks, the gather of this one's last two rows.
    vec4 above = textureGather(u_height, vec2(float(x + 1), float(first_row * B)) * inv_n);
    for (int k = 0; k < ROWS; ++k) {
        int y0 = (first_row + k) * B;
        // Both columns' heights and their outer neighbours' from two textureGathers a pair of rows and one each above
        // and below: the same values as the serial layout's surface_of.  A gather at the corner (cx, cy) holds texels
        // cx - 1, cx by cy - 1, cy as (x-1, y), (x, y), (x, y-1), (x-1, y-1) (surface_gathered).  For j = -1 .. B:
        // a[j + 1], b[j + 1] = h(x, y0 + j), h(x + 1, y0 + j); for j = 0 .. B - 1: w[j], e[j] = h(x - 1, y0 + j),
        // h(x + 2, y0 + j).
        float a[B + 2], b[B + 2], w[B], e[B];
        for (int p = 0; p < B / 2; ++p) {
            float cy = float(y0 + 2 * p + 1);
            vec4 left = textureGather(u_height, vec2(float(x), cy) * inv_n);        // columns x - 1, x
            vec4 right = textureGather(u_height, vec2(float(x + 2), cy) * inv_n);   // columns x + 1, x + 2
            w[2 * p] = left.w; w[2 * p + 1] = left.x; a[2 * p + 1] = left.z; a[2 * p + 2] = left.y;
            b[2 * p + 1] = right.w; b[2 * p + 2] = right.x; e[2 * p] = right.z; e[2 * p + 1] = right.y;
        }
        vec4 below = textureGather(u_height, vec2(float(x + 1), float(y0 + B)) * inv_n);   // rows y0 + B - 1, y0 + B
        a[0] = above.w; b[0] = above.z; a[B + 1] = below.x; b[B + 1] = below.y;
        above = below;
        Range range = range_empty();
        for (int j = 0; j < B; ++j) {
            add_texel(range, x, y0 + j, n, a[j + 1], w[j], b[j + 1], a[j], a[j + 2]);
            add_texel(range, x + 1, y0 + j, n, b[j + 1], a[j + 1], e[j], b[j], b[j + 2]);
        }
#ifdef CLUSTER_JOIN
        range = cluster_join(range);     // every lane of the cluster is here: none has left the loop early
#else
        s_columns[lane] = range;
        memoryBarrierShared();
        barrier();
        for (int i = 0; i < CLUSTER; ++i) range = range_join(range, s_columns[lane - lane % CLUSTER + i]);
        barrier();                       // read before the next row of blocks overwrites it
#endif
        if (lane % CLUSTER == k) mine = range;
    }
    ivec2 block = ivec2(x / B, first_row + lane % CLUSTER);
    if (lane % CLUSTER < ROWS && block.x * B < n && block.y * B < n) store_block(block, block_range(mine), n);
}
#endif
