#version 330
// mesh-warp, surface pass: per texel (h, dh/dx, dh/dy, d2h/dxdy), the slopes by the
// pre-pass's central differences (periodic wrap) and the cross derivative by central
// differences of those: the Hermite data of the bicubic Catmull-Rom surface.
uniform sampler2D u_height;   // R32F, heights h in metres relative to the mean depth
uniform float u_texel;        // texel edge, metres
out vec4 o_surface;

float H(ivec2 p, int dx, int dy, ivec2 n) {
    return texelFetch(u_height, ivec2((p.x + dx + n.x) % n.x, (p.y + dy + n.y) % n.y), 0).r;
}

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    ivec2 n = textureSize(u_height, 0);
    float h = texelFetch(u_height, p, 0).r;
    vec2 slope = vec2(H(p, 1, 0, n) - H(p, -1, 0, n), H(p, 0, 1, n) - H(p, 0, -1, n)) / (2.0 * u_texel);
    float hxy = ((H(p, 1, 1, n) - H(p, -1, 1, n)) - (H(p, 1, -1, n) - H(p, -1, -1, n))) / (4.0 * u_texel * u_texel);
    o_surface = vec4(h, slope, hxy);
}
