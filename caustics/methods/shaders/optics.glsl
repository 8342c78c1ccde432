// The pre-pass's physics, once for GLSL (mirrors caustics/optics.py; the fragment and
// compute pre-passes both include this file, and tests/test_prepass_matches_optics.py
// pins the read-back beams to the float64 module).
uniform vec3 u_light;         // unit direction the light travels (z < 0)
uniform float u_texel;        // texel edge, metres
uniform float u_depth;        // mean water depth, metres
uniform float u_ior;          // water's index of refraction (air = 1)
uniform float u_unit_weight;  // cos(zenith) * T(zenith), for WEIGHT_UNIT

float fresnel_transmittance(float cos_i, float cos_t, float n) {
    float rs = (cos_i - n * cos_t) / (cos_i + n * cos_t);
    float rp = (n * cos_i - cos_t) / (n * cos_i + cos_t);
    return 1.0 - 0.5 * (rs * rs + rp * rp);
}

// A beam from the surface point of height h (metres, relative to the mean depth) and
// slope (dh/dx, dh/dy): (ground hit minus the surface point in pixels, weight, 1.0 if
// it faces away from the sun).
vec4 refract_beam(float h, vec2 slope) {
    vec3 N = vec3(-slope, 1.0);             // unnormalised: |N| dA_horizontal = dA_surface
    vec3 nrm = normalize(N);
    float cos_i_raw = -dot(u_light, nrm);
    bool facing = cos_i_raw > 0.0;
    float cos_i = max(cos_i_raw, 0.0);
    float eta = 1.0 / u_ior;
    float cos_t = sqrt(max(1.0 - eta * eta * (1.0 - cos_i * cos_i), 0.0));
    vec3 t = eta * u_light + (eta * cos_i - cos_t) * nrm;
    float s = (u_depth + h) / max(-t.z, 1e-12);
    vec2 hit = s * t.xy / u_texel;
#ifdef WEIGHT_UNIT
    float w = u_unit_weight;
#else
    float w = facing ? fresnel_transmittance(cos_i, cos_t, u_ior) * max(-dot(u_light, N), 0.0) : 0.0;
#endif
    return vec4(hit, w, facing ? 0.0 : 1.0);
}

// dh/dx, dh/dy by central differences with periodic wrap: a simulated surface has no
// analytic form.  (p + n - 1) % n keeps % away from negative operands.
// From the four neighbours' heights (x - 1, x + 1, y - 1, y + 1).
vec2 central_slope_of(float hxm, float hxp, float hym, float hyp) {
    return vec2(hxp - hxm, hyp - hym) / (2.0 * u_texel);
}

// lo, hi: the (wrapped) neighbours' indices, p - 1 and p + 1 per axis.
vec2 central_slope_between(sampler2D heights, ivec2 p, ivec2 lo, ivec2 hi) {
    return central_slope_of(texelFetch(heights, ivec2(lo.x, p.y), 0).r, texelFetch(heights, ivec2(hi.x, p.y), 0).r,
                            texelFetch(heights, ivec2(p.x, lo.y), 0).r, texelFetch(heights, ivec2(p.x, hi.y), 0).r);
}

vec2 central_slope(sampler2D heights, ivec2 p) {
    ivec2 n = textureSize(heights, 0);
    return central_slope_between(heights, p, (p + n - 1) % n, (p + 1) % n);
}

// The beam of texel p (in [0, n)^2 of an n x n map), its neighbours wrapped by comparisons, not a
// division (integer division is a long sequence on a GPU and is not vectorised by llvmpipe).
// Texel p's surface: (height, dh/dx, dh/dy), what refract_beam takes.
vec3 surface_texel(sampler2D heights, ivec2 p, int n) {
    ivec2 lo = ivec2(p.x == 0 ? n - 1 : p.x - 1, p.y == 0 ? n - 1 : p.y - 1);
    ivec2 hi = ivec2(p.x == n - 1 ? 0 : p.x + 1, p.y == n - 1 ? 0 : p.y + 1);
    return vec3(texelFetch(heights, p, 0).r, central_slope_between(heights, p, lo, hi));
}

vec4 refract_texel(sampler2D heights, ivec2 p, int n) {
    vec3 s = surface_texel(heights, p, n);
    return refract_beam(s.x, s.yz);
}

// The beam of texel t (any integer: unwrapped) from two textureGathers of a height texture that repeats
// (moderngl's default): the sampler wraps the indices, so no integer wrap, and the 2 x 2 quads at t's
// lower and upper corners hold its height and its four neighbours (two fetches, not five).  A gather at
// the corner u = t / n takes texels t - 1 and t on each axis (u n - 1/2 = t - 1/2: half a texel from
// either rounding, whatever the float error of t / n) and returns them as (x-1, y), (x, y), (x, y-1),
// (x-1, y-1); the one at (t + 1) / n as (x, y+1), (x+1, y+1), (x+1, y), (x, y).
#if __VERSION__ >= 400   // textureGather: not in the fragment passes' GLSL 3.30
vec3 surface_gathered(sampler2D heights, ivec2 t, float inv_n) {
    vec2 corner = vec2(t) * inv_n;
    vec4 lo = textureGather(heights, corner);
    vec4 hi = textureGather(heights, corner + vec2(inv_n));
    return vec3(lo.y, central_slope_of(lo.x, hi.z, lo.z, hi.x));
}

vec4 refract_texel_gathered(sampler2D heights, ivec2 t, float inv_n) {
    vec3 s = surface_gathered(heights, t, inv_n);
    return refract_beam(s.x, s.yz);
}
#endif

// The first of the (up to) two pixels per axis a beam of texel t reaches: t + floor(d), d clamped
// only so that int() stays defined for beams that fly far off.
ivec2 first_pixel(ivec2 t, vec4 b) {
    return t + ivec2(floor(clamp(b.xy, -1.0e9, 1.0e9)));
}
