#version 430
// naive-gather-compute: the N x N gather (naive_gather.glsl) as a compute shader, one
// invocation per pixel, 16 x 16 a group.
//   STAGE_WINDOW: the group first copies the (16 + 2R)^2 beams its pixels' windows cover into
//     shared memory (dx, dy and weight: 12 bytes each), so each is read from memory once per
//     group instead of by up to N^2 invocations; the sums are the same terms in the same order.
//   otherwise: each window texel fetched through the texture cache (neighbouring invocations
//     read overlapping windows, so most fetches hit it).
// Defines: R, optionally STAGE_WINDOW.
layout(local_size_x = 16, local_size_y = 16) in;
#include "common.glsl"
#include "naive_gather.glsl"
layout(binding = 0) uniform sampler2D u_beams;            // pre-pass output: (dx, dy, weight, facing_away)
layout(r32f, binding = 0) writeonly uniform image2D u_map;
uniform ivec2 u_centre;                                    // floor(o + 0.5): the flat-water shift, pixels
#ifdef STAGE_WINDOW
#define SPAN (16 + 2 * R)                                  // texels per edge the group's windows cover
shared float s_dx[SPAN * SPAN], s_dy[SPAN * SPAN], s_w[SPAN * SPAN];
#endif

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    int n = textureSize(u_beams, 0).x;
#ifdef STAGE_WINDOW
    // Slot (0, 0) is texel g - c - R (unwrapped), the first texel of the group's first pixel's window.
    ivec2 first = ivec2(gl_WorkGroupID.xy) * 16 - u_centre - ivec2(R);
    for (int i = int(gl_LocalInvocationIndex); i < SPAN * SPAN; i += 256) {
        vec4 b = texelFetch(u_beams, ivec2(wrap_pixel(first.x + i % SPAN, n), wrap_pixel(first.y + i / SPAN, n)), 0);
        s_dx[i] = b.x;
        s_dy[i] = b.y;
        s_w[i] = b.z;
    }
    barrier();
    if (p.x >= n || p.y >= n) return;
    ivec2 l = ivec2(gl_LocalInvocationID.xy);
    float sum = 0.0;
    for (int ky = -R; ky <= R; ++ky) {
        float oy = float(ky - u_centre.y);
        int row = (l.y + ky + R) * SPAN + l.x + R;
        for (int kx = -R; kx <= R; ++kx)
            sum += window_term(vec4(s_dx[row + kx], s_dy[row + kx], s_w[row + kx], 0.0), kx, oy, u_centre);
    }
#else
    if (p.x >= n || p.y >= n) return;
    float sum = naive_gather(u_beams, p, u_centre);
#endif
    imageStore(u_map, p, vec4(sum));
}
