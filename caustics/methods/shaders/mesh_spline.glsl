// mesh-warp, spline surface: one axis of the interpolating bicubic spline's knot
// derivatives, shared by the fragment (mesh_spline.frag.glsl) and compute
// (mesh_spline.comp.glsl) forms. The periodic cubic spline through samples h_j has knot
// slopes s_j = sum_m D_m h_{j+m} / texel, D_m = (p_{m-1} - p_{m+1}) / 2 with
// p_k = sqrt(3) z^|k|, z = sqrt(3) - 2 (the B-spline prefilter), truncated at |m| <= M
// (|D_M| < 1e-8).
// AXIS_X: reads the heights (R32F), gives (h, h_x).
// AXIS_Y: reads (h, h_x), gives (h, h_x, h_y, h_xy): the Hermite data of the C2 bicubic spline.
// Defines: AXIS_X or AXIS_Y, M, TAPS (D_1 .. D_M; D_0 = 0, D_-m = -D_m).
uniform sampler2D u_in;
uniform float u_texel;        // texel edge, metres
const float D[M] = float[](TAPS);

#ifdef AXIS_X
vec2 spline_data(ivec2 p, int n) {
    float s = 0.0;
    for (int m = M; m >= 1; --m) {        // smallest taps first
        float hp = texelFetch(u_in, ivec2((p.x + m) % n, p.y), 0).r;
        float hm = texelFetch(u_in, ivec2((p.x + (M / n + 1) * n - m) % n, p.y), 0).r;
        s += D[m - 1] * (hp - hm);
    }
    return vec2(texelFetch(u_in, p, 0).r, s / u_texel);
}
#else
vec4 spline_data(ivec2 p, int n) {
    vec2 s = vec2(0.0);
    for (int m = M; m >= 1; --m) {
        vec2 hp = texelFetch(u_in, ivec2(p.x, (p.y + m) % n), 0).rg;
        vec2 hm = texelFetch(u_in, ivec2(p.x, (p.y + (M / n + 1) * n - m) % n), 0).rg;
        s += D[m - 1] * (hp - hm);
    }
    return vec4(texelFetch(u_in, p, 0).rg, s / u_texel);
}
#endif
