#version 430
// Pass 2 (y direction) as a compute shader: pixel (x, y) sums, over the offsets jo
// in [-R, R], what texel row y - cy - jo stored in layer jo + R (pass2.frag.glsl's sum
// over every slice at once, in the same order).
// Defines: R, TX, TY.
#include "common.glsl"
layout(local_size_x = TX, local_size_y = TY) in;
layout(binding = 0) uniform sampler2DArray u_rows;
layout(r32f, binding = 0) writeonly uniform image2D u_map;
uniform ivec2 u_centre;
#define N (2 * R + 1)

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    int n = textureSize(u_rows, 0).x;
    if (p.x >= n || p.y >= n) return;
    float sum = 0.0;
    for (int j = 0; j < N; ++j) {
        int r = wrap(p.y - u_centre.y - (j - R), n);
        sum += texelFetch(u_rows, ivec3(p.x, r, j), 0).r;
    }
    imageStore(u_map, p, vec4(sum));
}
