#version 330
// Pass 2 (y direction). Pixel (x, y) sums, over the offsets jo of this draw's
// slice, the value texel row r = y - cy - jo stored for offset jo in Pass 1:
// that row's beams landing on receiving row r + cy + jo = y.  Draws of several
// slices accumulate by additive blending into the caustic map.
// Defines: R, J0, NJ, NT (as in Pass 1).
#include "common.glsl"
uniform ivec2 u_centre;
uniform sampler2D u_rows[NT]; // Pass 1 targets of this slice, 4 offsets each

// Sampler arrays take only constant indices in GLSL 3.30: one block per target.
#define GATHER(T)                                                              \
    for (int c = 0; c < 4; ++c) {                                              \
        int j = 4 * T + c;                                                     \
        if (j < NJ) {                                                          \
            int jo = J0 + j - R;                                               \
            int r = wrap(p.y - u_centre.y - jo, n);                            \
            sum += texelFetch(u_rows[T], ivec2(p.x, r), 0)[c];                 \
        }                                                                      \
    }

out float o_map;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    int n = textureSize(u_rows[0], 0).y;
    float sum = 0.0;
    GATHER(0)
#if NT > 1
    GATHER(1)
#endif
#if NT > 2
    GATHER(2)
#endif
#if NT > 3
    GATHER(3)
#endif
#if NT > 4
    GATHER(4)
#endif
#if NT > 5
    GATHER(5)
#endif
#if NT > 6
    GATHER(6)
#endif
#if NT > 7
    GATHER(7)
#endif
    o_map = sum;
}
