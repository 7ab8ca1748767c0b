// OpenCL twins of sampling/warp.rs (same names, same formulas): the micro-buffer pixel mapping.

// The concentric map's signed radius and angle within its sector's half-plane (Rust twin).
static inline float concentric_polar(float2 u, float* phi) {
    float a = 2.0f * u.x - 1.0f;
    float b = 2.0f * u.y - 1.0f;
    if (a == 0.0f && b == 0.0f) { *phi = 0.0f; return 0.0f; }
    if (a * a > b * b) { *phi = (M_PI_F / 4.0f) * (b / a); return a; }
    *phi = M_PI_F / 2.0f - (M_PI_F / 4.0f) * (a / b);
    return b;
}

static inline float2 square_to_concentric_disc(float2 u) {
    float phi;
    float r = concentric_polar(u, &phi);
    return (float2)(r * cos(phi), r * sin(phi));
}

static inline float2 concentric_disc_to_square(float2 p) {
    float r = length(p);
    if (r == 0.0f) return (float2)(0.5f, 0.5f);
    float phi = atan2(p.y, p.x);
    if (phi < -M_PI_F / 4.0f) phi += 2.0f * M_PI_F;
    float a, b;
    if (phi < M_PI_F / 4.0f) { a = r; b = phi * a / (M_PI_F / 4.0f); }
    else if (phi < 3.0f * M_PI_F / 4.0f) { b = r; a = -(phi - M_PI_F / 2.0f) * b / (M_PI_F / 4.0f); }
    else if (phi < 5.0f * M_PI_F / 4.0f) { a = -r; b = (phi - M_PI_F) * a / (M_PI_F / 4.0f); }
    else { b = -r; a = -(phi - 3.0f * M_PI_F / 2.0f) * b / (M_PI_F / 4.0f); }
    return (float2)((a + 1.0f) * 0.5f, (b + 1.0f) * 0.5f);
}

static inline float2 square_to_polar_params(float2 u) {
    float phi;
    float r = concentric_polar(u, &phi);
    float angle = (phi + (r < 0.0f ? M_PI_F : 0.0f)) * (0.5f / M_PI_F);
    if (angle < 0.0f) angle += 1.0f;
    return (float2)(fmin(r * r, 1.0f), fmin(angle, 1.0f - FLT_EPSILON));
}

static inline float2 polar_params_to_square(float2 p) {
    float rho = sqrt(clamp(p.x, 0.0f, 1.0f));
    float phi = p.y * 2.0f * M_PI_F;
    return concentric_disc_to_square((float2)(rho * cos(phi), rho * sin(phi)));
}

static inline float3 polar_to_cosine_hemisphere(float2 p) {
    float rho = sqrt(clamp(p.x, 0.0f, 1.0f));
    float phi = 2.0f * M_PI_F * p.y;
    float z = sqrt(fmax(1.0f - p.x, 0.0f));
    return (float3)(rho * cos(phi), rho * sin(phi), z);
}

static inline float2 cosine_hemisphere_to_polar(float3 w) {
    float rho2 = fmin(w.x * w.x + w.y * w.y, 1.0f);
    float phi = atan2(w.y, w.x) * (0.5f / M_PI_F);
    if (phi < 0.0f) phi += 1.0f;
    return (float2)(rho2, phi);
}
