// The N x N gather (N = 2R+1) at pixel p, for naive-gather's fragment and compute forms.
// Pixel p sums, over the texels t = p - centre + k, k in [-R, R]^2 (wrapped), the beam's
// weight times the overlap of a unit square at its hit with the pixel
// (caustics.beams.gather_oracle): N^2 texel reads per pixel, where the two passes need 2N.
// Needs: R defined, common.glsl.

// The part of beam b (at window offset kx, the row's oy = ky - centre.y) in the pixel: texel (unwrapped)
// is p - c + k, so hit - pixel = k - c + (dx, dy), as in Pass 1.
float window_term(vec4 b, int kx, float oy, ivec2 centre) {
    float ax = max(0.0, 1.0 - abs(float(kx - centre.x) + b.x));
    float w = b.z * ax;
    return w * max(0.0, 1.0 - abs(oy + b.y));
}

float naive_gather(sampler2D beams, ivec2 p, ivec2 centre) {
    int n = textureSize(beams, 0).x;
    int tx0 = wrap(p.x - centre.x - R, n);
    int ty = wrap(p.y - centre.y - R, n);
    float sum = 0.0;
    for (int ky = -R; ky <= R; ++ky) {
        float oy = float(ky - centre.y);
        int tx = tx0;
        for (int kx = -R; kx <= R; ++kx) {
            sum += window_term(texelFetch(beams, ivec2(tx, ty), 0), kx, oy, centre);
            tx = (tx + 1 == n) ? 0 : tx + 1;
        }
        ty = (ty + 1 == n) ? 0 : ty + 1;
    }
    return sum;
}
