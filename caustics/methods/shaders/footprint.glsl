// two-pass-footprint's helpers, once for its fragment and compute shaders (mirrors
// caustics/footprint.py): the five-point slopes, the box widths from the neighbours'
// hits, and the part of a box that lands in a pixel.
#define MIN_WIDTH (1.0 / 16.0)   // caustics.footprint.MIN_WIDTH

#include "common.glsl"

// dh/dx, dh/dy by (8 (h[+1] - h[-1]) - (h[+2] - h[-2])) / (12 texel), periodic: the
// central difference's slope error at 8 texels per wavelength is 10%, this one's 1.2%.
vec2 fourth_order_slope(sampler2D heights, ivec2 p, float texel) {
    ivec2 n = textureSize(heights, 0);
    float xp1 = texelFetch(heights, ivec2(wrap_near(p.x + 1, n.x), p.y), 0).r;
    float xm1 = texelFetch(heights, ivec2(wrap_near(p.x - 1, n.x), p.y), 0).r;
    float xp2 = texelFetch(heights, ivec2(wrap_near(p.x + 2, n.x), p.y), 0).r;
    float xm2 = texelFetch(heights, ivec2(wrap_near(p.x - 2, n.x), p.y), 0).r;
    float yp1 = texelFetch(heights, ivec2(p.x, wrap_near(p.y + 1, n.y)), 0).r;
    float ym1 = texelFetch(heights, ivec2(p.x, wrap_near(p.y - 1, n.y)), 0).r;
    float yp2 = texelFetch(heights, ivec2(p.x, wrap_near(p.y + 2, n.y)), 0).r;
    float ym2 = texelFetch(heights, ivec2(p.x, wrap_near(p.y - 2, n.y)), 0).r;
    return vec2(8.0 * (xp1 - xm1) - (xp2 - xm2), 8.0 * (yp1 - ym1) - (yp2 - ym2)) / (12.0 * texel);
}

// Box widths (wx, wy), pixels, of a beam from its neighbours' hits (hit minus their texel
// centres, .xy of the pre-pass output) one and two texels away along x (xp1 = x + 1, ...) and
// y: the hit's steps to them are dX/dj = 1 + d(dx)/dj, dX/di = d(dx)/di, dY/dj = d(dy)/dj,
// dY/di = 1 + d(dy)/di (five-point differences); the box with the variance of the
// parallelogram they span has wx = |(dX/dj, dX/di)|, wy = |(dY/dj, dY/di)|.
vec2 widths_from_neighbours(vec2 xp1, vec2 xm1, vec2 xp2, vec2 xm2, vec2 yp1, vec2 ym1, vec2 yp2, vec2 ym2) {
    vec2 dj = (8.0 * (xp1 - xm1) - (xp2 - xm2)) / 12.0;   // d(dx, dy)/dj
    vec2 di = (8.0 * (yp1 - ym1) - (yp2 - ym2)) / 12.0;   // d(dx, dy)/di
    vec2 w = vec2(length(vec2(1.0 + dj.x, di.x)), length(vec2(dj.y, 1.0 + di.y)));
    return max(w, vec2(MIN_WIDTH));
}

// The widths of the beam of texel p, its neighbours read from the pre-pass output (periodic).
vec2 footprint_widths(sampler2D beams, ivec2 p) {
    ivec2 n = textureSize(beams, 0);
    return widths_from_neighbours(
        texelFetch(beams, ivec2(wrap_near(p.x + 1, n.x), p.y), 0).xy, texelFetch(beams, ivec2(wrap_near(p.x - 1, n.x), p.y), 0).xy,
        texelFetch(beams, ivec2(wrap_near(p.x + 2, n.x), p.y), 0).xy, texelFetch(beams, ivec2(wrap_near(p.x - 2, n.x), p.y), 0).xy,
        texelFetch(beams, ivec2(p.x, wrap_near(p.y + 1, n.y)), 0).xy, texelFetch(beams, ivec2(p.x, wrap_near(p.y - 1, n.y)), 0).xy,
        texelFetch(beams, ivec2(p.x, wrap_near(p.y + 2, n.y)), 0).xy, texelFetch(beams, ivec2(p.x, wrap_near(p.y - 2, n.y)), 0).xy);
}

// Overlap length of the box [e - w/2, e + w/2] with the pixel [-1/2, 1/2]; written
// without subtracting the box's two edges, so a narrow box keeps its precision.
// w = 1 gives the two-pass's tent max(0, 1 - |e|).
float box_overlap(float e, float w) { return clamp(0.5 + 0.5 * w - abs(e), 0.0, min(1.0, w)); }
