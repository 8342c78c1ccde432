#version 430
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
// Defines: R, B (block edge), optionally WEIGHT_UNIT, SERIAL_BLOCKS with G (below).
#include "common.glsl"
#include "optics.glsl"
layout(binding = 0) uniform sampler2D u_height;
layout(rgba32i, binding = 1) writeonly uniform iimage2D u_bounds;   // (lo.x, lo.y, hi.x, hi.y) per block
uniform ivec2 u_centre;
#define EMPTY (1 << 29)

// The offsets texel t can add to, widened by one, or an empty range.
ivec4 texel_range(ivec2 t, int n) {
    vec4 b = refract_texel(u_height, t, n);
    if (b.z > 0.0) {
        ivec2 fl = ivec2(floor(clamp(b.xy, -1.0e9, 1.0e9)));
        ivec2 lo = max(fl - 1, u_centre - R), hi = min(fl + 2, u_centre + R);
        if (lo.x <= hi.x && lo.y <= hi.y) return ivec4(lo, hi);
    }
    return ivec4(EMPTY, EMPTY, -EMPTY, -EMPTY);
}

ivec4 union_of(ivec4 a, ivec4 b) { return ivec4(min(a.xy, b.xy), max(a.zw, b.zw)); }

#ifdef SERIAL_BLOCKS
// One invocation a block, its texels in turn (llvmpipe: a group per core costs more than the loop, and
// 8 x 8 invocations a block made 4096 groups at 512^2), G x G blocks a group.
layout(local_size_x = G, local_size_y = G) in;
void main() {
    int n = textureSize(u_height, 0).x;
    ivec2 block = ivec2(gl_GlobalInvocationID.xy);
    ivec2 t0 = block * B;
    if (t0.x >= n || t0.y >= n) return;
    ivec4 range = ivec4(EMPTY, EMPTY, -EMPTY, -EMPTY);
    for (int j = 0; j < B && t0.y + j < n; ++j)
        for (int i = 0; i < B && t0.x + i < n; ++i) range = union_of(range, texel_range(t0 + ivec2(i, j), n));
    imageStore(u_bounds, block, range);
}
#else
// One invocation a texel, a group a block (a GPU: enough invocations in flight), the union by shared atomics.
layout(local_size_x = B, local_size_y = B) in;
shared int s_lo_x, s_lo_y, s_hi_x, s_hi_y;
void main() {
    int n = textureSize(u_height, 0).x;
    ivec2 t = ivec2(gl_GlobalInvocationID.xy);
    if (gl_LocalInvocationIndex == 0u) {
        s_lo_x = EMPTY; s_lo_y = EMPTY; s_hi_x = -EMPTY; s_hi_y = -EMPTY;
    }
    barrier();
    if (t.x < n && t.y < n) {       // the last blocks of a map that is no multiple of B are partial
        ivec4 r = texel_range(t, n);
        if (r.x <= r.z) {
            atomicMin(s_lo_x, r.x); atomicMin(s_lo_y, r.y); atomicMax(s_hi_x, r.z); atomicMax(s_hi_y, r.w);
        }
    }
    barrier();
    if (gl_LocalInvocationIndex == 0u)
        imageStore(u_bounds, ivec2(gl_WorkGroupID.xy), ivec4(s_lo_x, s_lo_y, s_hi_x, s_hi_y));
}
#endif
