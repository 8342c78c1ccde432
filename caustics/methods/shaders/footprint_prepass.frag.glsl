#version 330
// two-pass-footprint's pre-pass, first draw: refract the sun through each texel once
// (optics.glsl) with the five-point slope (footprint.glsl). Output per texel:
// (dx, dy) = ground hit minus texel centre in pixels, the beam's weight, 1.0 if it
// faces away from the sun (as prepass.frag.glsl).
#include "optics.glsl"
#include "footprint.glsl"
uniform sampler2D u_height;   // R32F, heights h in metres relative to the mean depth
out vec4 o_beam;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    o_beam = refract_beam(texelFetch(u_height, p, 0).r, fourth_order_slope(u_height, p, u_texel));
}
