// Pass 1's deposit of one beam b (dx, dy, weight, facing_away), once for pass1.frag.glsl
// and pass1.comp.glsl: x_weight is the beam's weight times the part of it in the pixel
// column (hit - pixel = e), y_factor the part landing on a receiving row (hit - row = e).
// The two-pass lands a beam as the one-texel square (the tent max(0, 1 - |e|) per axis);
// with FOOTPRINT (two-pass-footprint) as the box of widths wd (footprint.glsl), the
// division by wy folded into x_weight.
#include "footprint.glsl"
#ifdef FOOTPRINT
float x_weight(vec4 b, vec2 wd, float e) { return b.z * box_overlap(e, wd.x) / (wd.x * wd.y); }
float y_factor(vec2 wd, float e) { return clamp(0.5 + 0.5 * wd.y - abs(e), 0.0, min(1.0, wd.y)); }
#else
float x_weight(vec4 b, vec2 wd, float e) { return b.z * max(0.0, 1.0 - abs(e)); }
float y_factor(vec2 wd, float e) { return max(0.0, 1.0 - abs(e)); }
#endif
