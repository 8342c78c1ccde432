#version 330
// Resolve of an (n+1)^2 target into the n^2 map: the extra column n and row n are
// pixel columns/rows 0 of the next tile (periodic wrap), added onto them.
uniform sampler2D u_padded;
out float o_map;

void main() {
    ivec2 p = ivec2(gl_FragCoord.xy);
    int n = textureSize(u_padded, 0).x - 1;
    float v = texelFetch(u_padded, p, 0).r;
    if (p.x == 0) v += texelFetch(u_padded, ivec2(n, p.y), 0).r;
    if (p.y == 0) v += texelFetch(u_padded, ivec2(p.x, n), 0).r;
    if (p.x == 0 && p.y == 0) v += texelFetch(u_padded, ivec2(n, n), 0).r;
    o_map = v;
}
