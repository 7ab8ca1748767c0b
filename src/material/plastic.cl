// OpenCL twin of material/plastic.rs: the rough coating lobe (microfacet reflection of
// dielectric.cl, times `specular`) and the diffuse base lobe (cosine-sampled). The rough
// coating's transmittance table and internal reflectance are computed on the host
// (`plastic::tables`) and passed in the block, so the device interpolates the very same table.
// `albedo` is the base's reflectance ρ at the gather point.
//
// params: P_PLASTIC_* slots (material/gpu.rs, `param_slots!`): specular, eta, alpha (0: smooth),
//         distribution, nonlinear, internal reflectance, the coating model, the coat's mean
//         albedo and the Disney base's roughness; table: t(cos θ) at cos θ = i / 63 (albedo-scaled: the coat's
//         albedo E(cos θ) instead).

// P_PLASTIC_COATING values (gpu.rs leaf_block): Mitsuba's interface, albedo-scaled, Disney.
#define PLASTIC_COATING_ALBEDO_SCALED 1.0f
#define PLASTIC_COATING_DISNEY 2.0f

// The table at cos θ = x: t, or the coat's albedo E for an albedo-scaled plastic.
static inline float plastic_transmittance(__global const GpuMaterial* m, float x) { return mat_table(m, x); }

static inline float3 plastic_base(float3 rho, float r_int, int nonlinear) {
    return nonlinear ? rho / (1.0f - rho * r_int) : rho / (1.0f - r_int);
}

static inline float3 plastic_smooth_diffuse_eval(float3 rho, float eta, float fdr, int nonlinear, float3 wo, float3 wi) {
    if (wo.z <= 0.0f || wi.z <= 0.0f) return (float3)(0.0f);
    float fi = fresnel_dielectric_f(wo.z, eta);
    float fo = fresnel_dielectric_f(wi.z, eta);
    return plastic_base(rho, fdr, nonlinear) * ((1.0f - fi) * (1.0f - fo) * M_1_PI_F * wi.z / (eta * eta));
}

static inline float3 plastic_rough_diffuse_eval(__global const GpuMaterial* m, float3 rho, float eta, int nonlinear,
                                         float3 wo, float3 wi) {
    if (wo.z <= 0.0f || wi.z <= 0.0f) return (float3)(0.0f);
    float ti = plastic_transmittance(m, wo.z);
    float to = plastic_transmittance(m, wi.z);
    return plastic_base(rho, m->params[P_PLASTIC_INT_REFLECTANCE], nonlinear) * (M_1_PI_F * wi.z * ti * to / (eta * eta));
}

static inline float plastic_coating_eval(Distribution d, float eta, float3 wo, float3 wi) {
    if (wo.z <= 0.0f || wi.z <= 0.0f) return 0.0f;
    float3 h = normalize(wo + wi);
    float f = fresnel_dielectric_f(dot(wo, h), eta);
    return f * distribution_d(d, h) * distribution_g(d, wo, wi, h) / (4.0f * wo.z);
}

// The albedo-scaled base (glTF, MTL): ρ/π · a(θo) a(θi) / ā · cos θi with
// a(θ) = 1 − s·E(θ), the table holding the coat's albedo E (plastic.rs albedo_scaled_base_eval).
static inline float3 plastic_albedo_scaled_base_eval(__global const GpuMaterial* m, float3 rho, float3 specular,
                                              float3 wo, float3 wi) {
    if (wo.z <= 0.0f || wi.z <= 0.0f) return (float3)(0.0f);
    float3 one = (float3)(1.0f);
    float3 ao = one - specular * plastic_transmittance(m, wo.z);
    float3 ai = one - specular * plastic_transmittance(m, wi.z);
    float3 mean = one - specular * m->params[P_PLASTIC_COAT_ALBEDO_AVERAGE];
    return rho * ao * ai / mean * (M_1_PI_F * wi.z);
}

