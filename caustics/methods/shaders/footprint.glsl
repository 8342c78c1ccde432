// two-pass-footprint's helpers, once for its fragment and compute shaders (mirrors
// caustics/footprint.py): the five-point slopes, the box widths from the neighbours'
// hits, and the part of a box that lands in a pixel.
// Widths travel to Pass 1 as fixed point, WIDTH_STEPS per pixel, 12 bits each, packed
// into one float as the integer qx * 4096 + qy (< 2^24, so exact in float32): Pass 1
// then reads 16 bytes per beam, as the two-pass's does (caustics/footprint.py).
#define WIDTH_STEPS 64.0
#define MIN_STEPS 4.0            // narrowest box, 1/16 px: caustics.footprint.MIN_WIDTH
#define MAX_STEPS 4095.0

// Periodic index. GLSL leaves % undefined for negative operands, so never feed it one.
int wrap(int a, int n) { return a >= 0 ? a % n : (n - 1) - ((-a - 1) % n); }

// dh/dx, dh/dy by (8 (h[+1] - h[-1]) - (h[+2] - h[-2])) / (12 texel), periodic: the
// central difference's slope error at 8 texels per wavelength is 10%, this one's 1.2%.
vec2 fourth_order_slope(sampler2D heights, ivec2 p, float texel) {
    ivec2 n = textureSize(heights, 0);
    float xp1 = texelFetch(heights, ivec2(wrap(p.x + 1, n.x), p.y), 0).r;
    float xm1 = texelFetch(heights, ivec2(wrap(p.x - 1, n.x), p.y), 0).r;
    float xp2 = texelFetch(heights, ivec2(wrap(p.x + 2, n.x), p.y), 0).r;
    float xm2 = texelFetch(heights, ivec2(wrap(p.x - 2, n.x), p.y), 0).r;
    float yp1 = texelFetch(heights, ivec2(p.x, wrap(p.y + 1, n.y)), 0).r;
    float ym1 = texelFetch(heights, ivec2(p.x, wrap(p.y - 1, n.y)), 0).r;
    float yp2 = texelFetch(heights, ivec2(p.x, wrap(p.y + 2, n.y)), 0).r;
    float ym2 = texelFetch(heights, ivec2(p.x, wrap(p.y - 2, n.y)), 0).r;
    return vec2(8.0 * (xp1 - xm1) - (xp2 - xm2), 8.0 * (yp1 - ym1) - (yp2 - ym2)) / (12.0 * texel);
}

// Box widths (wx, wy), pixels, unrounded, of the beam of texel p from its neighbours' hits (the
// pre-pass output, hit minus texel centre in .xy): the hit's steps to them are
// dX/dj = 1 + d(dx)/dj, dX/di = d(dx)/di, dY/dj = d(dy)/dj, dY/di = 1 + d(dy)/di
// (five-point differences); the box with the variance of the parallelogram they span
// has wx = |(dX/dj, dX/di)|, wy = |(dY/dj, dY/di)|.
vec2 footprint_widths(sampler2D beams, ivec2 p) {
    ivec2 n = textureSize(beams, 0);
    vec2 xp1 = texelFetch(beams, ivec2(wrap(p.x + 1, n.x), p.y), 0).xy;
    vec2 xm1 = texelFetch(beams, ivec2(wrap(p.x - 1, n.x), p.y), 0).xy;
    vec2 xp2 = texelFetch(beams, ivec2(wrap(p.x + 2, n.x), p.y), 0).xy;
    vec2 xm2 = texelFetch(beams, ivec2(wrap(p.x - 2, n.x), p.y), 0).xy;
    vec2 yp1 = texelFetch(beams, ivec2(p.x, wrap(p.y + 1, n.y)), 0).xy;
    vec2 ym1 = texelFetch(beams, ivec2(p.x, wrap(p.y - 1, n.y)), 0).xy;
    vec2 yp2 = texelFetch(beams, ivec2(p.x, wrap(p.y + 2, n.y)), 0).xy;
    vec2 ym2 = texelFetch(beams, ivec2(p.x, wrap(p.y - 2, n.y)), 0).xy;
    vec2 dj = (8.0 * (xp1 - xm1) - (xp2 - xm2)) / 12.0;   // d(dx, dy)/dj
    vec2 di = (8.0 * (yp1 - ym1) - (yp2 - ym2)) / 12.0;   // d(dx, dy)/di
    return vec2(length(vec2(1.0 + dj.x, di.x)), length(vec2(dj.y, 1.0 + di.y)));
}

// Widths (pixels) to the packed float, rounded to 1/WIDTH_STEPS px within [MIN_STEPS, MAX_STEPS] steps.
float pack_widths(vec2 w) {
    vec2 q = clamp(floor(w * WIDTH_STEPS + 0.5), MIN_STEPS, MAX_STEPS);
    return q.x * 4096.0 + q.y;
}

// The packed float back to widths, pixels: every step is exact float arithmetic.
vec2 unpack_widths(float code) {
    float qx = floor(code / 4096.0);
    return vec2(qx, code - 4096.0 * qx) / WIDTH_STEPS;
}

// Overlap length of the box [e - w/2, e + w/2] with the pixel [-1/2, 1/2]; written
// without subtracting the box's two edges, so a narrow box keeps its precision.
// w = 1 gives the two-pass's tent max(0, 1 - |e|).
float box_overlap(float e, float w) { return clamp(0.5 + 0.5 * w - abs(e), 0.0, min(1.0, w)); }
