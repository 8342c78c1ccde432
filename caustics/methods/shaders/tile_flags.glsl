// The tiles along one axis that the pixels p0 .. p1 (unwrapped, p0 <= p1) cover on a repeating map of n pixels cut
// into tiles of TILE (the last one partial where TILE does not divide n): one or two intervals of tile indices
// (x .. y, z .. w; the second empty, z > w, unless the pixels wrap past the map's edge), every tile where they span
// the map.  (two_pass_fused_bounds.comp.glsl flags the tiles a block's range reaches with it.)
ivec4 tiles_covered(int p0, int p1, int n) {
    int last = (n - 1) / TILE;
    if (p1 - p0 + 1 >= n) return ivec4(0, last, 1, 0);
    int q0 = wrap(p0, n), q1 = wrap(p1, n);
    return q0 <= q1 ? ivec4(q0 / TILE, q1 / TILE, 1, 0) : ivec4(q0 / TILE, last, 0, q1 / TILE);
}
