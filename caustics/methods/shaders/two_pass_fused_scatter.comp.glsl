#version 430
#extension GL_NV_shader_atomic_float : require
// two-pass-fused, scatter form: the pre-pass, Pass 1 and Pass 2 in one dispatch; neither
// the beams nor the N = 2R+1 partial sums per pixel reach memory.
//
// The two-pass's map at pixel (x, y) is the sum over the window's texels (x - cx + k,
// y - cy - jo), k and jo in [-R, R], of w * ax * ay with ax = max(0, 1 - |(k - cx) + dx|)
// and ay = max(0, 1 - |dy - (jo + cy)|).  Each tent is nonzero for at most two pixels:
// for texel column t, ax > 0 only at x = t + floor(dx) and x + 1 (every other integer is
// >= 1 away, in float too).  So a texel adds to at most four pixels, and a work group
// that owns a T x T tile of the map visits the texels whose window can reach it (the tile
// widened by R on each side, less the flat shift (cx, cy)), refracts each one itself
// (optics.glsl, the pre-pass's code), and adds its (up to) four products, the two-pass's
// tents and only where the window admits them (|k|, |jo| <= R), into the tile's
// accumulator in shared memory.  Per output pixel that is ((T + 2R) / T)^2
// texels instead of Pass 1's N and Pass 2's N.  The sums' order differs from the two-pass
// (and between runs on a GPU: float atomics), so the map equals it to float rounding.
// Defines: R, T (tile edge), L (invocations per edge: L x L), optionally STAGE_HEIGHTS, WEIGHT_UNIT,
// LIST_LANES (the region dealt out as one list, not by columns: ScatterTile.list_lanes), GATHER_HEIGHTS
// (each texel's stencil from two textureGathers of the repeating texture at its unwrapped index: no
// wrapped indices at all, so the region loops step plain integers), REGION_CULLED with B, CAP and MAP_N
// (below: only the B x B blocks of the region whose beams can land in the tile; MAP_N the map's size) and
// optionally MAP_CLEARED (store_zeros).
// ABLATE_* are timing diagnostics for scripts/gpu_fused_ablation.py, never a method's: each takes one
// cost out of the frame, so its map is wrong.  ABLATE_ATOMICS adds to the accumulator without atomics
// (lanes that meet race), ABLATE_INT_ATOMICS adds fixed-point integers (the hardware's native shared
// atomic), ABLATE_FETCHES refracts from the texel's own height alone (one fetch, not five),
// ABLATE_OPTICS replaces the refraction by a beam a few flops make from that one height.
#include "common.glsl"
#include "optics.glsl"
layout(local_size_x = L, local_size_y = L) in;
layout(binding = 0) uniform sampler2D u_height;           // R32F heights, metres relative to the mean depth
layout(r32f, binding = 0) writeonly uniform image2D u_map;
uniform ivec2 u_centre;                                    // floor(o + 0.5): the flat-water shift, pixels
#define W (T + 2 * R)                                      // texels per edge whose window reaches the tile
// The tile's accumulator with a border of one pixel on every side (pixels -1 .. T per axis, so a beam's 2 x 2
// products need no test of their own), rows of T + 3 floats: an odd stride, so the lanes of a warp that land in
// the same column of adjacent rows hit different shared-memory banks.
#define STRIDE (T + 3)
#define ACCUM_CELLS ((T + 2) * STRIDE)
int accum_index(int x, int y) { return (y + 1) * STRIDE + x + 1; }
#if (defined(STAGE_HEIGHTS) || defined(GATHER_HEIGHTS)) && (defined(ABLATE_FETCHES) || defined(ABLATE_OPTICS))
#error "ABLATE_FETCHES and ABLATE_OPTICS time the fetched heights, not STAGE_HEIGHTS or GATHER_HEIGHTS"
#endif
#if defined(STAGE_HEIGHTS) && defined(REGION_CULLED)
#error "STAGE_HEIGHTS stages the whole region: not with REGION_CULLED"
#endif
#if defined(STAGE_HEIGHTS) && defined(GATHER_HEIGHTS)
#error "STAGE_HEIGHTS and GATHER_HEIGHTS: two ways of reading the heights"
#endif
#ifdef ABLATE_INT_ATOMICS
shared uint s_map[ACCUM_CELLS];
#define ACCUMULATE(i, v) atomicAdd(s_map[i], uint((v) * 65536.0))
#define ACCUMULATED(i) (float(s_map[i]) / 65536.0)
#define ZERO 0u
#else
shared float s_map[ACCUM_CELLS];
#ifdef ABLATE_ATOMICS
#define ACCUMULATE(i, v) s_map[i] += (v)
#else
#define ACCUMULATE(i, v) atomicAdd(s_map[i], v)
#endif
#define ACCUMULATED(i) s_map[i]
#define ZERO 0.0
#endif
#ifdef REGION_CULLED
// Where the region's beams can land, per B x B block of texels (two_pass_fused_bounds.comp.glsl):
// offsets (pixel - texel) lo.xy .. hi.xy; the blocks of the region that can reach the tile, listed.
layout(binding = 1) uniform isampler2D u_bounds;
// This frame's number where some block's range reaches the tile (two_pass_fused_bounds.comp.glsl's store_block).
layout(r32i, binding = 2) readonly uniform iimage2D u_tile_flags;
uniform int u_frame;
shared ivec4 s_blocks[CAP];        // (unwrapped start, wrapped start) of each block kept
shared int s_kept;
#endif
#ifdef STAGE_HEIGHTS
// The region's heights with a one-texel border (the slopes' neighbours), staged once per group:
// one texture fetch per texel instead of five.  Texel (i, j) of the region is s_h[(j + 1) * HW + i + 1].
#define HW (W + 2)
shared float s_h[HW * HW];
#endif

