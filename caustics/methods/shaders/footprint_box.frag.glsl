#version 330
// two-pass-footprint's pre-pass, second draw: each beam as Pass 1 reads it, its hit
// and weight with its box widths from its neighbours' hits (footprint.glsl), packed.
#include "footprint.glsl"
uniform sampler2D u_beams;    // first draw's output: (dx, dy, weight, facing_away)
out vec4 o_box;               // (dx, dy, weight, pack_widths(wx, wy))

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec4 b = texelFetch(u_beams, p, 0);
    o_box = vec4(b.xyz, pack_widths(footprint_widths(u_beams, p)));
}
