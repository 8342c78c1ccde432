#version 430
// The pre-pass as a compute shader (two-pass-compute, and with FIVE_POINT_SLOPE
// two-pass-footprint-compute's first dispatch): prepass.frag.glsl's formulas
// (optics.glsl), one invocation per texel, beams written by imageStore.
layout(local_size_x = 16, local_size_y = 16) in;
#include "optics.glsl"
#include "footprint.glsl"
layout(binding = 0) uniform sampler2D u_height;           // R32F heights, metres relative to the mean depth
layout(rgba32f, binding = 0) writeonly uniform image2D u_beams;

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    ivec2 n = textureSize(u_height, 0);
    if (p.x >= n.x || p.y >= n.y) return;
#ifdef FIVE_POINT_SLOPE
    vec2 slope = fourth_order_slope(u_height, p, u_texel);
#else
    vec2 slope = central_slope(u_height, p);
#endif
    imageStore(u_beams, p, refract_beam(texelFetch(u_height, p, 0).r, slope));
}
