#version 430
// two-pass-footprint-compute's pre-pass, second dispatch: footprint_box.frag.glsl.
layout(local_size_x = 16, local_size_y = 16) in;
#include "footprint.glsl"
layout(binding = 0) uniform sampler2D u_beams;            // first dispatch's output: (dx, dy, weight, facing_away)
layout(rgba32f, binding = 0) writeonly uniform image2D u_boxes;  // (dx, dy, weight, pack_widths(wx, wy))

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    ivec2 n = textureSize(u_beams, 0);
    if (p.x >= n.x || p.y >= n.y) return;
    vec4 b = texelFetch(u_beams, p, 0);
    imageStore(u_boxes, p, vec4(b.xyz, pack_widths(footprint_widths(u_beams, p))));
}
