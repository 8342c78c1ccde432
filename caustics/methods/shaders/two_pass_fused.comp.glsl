#version 430
// two-pass-fused: Pass 1 and Pass 2 in one dispatch; the N = 2R+1 partial sums per
// pixel live in shared memory only.
//
// A work group owns an output tile of TX columns x TY rows.  Output row y takes, for
// each offset jo in [-R, R], what texel row r = y - cy - jo contributes to it (Pass 2),
// so the tile needs the HALO = TY + 2R texel rows r = g.y - cy - R + h, h in [0, HALO).
// The group's TX x S invocations walk them S at a time: slab s stages row h = it*S + s
// (its TX + 2R beams, once per tile instead of N times), then invocation (x, s) does
// Pass 1 for (column x, row h): for each of the N texels k of the row, ax and w = weight
// * ax as in pass1.comp.glsl, and the receiving rows.  The tent max(0, 1 - |dy - jo - cy|)
// is nonzero for at most two offsets, jo + cy = floor(dy) and floor(dy) + 1 (for every
// other integer |dy - (jo + cy)| >= 1 holds in float too), so only those two are
// evaluated, with pass1.comp.glsl's expression.  Offset jo of row h lands on tile row
// yl = h + jo - R; the product goes straight into s_acc[s][yl][x], which only
// invocation (x, s) ever writes (no atomics, no barrier until the end).  Pass 2 is then
// the sum over the S slabs' accumulators.
// With DIRECT_FETCH nothing is staged: each invocation fetches its row's N beams from
// the texture (cheaper than shared memory on llvmpipe), and no barrier sits in the loop.
// Defines: R, TX, TY, S, optionally DIRECT_FETCH.
#include "common.glsl"
layout(local_size_x = TX, local_size_y = S) in;
layout(binding = 0) uniform sampler2D u_beams;            // pre-pass output: (dx, dy, weight, facing_away)
layout(r32f, binding = 0) writeonly uniform image2D u_map;
uniform ivec2 u_centre;                                    // floor(o + 0.5): the flat-water shift, pixels
#define N (2 * R + 1)
#define SPAN (TX + 2 * R)
#define HALO (TY + 2 * R)
#define ITERATIONS ((HALO + S - 1) / S)
// Two buffers of staged rows: iteration it writes buffer it & 1 while no invocation can
// still be reading it (all passed the barrier of iteration it - 1), so one barrier per row.
#ifndef DIRECT_FETCH
shared vec4 s_beams[2][S][SPAN];
#endif
shared float s_acc[S][TY][TX];

void main() {
    int n = textureSize(u_beams, 0).x;
    ivec2 g = ivec2(gl_WorkGroupID.xy) * ivec2(TX, TY);
    int lx = int(gl_LocalInvocationID.x), s = int(gl_LocalInvocationID.y);
    for (int yl = 0; yl < TY; ++yl) s_acc[s][yl][lx] = 0.0;
    for (int it = 0; it < ITERATIONS; ++it) {
        int h = it * S + s;
        int buf = it & 1;
#ifdef DIRECT_FETCH
        if (h < HALO) {
            int row = wrap(g.y - u_centre.y - R + h, n);
            int tx = wrap(g.x + lx - u_centre.x - R, n);
            for (int k = -R; k <= R; ++k) {
                vec4 b = texelFetch(u_beams, ivec2(tx, row), 0);
                tx = (tx + 1 == n) ? 0 : tx + 1;
#else
        if (h < HALO) {
            int row = wrap(g.y - u_centre.y - R + h, n);
            // Column of staged slot i: g.x - cx - R + i (unwrapped), i in [0, SPAN).
            for (int i = lx; i < SPAN; i += TX)
                s_beams[buf][s][i] = texelFetch(u_beams, ivec2(wrap(g.x - u_centre.x - R + i, n), row), 0);
        }
        barrier();
        if (h < HALO) {
            for (int k = -R; k <= R; ++k) {
                vec4 b = s_beams[buf][s][lx + k + R];
#endif
                float ax = max(0.0, 1.0 - abs(float(k - u_centre.x) + b.x));
                float w = b.z * ax;
                // Offset index j = jo + R of the first nonzero tap (dy clamped only so int() stays defined).
                int j0 = int(floor(clamp(b.y, -1.0e9, 1.0e9))) - u_centre.y + R;
                int yl0 = h + j0 - 2 * R;
                if (w > 0.0 && j0 >= 0 && j0 < N && yl0 >= 0 && yl0 < TY)
                    s_acc[s][yl0][lx] += w * max(0.0, 1.0 - abs(b.y - float(j0 - R + u_centre.y)));
                if (w > 0.0 && j0 + 1 >= 0 && j0 + 1 < N && yl0 + 1 >= 0 && yl0 + 1 < TY)
                    s_acc[s][yl0 + 1][lx] += w * max(0.0, 1.0 - abs(b.y - float(j0 + 1 - R + u_centre.y)));
            }
        }
    }
    barrier();
    int x = g.x + lx;
    if (x >= n) return;
    for (int yl = s; yl < TY; yl += S) {
        int y = g.y + yl;
        if (y >= n) break;
        float sum = 0.0;
        for (int q = 0; q < S; ++q) sum += s_acc[q][yl][lx];
        imageStore(u_map, ivec2(x, y), vec4(sum));
    }
}