// Burley's diffuse as Mitsuba's principled has it (plastic.rs disney_base_eval).
static inline float3 plastic_disney_base_eval(float3 rho, float roughness, float3 wo, float3 wi) {
    if (wo.z <= 0.0f || wi.z <= 0.0f) return (float3)(0.0f);
    float fo = fresnel_schlick_weight(wo.z), fi = fresnel_schlick_weight(wi.z);
    float cos_d = dot(wo, normalize(wo + wi));
    float rr = 2.0f * roughness * cos_d * cos_d;
    float f = (1.0f - 0.5f * fi) * (1.0f - 0.5f * fo) + rr * (fo + fi + fo * fi * (rr - 1.0f));
    return rho * (f * M_1_PI_F * wi.z);
}

// ---- the plastic material (Bsdf::lobe_* for Plastic): rough: lobe 0 coating, lobe 1 base;
// smooth: lobe 0 base ----

static inline Distribution plastic_distribution(__global const GpuMaterial* m) {
    return distribution_new(m->params[P_PLASTIC_DISTRIBUTION], m->params[P_PLASTIC_ALPHA]);
}
static inline int plastic_rough(__global const GpuMaterial* m) { return m->params[P_PLASTIC_ALPHA] > 0.0f; }
static inline int plastic_is_coating(__global const GpuMaterial* m, uint lobe) { return plastic_rough(m) && lobe == 0; }
static inline int plastic_is_base(__global const GpuMaterial* m, uint lobe) { return lobe + 1 == m->lobes; }

static inline float3 plastic_lobe_eval(__global const GpuMaterial* m, float3 rho, uint lobe, float3 wo, float3 wi) {
    float eta = m->params[P_PLASTIC_ETA];
    if (plastic_is_coating(m, lobe))
        return mat_param3(m, P_PLASTIC_SPECULAR) * plastic_coating_eval(plastic_distribution(m), eta, wo, wi);
    if (plastic_is_base(m, lobe) && m->params[P_PLASTIC_COATING] == PLASTIC_COATING_ALBEDO_SCALED)
        return plastic_albedo_scaled_base_eval(m, rho, mat_param3(m, P_PLASTIC_SPECULAR), wo, wi);
    if (plastic_is_base(m, lobe) && m->params[P_PLASTIC_COATING] == PLASTIC_COATING_DISNEY)
        return plastic_disney_base_eval(rho, m->params[P_PLASTIC_DISNEY_ROUGHNESS], wo, wi);
    if (plastic_is_base(m, lobe)) {
        int nonlinear = m->params[P_PLASTIC_NONLINEAR] != 0.0f;
        return plastic_rough(m) ? plastic_rough_diffuse_eval(m, rho, eta, nonlinear, wo, wi)
                                : plastic_smooth_diffuse_eval(rho, eta, m->params[P_PLASTIC_INT_REFLECTANCE], nonlinear, wo, wi);
    }
    return (float3)(0.0f);
}

static inline int plastic_lobe_sample(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float2 u,
                               float3* wi, float3* weight, float* pdf) {
    float3 w;
    float p;
    int ok = 0;
    if (plastic_is_coating(m, lobe)) ok = wo.z > 0.0f && dielectric_reflect_lobe_sample(plastic_distribution(m), wo, u, &w, &p);
    else if (plastic_is_base(m, lobe)) ok = cosine_lobe_direction(wo, u, &w, &p);
    if (!ok) return 0;
    float3 wt = plastic_lobe_eval(m, albedo, lobe, wo, w) / p;
    if (!(finite3(wt) && finite3(w))) return 0;
    *wi = w;
    *weight = wt;
    *pdf = p;
    return 1;
}

static inline float plastic_lobe_pdf(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi) {
    if (plastic_is_coating(m, lobe)) return wo.z <= 0.0f ? 0.0f : dielectric_reflect_lobe_pdf(plastic_distribution(m), wo, wi);
    if (plastic_is_base(m, lobe)) return lambert_pdf(wo, wi);
    return 0.0f;
}

static inline int plastic_lobe_inverse(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi,
                                float2* u) {
    if (plastic_is_coating(m, lobe)) return wo.z > 0.0f && dielectric_reflect_lobe_inverse(plastic_distribution(m), wo, wi, u);
    if (plastic_is_base(m, lobe)) return lambert_inverse(wo, wi, u);
    return 0;
}
