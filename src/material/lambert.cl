// OpenCL twin of material/lambert.rs. `albedo` is the reflectance at the gather point.

static inline float3 lambert_eval(float3 albedo, float3 wo, float3 wi) {
    return (wo.z <= 0.0f || wi.z <= 0.0f) ? (float3)(0.0f) : albedo * (M_1_PI_F * wi.z);
}

static inline float lambert_pdf(float3 wo, float3 wi) {
    return (wo.z <= 0.0f || wi.z <= 0.0f) ? 0.0f : wi.z * M_1_PI_F;
}

// u = (rho^2, phi / 2pi). Returns 0 when no direction is sampled.
static inline int lambert_sample(float3 albedo, float3 wo, float2 u, float3* wi, float3* weight, float* pdf) {
    if (wo.z <= 0.0f) return 0;
    *wi = polar_to_cosine_hemisphere(u);
    *pdf = (*wi).z * M_1_PI_F;
    *weight = albedo;
    return *pdf > 0.0f;
}

static inline int lambert_inverse(float3 wo, float3 wi, float2* u) {
    if (wo.z <= 0.0f || wi.z <= 0.0f) return 0;
    *u = cosine_hemisphere_to_polar(wi);
    return 1;
}

// Uniform lobe entry points the material dispatch calls (one lobe).
static inline int diffuse_lobe_sample(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float2 u,
                               float3* wi, float3* weight, float* pdf) {
    return lambert_sample(albedo, wo, u, wi, weight, pdf);
}
static inline float diffuse_lobe_pdf(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi) {
    return lambert_pdf(wo, wi);
}
static inline int diffuse_lobe_inverse(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi, float2* u) {
    return lambert_inverse(wo, wi, u);
}

// The cosine lobe model of material/mod.rs (`LobeModel::Cosine` in `lobe_direction`), shared by
// the diffuse lobes whose weight is not exactly the albedo (Oren–Nayar, plastic's base).
static inline int cosine_lobe_direction(float3 wo, float2 u, float3* wi, float* pdf) {
    if (wo.z <= 0.0f) return 0;
    *wi = polar_to_cosine_hemisphere(u);
    *pdf = lambert_pdf(wo, *wi);
    return *pdf > 0.0f;
}
