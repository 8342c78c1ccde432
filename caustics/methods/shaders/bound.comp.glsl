#version 430
// The bytes-moving bound: reads u_read vec4s and writes u_write vec4s, each once,
// coalesced, and does nothing else. Invocation i writes dst[i], the sum of
// src[i], src[i + u_write], ... (so every read feeds a write and none is optimised away).
layout(local_size_x = 256) in;
layout(std430, binding = 0) readonly buffer Src { vec4 src[]; };
layout(std430, binding = 1) writeonly buffer Dst { vec4 dst[]; };
uniform uint u_read;          // vec4s to read
uniform uint u_write;         // vec4s to write
uniform uint u_row;           // invocations per row of work groups

void main() {
    uint i = gl_GlobalInvocationID.y * u_row + gl_GlobalInvocationID.x;
    if (i >= u_write) return;
    vec4 acc = vec4(0.0);
    for (uint j = i; j < u_read; j += u_write) acc += src[j];
    dst[i] = acc;
}
