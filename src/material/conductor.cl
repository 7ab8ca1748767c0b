// OpenCL twin of material/conductor.rs: the rough conductor's one lobe (front side only),
// sampled by the microfacet reflection lobe of dielectric.cl.
//
// params: P_CONDUCTOR_* slots (material/gpu.rs, `param_slots!`): eta, k, specular, alpha,
//         distribution, Schlick (then the eta slots hold F0), the white lobe's mean albedo for
//         multiple scattering (0: off; the table then holds its albedo E(cos θ)).

// conductor.rs fresnel: Schlick's from F0 = eta, or the complex-IOR one.
static inline float3 conductor_fresnel(float c, float3 eta, float3 k, int schlick) {
    if (!schlick) return fresnel_conductor(c, eta, k);
    return eta + ((float3)(1.0f) - eta) * fresnel_schlick_weight(c);
}

static inline float3 conductor_rough_eval(Distribution d, float3 eta, float3 k, int schlick, float3 specular,
                                          float3 wo, float3 wi) {
    if (wo.z <= 0.0f || wi.z <= 0.0f) return (float3)(0.0f);
    float3 h = normalize(wo + wi);
    float dg = distribution_d(d, h) * distribution_g(d, wo, wi, h) / (4.0f * wo.z);
    if (dg <= 0.0f) return (float3)(0.0f);
    return specular * conductor_fresnel(dot(wo, h), eta, k, schlick) * dg;
}

// conductor.rs multiscatter_factor: the table holds the white lobe's albedo E(cos θ).
static inline float3 conductor_multiscatter_factor(__global const GpuMaterial* m, float wo_z) {
    float mean = m->params[P_CONDUCTOR_MULTISCATTER_AVERAGE];
    float3 f0 = mat_param3(m, P_CONDUCTOR_ETA);
    float3 f_avg = f0 + ((float3)(1.0f) - f0) / 21.0f;
    float3 f_ms = f_avg * mean / ((float3)(1.0f) - f_avg * (1.0f - mean));
    float eo = fmax(mat_table(m, wo_z), 1e-3f);
    return (float3)(1.0f) + f_ms * ((1.0f - eo) / eo);
}

static inline Distribution conductor_distribution(__global const GpuMaterial* m) {
    return distribution_new(m->params[P_CONDUCTOR_DISTRIBUTION], m->params[P_CONDUCTOR_ALPHA]);
}

static inline int conductor_lobe_sample(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float2 u,
                                 float3* wi, float3* weight, float* pdf) {
    if (lobe != 0 || wo.z <= 0.0f) return 0;
    Distribution d = conductor_distribution(m);
    float3 w;
    float p;
    if (!dielectric_reflect_lobe_sample(d, wo, u, &w, &p)) return 0;
    float3 f = conductor_rough_eval(d, mat_param3(m, P_CONDUCTOR_ETA), mat_param3(m, P_CONDUCTOR_K),
                                    m->params[P_CONDUCTOR_SCHLICK] != 0.0f, mat_param3(m, P_CONDUCTOR_SPECULAR), wo, w);
    if (m->params[P_CONDUCTOR_MULTISCATTER_AVERAGE] > 0.0f) f *= conductor_multiscatter_factor(m, wo.z);
    float3 wt = f / p;
    if (!(finite3(wt) && finite3(w))) return 0;
    *wi = w;
    *weight = wt;
    *pdf = p;
    return 1;
}

static inline float conductor_lobe_pdf(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi) {
    if (lobe != 0 || wo.z <= 0.0f) return 0.0f;
    return dielectric_reflect_lobe_pdf(conductor_distribution(m), wo, wi);
}

static inline int conductor_lobe_inverse(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi,
                                  float2* u) {
    if (lobe != 0 || wo.z <= 0.0f) return 0;
    return dielectric_reflect_lobe_inverse(conductor_distribution(m), wo, wi, u);
}
