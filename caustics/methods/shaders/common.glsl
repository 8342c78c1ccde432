// Helpers every method's shaders share, included by name (each file is included once per shader).

// Periodic index. GLSL leaves % undefined for negative operands, so never feed it one.
int wrap(int a, int n) { return a >= 0 ? a % n : (n - 1) - ((-a - 1) % n); }

// floor(a / b) for b > 0 and any a (GLSL's / truncates toward zero).
int floor_div(int a, int b) { return a >= 0 ? a / b : -((-a - 1) / b) - 1; }

// Periodic index of a within one period of [0, n) (stencils' p +- 1, p +- 2 for n >= 2):
// no integer division, which llvmpipe cannot vectorise.
int wrap_near(int a, int n) { return a < 0 ? a + n : (a >= n ? a - n : a); }

// Periodic index of a >= 0 that is usually < 2n (a wrapped base plus a small offset): subtractions
// instead of a division by the runtime n, which costs tens of instructions on a GPU.
int wrap_up(int a, int n) { while (a >= n) a -= n; return a; }

// Periodic index of any a: subtractions for the usual case (within a period of [0, n)), a division
// only for what lands further (a beam displaced by more than a period).
int wrap_pixel(int a, int n) { return (a >= -n && a < 2 * n) ? wrap_near(a, n) : wrap(a, n); }

// A product added to the map with a float atomic: to the image u_map, or with MAP_BUFFER to a storage
// buffer of the map's floats in row order (AddsToMap's map_writes = buffer; u_map_width its row length).
// ABLATE_ATOMICS (a timing diagnostic of scripts/gpu_fused_ablation.py, never a method's: its map is
// wrong) stores it instead, so that the difference is what the atomics cost.
#ifdef MAP_BUFFER
layout(std430, binding = 0) buffer MapBuffer { float map_values[]; };
uniform int u_map_width;
#ifdef ABLATE_ATOMICS
#define MAP_ADD(p, v) map_values[(p).y * u_map_width + (p).x] = (v)
#else
#define MAP_ADD(p, v) atomicAdd(map_values[(p).y * u_map_width + (p).x], v)
#endif
#elif defined(ABLATE_ATOMICS)
#define MAP_ADD(p, v) imageStore(u_map, p, vec4(v))
#else
#define MAP_ADD(p, v) imageAtomicAdd(u_map, p, v)
#endif
