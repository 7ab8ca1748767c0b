// OpenCL twin of material/oren_nayar.rs (full model with the interreflection term), sampled by
// the cosine lobe. `albedo` is the reflectance at the gather point.
//
// params: P_OREN_NAYAR_SIGMA (radians).

static inline float3 oren_nayar_eval(float3 rho, float sigma, float3 wo, float3 wi) {
    if (wo.z <= 0.0f || wi.z <= 0.0f) return (float3)(0.0f);
    float s2 = sigma * sigma;
    float sin_o = sqrt(fmax(1.0f - wo.z * wo.z, 0.0f));
    float sin_i = sqrt(fmax(1.0f - wi.z * wi.z, 0.0f));
    float cos_dphi = (sin_o > 1e-4f && sin_i > 1e-4f)
                         ? clamp((wo.x * wi.x + wo.y * wi.y) / (sin_o * sin_i), -1.0f, 1.0f)
                         : 0.0f;
    float th_o = acos(fmin(wo.z, 1.0f));
    float th_i = acos(fmin(wi.z, 1.0f));
    float alpha = fmax(th_o, th_i);
    float beta = fmin(th_o, th_i);
    float sin_a, sin_b, tan_b;
    if (wo.z > wi.z) { sin_a = sin_i; sin_b = sin_o; tan_b = sin_o / wo.z; }
    else { sin_a = sin_o; sin_b = sin_i; tan_b = sin_i / wi.z; }
    float tmp = s2 / (s2 + 0.09f);
    float tmp2 = 4.0f * M_1_PI_F * M_1_PI_F * alpha * beta;
    float tmp3 = 2.0f * beta * M_1_PI_F;
    float c1 = 1.0f - 0.5f * s2 / (s2 + 0.33f);
    float c2 = 0.45f * tmp;
    float c3 = 0.125f * tmp * tmp2 * tmp2;
    float c4 = 0.17f * s2 / (s2 + 0.13f);
    if (cos_dphi > 0.0f) c2 *= sin_a;
    else c2 *= sin_a - tmp3 * tmp3 * tmp3;
    float tan_half = (sin_a + sin_b) / (sqrt(fmax(1.0f - sin_a * sin_a, 0.0f)) + sqrt(fmax(1.0f - sin_b * sin_b, 0.0f)));
    float3 single = rho * (c1 + cos_dphi * c2 * tan_b + (1.0f - fabs(cos_dphi)) * c3 * tan_half);
    float3 dbl = rho * rho * (c4 * (1.0f - cos_dphi * tmp3 * tmp3));
    // Clamped at zero as in the Rust twin (the C2 term overshoots at grazing, opposite angles).
    return fmax((single + dbl) * (M_1_PI_F * wi.z), (float3)(0.0f));
}

static inline int oren_nayar_lobe_sample(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float2 u,
                                  float3* wi, float3* weight, float* pdf) {
    float3 w;
    float p;
    if (lobe != 0 || !cosine_lobe_direction(wo, u, &w, &p)) return 0;
    float3 wt = oren_nayar_eval(albedo, m->params[P_OREN_NAYAR_SIGMA], wo, w) / p;
    if (!(isfinite(wt.x) && isfinite(wt.y) && isfinite(wt.z))) return 0;
    *wi = w;
    *weight = wt;
    *pdf = p;
    return 1;
}
static inline float oren_nayar_lobe_pdf(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi) {
    return lobe == 0 ? lambert_pdf(wo, wi) : 0.0f;
}
static inline int oren_nayar_lobe_inverse(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi,
                                   float2* u) {
    return lobe == 0 && lambert_inverse(wo, wi, u);
}
