// mesh-warp, one vertex of the surface grid (K vertices per texel edge): lattice vertex
// (J, I) sits at (J/K + 0.5, I/K + 0.5) pixels, so every K-th one is a texel centre.
// Its height and slopes come from the bicubic Hermite patch of its texel cell (per-texel
// (h, h_x, h_y, h_xy) in u_surface: the C2 spline or Catmull-Rom, mesh_spline /
// mesh_surface); it refracts like a pre-pass beam. Needs optics.glsl before it.
// K: a define or a uniform int declared before this file.
uniform sampler2D u_surface;  // (h, h_x, h_y, h_xy) per texel

// (ground hit minus the vertex in pixels, beam weight) of lattice vertex (J, I), J, I in [0, K n].
vec3 lattice_beam(int J, int I) {
    int n = textureSize(u_surface, 0).x;
    int tj = J / K, ti = I / K;                 // texel cell (tj, ti), tj, ti in [0, n]
    float u = float(J - tj * K) / float(K);
    float v = float(I - ti * K) / float(K);
    int j0 = tj % n, i0 = ti % n, j1 = (tj + 1) % n, i1 = (ti + 1) % n;
    vec4 s00 = texelFetch(u_surface, ivec2(j0, i0), 0);
    vec4 s10 = texelFetch(u_surface, ivec2(j1, i0), 0);
    vec4 s01 = texelFetch(u_surface, ivec2(j0, i1), 0);
    vec4 s11 = texelFetch(u_surface, ivec2(j1, i1), 0);
    // Cubic Hermite bases (A: values, B: tangents) and their derivatives, per axis.
    vec2 Au = vec2((2.0 * u - 3.0) * u * u + 1.0, (3.0 - 2.0 * u) * u * u);
    vec2 Bu = vec2(((u - 2.0) * u + 1.0) * u, (u - 1.0) * u * u);
    vec2 dAu = vec2(6.0 * u * (u - 1.0), 6.0 * u * (1.0 - u));
    vec2 dBu = vec2((3.0 * u - 4.0) * u + 1.0, (3.0 * u - 2.0) * u);
    vec2 Av = vec2((2.0 * v - 3.0) * v * v + 1.0, (3.0 - 2.0 * v) * v * v);
    vec2 Bv = vec2(((v - 2.0) * v + 1.0) * v, (v - 1.0) * v * v);
    vec2 dAv = vec2(6.0 * v * (v - 1.0), 6.0 * v * (1.0 - v));
    vec2 dBv = vec2((3.0 * v - 4.0) * v + 1.0, (3.0 * v - 2.0) * v);
    float d = u_texel;
    mat2 P = mat2(s00.x, s01.x, s10.x, s11.x);     // P[a][b]: corner (a along x, b along y)
    mat2 X = mat2(s00.y, s01.y, s10.y, s11.y);
    mat2 Y = mat2(s00.z, s01.z, s10.z, s11.z);
    mat2 C = mat2(s00.w, s01.w, s10.w, s11.w);
    float h = 0.0, hx = 0.0, hy = 0.0;
    for (int a = 0; a < 2; ++a) {
        for (int b = 0; b < 2; ++b) {
            h += Au[a] * Av[b] * P[a][b] + d * (Bu[a] * Av[b] * X[a][b] + Au[a] * Bv[b] * Y[a][b])
                 + d * d * Bu[a] * Bv[b] * C[a][b];
            hx += dAu[a] * Av[b] * P[a][b] / d + dBu[a] * Av[b] * X[a][b] + dAu[a] * Bv[b] * Y[a][b]
                  + d * dBu[a] * Bv[b] * C[a][b];
            hy += Au[a] * dAv[b] * P[a][b] / d + Bu[a] * dAv[b] * X[a][b] + Au[a] * dBv[b] * Y[a][b]
                  + d * Bu[a] * dBv[b] * C[a][b];
        }
    }
    return refract_beam(h, vec2(hx, hy)).xyz;
}
