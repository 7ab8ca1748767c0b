// OpenCL twin of material/dielectric.rs, the rough interface as lobes (`dielectric_<fn>`): the
// microfacet reflection lobe (shared by conductor and plastic) and the transmission lobe, each
// sampled from the `D cos` half-vector map with an analytic inverse. Then the rough dielectric's
// entry points: lobe 0 reflection (either side), lobe 1 transmission.
//
// params: P_DIELECTRIC_* slots (material/gpu.rs, `param_slots!`): eta (interior / exterior), alpha,
// distribution, reflect, transmit.

static inline float dielectric_eta_from(float eta, float3 wo) { return wo.z > 0.0f ? eta : 1.0f / eta; }

static inline int dielectric_half_reflect(float3 wo, float3 wi, float3* h) {
    if (wo.z * wi.z <= 0.0f) return 0;
    float3 v = normalize(wo + wi);
    if (v.z < 0.0f) v = -v;
    *h = v;
    return dot(wo, v) * wo.z > 0.0f && dot(wi, v) * wi.z > 0.0f && finite3(v);
}

static inline int dielectric_half_refract(float eta, float3 wo, float3 wi, float3* h) {
    if (wo.z * wi.z >= 0.0f) return 0;
    float e = dielectric_eta_from(eta, wo);
    float3 v = normalize(wo + wi * e);
    if (v.z < 0.0f) v = -v;
    *h = v;
    return dot(wo, v) * wo.z > 0.0f && dot(wi, v) * wi.z > 0.0f && finite3(v);
}

static inline float dielectric_refract_jacobian(float e, float3 wo, float3 wi, float3 h) {
    float den = dot(wo, h) + e * dot(wi, h);
    return fabs(e * e * dot(wi, h)) / (den * den);
}

static inline float dielectric_rough_eval_r(Distribution d, float eta, float3 wo, float3 wi) {
    if (wo.z == 0.0f) return 0.0f;
    float3 h;
    if (!dielectric_half_reflect(wo, wi, &h)) return 0.0f;
    float f = fresnel_dielectric_f(dot(wo, h), eta);
    return f * distribution_d(d, h) * distribution_g(d, wo, wi, h) / (4.0f * fabs(wo.z));
}

static inline float dielectric_rough_eval_t(Distribution d, float eta, float3 wo, float3 wi) {
    if (wo.z == 0.0f) return 0.0f;
    float3 h;
    if (!dielectric_half_refract(eta, wo, wi, &h)) return 0.0f;
    float e = dielectric_eta_from(eta, wo);
    float f = fresnel_dielectric_f(dot(wo, h), eta);
    float a = dot(wo, h), b = dot(wi, h);
    float den = a + e * b;
    return fabs((1.0f - f) * distribution_d(d, h) * distribution_g(d, wo, wi, h) * a * b / (wo.z * den * den));
}

static inline int dielectric_reflect_lobe_sample(Distribution d, float3 wo, float2 u, float3* wi, float* pdf) {
    float3 h = distribution_sample_ndf(d, u);
    if (dot(wo, h) * wo.z <= 0.0f) return 0;
    float3 w = fresnel_reflect(wo, h);
    if (w.z * wo.z <= 0.0f) return 0;
    float p = distribution_ndf_pdf(d, h) / (4.0f * fabs(dot(wo, h)));
    *wi = w;
    *pdf = p;
    return p > 0.0f && isfinite(p);
}

static inline float dielectric_reflect_lobe_pdf(Distribution d, float3 wo, float3 wi) {
    float3 h;
    return dielectric_half_reflect(wo, wi, &h) ? distribution_ndf_pdf(d, h) / (4.0f * fabs(dot(wi, h))) : 0.0f;
}

static inline int dielectric_reflect_lobe_inverse(Distribution d, float3 wo, float3 wi, float2* u) {
    float3 h;
    if (!dielectric_half_reflect(wo, wi, &h)) return 0;
    *u = distribution_ndf_inverse(d, h);
    return 1;
}

