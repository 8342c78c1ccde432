#version 330
// two-pass-footprint's pre-pass, second draw: each beam's box widths (wx, wy) in
// pixels from its neighbours' hits (footprint.glsl).
#include "footprint.glsl"
uniform sampler2D u_beams;    // first draw's output: (dx, dy, weight, facing_away)
out vec2 o_widths;

void main() {
    o_widths = footprint_widths(u_beams, ivec2(gl_FragCoord.xy));
}
