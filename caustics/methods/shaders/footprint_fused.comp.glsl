#version 430
#extension GL_NV_shader_atomic_float : require
// two-pass-footprint-fused: two-pass-footprint's Pass 1 and Pass 2 (and its widths pass) in
// one dispatch after the five-point pre-pass.  The footprint two-pass adds to pixel (x, y),
// for every texel t of its window (|t - p + c| <= R per axis), w * fx * fy: the parts of
// t's box in the pixel's column and row (pass1_deposit.glsl).  Those are nonzero only for
// the pixels the box covers, about (W + 1)^2 of them, so here one invocation per texel
// takes its beam, its widths from its neighbours' hits (footprint.glsl), and adds each of
// those products that the window admits to the map with an image float atomic (the map
// cleared before the dispatch): no widths texture and no N sums per pixel through memory.
// The products are Pass 1's expressions (hit - pixel = (texel - pixel) + d, integers exact);
// only their order of summation differs.
// Defines: R.
layout(local_size_x = 16, local_size_y = 16) in;
#include "common.glsl"
#include "pass1_deposit.glsl"
layout(binding = 0) uniform sampler2D u_beams;            // pre-pass output: (dx, dy, weight, facing_away)
layout(r32f, binding = 0) uniform image2D u_map;          // zero before the dispatch; products added atomically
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

void main() {
    ivec2 t = ivec2(gl_GlobalInvocationID.xy);
    int n = textureSize(u_beams, 0).x;
    if (t.x >= n || t.y >= n) return;
    vec4 b = texelFetch(u_beams, t, 0);
    if (!(b.z > 0.0)) return;
    vec2 wd = footprint_widths(u_beams, t);
    ivec2 xs = reach(t.x, b.x, wd.x, u_centre.x), ys = reach(t.y, b.y, wd.y, u_centre.y);
    for (int x = xs.x; x <= xs.y; ++x) {
        float w = x_weight(b, wd, float(t.x - x) + b.x);
        if (!(w > 0.0)) continue;
        int px = wrap_pixel(x, n);
        for (int y = ys.x; y <= ys.y; ++y) {
            float fy = y_factor(wd, b.y - float(y - t.y));
            if (fy > 0.0) imageAtomicAdd(u_map, ivec2(px, wrap_pixel(y, n)), w * fy);
        }
    }
}
