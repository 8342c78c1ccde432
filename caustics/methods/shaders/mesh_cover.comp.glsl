#version 430
// mesh-warp, exact coverage: every triangle of the refracted grid adds, to every pixel
// it overlaps, its light x (area of the overlap) / (its area on the ground), so its
// light lands where it lands however thin the triangle (a fold) or large (a divergence).
// One work group refracts the (TILE+1)^2 lattice vertices of a TILE x TILE block of
// cells into shared memory; each invocation then covers the two triangles of its cell:
// (J,I)-(J,I+1)-(J+1,I) and (J,I+1)-(J+1,I)-(J+1,I+1), the pixel-centre path's split.
//
// Coverage, analytic and without clipping loops: with the corners sorted along an axis
// (v0 <= v1 <= v2), the fraction of a triangle's area below the line v = c is
//   (c - v0)^2 / ((v1 - v0)(v2 - v0))        for v0 <= c <= v1,
//   1 - (v2 - c)^2 / ((v2 - v0)(v2 - v1))    for v1 <= c <= v2
// (its cross-section grows linearly from the first corner and shrinks to the last), a
// ratio of bounded factors that stays in [0, 1] in float for any sliver. The fraction
// in the quadrant x <= X, y <= Y, Q(X, Y), splits the triangle at x = X: for X <= x1 the
// left part is the corner triangle at v0 (area fraction: the formula above in x), else
// the whole minus the corner triangle at v2. A pixel's share is Q's inclusion-exclusion
// over its four corners; a triangle within 2 x 2 pixels (nearly all) needs one Q and
// two edge fractions, and its four shares are normalised to sum to 1. So the light of
// every triangle is kept (to float rounding) whatever its shape.
//
// Accumulation: per pixel a 64-bit unsigned fixed-point sum in two uints (lo, hi) with
// 2^frac_bits units per E_perp, added with two 32-bit atomics (the carry out of lo goes
// into hi): integer addition is exact and order-free, so the map is deterministic and the
// only loss is the rounding of each add to a unit (mesh_warp.py states the bound).
// Periodic wrap: pixel indices modulo n.
// Defines: TILE, W_MAX (WEIGHT_UNIT for the unit weight). K, the fixed point and the
// clamped area ratio are uniforms, so one compiled program serves every grid.
#include "common.glsl"
layout(local_size_x = TILE, local_size_y = TILE) in;
uniform int K;                // grid cells per texel edge (mesh_lattice.glsl)
#include "optics.glsl"
#include "mesh_lattice.glsl"
layout(std430, binding = 0) buffer Accumulator { uint acc[]; };   // (lo, hi) per pixel, row-major
uniform int u_n;
uniform float u_hi_unit;      // 2^(frac_bits - 32): units of the hi word per E_perp
uniform float u_least_area;   // a0 / max gain: irradiance = light / max(area, u_least_area); 0: no clamp
uniform ivec2 u_shift;        // the flat-water offset rounded (the search centre): keeps the fractions' sums small

#define V (TILE + 1)
// Vertex positions on the ground, pixels: integer part + fraction in [0, 1), computed once per
// lattice vertex from (J, I) alone, so every triangle (and work group) sharing a vertex sees
// the same point and the triangles tile the ground without gaps or overlaps.
shared ivec2 s_pix[V * V];
shared vec2 s_frac[V * V];
shared float s_w[V * V];

void add_to_sums(ivec2 pix, float light) {
    ivec2 p = ivec2(wrap(pix.x, u_n), wrap(pix.y, u_n));
    uint idx = 2u * uint(p.y * u_n + p.x);
    float s = light * u_hi_unit;
    float hi = floor(s);
    float lo = roundEven((s - hi) * 4294967296.0);     // exact product; rounding to a unit
    if (lo >= 4294967296.0) { hi += 1.0; lo = 0.0; }
    uint l = uint(lo);
    uint old = atomicAdd(acc[idx], l);
    uint h = uint(hi) + (old > 0xFFFFFFFFu - l ? 1u : 0u);
    if (h != 0u) atomicAdd(acc[idx + 1u], h);
}

// Consecutive deposits into one pixel (the two triangles of a cell, mostly) are summed
// before they go to the atomics: half the atomics where the grid is finer than the pixels.
ivec2 g_pending_pix = ivec2(0);
float g_pending = 0.0;

void deposit(ivec2 pix, float light) {
    if (pix == g_pending_pix) {
        g_pending += light;
        return;
    }
    if (g_pending > 0.0) add_to_sums(g_pending_pix, g_pending);
    g_pending_pix = pix;
    g_pending = light;
}

// Fraction of a triangle's area below v = c, its corners' coordinates along v sorted (v0 <= v1 <= v2).
float below_sorted(float v0, float v1, float v2, float c) {
    if (c <= v0) return 0.0;
    if (c >= v2) return 1.0;
    if (c <= v1) return ((c - v0) * (c - v0)) / ((v1 - v0) * (v2 - v0));
    return 1.0 - ((v2 - c) * (v2 - c)) / ((v2 - v0) * (v2 - v1));
}

float below(float a, float b, float c, float y) {
    return below_sorted(min(min(a, b), c), max(min(a, b), min(max(a, b), c)), max(max(a, b), c), y);
}

