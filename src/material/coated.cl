// OpenCL twin of the clear coat (`Bsdf::Coated` in material/mod.rs, its rules in material/coat.rs):
// lobe 0 is the coat's GGX reflection (plastic.cl's coating lobe times the weight), lobe l > 0
// the base's lobe l − 1 times what the coat lets through. The base is a leaf block, or a blend
// of leaves, appended after the scene's materials (material::gpu::gpu_materials); the leaf
// dispatch `mat_leaf_lobe_*` (generated before this file) or blend.cl runs it. `albedo` is the base lobe's colour.
//
// params: P_COATED_* slots (material/gpu.rs, `param_slots!`): weight, eta, GGX alpha, the
//         cosine lobes' normaliser K (coat.rs), the offset to the base block and the base lobes that are cosine lobes
//         (bit l), the integers as bit patterns; table: the coat's albedo E(cos θ), as
//         plastic_transmittance reads it.

static inline Distribution coated_distribution(__global const GpuMaterial* m) {
    return distribution_new(0.0f, m->params[P_COATED_ALPHA]);
}

static inline float coated_through(__global const GpuMaterial* m, float c) {
    return fmax(1.0f - m->params[P_COATED_WEIGHT] * plastic_transmittance(m, c), 0.0f);
}

// coat.rs base_factor.
static inline float coated_base_factor(__global const GpuMaterial* m, uint base_lobe, float3 wo, float3 wi) {
    if (wo.z > 0.0f && wi.z > 0.0f) {
        float ao = coated_through(m, wo.z), ai = coated_through(m, wi.z);
        if ((as_uint(m->params[P_COATED_BASE_COSINE]) >> base_lobe) & 1u) {
            return ao * ai / fmax(m->params[P_COATED_COSINE_NORM], 1e-6f);
        }
        return fmin(ao, ai);
    }
    if (wo.z > 0.0f) return coated_through(m, wo.z);
    if (wi.z > 0.0f) return coated_through(m, wi.z);
    return 1.0f;
}

static inline __global const GpuMaterial* coated_base(__global const GpuMaterial* m) {
    return m + as_uint(m->params[P_COATED_BASE_OFFSET]);
}

// The base's lobe: a leaf's, or a blend's of leaves (blend.cl, included before this file).
static inline int coated_base_sample(__global const GpuMaterial* b, float3 albedo, uint lobe, float3 wo, float2 u,
                                     float3* wi, float3* weight, float* pdf) {
    if (b->tag == MAT_BLEND) return blend_lobe_sample(b, albedo, lobe, wo, u, wi, weight, pdf);
    return mat_leaf_lobe_sample(b, albedo, lobe, wo, u, wi, weight, pdf);
}
static inline float coated_base_pdf(__global const GpuMaterial* b, float3 albedo, uint lobe, float3 wo, float3 wi) {
    if (b->tag == MAT_BLEND) return blend_lobe_pdf(b, albedo, lobe, wo, wi);
    return mat_leaf_lobe_pdf(b, albedo, lobe, wo, wi);
}
static inline int coated_base_inverse(__global const GpuMaterial* b, float3 albedo, uint lobe, float3 wo, float3 wi,
                                      float2* u) {
    if (b->tag == MAT_BLEND) return blend_lobe_inverse(b, albedo, lobe, wo, wi, u);
    return mat_leaf_lobe_inverse(b, albedo, lobe, wo, wi, u);
}

static inline int coated_lobe_sample(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float2 u,
                                     float3* wi, float3* weight, float* pdf) {
    if (lobe > 0) {
        if (!coated_base_sample(coated_base(m), albedo, lobe - 1, wo, u, wi, weight, pdf)) return 0;
        *weight *= coated_base_factor(m, lobe - 1, wo, *wi);
        return 1;
    }
    Distribution d = coated_distribution(m);
    float3 w;
    float p;
    if (!(wo.z > 0.0f && dielectric_reflect_lobe_sample(d, wo, u, &w, &p))) return 0;
    float3 wt = (float3)(m->params[P_COATED_WEIGHT] * plastic_coating_eval(d, m->params[P_COATED_ETA], wo, w) / p);
    if (!(finite3(wt) && finite3(w))) return 0;
    *wi = w;
    *weight = wt;
    *pdf = p;
    return 1;
}

static inline float coated_lobe_pdf(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi) {
    if (lobe > 0) return coated_base_pdf(coated_base(m), albedo, lobe - 1, wo, wi);
    return wo.z <= 0.0f ? 0.0f : dielectric_reflect_lobe_pdf(coated_distribution(m), wo, wi);
}

static inline int coated_lobe_inverse(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi,
                                      float2* u) {
    if (lobe > 0) return coated_base_inverse(coated_base(m), albedo, lobe - 1, wo, wi, u);
    return wo.z > 0.0f && dielectric_reflect_lobe_inverse(coated_distribution(m), wo, wi, u);
}
