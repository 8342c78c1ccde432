#version 330
// Pre-pass: refract the sun through each texel once (the physics: optics.glsl).
// Output per texel: (dx, dy) = ground hit minus texel centre in pixels, the beam's
// weight (0 where the texel faces away from the sun), and 1.0 if it faces away.
// Slopes by periodic central differences; with FIVE_POINT_SLOPE (two-pass-footprint's
// first draw) by the five-point difference (footprint.glsl).
#include "optics.glsl"
#include "footprint.glsl"
uniform sampler2D u_height;   // R32F, heights h in metres relative to the mean depth
out vec4 o_beam;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
#ifdef FIVE_POINT_SLOPE
    vec2 slope = fourth_order_slope(u_height, p, u_texel);
#else
    vec2 slope = central_slope(u_height, p);
#endif
    o_beam = refract_beam(texelFetch(u_height, p, 0).r, slope);
}
