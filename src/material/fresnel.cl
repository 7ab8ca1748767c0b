// OpenCL twin of material/fresnel.rs (the parts the lobes use): same names prefixed `fresnel_`,
// same formulas. Helper: no entry points.

static inline int finite3(float3 v) { return isfinite(v.x) && isfinite(v.y) && isfinite(v.z); }

// Returns F; writes cos_t (signed, opposite side to cos_i, 0 under TIR), eta_it and eta_ti.
static inline float fresnel_dielectric(float cos_i, float eta, float* cos_t, float* eta_it, float* eta_ti) {
    int outside = cos_i >= 0.0f;
    float e_it = outside ? eta : 1.0f / eta;
    float e_ti = outside ? 1.0f / eta : eta;
    float cos_t2 = 1.0f - (1.0f - cos_i * cos_i) * e_ti * e_ti;
    float ci = fabs(cos_i);
    float ct = sqrt(fmax(cos_t2, 0.0f));
    float f;
    if (eta == 1.0f) {
        f = 0.0f;
    } else if (ci == 0.0f) {
        f = 1.0f;
    } else {
        float a_s = (ci - e_it * ct) / (ci + e_it * ct);
        float a_p = (ct - e_it * ci) / (ct + e_it * ci);
        f = 0.5f * (a_s * a_s + a_p * a_p);
    }
    *cos_t = cos_i >= 0.0f ? -ct : ct;
    *eta_it = e_it;
    *eta_ti = e_ti;
    return fmin(f, 1.0f);
}

// F only.
static inline float fresnel_dielectric_f(float cos_i, float eta) {
    float ct, eit, eti;
    return fresnel_dielectric(cos_i, eta, &ct, &eit, &eti);
}

// fresnel.rs schlick_weight: (1 − c)⁵.
static inline float fresnel_schlick_weight(float c) {
    float m = clamp(1.0f - c, 0.0f, 1.0f);
    float m2 = m * m;
    return m2 * m2 * m;
}

static inline float fresnel_conductor1(float cos_i, float eta, float k) {
    float c2 = cos_i * cos_i;
    float s2 = 1.0f - c2;
    float s4 = s2 * s2;
    float t1 = eta * eta - k * k - s2;
    float a2pb2 = sqrt(fmax(t1 * t1 + 4.0f * k * k * eta * eta, 0.0f));
    float a = sqrt(fmax(0.5f * (a2pb2 + t1), 0.0f));
    float term1 = a2pb2 + c2;
    float term2 = 2.0f * cos_i * a;
    float rs = (term1 - term2) / (term1 + term2);
    float term3 = a2pb2 * c2 + s4;
    float term4 = term2 * s2;
    float rp = rs * (term3 - term4) / (term3 + term4);
    return 0.5f * (rs + rp);
}

static inline float3 fresnel_conductor(float cos_i, float3 eta, float3 k) {
    return (float3)(fresnel_conductor1(cos_i, eta.x, k.x), fresnel_conductor1(cos_i, eta.y, k.y),
                    fresnel_conductor1(cos_i, eta.z, k.z));
}

static inline float3 fresnel_reflect(float3 w, float3 m) { return 2.0f * dot(w, m) * m - w; }

static inline float3 fresnel_refract(float3 w, float3 m, float cos_t, float eta_ti) {
    return m * (dot(w, m) * eta_ti + cos_t) - w * eta_ti;
}