#ifdef REGION_CULLED
// The tile at g stored as zeros (a tile that keeps no block), unless the frame cleared the map first (MAP_CLEARED:
// FusedOptions.empty_tiles = clear, a dispatch of its own: GLMethod.clear_map).
void store_zeros(ivec2 g, ivec2 l, int n) {
#ifdef MAP_CLEARED
    return;
#endif
    for (int i = l.y * L + l.x; i < T * T; i += L * L) {
        ivec2 q = g + ivec2(i % T, i / T);
        if (q.x < n && q.y < n) imageStore(u_map, q, vec4(0.0));
    }
}

// The linear index p nb + k of the block holding unwrapped texel u: block k of period p (nb a period).
int block_id(int u, int n, int nb) { return floor_div(u, n) * nb + wrap(u, n) / B; }
#endif

// Region texel (i, j), unwrapped (tx, ty) = origin + (i, j), at wrapped index `texel` (unused with
// GATHER_HEIGHTS): refracts it and adds its (up to) four products to the tile's accumulator.
void add_texel(int i, int j, ivec2 origin, ivec2 texel, ivec2 g, int n) {
    int tx = origin.x + i, ty = origin.y + j;
#ifdef STAGE_HEIGHTS
    int si = (j + 1) * HW + i + 1;
    vec4 b = refract_beam(s_h[si], central_slope_of(s_h[si - 1], s_h[si + 1], s_h[si - HW], s_h[si + HW]));
#elif defined(ABLATE_OPTICS)
    float h = texelFetch(u_height, texel, 0).r;
    vec4 b = vec4(h * 1.0e3, h * 7.0e2, 1.0, 0.0);
#elif defined(ABLATE_FETCHES)
    float h = texelFetch(u_height, texel, 0).r;
    vec4 b = refract_beam(h, vec2(h, -h) * 10.0);
#elif defined(GATHER_HEIGHTS)
    vec4 b = refract_texel_gathered(u_height, ivec2(tx, ty), 1.0 / float(n));
#else
    vec4 b = refract_texel(u_height, texel, n);
#endif
    if (!(b.z > 0.0)) return;
    // The beam lands between pixels p0 and p0 + 1 on each axis, p0 = t + floor(d) (first_pixel), where
    // the two-pass's tents max(0, 1 - |(t - x) + d|) are 1 - f and f, f = d - floor(d) (one rounding at
    // most, as in the two-pass's own tent at p0; exact unless -0.5 < d < 0).  Pixel p0.x + a sees the texel at window offset
    // k = tx - x + cx = kx - a, pixel p0.y + c at jo = y - cy - ty = ky + c; only |k|, |jo| <= R count.
    vec2 d = clamp(b.xy, -1.0e9, 1.0e9);
    vec2 fl = floor(d);
    vec2 f = d - fl;
    ivec2 q0 = ivec2(tx, ty) + ivec2(fl) - g;                // p0 in the tile's coordinates
    // The accumulator has a border of one pixel (ACCUM_BORDER): a beam whose 2 x 2 pixels touch the tile adds
    // all four products, those outside the window as zeros (x + 0 = x) and those on the border to cells
    // never stored, with no test per product (the GPU's instruction issue is what bounds this loop).
    if (any(lessThan(q0, ivec2(-1))) || any(greaterThanEqual(q0, ivec2(T)))) return;
    int kx = u_centre.x - int(fl.x), ky = int(fl.y) - u_centre.y;
    float ax0 = abs(kx) <= R ? 1.0 - f.x : 0.0, ax1 = abs(kx - 1) <= R ? f.x : 0.0;
    float ay0 = abs(ky) <= R ? 1.0 - f.y : 0.0, ay1 = abs(ky + 1) <= R ? f.y : 0.0;
    if (ax0 + ax1 == 0.0 || ay0 + ay1 == 0.0) return;    // the window admits none of its pixels
    float w0 = b.z * ax0, w1 = b.z * ax1;
    int at = accum_index(q0.x, q0.y);
    ACCUMULATE(at, w0 * ay0);
    ACCUMULATE(at + 1, w1 * ay0);
    ACCUMULATE(at + STRIDE, w0 * ay1);
    ACCUMULATE(at + STRIDE + 1, w1 * ay1);
}

