#version 430
#extension GL_KHR_shader_subgroup_clustered : require
// Whether the culled region's bounds pass may join a block's B columns with clustered subgroup operations
// (two_pass_fused_bounds.comp.glsl, CLUSTER_JOIN): each invocation of a COLUMNS-wide group stores the least and
// greatest local index of its cluster of CLUSTER (the pass's invocations a block).  The join is right only where every
// cluster is CLUSTER consecutive invocations starting at a multiple of CLUSTER (lanes lane - lane % CLUSTER ..), which
// GL does not promise (how a group's invocations make subgroups is the driver's), so the method asks this first
// (subgroup_join).
layout(local_size_x = COLUMNS) in;
layout(std430, binding = 0) writeonly buffer Clusters { ivec2 clusters[]; };
void main() {
    int lane = int(gl_LocalInvocationID.x);
    clusters[gl_GlobalInvocationID.x] = ivec2(subgroupClusteredMin(lane, CLUSTER), subgroupClusteredMax(lane, CLUSTER));
}
