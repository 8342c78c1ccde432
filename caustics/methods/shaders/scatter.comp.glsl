#version 430
#extension GL_NV_shader_atomic_float : require
// scatter-compute: scatter's splat as one compute dispatch.  One invocation per texel
// refracts it (the pre-pass's optics.glsl, in the same dispatch: no beam texture through
// memory) and adds its tent to the (up to) 2 x 2 pixels it reaches with float atomics (MAP_ADD:
// the map image, or with MAP_BUFFER a storage buffer copied into it after the dispatch), into
// the map cleared before the dispatch.  The same products as scatter's
// fragments (hit - pixel = (texel - pixel) + (dx, dy), integers exact), summed in atomic
// order instead of blending order; pixels wrap straight into [0, n), so no padded target
// and no resolve pass.
// Defines: optionally WEIGHT_UNIT, MAP_BUFFER.
layout(local_size_x = 16, local_size_y = 16) in;
#include "common.glsl"
#include "optics.glsl"
layout(binding = 0) uniform sampler2D u_height;           // R32F heights, metres relative to the mean depth
layout(r32f, binding = 0) uniform image2D u_map;          // zero before the dispatch; products added atomically (unused with MAP_BUFFER)

void main() {
    ivec2 t = ivec2(gl_GlobalInvocationID.xy);
    int n = textureSize(u_height, 0).x;
    if (t.x >= n || t.y >= n) return;
    vec4 b = refract_texel(u_height, t, n);
    if (!(b.z > 0.0)) return;
    ivec2 p0 = first_pixel(t, b);
    for (int a = 0; a < 2; ++a) {
        int x = p0.x + a;
        float w = b.z * max(0.0, 1.0 - abs(float(t.x - x) + b.x));
        if (!(w > 0.0)) continue;
        int wx = wrap_pixel(x, n);
        for (int c = 0; c < 2; ++c) {
            int y = p0.y + c;
            float ay = max(0.0, 1.0 - abs(float(t.y - y) + b.y));
            if (ay > 0.0) MAP_ADD(ivec2(wx, wrap_pixel(y, n)), w * ay);
        }
    }
}
