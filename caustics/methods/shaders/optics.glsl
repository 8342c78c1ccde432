// The pre-pass's physics as functions (prepass.frag.glsl states the same formulas
// inline; tests/test_peer_methods.py pins the compute pre-pass that includes this
// file equal to it).  Needs the uniforms u_light, u_texel, u_depth, u_ior, u_unit_weight.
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