static inline int dielectric_transmit_lobe_sample(Distribution d, float eta, float3 wo, float2 u, float3* wi, float* pdf) {
    float3 h = distribution_sample_ndf(d, u);
    if (dot(wo, h) * wo.z <= 0.0f) return 0;
    float cos_t, eta_it, eta_ti;
    fresnel_dielectric(dot(wo, h), eta, &cos_t, &eta_it, &eta_ti);
    if (cos_t == 0.0f) return 0;
    float3 w = fresnel_refract(wo, h, cos_t, eta_ti);
    if (w.z * wo.z >= 0.0f || dot(w, h) * w.z <= 0.0f) return 0;
    float p = distribution_ndf_pdf(d, h) * dielectric_refract_jacobian(eta_it, wo, w, h);
    *wi = w;
    *pdf = p;
    return p > 0.0f && isfinite(p);
}

static inline float dielectric_transmit_lobe_pdf(Distribution d, float eta, float3 wo, float3 wi) {
    float3 h;
    return dielectric_half_refract(eta, wo, wi, &h)
               ? distribution_ndf_pdf(d, h) * dielectric_refract_jacobian(dielectric_eta_from(eta, wo), wo, wi, h)
               : 0.0f;
}

static inline int dielectric_transmit_lobe_inverse(Distribution d, float eta, float3 wo, float3 wi, float2* u) {
    float3 h;
    if (!dielectric_half_refract(eta, wo, wi, &h)) return 0;
    *u = distribution_ndf_inverse(d, h);
    return 1;
}

// ---- the rough dielectric material (Bsdf::lobe_* for Dielectric) ----

static inline Distribution dielectric_distribution(__global const GpuMaterial* m) {
    return distribution_new(m->params[P_DIELECTRIC_DISTRIBUTION], m->params[P_DIELECTRIC_ALPHA]);
}

static inline float3 dielectric_lobe_eval(__global const GpuMaterial* m, uint lobe, float3 wo, float3 wi) {
    Distribution d = dielectric_distribution(m);
    float eta = m->params[P_DIELECTRIC_ETA];
    if (lobe == 0) return mat_param3(m, P_DIELECTRIC_REFLECT) * dielectric_rough_eval_r(d, eta, wo, wi);
    if (lobe == 1) return mat_param3(m, P_DIELECTRIC_TRANSMIT) * dielectric_rough_eval_t(d, eta, wo, wi);
    return (float3)(0.0f);
}

static inline int dielectric_lobe_sample(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float2 u,
                                  float3* wi, float3* weight, float* pdf) {
    Distribution d = dielectric_distribution(m);
    float3 w;
    float p;
    int ok = 0;
    if (lobe == 0) ok = dielectric_reflect_lobe_sample(d, wo, u, &w, &p);
    else if (lobe == 1) ok = dielectric_transmit_lobe_sample(d, m->params[P_DIELECTRIC_ETA], wo, u, &w, &p);
    if (!ok) return 0;
    float3 wt = dielectric_lobe_eval(m, lobe, wo, w) / p;
    if (!(finite3(wt) && finite3(w))) return 0;
    *wi = w;
    *weight = wt;
    *pdf = p;
    return 1;
}

static inline float dielectric_lobe_pdf(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi) {
    Distribution d = dielectric_distribution(m);
    if (lobe == 0) return dielectric_reflect_lobe_pdf(d, wo, wi);
    if (lobe == 1) return dielectric_transmit_lobe_pdf(d, m->params[P_DIELECTRIC_ETA], wo, wi);
    return 0.0f;
}

static inline int dielectric_lobe_inverse(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi,
                                   float2* u) {
    Distribution d = dielectric_distribution(m);
    if (lobe == 0) return dielectric_reflect_lobe_inverse(d, wo, wi, u);
    if (lobe == 1) return dielectric_transmit_lobe_inverse(d, m->params[P_DIELECTRIC_ETA], wo, wi, u);
    return 0;
}
