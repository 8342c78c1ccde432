#version 330
// Pre-pass: refract the sun through each height texel once (mirrors caustics/optics.py).
// Output per texel: (dx, dy) = ground hit minus texel centre in pixels, the beam's
// weight (0 where the texel faces away from the sun), and 1.0 if it faces away.
uniform sampler2D u_height;   // R32F, heights h in metres relative to the mean depth
uniform vec3 u_light;         // unit direction the light travels (z < 0)
uniform float u_texel;        // texel edge, metres
uniform float u_depth;        // mean water depth, metres
uniform float u_ior;          // water's index of refraction (air = 1)
uniform float u_unit_weight;  // cos(zenith) * T(zenith), for WEIGHT_UNIT
out vec4 o_beam;

float fresnel_transmittance(float cos_i, float cos_t, float n) {
    float rs = (cos_i - n * cos_t) / (cos_i + n * cos_t);
    float rp = (n * cos_i - cos_t) / (n * cos_i + cos_t);
    return 1.0 - 0.5 * (rs * rs + rp * rp);
}

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    ivec2 n = textureSize(u_height, 0);
    float h = texelFetch(u_height, p, 0).r;
    // Central differences with periodic wrap: the surface has no analytic form here.
    float hxp = texelFetch(u_height, ivec2((p.x + 1) % n.x, p.y), 0).r;
    float hxm = texelFetch(u_height, ivec2((p.x + n.x - 1) % n.x, p.y), 0).r;
    float hyp = texelFetch(u_height, ivec2(p.x, (p.y + 1) % n.y), 0).r;
    float hym = texelFetch(u_height, ivec2(p.x, (p.y + n.y - 1) % n.y), 0).r;
    vec2 slope = vec2(hxp - hxm, hyp - hym) / (2.0 * u_texel);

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
    o_beam = vec4(hit, w, facing ? 0.0 : 1.0);
}
