#version 430
// Roofline calibration: the time of a dispatch itself (one work group that does nothing),
// the floor under any frame made of compute dispatches, whatever its bytes and flops.
layout(local_size_x = 1) in;

void main() {}
