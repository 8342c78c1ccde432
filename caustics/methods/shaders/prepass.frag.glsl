#version 330
// Pre-pass: refract the sun through each texel once (the physics: optics.glsl).
// Output per texel: (dx, dy) = ground hit minus texel centre in pixels, the beam's
// weight (0 where the texel faces away from the sun), and 1.0 if it faces away.
#include "optics.glsl"
uniform sampler2D u_height;   // R32F, heights h in metres relative to the mean depth
out vec4 o_beam;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    o_beam = refract_beam(texelFetch(u_height, p, 0).r, central_slope(u_height, p));
}