// Q(X, Y): fraction of triangle (p0, p1, p2), sorted by x, in the quadrant x <= X, y <= Y.
float quadrant(vec2 p0, vec2 p1, vec2 p2, float X, float Y) {
    if (X <= p0.x) return 0.0;
    float whole = below(p0.y, p1.y, p2.y, Y);
    if (X >= p2.x) return whole;
    float y02 = p0.y + (p2.y - p0.y) * ((X - p0.x) / (p2.x - p0.x));
    if (X <= p1.x) {   // left part: the corner triangle at p0
        float y01 = p0.y + (p1.y - p0.y) * ((X - p0.x) / (p1.x - p0.x));
        float a = ((X - p0.x) * (X - p0.x)) / ((p1.x - p0.x) * (p2.x - p0.x));
        return a * below(p0.y, y01, y02, Y);
    }
    float y12 = p1.y + (p2.y - p1.y) * ((X - p1.x) / (p2.x - p1.x));
    float a = ((p2.x - X) * (p2.x - X)) / ((p2.x - p0.x) * (p2.x - p1.x));
    return whole - a * below(p2.y, y12, y02, Y);   // the whole minus the corner triangle at p2
}

// Triangle of shared vertices a, b, c.
void triangle(int a, int b, int c) {
    float w = min((s_w[a] + s_w[b] + s_w[c]) / 3.0, W_MAX);
    if (!(w > 0.0)) return;
    float light = w * (0.5 / float(K * K));       // weight x area before refraction (pixels^2)
    ivec2 o = s_pix[a];
    vec2 r0 = s_frac[a], r1 = vec2(s_pix[b] - o) + s_frac[b], r2 = vec2(s_pix[c] - o) + s_frac[c];
    if (u_least_area > 0.0) {                     // clamped area ratio: light beyond the gain is lost
        float area = 0.5 * abs((r1.x - r0.x) * (r2.y - r0.y) - (r1.y - r0.y) * (r2.x - r0.x));
        light *= area / max(area, u_least_area);
    }
    // Local coordinates from the pixel of the bounding box's lowest corner: integer shifts, exact.
    vec2 lof = floor(min(min(r0, r1), r2));
    o += ivec2(lof);
    r0 -= lof; r1 -= lof; r2 -= lof;
    vec2 hi = max(max(r0, r1), r2);
    if (hi.x < 1.0 && hi.y < 1.0) {               // inside one pixel
        deposit(o, light);
        return;
    }
    vec2 p0 = r0, p1 = r1, p2 = r2, t;            // sorted by x for Q
    if (p0.x > p1.x) { t = p0; p0 = p1; p1 = t; }
    if (p1.x > p2.x) { t = p1; p1 = p2; p2 = t; }
    if (p0.x > p1.x) { t = p0; p0 = p1; p1 = t; }
    if (hi.x < 2.0 && hi.y < 2.0) {               // within 2 x 2 pixels: the lines x = 1 and y = 1
        float ll = quadrant(p0, p1, p2, 1.0, 1.0);
        float left = below_sorted(p0.x, p1.x, p2.x, 1.0);
        float low = below(p0.y, p1.y, p2.y, 1.0);
        vec4 sh = max(vec4(ll, left - ll, low - ll, 1.0 - left - low + ll), 0.0);   // (0,0) (0,1) (1,0) (1,1)
        sh *= light / (sh.x + sh.y + sh.z + sh.w);
        if (sh.x > 0.0) deposit(o, sh.x);
        if (sh.y > 0.0) deposit(o + ivec2(0, 1), sh.y);
        if (sh.z > 0.0) deposit(o + ivec2(1, 0), sh.z);
        if (sh.w > 0.0) deposit(o + ivec2(1, 1), sh.w);
        return;
    }
    // Larger (a divergence, K = 1): every pixel of the bounding box, by Q at its corners.
    ivec2 last = ivec2(floor(hi));
    for (int ix = 0; ix <= last.x; ++ix) {
        float qa = 0.0, qb = 0.0;                 // Q(ix, iy), Q(ix + 1, iy); 0 below the box
        for (int iy = 0; iy <= last.y; ++iy) {
            float qc = quadrant(p0, p1, p2, float(ix), float(iy + 1));
            float qd = quadrant(p0, p1, p2, float(ix + 1), float(iy + 1));
            float share = (qd - qc) - (qb - qa);
            if (share > 0.0) deposit(o + ivec2(ix, iy), light * share);
            qa = qc;
            qb = qd;
        }
    }
}

void main() {
    ivec2 cell0 = ivec2(gl_WorkGroupID.xy) * TILE;
    int m = K * u_n;
    for (uint i = gl_LocalInvocationIndex; i < uint(V * V); i += uint(TILE * TILE)) {
        ivec2 lat = cell0 + ivec2(int(i % uint(V)), int(i / uint(V)));
        vec3 beam = lattice_beam(lat.x, lat.y);
        // J/K + 0.5 = (2J + K) / 2K: its integer part exactly, its fraction from the remainder.
        ivec2 num = 2 * lat + K;
        ivec2 q = num / (2 * K);
        vec2 x = vec2(num - q * (2 * K)) / float(2 * K) + (beam.xy - vec2(u_shift));
        vec2 fx = floor(x);
        s_pix[i] = q + ivec2(fx) + u_shift;
        s_frac[i] = x - fx;
        s_w[i] = beam.z;
    }
    barrier();
    ivec2 l = ivec2(gl_LocalInvocationID.xy);
    ivec2 c = cell0 + l;
    if (c.x >= m || c.y >= m) return;
    int v00 = l.y * V + l.x;
    triangle(v00, v00 + V, v00 + 1);
    triangle(v00 + V, v00 + 1, v00 + V + 1);
    if (g_pending > 0.0) add_to_sums(g_pending_pix, g_pending);
}
