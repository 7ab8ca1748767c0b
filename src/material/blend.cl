// OpenCL twin of the blend in material/mod.rs (`Bsdf::blend_child`): the lobes of component a,
// then those of b, each scaled by its blend factor (1 − w or w). The children's blocks follow
// the scene's materials in the buffer (material::gpu::gpu_materials); the leaf dispatch
// `mat_leaf_lobe_*` (generated before this file) runs them. `albedo` is the component's colour.
//
// params: P_BLEND_* slots (material/gpu.rs, `param_slots!`): the constant weight, the offsets to
// a's and b's blocks, the lobes of a
//         (the integers as bit patterns).

static inline __global const GpuMaterial* blend_child(__global const GpuMaterial* m, uint lobe, uint* l, float* s) {
    uint na = as_uint(m->params[P_BLEND_A_LOBES]);
    float w = m->params[P_BLEND_WEIGHT];
    if (lobe < na) {
        *l = lobe;
        *s = 1.0f - w;
        return m + as_uint(m->params[P_BLEND_A_OFFSET]);
    }
    *l = lobe - na;
    *s = w;
    return m + as_uint(m->params[P_BLEND_B_OFFSET]);
}

static inline int blend_lobe_sample(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float2 u,
                             float3* wi, float3* weight, float* pdf) {
    uint l;
    float s;
    __global const GpuMaterial* c = blend_child(m, lobe, &l, &s);
    if (!mat_leaf_lobe_sample(c, albedo, l, wo, u, wi, weight, pdf)) return 0;
    *weight *= s;
    return 1;
}
static inline float blend_lobe_pdf(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi) {
    uint l;
    float s;
    __global const GpuMaterial* c = blend_child(m, lobe, &l, &s);
    return mat_leaf_lobe_pdf(c, albedo, l, wo, wi);
}
static inline int blend_lobe_inverse(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi, float2* u) {
    uint l;
    float s;
    __global const GpuMaterial* c = blend_child(m, lobe, &l, &s);
    return mat_leaf_lobe_inverse(c, albedo, l, wo, wi, u);
}