void main() {
#ifdef REGION_CULLED
    // The map's size a constant: every lane finds the region's first and last blocks (block_id: floor_div and
    // wrap by n), and eight integer divisions by a runtime n cost each lane more than the rest of a culled
    // dispatch with next to nothing to visit (an H100 at 4096^2, R = 3: reports/benchmarks/scatter-probe-h100/).
    const int n = MAP_N;
#else
    int n = textureSize(u_height, 0).x;
#endif
    ivec2 g = ivec2(gl_WorkGroupID.xy) * T;
    ivec2 l = ivec2(gl_LocalInvocationID.xy);
#ifdef REGION_CULLED
    // A tile no block reaches (the bounds pass did not flag it this frame) is zero: stored as such with no block list,
    // no barrier.  The flag is the group's (one address), so the whole group leaves here or none of it does.
    if (imageLoad(u_tile_flags, ivec2(gl_WorkGroupID.xy)).r != u_frame) {
        store_zeros(g, l, n);
        return;
    }
    // The accumulator is cleared only once the tile is known to keep a block (below).
    if (l.x == 0 && l.y == 0) s_kept = 0;
#else
    for (int i = l.y * L + l.x; i < ACCUM_CELLS; i += L * L) s_map[i] = ZERO;
#endif
    barrier();
    // Texel (i, j) of the region is unwrapped texel g - centre - R + (i, j).
    ivec2 origin = g - u_centre - ivec2(R);
#ifdef STAGE_HEIGHTS
    for (int i = l.y * L + l.x; i < HW * HW; i += L * L)
        s_h[i] = texelFetch(u_height, ivec2(wrap(origin.x - 1 + i % HW, n), wrap(origin.y - 1 + i / HW, n)), 0).r;
    barrier();
#endif
#if defined(REGION_CULLED)
    // The region's texels [origin, origin + W) by blocks: block b of period p starts at unwrapped texel
    // p n + b B (B texels, fewer in a map's last block where B does not divide n), so the blocks met
    // along an axis are consecutive in the linear index p nb + b, whatever R and n (a window wider than
    // the map meets each block several times, each at its own unwrapped place, as the sums do).
    int nb = (n + B - 1) / B;
    ivec2 first = ivec2(block_id(origin.x, n, nb), block_id(origin.y, n, nb));
    ivec2 last = ivec2(block_id(origin.x + W - 1, n, nb), block_id(origin.y + W - 1, n, nb));
    ivec2 blocks = last - first + 1;
    for (int q = l.y * L + l.x; q < blocks.x * blocks.y; q += L * L) {
        ivec2 id = first + ivec2(q % blocks.x, q / blocks.x);
        ivec2 period = ivec2(floor_div(id.x, nb), floor_div(id.y, nb));
        ivec2 wrapped = (id - period * nb) * B;                 // the block's first texel in [0, n)
        ivec2 start = period * n + wrapped;                     // ... and where the region meets it
        ivec4 o = texelFetch(u_bounds, wrapped / B, 0);
        ivec2 lo = start + o.xy - g, hi = start + min(ivec2(B), ivec2(n) - wrapped) - 1 + o.zw - g;
        if (lo.x < T && hi.x >= 0 && lo.y < T && hi.y >= 0) s_blocks[atomicAdd(s_kept, 1)] = ivec4(start, wrapped);
    }
    barrier();
    int kept = s_kept;
    // A tile no block's beams reach (most of a large map's tiles at a small R: a window truncates most beams)
    // is zero: stored as such, with no accumulator to clear or read.  kept is the group's (read after the
    // barrier), so the whole group leaves here or none of it does, and the barriers below stay uniform.
    if (kept == 0) {
        store_zeros(g, l, n);
        return;
    }
    for (int i = l.y * L + l.x; i < ACCUM_CELLS; i += L * L) s_map[i] = ZERO;
    barrier();
#if (L * L) % (B * B) == 0
    // Each invocation keeps its texel of a block, BPS blocks a step (one on llvmpipe, where the block
    // is then the same for the whole group: one load, not one per lane).
    const int BPS = (L * L) / (B * B);
    int lane = l.y * L + l.x;
    ivec2 within = ivec2(lane % B, (lane / B) % B);
    for (int k = lane / (B * B); k < kept; k += BPS) {
        ivec4 blk = s_blocks[k];
#else
    for (int q = l.y * L + l.x; q < kept * B * B; q += L * L) {
        ivec4 blk = s_blocks[q / (B * B)];
        ivec2 within = ivec2(q % B, (q / B) % B);
#endif
        if (blk.z + within.x < n && blk.w + within.y < n)       // a partial block's texels only
            add_texel(blk.x + within.x - origin.x, blk.y + within.y - origin.y, origin, blk.zw + within, g, n);
    }
#elif defined(GATHER_HEIGHTS) && defined(LIST_LANES)
    for (int q = l.y * L + l.x; q < W * W; q += L * L) add_texel(q % W, q / W, origin, ivec2(0), g, n);
#elif defined(GATHER_HEIGHTS)
    for (int j = l.y; j < W; j += L)
        for (int i = l.x; i < W; i += L) add_texel(i, j, origin, ivec2(0), g, n);
#elif defined(LIST_LANES)
    // The W x W region dealt out to the L x L invocations as one list, row after row (q = j W + i).
    // Where W is well short of a multiple of L (W = 70 at T = 64, R = 3, L = 32) the column layout
    // below leaves many lanes idle in each row's last step; the list fills every lane but the last
    // step's, for a division by the constant W (a multiply and shifts) and a wrap per texel.
    ivec2 wrapped = ivec2(wrap(origin.x, n), wrap(origin.y, n));
    for (int q = l.y * L + l.x; q < W * W; q += L * L) {
        int i = q % W, j = q / W;
        add_texel(i, j, origin, ivec2(wrap_up(wrapped.x + i, n), wrap_up(wrapped.y + j, n)), g, n);
    }
#else
    // Invocation (lx, ly) takes region columns lx, lx + L, ... of rows ly, ly + L, ...: its wrapped
    // index is stepped along (one wrap per invocation, then a subtraction where a step crosses the edge).
    int row = wrap(origin.y + l.y, n);
    int col0 = wrap(origin.x + l.x, n);
    for (int j = l.y; j < W; j += L) {
        int col = col0;
        for (int i = l.x; i < W; i += L) {
            add_texel(i, j, origin, ivec2(col, row), g, n);
            for (col += L; col >= n; col -= n) {}
        }
        for (row += L; row >= n; row -= n) {}
    }
#endif
    barrier();
    for (int i = l.y * L + l.x; i < T * T; i += L * L) {
        ivec2 q = g + ivec2(i % T, i / T);
        if (q.x < n && q.y < n) imageStore(u_map, q, vec4(ACCUMULATED(accum_index(i % T, i / T))));
    }
}
