#version 430
// naive-gather-compute: the N x N gather (naive_gather.glsl) as a compute shader, one
// invocation per pixel, each window texel fetched through the texture cache (neighbouring
// invocations read overlapping windows, so most fetches hit it).
// Defines: R.
layout(local_size_x = 16, local_size_y = 16) in;
#include "common.glsl"
#include "naive_gather.glsl"
layout(binding = 0) uniform sampler2D u_beams;            // pre-pass output: (dx, dy, weight, facing_away)
layout(r32f, binding = 0) writeonly uniform image2D u_map;
uniform ivec2 u_centre;                                    // floor(o + 0.5): the flat-water shift, pixels

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    int n = textureSize(u_beams, 0).x;
    if (p.x >= n || p.y >= n) return;
    imageStore(u_map, p, vec4(naive_gather(u_beams, p, u_centre)));
}
