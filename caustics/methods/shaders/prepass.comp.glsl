#version 430
// The pre-pass as a compute shader (two-pass-compute): prepass.frag.glsl's formulas
// (optics.glsl), one invocation per texel, beams written by imageStore.
layout(local_size_x = 16, local_size_y = 16) in;
#include "optics.glsl"
layout(binding = 0) uniform sampler2D u_height;           // R32F heights, metres relative to the mean depth
layout(rgba32f, binding = 0) writeonly uniform image2D u_beams;

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    ivec2 n = textureSize(u_height, 0);
    if (p.x >= n.x || p.y >= n.y) return;
    float h = texelFetch(u_height, p, 0).r;
    // Central differences with periodic wrap, as the fragment pre-pass.
    float hxp = texelFetch(u_height, ivec2((p.x + 1) % n.x, p.y), 0).r;
    float hxm = texelFetch(u_height, ivec2((p.x + n.x - 1) % n.x, p.y), 0).r;
    float hyp = texelFetch(u_height, ivec2(p.x, (p.y + 1) % n.y), 0).r;
    float hym = texelFetch(u_height, ivec2(p.x, (p.y + n.y - 1) % n.y), 0).r;
    vec2 slope = vec2(hxp - hxm, hyp - hym) / (2.0 * u_texel);
    imageStore(u_beams, p, refract_beam(h, slope));
}
