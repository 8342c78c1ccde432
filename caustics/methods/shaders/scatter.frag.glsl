#version 330
// scatter: the tent of one beam at this pixel, added by blending (ONE, ONE).
// Same arithmetic as Pass 1: hit - pixel = (texel - pixel) + (dx, dy), integers exact.
flat in ivec2 v_texel;
flat in vec3 v_beam;
out float o_map;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    vec2 a = vec2(v_texel - p) + v_beam.xy;
    float ax = max(0.0, 1.0 - abs(a.x));
    float w = v_beam.z * ax;
    o_map = w * max(0.0, 1.0 - abs(a.y));
}
