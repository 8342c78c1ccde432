#version 330
// naive-gather: the N x N gather (naive_gather.glsl) in one fragment pass.
// Defines: R.
#include "common.glsl"
#include "naive_gather.glsl"
uniform sampler2D u_beams;    // pre-pass output: (dx, dy, weight, facing_away)
uniform ivec2 u_centre;       // floor(o + 0.5): the flat-water shift, pixels
out float o_map;

void main() {
    o_map = naive_gather(u_beams, ivec2(gl_FragCoord.xy), u_centre);
}
