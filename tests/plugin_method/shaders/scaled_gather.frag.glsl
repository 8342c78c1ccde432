#version 330
// scaled-gather: pixel p sums, over the texels t = p - centre + k, k in [-R, R]^2
// (wrapped), gain x the beam's weight x the tent of its hit against the pixel.
// Defines: R; optionally COLUMNS_OUTER.
#include "common.glsl"
uniform sampler2D u_beams;    // the core pre-pass's output: (dx, dy, weight, facing_away)
uniform ivec2 u_centre;       // the search centre: floor(o + 0.5) of the flat-water offset
uniform float u_gain;
out float o_map;

float deposit(ivec2 p, int kx, int ky, int n) {
    vec4 b = texelFetch(u_beams, ivec2(wrap(p.x - u_centre.x + kx, n), wrap(p.y - u_centre.y + ky, n)), 0);
    // The texel (unwrapped) is p - c + k, so hit - pixel = k - c + (dx, dy).
    return b.z * max(0.0, 1.0 - abs(float(kx - u_centre.x) + b.x)) * max(0.0, 1.0 - abs(float(ky - u_centre.y) + b.y));
}

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    int n = textureSize(u_beams, 0).x;
    float sum = 0.0;
    for (int a = -R; a <= R; ++a)
        for (int b = -R; b <= R; ++b)
#ifdef COLUMNS_OUTER
            sum += deposit(p, a, b, n);
#else
            sum += deposit(p, b, a, n);
#endif
    o_map = u_gain * sum;
}
