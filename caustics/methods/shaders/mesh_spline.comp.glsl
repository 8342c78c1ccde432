#version 430
// mesh-warp, spline surface: one axis of the knot derivatives (mesh_spline.glsl), one
// invocation per texel.  On an NVIDIA H200 the fragment form took 0.76 ms per axis at
// 1024^2, half of mesh-warp's frame; this form runs where compute shaders do.
layout(local_size_x = 16, local_size_y = 16) in;
#include "mesh_spline.glsl"
#ifdef AXIS_X
layout(rg32f, binding = 0) writeonly uniform image2D u_out;
#else
layout(rgba32f, binding = 0) writeonly uniform image2D u_out;
#endif

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    int n = textureSize(u_in, 0).x;
    if (p.x >= n || p.y >= n) return;
#ifdef AXIS_X
    imageStore(u_out, p, vec4(spline_data(p, n), 0.0, 0.0));
#else
    imageStore(u_out, p, spline_data(p, n));
#endif
}
