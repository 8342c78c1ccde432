#version 430
// Roofline calibration: the device's copy bandwidth.  Invocation i copies the vec4s
// i, i + T, i + 2T, ... (T = invocations in the dispatch, VPI of them each), so every
// pass over the buffers is coalesced; bytes moved = 2 x the buffer size (read + write).
// Defines: VPI (vec4s per invocation).
layout(local_size_x = 256) in;
layout(std430, binding = 0) readonly buffer Src { vec4 src[]; };
layout(std430, binding = 1) writeonly buffer Dst { vec4 dst[]; };

void main() {
    uint total = gl_NumWorkGroups.x * gl_WorkGroupSize.x;
    uint i = gl_GlobalInvocationID.x;
    for (uint k = 0u; k < uint(VPI); ++k) dst[i + k * total] = src[i + k * total];
}
