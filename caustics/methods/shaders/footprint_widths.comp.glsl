#version 430
// two-pass-footprint-compute's pre-pass, second dispatch: footprint_widths.frag.glsl.
layout(local_size_x = 16, local_size_y = 16) in;
#include "footprint.glsl"
layout(binding = 0) uniform sampler2D u_beams;            // first dispatch's output: (dx, dy, weight, facing_away)
layout(rg32f, binding = 0) writeonly uniform image2D u_widths;

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    ivec2 n = textureSize(u_beams, 0);
    if (p.x >= n.x || p.y >= n.y) return;
    imageStore(u_widths, p, vec4(footprint_widths(u_beams, p), 0.0, 0.0));
}
