#version 430
#extension GL_NV_shader_atomic_float : require
// two-pass-fused, texel form: the scatter form's four products per texel (see
// two_pass_fused_scatter.comp.glsl for why a texel adds to at most four pixels), but with
// each texel refracted exactly once per frame.  The scatter form gives each work group a
// tile of the *map* and so refracts the (T + 2R)^2 texels whose windows reach it: a halo
// of ((T + 2R) / T)^2 refractions per pixel (1.5x at T = 64, R = 7; 3.8x at R = 31).
// Here a group owns a T x T tile of *texels* and the halo moves to the output: the map is
// cleared before the dispatch and every product is added to it with an image float atomic.
//   SHARED_ACCUM: products gather first in a shared accumulator over the pixels the tile's
//     windows can reach (tile shifted by the flat shift, widened by R: (T + 2R)^2), then
//     each nonzero entry goes to the map with one atomic: ~1 global atomic per pixel when
//     beams spread little, instead of up to 4 per texel.
//   otherwise: each product is its own atomic on the map (no shared memory, no barrier;
//     the form for any R, and the one with the most texels in flight).
// The window test (|k|, |jo| <= R) is the two-pass's, on the unwrapped offsets, so each
// product lands where the two-pass's sum puts it, for any map size (a texel appearing
// twice in a window that wraps the map is added twice, as there).  Sums are in atomic
// order: equal to the two-pass to float rounding, not bit for bit.
// Defines: R, T (texels per tile edge), L (invocations per edge: L x L), optionally SHARED_ACCUM, WEIGHT_UNIT.
#include "common.glsl"
#include "optics.glsl"
layout(local_size_x = L, local_size_y = L) in;
layout(binding = 0) uniform sampler2D u_height;           // R32F heights, metres relative to the mean depth
layout(r32f, binding = 0) uniform image2D u_map;          // zero before the dispatch; products added atomically
uniform ivec2 u_centre;                                    // floor(o + 0.5): the flat-water shift, pixels
#ifdef SHARED_ACCUM
#define W (T + 2 * R)                                      // pixels per edge the tile's windows can reach
#define STRIDE (W + 1)                                     // rows padded by one float: fewer bank conflicts
shared float s_map[W * STRIDE];
#endif

// q: the pixel less the group's origin, in [0, T + 2R) on both axes (the window test bounds it);
// base: the origin wrapped into the map, so the pixel wraps with subtractions, not a division.
void add_product(ivec2 q, ivec2 base, float v, int n) {
#ifdef SHARED_ACCUM
    atomicAdd(s_map[q.y * STRIDE + q.x], v);
#else
    imageAtomicAdd(u_map, ivec2(wrap_up(base.x + q.x, n), wrap_up(base.y + q.y, n)), v);
#endif
}

void main() {
    int n = textureSize(u_height, 0).x;
    ivec2 g = ivec2(gl_WorkGroupID.xy) * T;
    ivec2 l = ivec2(gl_LocalInvocationID.xy);
    // Pixel (unwrapped) of the accumulator's first entry: texel g's window starts R left of g + centre.
    ivec2 origin = g + u_centre - ivec2(R);
    ivec2 base = ivec2(wrap(origin.x, n), wrap(origin.y, n));
#ifdef SHARED_ACCUM
    for (int i = l.y * L + l.x; i < W * STRIDE; i += L * L) s_map[i] = 0.0;
    barrier();
#endif
    for (int j = l.y; j < T && g.y + j < n; j += L) {
        int ty = g.y + j;
        for (int i = l.x; i < T && g.x + i < n; i += L) {
            int tx = g.x + i;
            vec4 b = refract_texel(u_height, ivec2(tx, ty), n);
            if (!(b.z > 0.0)) continue;
            ivec2 p0 = first_pixel(ivec2(tx, ty), b);
            for (int a = 0; a < 2; ++a) {
                int x = p0.x + a;
                // The two-pass's x tent of pixel x for this texel, inside its window only.
                if (abs(tx - x + u_centre.x) > R) continue;
                float w = b.z * max(0.0, 1.0 - abs(float(tx - x) + b.x));
                if (!(w > 0.0)) continue;
                for (int c = 0; c < 2; ++c) {
                    int y = p0.y + c;
                    if (abs(y - u_centre.y - ty) > R) continue;
                    float ay = max(0.0, 1.0 - abs(b.y - float(y - ty)));
                    if (ay > 0.0) add_product(ivec2(x, y) - origin, base, w * ay, n);
                }
            }
        }
    }
#ifdef SHARED_ACCUM
    barrier();
    for (int i = l.y * L + l.x; i < W * W; i += L * L) {
        float v = s_map[(i / W) * STRIDE + i % W];
        if (v != 0.0) imageAtomicAdd(u_map, ivec2(wrap_up(base.x + i % W, n), wrap_up(base.y + i / W, n)), v);
    }
#endif
}
