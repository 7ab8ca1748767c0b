// OpenCL twin of material/microfacet.rs, the part the lobes use: D, Smith G, and the `D cos`
// half-vector map with its inverse (`distribution_<method>`). The visible-normal sampler is for
// whole-BSDF sampling only and has no twin. Helper: no entry points.

#define MF_GGX 0
#define MF_BECKMANN 1

// alpha is already clamped to MIN_ALPHA on the host (Distribution::new).
typedef struct { int kind; float alpha; } Distribution;

static inline Distribution distribution_new(float kind, float alpha) {
    Distribution d;
    d.kind = kind != 0.0f ? MF_BECKMANN : MF_GGX;
    d.alpha = alpha;
    return d;
}

static inline float distribution_d(Distribution d, float3 m) {
    float a2 = d.alpha * d.alpha;
    float c2 = m.z * m.z;
    float r;
    if (d.kind == MF_BECKMANN) {
        r = exp(-(m.x * m.x + m.y * m.y) / (a2 * c2)) / (M_PI_F * a2 * c2 * c2);
    } else {
        float t = (m.x * m.x + m.y * m.y) / a2 + c2;
        r = 1.0f / (M_PI_F * a2 * t * t);
    }
    return (r * m.z > 1e-20f && isfinite(r)) ? r : 0.0f;
}

static inline float distribution_g1(Distribution d, float3 v, float3 m) {
    if (dot(v, m) * v.z <= 0.0f) return 0.0f;
    float xy = d.alpha * d.alpha * (v.x * v.x + v.y * v.y);
    if (xy == 0.0f) return 1.0f;
    float t2 = xy / (v.z * v.z);
    if (d.kind == MF_BECKMANN) {
        float a = 1.0f / sqrt(t2);
        return a >= 1.6f ? 1.0f : (3.535f * a + 2.181f * a * a) / (1.0f + 2.276f * a + 2.577f * a * a);
    }
    return 2.0f / (1.0f + sqrt(1.0f + t2));
}

static inline float distribution_g(Distribution d, float3 wo, float3 wi, float3 m) {
    return distribution_g1(d, wo, m) * distribution_g1(d, wi, m);
}

static inline float distribution_tan2_from_u1(Distribution d, float u1) {
    float a2 = d.alpha * d.alpha;
    u1 = clamp(u1, 0.0f, 1.0f - 1e-7f);
    return d.kind == MF_GGX ? a2 * u1 / (1.0f - u1) : -a2 * log1p(-u1);
}

static inline float3 distribution_sample_ndf(Distribution d, float2 u) {
    float t2 = distribution_tan2_from_u1(d, u.x);
    float c = 1.0f / sqrt(1.0f + t2);
    float s = sqrt(fmax(1.0f - c * c, 0.0f));
    float phi = 2.0f * M_PI_F * u.y;
    return (float3)(s * cos(phi), s * sin(phi), c);
}

static inline float distribution_ndf_pdf(Distribution d, float3 m) { return distribution_d(d, m) * fmax(m.z, 0.0f); }

static inline float2 distribution_ndf_inverse(Distribution d, float3 m) {
    float a2 = d.alpha * d.alpha;
    float t2 = (m.x * m.x + m.y * m.y) / fmax(m.z * m.z, 1e-30f);
    float u1 = d.kind == MF_GGX ? t2 / (a2 + t2) : -expm1(-t2 / a2);
    float u2 = atan2(m.y, m.x) / (2.0f * M_PI_F);
    if (u2 < 0.0f) u2 += 1.0f;
    return (float2)(clamp(u1, 0.0f, 1.0f), fmin(u2, 1.0f - FLT_EPSILON));
}
