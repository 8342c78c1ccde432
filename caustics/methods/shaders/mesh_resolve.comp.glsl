#version 430
// mesh-warp, exact coverage: the fixed-point sums (lo, hi per pixel, 2^frac_bits units
// per E_perp) into the R32F map, and the sums back to 0 for the next frame.
layout(local_size_x = 16, local_size_y = 16) in;
layout(std430, binding = 0) buffer Accumulator { uint acc[]; };
layout(r32f, binding = 0) writeonly uniform image2D u_map;
uniform int u_n;
uniform float u_hi_value;   // 2^(32 - frac_bits): E_perp per unit of the hi word
uniform float u_lo_value;   // 2^-frac_bits

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    if (p.x >= u_n || p.y >= u_n) return;
    uint idx = 2u * uint(p.y * u_n + p.x);
    uint lo = acc[idx], hi = acc[idx + 1u];
    acc[idx] = 0u;
    acc[idx + 1u] = 0u;
    float v = float(hi) * u_hi_value + float(lo) * u_lo_value;
    imageStore(u_map, p, vec4(v));
}
