#version 430
// The map's zeros by a compute dispatch (GLMethod.clear_map): a compute method whose frame adds into the map
// clears it so, without switching to the graphics pipeline.  A framebuffer clear of the same r32f texture took
// 1.2 ms at 4096^2 on an H100 (reports/benchmarks/session14/call8-h100/), 40x the bytes' time.
layout(local_size_x = 16, local_size_y = 16) in;
layout(r32f, binding = 0) writeonly uniform image2D u_map;

void main() {
    ivec2 p = ivec2(gl_GlobalInvocationID.xy);
    if (all(lessThan(p, imageSize(u_map)))) imageStore(u_map, p, vec4(0.0));
}
