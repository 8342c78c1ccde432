#version 430
// The map's storage buffer (AddsToMap's map_writes = buffer) by compute dispatches, the frame's pipeline unswitched:
// CLEAR_BUFFER zeros it before the products are added, else it is copied into the map texture after.  (A buffer copy
// from a zero buffer and a texture upload from the buffer cost 0.13 ms at 1024^2 together on an H100 between the
// frame's compute dispatches: methods-gpu-h100.csv of call 14.9, map buffer against image.)
layout(local_size_x = 16, local_size_y = 16) in;
layout(std430, binding = 0) buffer MapBuffer { float map_values[]; };
#ifndef CLEAR_BUFFER
layout(r32f, binding = 0) writeonly uniform image2D u_map;
#endif
uniform int u_map_width;

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    if (p.x >= u_map_width || p.y >= u_map_width) return;
#ifdef CLEAR_BUFFER
    map_values[p.y * u_map_width + p.x] = 0.0;
#else
    imageStore(u_map, p, vec4(map_values[p.y * u_map_width + p.x]));
#endif
}
