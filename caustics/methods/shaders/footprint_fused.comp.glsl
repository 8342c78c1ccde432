#version 430
#extension GL_NV_shader_atomic_float : require
// two-pass-footprint-fused: two-pass-footprint's Pass 1 and Pass 2 (and its widths pass) in
// one dispatch.  The footprint two-pass adds to pixel (x, y), for every texel t of its window
// (|t - p + c| <= R per axis), w * fx * fy: the parts of t's box in the pixel's column and row
// (pass1_deposit.glsl).  Those are nonzero only for the pixels the box covers, about (W + 1)^2
// of them, so here one invocation per texel takes its beam, its widths from its neighbours'
// hits (footprint.glsl), and adds each of those products that the window admits to the map
// with a float atomic (MAP_ADD: the map image, or with MAP_BUFFER a storage buffer copied into it after the
// dispatch; the map cleared before it): no widths texture and no
// N sums per pixel through memory.  The products are Pass 1's expressions (hit - pixel =
// (texel - pixel) + d, integers exact); only their order of summation differs.
//   REFRACT_IN_TILE: the pre-pass is in the dispatch too.  A group of 16 x 16 texels refracts
//     its tile and the 2 texels around it that the widths' five-point differences reach
//     (20 x 20: 1.56 refractions a texel) into shared memory, so beams never reach memory.
//   otherwise: the beams are the pre-pass's texture, 9 fetched per texel.
// Defines: R, optionally REFRACT_IN_TILE (and then WEIGHT_UNIT as the pre-pass takes it), MAP_BUFFER.
layout(local_size_x = 16, local_size_y = 16) in;
#include "common.glsl"
#include "pass1_deposit.glsl"
#ifdef REFRACT_IN_TILE
#include "optics.glsl"
layout(binding = 0) uniform sampler2D u_height;           // R32F heights, metres relative to the mean depth
#define SPAN (16 + 4)                                      // the tile and 2 texels each side
shared vec4 s_beams[SPAN * SPAN];
#else
layout(binding = 0) uniform sampler2D u_beams;            // pre-pass output: (dx, dy, weight, facing_away)
#endif
layout(r32f, binding = 0) uniform image2D u_map;          // zero before the dispatch; products added atomically (unused with MAP_BUFFER)
uniform ivec2 u_centre;                                    // floor(o + 0.5): the flat-water shift, pixels

// The pixels along one axis that both the box (hit - texel centre d, width wd) and texel
// coordinate t's window reach: [max(box's first, t + c - R), min(box's last, t + c + R)].
// The box covers pixels with |t + d - x| < (1 + wd) / 2; d is clamped only to keep int() defined.
ivec2 reach(int t, float d, float wd, int c) {
    float half_span = 0.5 + 0.5 * wd;
    int lo = t + int(floor(clamp(d - half_span, -1.0e9, 1.0e9)));
    int hi = t + int(floor(clamp(d + half_span, -1.0e9, 1.0e9)));
    return ivec2(max(lo, t + c - R), min(hi, t + c + R));
}

#ifdef REFRACT_IN_TILE
vec2 hit_at(ivec2 q) { return s_beams[q.y * SPAN + q.x].xy; }
#endif

void main() {
    ivec2 t = ivec2(gl_GlobalInvocationID.xy);
#ifdef REFRACT_IN_TILE
    int n = textureSize(u_height, 0).x;
    ivec2 origin = ivec2(gl_WorkGroupID.xy) * 16 - 2;      // texel of shared slot 0 (unwrapped)
    for (int i = int(gl_LocalInvocationIndex); i < SPAN * SPAN; i += 256) {
        ivec2 q = ivec2(wrap_pixel(origin.x + i % SPAN, n), wrap_pixel(origin.y + i / SPAN, n));
        s_beams[i] = refract_beam(texelFetch(u_height, q, 0).r, fourth_order_slope(u_height, q, u_texel));
    }
    barrier();
    if (t.x >= n || t.y >= n) return;
    ivec2 l = ivec2(gl_LocalInvocationID.xy) + 2;          // this texel's slot
    vec4 b = s_beams[l.y * SPAN + l.x];
    if (!(b.z > 0.0)) return;
    vec2 wd = widths_from_neighbours(hit_at(l + ivec2(1, 0)), hit_at(l - ivec2(1, 0)), hit_at(l + ivec2(2, 0)),
                                     hit_at(l - ivec2(2, 0)), hit_at(l + ivec2(0, 1)), hit_at(l - ivec2(0, 1)),
                                     hit_at(l + ivec2(0, 2)), hit_at(l - ivec2(0, 2)));
#else
    int n = textureSize(u_beams, 0).x;
    if (t.x >= n || t.y >= n) return;
    vec4 b = texelFetch(u_beams, t, 0);
    if (!(b.z > 0.0)) return;
    vec2 wd = footprint_widths(u_beams, t);
#endif
    ivec2 xs = reach(t.x, b.x, wd.x, u_centre.x), ys = reach(t.y, b.y, wd.y, u_centre.y);
    for (int x = xs.x; x <= xs.y; ++x) {
        float w = x_weight(b, wd, float(t.x - x) + b.x);
        if (!(w > 0.0)) continue;
        int px = wrap_pixel(x, n);
        for (int y = ys.x; y <= ys.y; ++y) {
            float fy = y_factor(wd, b.y - float(y - t.y));
            if (fy > 0.0) MAP_ADD(ivec2(px, wrap_pixel(y, n)), w * fy);
        }
    }
}
