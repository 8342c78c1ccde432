#version 330
// mesh-warp, spline surface: one axis of the knot derivatives (mesh_spline.glsl) as a
// full-screen pass, for contexts without compute shaders.
#include "mesh_spline.glsl"
#ifdef AXIS_X
out vec2 o_out;
#else
out vec4 o_out;
#endif

void main() {
    o_out = spline_data(ivec2(gl_FragCoord.xy), textureSize(u_in, 0).x);
}
