#version 330
// Pass 1 (x direction). Fragment (x, r) walks the N = 2R+1 texels of texel row r
// around its search centre and, for each receiving-row offset jo in this draw's
// slice [J0 - R, J0 - R + NJ), accumulates  w * ax * ay(jo)  where
//   ax = max(0, 1 - |hit_x - pixel x|)   (against this fragment's column x)
//   ay = max(0, 1 - |hit_y - pixel (r + cy + jo)|)  (the receiving row).
// With FOOTPRINT (two-pass-footprint) each beam lands as its box instead of the
// one-texel square (pass1_deposit.glsl), the widths read from u_widths.
// Defines: R, J0 (first offset index of this draw), NJ (offsets in it), NT = ceil(NJ/4);
// optionally FOOTPRINT.
#include "common.glsl"
#include "pass1_deposit.glsl"
uniform sampler2D u_beams;    // pre-pass output: (dx, dy, weight, facing_away)
#ifdef FOOTPRINT
uniform sampler2D u_widths;   // pre-pass output: box widths (wx, wy), pixels
#endif
uniform ivec2 u_centre;       // floor(o + 0.5): the flat-water shift, pixels
layout(location = 0) out vec4 o_0;
#if NT > 1
layout(location = 1) out vec4 o_1;
#endif
#if NT > 2
layout(location = 2) out vec4 o_2;
#endif
#if NT > 3
layout(location = 3) out vec4 o_3;
#endif
#if NT > 4
layout(location = 4) out vec4 o_4;
#endif
#if NT > 5
layout(location = 5) out vec4 o_5;
#endif
#if NT > 6
layout(location = 6) out vec4 o_6;
#endif
#if NT > 7
layout(location = 7) out vec4 o_7;
#endif

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    int n = textureSize(u_beams, 0).x;
    float acc[NT * 4];
    for (int j = 0; j < NT * 4; ++j) acc[j] = 0.0;
    for (int k = -R; k <= R; ++k) {
        ivec2 t = ivec2(wrap(p.x - u_centre.x + k, n), p.y);
        vec4 b = texelFetch(u_beams, t, 0);
        // Texel column (unwrapped) is p.x - cx + k, so hit - pixel = k - cx + dx.
#ifdef FOOTPRINT
        vec2 wd = texelFetch(u_widths, t, 0).xy;
#else
        vec2 wd = vec2(1.0);
#endif
        float w = x_weight(b, wd, float(k - u_centre.x) + b.x);
        if (w > 0.0) {
            for (int j = 0; j < NJ; ++j) acc[j] += w * y_factor(wd, b.y - float(J0 + j - R + u_centre.y));
        }
    }
    o_0 = vec4(acc[0], acc[1], acc[2], acc[3]);
#if NT > 1
    o_1 = vec4(acc[4], acc[5], acc[6], acc[7]);
#endif
#if NT > 2
    o_2 = vec4(acc[8], acc[9], acc[10], acc[11]);
#endif
#if NT > 3
    o_3 = vec4(acc[12], acc[13], acc[14], acc[15]);
#endif
#if NT > 4
    o_4 = vec4(acc[16], acc[17], acc[18], acc[19]);
#endif
#if NT > 5
    o_5 = vec4(acc[20], acc[21], acc[22], acc[23]);
#endif
#if NT > 6
    o_6 = vec4(acc[24], acc[25], acc[26], acc[27]);
#endif
#if NT > 7
    o_7 = vec4(acc[28], acc[29], acc[30], acc[31]);
#endif
}
