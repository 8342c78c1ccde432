#version 330
// mesh-warp, one triangle of the refracted grid: intensity = its beam weight (mean of
// its vertices') x its area before refraction / its area after (area ratio, clamped at
// MAX_GAIN), emitted once per tile it overlaps (periodic wrap: shifted by the multiple
// of n that brings its lowest corner into [0, n), plus copies one tile left/down where
// it sticks out; a triangle wider than the tile is drawn only over two tiles per axis).
// Defines: K, MAX_GAIN.
layout(triangles) in;
layout(triangle_strip, max_vertices = 12) out;
uniform int u_n;
flat in ivec2 v_lat[];
in vec2 v_disp[];
in float v_w[];
in vec2 v_pos[];
flat out float g_intensity;

void main() {
    vec2 g1 = vec2(v_lat[1] - v_lat[0]) / float(K);
    vec2 g2 = vec2(v_lat[2] - v_lat[0]) / float(K);
    vec2 e1 = g1 + (v_disp[1] - v_disp[0]);        // edges after refraction, small numbers
    vec2 e2 = g2 + (v_disp[2] - v_disp[0]);
    float a0 = abs(g1.x * g2.y - g1.y * g2.x);
    float a1 = abs(e1.x * e2.y - e1.y * e2.x);
    float w = (v_w[0] + v_w[1] + v_w[2]) / 3.0;
    if (!(w > 0.0)) return;
    float intensity = w * a0 / max(a1, a0 / MAX_GAIN);
    float fn = float(u_n);
    vec2 lo = min(min(v_pos[0], v_pos[1]), v_pos[2]);
    vec2 hi = max(max(v_pos[0], v_pos[1]), v_pos[2]);
    vec2 s = floor(lo / fn) * fn;
    s -= fn * vec2(lessThan(lo, s));                 // guard the division's rounding
    s += fn * vec2(greaterThanEqual(lo - s, vec2(fn)));
    int cx = hi.x - s.x > fn ? 2 : 1;
    int cy = hi.y - s.y > fn ? 2 : 1;
    for (int a = 0; a < cx; ++a) {
        for (int b = 0; b < cy; ++b) {
            vec2 sh = s + fn * vec2(a, b);
            for (int i = 0; i < 3; ++i) {
                gl_Position = vec4((v_pos[i] - sh) * (2.0 / fn) - 1.0, 0.0, 1.0);
                g_intensity = intensity;
                EmitVertex();
            }
            EndPrimitive();
        }
    }
}
