#version 330
// mesh-warp: the triangle's irradiance at every pixel centre it covers.
flat in float g_intensity;
out float o_map;

void main() { o_map = g_intensity; }
