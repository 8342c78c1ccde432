#version 430
// Roofline calibration: the device's FP32 multiply-add throughput.  Every invocation
// runs u_iterations rounds of 8 independent vec4 chains x = fma(x, a, b) (32 FMAs a
// round; 8 chains so FMA latency never stalls a GPU lane or a CPU's SIMD pipes), then
// writes their sum so no chain is dead code.  The trip count is a uniform and a, b
// are uniforms near (1, 0), so the compiler can neither unroll the loop away nor fold it.
layout(local_size_x = 256) in;
layout(std430, binding = 0) writeonly buffer Out { vec4 o[]; };
uniform int u_iterations;
uniform float u_a;            // 0.999999: the chains neither overflow nor go denormal
uniform float u_b;

void main() {
    uint i = gl_GlobalInvocationID.x;
    vec4 x0 = vec4(float(i) * 1e-7) + vec4(0.0, 0.1, 0.2, 0.3);
    vec4 x1 = x0 + 1.0, x2 = x0 + 2.0, x3 = x0 + 3.0, x4 = x0 + 4.0, x5 = x0 + 5.0, x6 = x0 + 6.0, x7 = x0 + 7.0;
    for (int k = 0; k < u_iterations; ++k) {
        x0 = fma(x0, vec4(u_a), vec4(u_b));
        x1 = fma(x1, vec4(u_a), vec4(u_b));
        x2 = fma(x2, vec4(u_a), vec4(u_b));
        x3 = fma(x3, vec4(u_a), vec4(u_b));
        x4 = fma(x4, vec4(u_a), vec4(u_b));
        x5 = fma(x5, vec4(u_a), vec4(u_b));
        x6 = fma(x6, vec4(u_a), vec4(u_b));
        x7 = fma(x7, vec4(u_a), vec4(u_b));
    }
    o[i] = ((x0 + x1) + (x2 + x3)) + ((x4 + x5) + (x6 + x7));
}
