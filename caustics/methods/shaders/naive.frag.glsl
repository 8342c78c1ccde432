#version 330
// naive-gather: the N x N gather (N = 2R+1) in one pass. Pixel p sums, over the
// texels t = p - centre + k, k in [-R, R]^2 (wrapped), the beam's weight times the
// overlap of a unit square at its hit with the pixel (caustics.beams.gather_oracle):
// N^2 texel reads per pixel, where the two passes need 2N.
// Defines: R.
#include "common.glsl"
uniform sampler2D u_beams;    // pre-pass output: (dx, dy, weight, facing_away)
uniform ivec2 u_centre;       // floor(o + 0.5): the flat-water shift, pixels
out float o_map;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    int n = textureSize(u_beams, 0).x;
    int tx0 = wrap(p.x - u_centre.x - R, n);
    int ty = wrap(p.y - u_centre.y - R, n);
    float sum = 0.0;
    for (int ky = -R; ky <= R; ++ky) {
        float oy = float(ky - u_centre.y);
        int tx = tx0;
        for (int kx = -R; kx <= R; ++kx) {
            vec4 b = texelFetch(u_beams, ivec2(tx, ty), 0);
            // Texel (unwrapped) is p - c + k, so hit - pixel = k - c + (dx, dy), as in Pass 1.
            float ax = max(0.0, 1.0 - abs(float(kx - u_centre.x) + b.x));
            float w = b.z * ax;
            sum += w * max(0.0, 1.0 - abs(oy + b.y));
            tx = (tx + 1 == n) ? 0 : tx + 1;
        }
        ty = (ty + 1 == n) ? 0 : ty + 1;
    }
    o_map = sum;
}
