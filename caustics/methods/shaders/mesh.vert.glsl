#version 330
// mesh-warp, pixel-centre coverage: one vertex of the surface grid, drawn as one
// instanced triangle strip per grid row: strip vertex v of instance I is lattice
// vertex (J, I + (v & 1)), J = v >> 1 in [0, K n] (mesh_lattice.glsl).
// Defines: K.
#include "optics.glsl"
#include "mesh_lattice.glsl"
flat out ivec2 v_lat;         // lattice index (J, I)
out vec2 v_disp;              // ground hit minus the vertex, pixels
out float v_w;                // beam weight per unit horizontal area
out vec2 v_pos;               // ground hit, pixels, unwrapped, on a 1/256-pixel grid

void main() {
    int J = gl_VertexID >> 1;
    int I = gl_InstanceID + (gl_VertexID & 1);
    vec3 beam = lattice_beam(J, I);
    v_lat = ivec2(J, I);
    v_disp = beam.xy;
    v_w = beam.z;
    vec2 p = vec2(J, I) / float(K) + 0.5 + beam.xy;
    // On a grid the rasteriser keeps exactly (8 subpixel bits), so a triangle's copy one
    // tile over (shifted by n in the geometry shader) covers exactly the shifted pixels.
    v_pos = floor(p * 256.0 + 0.5) / 256.0;
    gl_Position = vec4(0.0, 0.0, 0.0, 1.0);
}
