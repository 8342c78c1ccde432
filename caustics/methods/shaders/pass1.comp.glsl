#version 430
// Pass 1 (x direction) as a compute shader. A work group is a tile of TX x TY pixels:
// it first copies the TX + 2R beams each of its TY texel rows needs into shared
// memory (each beam read from memory once per tile instead of N times), then pixel
// (x, r) walks the N = 2R+1 texels of its row around its search centre and
// accumulates, for every receiving-row offset jo in [-R, R],  w * ax * ay(jo)  (the
// same arithmetic as pass1.frag.glsl, FOOTPRINT included: the widths are staged
// beside the beams), stored in layer jo + R of an R32F array.
// Defines: R, TX, TY; optionally FOOTPRINT.
layout(local_size_x = TX, local_size_y = TY) in;
#include "common.glsl"
#include "pass1_deposit.glsl"
layout(binding = 0) uniform sampler2D u_beams;            // pre-pass output: (dx, dy, weight, facing_away)
#ifdef FOOTPRINT
layout(binding = 1) uniform sampler2D u_widths;           // pre-pass output: box widths (wx, wy), pixels
#endif
layout(r32f, binding = 0) writeonly uniform image2DArray u_rows;
uniform ivec2 u_centre;                                    // floor(o + 0.5): the flat-water shift, pixels
#define N (2 * R + 1)
#define SPAN (TX + 2 * R)
shared vec4 s_beams[TY][SPAN];
#ifdef FOOTPRINT
shared vec2 s_widths[TY][SPAN];
#endif

void main() {
    int n = textureSize(u_beams, 0).x;
    ivec2 g = ivec2(gl_WorkGroupID.xy) * ivec2(TX, TY);
    int lx = int(gl_LocalInvocationID.x), ly = int(gl_LocalInvocationID.y);
    int row = g.y + ly;
    if (row < n) {
        // Column of shared slot i: g.x - cx - R + i (unwrapped), i in [0, SPAN).
        for (int i = lx; i < SPAN; i += TX) {
            ivec2 t = ivec2(wrap(g.x - u_centre.x - R + i, n), row);
            s_beams[ly][i] = texelFetch(u_beams, t, 0);
#ifdef FOOTPRINT
            s_widths[ly][i] = texelFetch(u_widths, t, 0).xy;
#endif
        }
    }
    barrier();
    int x = g.x + lx;
    if (x >= n || row >= n) return;
    float acc[N];
    for (int j = 0; j < N; ++j) acc[j] = 0.0;
    for (int k = -R; k <= R; ++k) {
        vec4 b = s_beams[ly][lx + k + R];
#ifdef FOOTPRINT
        vec2 wd = s_widths[ly][lx + k + R];
#else
        vec2 wd = vec2(1.0);
#endif
        float w = x_weight(b, wd, float(k - u_centre.x) + b.x);
        if (w > 0.0) {
            for (int j = 0; j < N; ++j) acc[j] += w * y_factor(wd, b.y - float(j - R + u_centre.y));
        }
    }
    for (int j = 0; j < N; ++j) imageStore(u_rows, ivec3(x, row, j), vec4(acc[j]));
}
