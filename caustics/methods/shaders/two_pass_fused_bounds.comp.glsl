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
// Defines: R, B (block edge), COLUMNS (B x blocks a group) or SERIAL_BLOCKS with G (below), optionally WEIGHT_UNIT
// and GATHER_HEIGHTS (each texel's stencil from two textureGathers, as in the scatter dispatch).
#include "common.glsl"
#include "optics.glsl"
layout(binding = 0) uniform sampler2D u_height;
layout(rgba32i, binding = 1) writeonly uniform iimage2D u_bounds;   // (lo.x, lo.y, hi.x, hi.y) per block
uniform ivec2 u_centre;
#define EMPTY (1 << 29)

// The offsets texel t can add to, widened by one, or an empty range.
ivec4 texel_range(ivec2 t, int n) {
#ifdef GATHER_HEIGHTS
    vec4 b = refract_texel_gathered(u_height, t, 1.0 / float(n));   // the heights as the scatter dispatch reads them
#else
    vec4 b = refract_texel(u_height, t, n);
#endif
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
// A GPU: an invocation a column of a block (its B texels in turn, their union in registers), BG blocks side by
// side a group, so a warp's lanes read consecutive texels of a row; each block's first invocation then joins
// its B columns from shared memory.  (An invocation a texel, a group a block, joined by four shared atomics a
// texel on the block's four bounds: 0.167 ms at 4096^2 on an H100, more than the whole region's frame at
// R = 3, its 64 lanes contending for each address.)
#define BG (COLUMNS / B)             // blocks a group (COLUMNS: invocations a group, a layout needs a literal)
layout(local_size_x = COLUMNS) in;
shared ivec4 s_columns[COLUMNS];
void main() {
    int n = textureSize(u_height, 0).x;
    int lane = int(gl_LocalInvocationID.x);
    ivec2 block = ivec2(int(gl_WorkGroupID.x) * BG + lane / B, gl_WorkGroupID.y);
    ivec2 t0 = block * B + ivec2(lane % B, 0);
    ivec4 range = ivec4(EMPTY, EMPTY, -EMPTY, -EMPTY);
    if (t0.x < n)                   // the last blocks of a map that is no multiple of B are partial
        for (int j = 0; j < B && t0.y + j < n; ++j) range = union_of(range, texel_range(t0 + ivec2(0, j), n));
    s_columns[lane] = range;
    barrier();
    if (lane % B == 0 && t0.x < n) {
        for (int i = 1; i < B; ++i) range = union_of(range, s_columns[lane + i]);
        imageStore(u_bounds, block, range);
    }
}
#endif
