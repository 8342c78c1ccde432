#version 330
// scatter: one point of size 2 per beam, a pixel-aligned 2x2-pixel square over the
// only pixels its tent can reach. The beam of texel t lands at t + 0.5 + d (pixels);
// pixel j receives max(0, 1 - |t + d - j|) per axis, nonzero only for j = t + floor(d)
// and t + floor(d) + 1. The square's corner is that first pixel wrapped into [0, n)
// (its centre, an integer, inside the target), drawn into an (n+1)^2 target whose
// last row and column the resolve pass folds back onto row and column 0 (periodic wrap).
#include "common.glsl"
uniform sampler2D u_beams;    // pre-pass output: (dx, dy, weight, facing_away)
flat out ivec2 v_texel;       // the beam's texel, shifted by the same multiple of n as its square
flat out vec3 v_beam;         // (dx, dy, weight)

void main() {
    int n = textureSize(u_beams, 0).x;
    ivec2 t = ivec2(gl_VertexID % n, gl_VertexID / n);
    vec4 b = texelFetch(u_beams, t, 0);
    ivec2 base = t + ivec2(floor(b.xy));
    ivec2 wb = ivec2(wrap(base.x, n), wrap(base.y, n));
    vec2 centre = vec2(wb + 1) / float(n + 1) * 2.0 - 1.0;
    // A beam of no light draws nothing: its point is put outside the target (points clip by centre).
    gl_Position = b.z > 0.0 ? vec4(centre, 0.0, 1.0) : vec4(-2.0, -2.0, 0.0, 1.0);
    gl_PointSize = 2.0;
    v_texel = t + (wb - base);
    v_beam = b.xyz;
}
