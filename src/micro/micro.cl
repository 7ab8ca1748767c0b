// OpenCL twin of micro/buffer.rs: one micro-buffer per lobe task. The host prepends the generated
// struct typedefs (Node, GpuMaterial, LobeTask), the warps (sampling/warp.cl), the pixel pattern
// (sampling/pattern.cl), the material snippets with their dispatch (mat_lobe_sample /
// mat_lobe_pdf / mat_lobe_inverse), and defines RES, MAX_POST, MAX_STACK, FLAT_CONE_COS,
// NODE_TWO_SIDED, NODE_CLIPPED, BOX_STEPS, NO_NODE, DEPTH_TIE, OVERHANG_RADII, OVERHANG_FACING,
// EDGE_ON_OWN_PLANE, VIEW_LINES, MASK_SIDE, the cover masks' VIEW_FRAMES and the materials'
// parameter slots P_* (cl/program.rs).

#define NPIX (RES * RES)

static inline float3 ld3(const float a[3]) { return (float3)(a[0], a[1], a[2]); }
static inline float3 gld3(__global const float a[3]) { return (float3)(a[0], a[1], a[2]); }

typedef struct {
    float3 x, s, t, n, wo, hemi, albedo, ng;
    float2 jitter;
    // The pixel pattern's permutations, tabulated once (pixel samples are recomputed per use).
    uchar sub_col[RES], sub_row[RES];
    uint lobe;
    __global const GpuMaterial* m;
} LobeQuery;

static inline float3 to_local(const LobeQuery* q, float3 v) { return (float3)(dot(v, q->s), dot(v, q->t), dot(v, q->n)); }
static inline float3 to_world(const LobeQuery* q, float3 v) { return q->s * v.x + q->t * v.y + q->n * v.z; }

static inline float ray_epsilon(float3 p) { return 1e-4f * (1.0f + fmax(fabs(p.x), fmax(fabs(p.y), fabs(p.z)))); }

static inline uint square_to_pixel(float2 sq) {
    int i = clamp((int)(sq.x * (float)RES), 0, RES - 1);
    int j = clamp((int)(sq.y * (float)RES), 0, RES - 1);
    return (uint)(j * RES + i);
}

static inline float sphere_solid_angle(float r, float d) {
    float s = fmin(r / d, 1.0f);
    return 2.0f * M_PI_F * s * s / (1.0f + sqrt(fmax(1.0f - s * s, 0.0f)));
}

// Direction and weight of pixel k (what setup_directions stores on the CPU). 0: no sample.
static inline int pixel_sample(const LobeQuery* q, uint k, float3* dir, float3* weight) {
    uint i = k % RES, j = k / RES;
    float2 sq = multi_jittered_at(i, j, RES, q->sub_col[j], q->sub_row[i], q->jitter);
    float2 u = square_to_polar_params(sq);
    float3 wi, w;
    float pdf;
    if (!mat_lobe_sample(q->m, q->albedo, q->lobe, q->wo, u, &wi, &w, &pdf)) return 0;
    if (!(isfinite(w.x) && isfinite(w.y) && isfinite(w.z))) return 0;
    if (w.x == 0.0f && w.y == 0.0f && w.z == 0.0f) return 0;
    *dir = to_world(q, wi);
    // Twin of setup_directions: no sample on the far side of the geometric surface.
    if (!(dot(*dir, q->ng) > 0.0f)) return 0;
    *weight = w;
    return 1;
}

static inline int culled(__global const Node* node, float3 x, float3 hemi, float d) {
    float3 c = gld3(node->center);
    float3 v = c - x;
    if (dot(v, hemi) < -node->radius) return 1;
    float3 a = gld3(node->axis);
    if (node->cone_cos >= FLAT_CONE_COS) {
        // Twin of buffer::culled: own plane (ray_epsilon off it) or any other plane to rounding.
        float eps = fabs(dot(a, hemi)) >= EDGE_ON_OWN_PLANE ? 1e-3f * node->radius + 2.0f * ray_epsilon(x)
                                                            : 1e-5f * node->radius;
        if (fabs(dot(x - c, a)) <= node->slab + eps) return 1;
    }
    if ((node->flags & NODE_TWO_SIDED) == 0 && d > node->radius) {
        float cos_to_x = dot(x - c, a) / d;
        float ca = node->cone_cos, sb = fmin(node->radius / d, 1.0f);
        float sa = sqrt(fmax(1.0f - ca * ca, 0.0f)), cb = sqrt(fmax(1.0f - sb * sb, 0.0f));
        float cos_sum = ca * cb - sa * sb;
        float sin_sum = sa * cb + ca * sb;
        if (cos_sum > 0.0f && cos_to_x < -sin_sum) return 1;
    }
    return 0;
}

static inline int overhang(__global const Node* leaf, float3 x, float3 hemi, float d) {
    float3 a = gld3(leaf->axis);
    // signbit(slab): the disc lies inside its triangle (Node::inside_its_triangle).
    return !signbit(leaf->slab) && d < OVERHANG_RADII * leaf->radius && dot(x - gld3(leaf->center), a) < 0.0f
        && dot(hemi, a) > OVERHANG_FACING;
}

// Twin of buffer::clipped_away (with hierarchy::clip_distance / clip_direction_unnormalised):
// h = point on the node's plane − centre.
static inline int clipped_away(__global const Node* node, float3 h, float slack) {
    uint f = node->flags;
    if ((f & NODE_CLIPPED) == 0u) return 0;
    float d = (float)((f >> 22) & 1023u) * (1.0f / 1023.0f) * node->radius + slack;
    if (dot(h, h) <= d * d) return 0;
    float u = (float)((f >> 2) & 1023u) * (2.0f / 1023.0f) - 1.0f;
    float v = (float)((f >> 12) & 1023u) * (2.0f / 1023.0f) - 1.0f;
    float z = 1.0f - fabs(u) - fabs(v);
    float t = fmax(-z, 0.0f);
    float3 m = (float3)(u + (u >= 0.0f ? -t : t), v + (v >= 0.0f ? -t : t), z);
    float s = dot(h, m);
    return s > 0.0f && s * s > d * d * dot(m, m);
}

// Twins of hierarchy::has_box / unpack_box and buffer::box_span / boxed_away.
static inline int has_box(uint f) { return (f & NODE_CLIPPED) == 0u && (f >> 2) != 0u; }

static inline void unpack_box(__global const Node* node, float3* lo, float3* hi) {
    uint f = node->flags;
    float step = 2.0f * node->radius / (float)BOX_STEPS;
    float3 c = gld3(node->center), r = (float3)(node->radius);
    *lo = (float3)((float)((f >> 2) & BOX_STEPS), (float)((f >> 7) & BOX_STEPS), (float)((f >> 12) & BOX_STEPS)) * step + (c - r);
    *hi = (c + r) - (float3)((float)((f >> 17) & BOX_STEPS), (float)((f >> 22) & BOX_STEPS), (float)((f >> 27) & BOX_STEPS)) * step;
}

static inline float2 box_span(float3 lo, float3 hi, float3 x, float3 dir) {
    float3 d = select(dir, (float3)(1e-30f), fabs(dir) < (float3)(1e-30f));
    float3 a = (lo - x) / d, b = (hi - x) / d;
    float3 near = fmin(a, b), far = fmax(a, b);
    return (float2)(fmax(0.0f, fmax(near.x, fmax(near.y, near.z))),
                    fmin(INFINITY, fmin(far.x, fmin(far.y, far.z))));
}

// h = point on the node's plane − centre.
static inline int boxed_away(__global const Node* node, float3 h, float pad) {
    if (!has_box(node->flags)) return 0;
    float3 lo, hi;
    unpack_box(node, &lo, &hi);
    float3 q = h + gld3(node->center);
    return any(q < lo - pad) || any(q > hi + pad);
}

static inline float coverage_depth(__global const Node* node, float3 x, float3 dir) {
    float3 c = gld3(node->center);
    float3 v = c - x;
    float tc = dot(v, dir);
    float miss2 = dot(v, v) - tc * tc;
    if (tc <= 0.0f || miss2 > node->radius * node->radius) return INFINITY;
    if (node->cone_cos >= FLAT_CONE_COS) {
        float3 a = gld3(node->axis);
        float denom = dot(dir, a);
        if (fabs(denom) > 1e-6f) {
            float t = dot(v, a) / denom;
            if (t > 0.0f) {
                float slack = node->slab * sqrt(fmax(1.0f - denom * denom, 0.0f)) / fabs(denom);
                float r = node->radius + slack;
                float3 h = x + dir * t - c;
                // No nearer than where the ray enters the sphere (the slab's slack may reach out).
                return dot(h, h) <= r * r && !clipped_away(node, h, slack) && !boxed_away(node, h, slack + node->slab)
                    ? fmax(t, tc - sqrt(fmax(node->radius * node->radius - miss2, 0.0f))) : INFINITY;
            }
        }
        return tc;
    }
    if (miss2 > node->slab * node->slab) return INFINITY;
    if (!has_box(node->flags)) return tc;
    float3 lo, hi;
    unpack_box(node, &lo, &hi);
    float2 span = box_span(lo, hi, x, dir);
    return span.x <= span.y ? clamp(tc, span.x, span.y) : INFINITY;
}

static inline float ray_disc(__global const Node* node, float3 x, float3 dir) {
    float3 n = gld3(node->axis);
    float denom = dot(dir, n);
    if (fabs(denom) < 1e-8f) return INFINITY;
    float3 c = gld3(node->center);
    float t = dot(c - x, n) / denom;
    if (t <= 0.0f) return INFINITY;
    float3 p = x + dir * t - c;
    return dot(p, p) <= node->radius * node->radius && !clipped_away(node, p, 0.0f) ? t : INFINITY;
}

static inline float rim_pdf_max(const LobeQuery* q, float3 wl, float sin_beta) {
    float s = fmin(sin_beta, 1.0f);
    float c = sqrt(fmax(1.0f - s * s, 0.0f));
    // Same basis as Frame::from_normal (Duff et al.).
    float sign = copysign(1.0f, wl.z);
    float aa = -1.0f / (sign + wl.z);
    float b = wl.x * wl.y * aa;
    float3 fs = (float3)(1.0f + sign * wl.x * wl.x * aa, sign * b, -sign * wl.x);
    float3 ft = (float3)(b, sign + wl.y * wl.y * aa, -wl.y);
    float m = 0.0f;
    m = fmax(m, mat_lobe_pdf(q->m, q->albedo, q->lobe, q->wo, wl * c + fs * s));
    m = fmax(m, mat_lobe_pdf(q->m, q->albedo, q->lobe, q->wo, wl * c - fs * s));
    m = fmax(m, mat_lobe_pdf(q->m, q->albedo, q->lobe, q->wo, wl * c + ft * s));
    m = fmax(m, mat_lobe_pdf(q->m, q->albedo, q->lobe, q->wo, wl * c - ft * s));
    return m;
}

// The view line nearest direction d (cover.rs nearest_view): the first of equals in table order.
static inline uint nearest_view(float3 d) {
    float3 a = fabs(d);
    int px = d.x >= 0.0f, py = d.y >= 0.0f, pz = d.z >= 0.0f;
    float best = a.x, c;
    uint k = 0;
    if (a.y > best) { best = a.y; k = 1; }
    if (a.z > best) { best = a.z; k = 2; }
    c = (a.x + a.y) * M_SQRT1_2_F; if (c > best) { best = c; k = px == py ? 3 : 4; }
    c = (a.x + a.z) * M_SQRT1_2_F; if (c > best) { best = c; k = px == pz ? 5 : 6; }
    c = (a.y + a.z) * M_SQRT1_2_F; if (c > best) { best = c; k = py == pz ? 7 : 8; }
    c = (a.x + a.y + a.z) * 0.57735026f;
    if (c > best) { k = 9 + 2 * (uint)(py != px) + (uint)(pz != px); }
    return k;
}

// Whether cover mask `mask` of view line `line` covers offset m (from the node's centre to the
// pixel ray's closest approach); scale = MASK_SIDE / 2r (cover.rs MaskView::covers).
static inline int mask_covers(ulong mask, uint line, float3 m, float scale) {
    float3 s = (float3)(VIEW_FRAMES[line][3], VIEW_FRAMES[line][4], VIEW_FRAMES[line][5]);
    float3 t = (float3)(VIEW_FRAMES[line][6], VIEW_FRAMES[line][7], VIEW_FRAMES[line][8]);
    float half_side = (float)MASK_SIDE * 0.5f;
    float x = dot(m, s) * scale + half_side, y = dot(m, t) * scale + half_side;
    if (!(x >= 0.0f && x < (float)MASK_SIDE && y >= 0.0f && y < (float)MASK_SIDE)) return 0;
    return (int)((mask >> ((uint)y * MASK_SIDE + (uint)x)) & 1ul);
}

// The depth a pixel keeps when node i, met at depth t by the ray x + t·dir, takes it from node
// `shown` (met at depth d), or INFINITY when it does not: nearer beyond the tie margin, or within
// it with its centre nearer the hit, keeping the nearer depth (buffer.rs claimed_depth).
static inline float claimed_depth(__global const Node* nodes, uint i, float t, float3 x, float3 dir,
                           float d, uint shown) {
    if (t < d * DEPTH_TIE) return t;
    if (t * DEPTH_TIE >= d || shown == NO_NODE) return INFINITY;
    float3 hit = x + dir * t;
    float3 a = hit - gld3(nodes[i].center), b = hit - gld3(nodes[shown].center);
    return dot(a, a) < dot(b, b) ? fmin(t, d) : INFINITY;
}

// Ray–disc tests of the post-traversal list's leaves against pixel k (inside DEFINE_GATHER).
#define RESOLVE_POST(k, dir)                                                                          \
    for (uint e = 0; e < npost; e++) {                                                                \
        float t = ray_disc(nodes + post[e], q->x, dir);                                               \
        float c = claimed_depth(nodes, post[e], t, q->x, dir, depth[k], index[k]);                   \
        if (c < INFINITY) { depth[k] = c; index[k] = post[e]; }                                       \
    }

// A pixel's sample direction inside the traversal, from a private table filled once per buffer
// (zero: no sample). Recomputing it from the lobe at every splat cost the H200 1.9× the kernel
// time at R = 8, threshold 16, and 16 % at R = 16, threshold 1 (Sponza, 10⁶ points); the
// CPU keeps its directions in the buffer for the same reason.
#define PIXEL_DIR(k, dir) ((dir = dirs[k]).x != 0.0f || dir.y != 0.0f || dir.z != 0.0f)

// The buffers live in private (AS = __private) or local (AS = __local) memory: one body, two
// address spaces, since OpenCL C 1.2 has no generic pointers.
#define DEFINE_GATHER(NAME, AS)                                                                       \
static inline float3 NAME(__global const Node* nodes, __global const ulong* masks, uint use_masks, \
                   uint leaves,                                                                      \
                   const LobeQuery* q, float threshold,                                              \
                   AS float* depth, AS uint* index, uint* visits_out) {                              \
    for (uint k = 0; k < NPIX; k++) { depth[k] = INFINITY; index[k] = NO_NODE; }                     \
    float3 dirs[NPIX];                                                                               \
    for (uint k = 0; k < NPIX; k++) {                                                                 \
        float3 d0, w0;                                                                                \
        dirs[k] = pixel_sample(q, k, &d0, &w0) ? d0 : (float3)(0.0f);                                 \
    }                                                                                                \
    /* (node, leaves, first leaf): the first leaf gives an inner node's cover-mask rank. */           \
    uint stack_i[MAX_STACK], stack_n[MAX_STACK], stack_f[MAX_STACK];                                 \
    uint post[MAX_POST];                                                                             \
    uint sp = 0, npost = 0, visits = 0;                                                              \
    stack_i[0] = 0; stack_n[0] = leaves; stack_f[0] = 0; sp = leaves > 0 ? 1 : 0;                     \
    while (sp > 0) {                                                                                 \
        sp--;                                                                                        \
        uint i = stack_i[sp], n = stack_n[sp], first = stack_f[sp];                                   \
        __global const Node* node = nodes + i;                                                        \
        visits++;                                                                                    \
        float3 v = gld3(node->center) - q->x;                                                         \
        float d = length(v);                                                                          \
        if (culled(node, q->x, q->hemi, d) || (n == 1 && overhang(node, q->x, q->hemi, d))) continue;  \
        int refine = 0, have_px = 0;                                                                  \
        uint px = 0;                                                                                 \
        if (d <= node->radius) {                                                                      \
            refine = 1;                                                                               \
        } else {                                                                                     \
            float3 wl = to_local(q, v / d);                                                           \
            float omega = sphere_solid_angle(node->radius, d);                                        \
            float pdf = mat_lobe_pdf(q->m, q->albedo, q->lobe, q->wo, wl);                            \
            if (omega * (float)NPIX * pdf <= threshold && omega * (float)NPIX * fmax(pdf, M_1_PI_F) > threshold) \
                pdf = fmax(pdf, rim_pdf_max(q, wl, node->radius / d));                                \
            float2 u;                                                                                 \
            float cover = omega * (float)NPIX * pdf;                                                  \
            if (cover > threshold) {                                                                  \
                refine = 1;                                                                           \
            } else if (mat_lobe_inverse(q->m, q->albedo, q->lobe, q->wo, wl, &u)) {                   \
                px = square_to_pixel(polar_params_to_square(u)); have_px = 1;                         \
            } else {                                                                                 \
                refine = omega * (float)NPIX > threshold;                                             \
            }                                                                                        \
        }                                                                                            \
        if (refine) {                                                                                \
            if (n == 1) {                                                                            \
                if (npost == MAX_POST) {                                                              \
                    /* List full: resolve it now, one pass over the pixels. */                        \
                    for (uint k = 0; k < NPIX; k++) {                                                 \
                        float3 dir, w;                                                                \
                        if (PIXEL_DIR(k, dir)) RESOLVE_POST(k, dir);                                  \
                    }                                                                                \
                    npost = 0;                                                                        \
                }                                                                                    \
                post[npost++] = i;                                                                    \
                continue;                                                                             \
            } else if (sp + 2 <= MAX_STACK) {                                                         \
                uint nl = n / 2;                                                                      \
                stack_i[sp] = i + 2 * nl; stack_n[sp] = n - nl; stack_f[sp] = first + nl;             \
                stack_i[sp + 1] = i + 1; stack_n[sp + 1] = nl; stack_f[sp + 1] = first;               \
                sp += 2;                                                                              \
                continue;                                                                             \
            }                                                                                        \
        }                                                                                            \
        if (have_px) {                                                                               \
            int pi = (int)(px % RES), pj = (int)(px / RES);                                           \
            /* A curved inner node is cut to its cover mask along the nearest view line. */           \
            int masked = use_masks && n > 1 && node->cone_cos < FLAT_CONE_COS;                        \
            uint line = masked ? nearest_view(v) : 0;                                                 \
            ulong mask = masked ? masks[(i - first) * VIEW_LINES + line] : ~0ul;                      \
            float mask_scale = (float)MASK_SIDE * 0.5f / node->radius;                                \
            for (int dj = -1; dj <= 1; dj++)                                                          \
                for (int di = -1; di <= 1; di++) {                                                    \
                    int a = pi + di, b = pj + dj;                                                     \
                    if (a < 0 || b < 0 || a >= RES || b >= RES) continue;                             \
                    uint k = (uint)(b * RES + a);                                                     \
                    float3 dir, w;                                                                    \
                    if (!PIXEL_DIR(k, dir)) continue;                                                 \
                    float t = coverage_depth(node, q->x, dir);                                        \
                    /* The common miss first, before the mask. */                                     \
                    if (t * DEPTH_TIE >= depth[k]                                                     \
                        || (masked && !mask_covers(mask, line, dir * dot(v, dir) - v, mask_scale)))  \
                        continue;                                                                     \
                    float c = claimed_depth(nodes, i, t, q->x, dir, depth[k], index[k]);              \
                    if (c < INFINITY) { depth[k] = c; index[k] = i; }                                 \
                }                                                                                    \
        }                                                                                            \
    }                                                                                                \
    float3 acc = (float3)(0.0f);                                                                      \
    for (uint k = 0; k < NPIX; k++) {                                                                 \
        float3 dir, w;                                                                                \
        if (!pixel_sample(q, k, &dir, &w)) continue;                                                  \
        RESOLVE_POST(k, dir);                                                                         \
        if (index[k] != NO_NODE) {                                                                    \
            __global const Node* nd = nodes + index[k];                                               \
            float3 l = dot(q->x - gld3(nd->center), gld3(nd->axis)) >= 0.0f ? gld3(nd->front) : gld3(nd->back); \
            acc += l * w;                                                                            \
        }                                                                                            \
    }                                                                                                \
    *visits_out = visits;                                                                            \
    return acc / (float)NPIX;                                                                        \
}

DEFINE_GATHER(gather_private, __private)
DEFINE_GATHER(gather_local, __local)

static inline LobeQuery load_task(__global const LobeTask* t, __global const GpuMaterial* mats) {
    LobeQuery q;
    q.x = gld3(t->x); q.s = gld3(t->s); q.t = gld3(t->t); q.n = gld3(t->n);
    q.wo = gld3(t->wo); q.hemi = gld3(t->hemi); q.albedo = gld3(t->albedo); q.ng = gld3(t->ng);
    q.jitter = (float2)(t->jitter[0], t->jitter[1]);
    for (uint r = 0; r < RES; r++) {
        q.sub_col[r] = (uchar)permute(r, RES, pattern_seed_x(t->pattern));
        q.sub_row[r] = (uchar)permute(r, RES, pattern_seed_y(t->pattern));
    }
    q.lobe = t->lobe;
    q.m = mats + t->material;
    return q;
}

// Mapping A: one work-item per lobe task, buffers in private memory.
__kernel void micro_gather(__global const Node* nodes, __global const ulong* masks, uint use_masks,
                           uint leaves, __global const LobeTask* tasks,
                           __global const GpuMaterial* mats, uint ntasks, float threshold,
                           __global float* out, __global uint* visits) {
    uint g = get_global_id(0);
    if (g >= ntasks) return;
    LobeQuery q = load_task(tasks + g, mats);
    float depth[NPIX];
    uint index[NPIX];
    uint v = 0;
    float3 r = gather_private(nodes, masks, use_masks, leaves, &q, threshold, depth, index, &v);
    out[3 * g] = r.x; out[3 * g + 1] = r.y; out[3 * g + 2] = r.z;
    visits[g] = v;
}

// Mapping B: the work-group's buffers in local memory (one slice per work-item).
__kernel void micro_gather_local(__global const Node* nodes, __global const ulong* masks, uint use_masks,
                                 uint leaves, __global const LobeTask* tasks,
                                 __global const GpuMaterial* mats, uint ntasks, float threshold,
                                 __global float* out, __global uint* visits,
                                 __local float* ldepth, __local uint* lindex) {
    uint g = get_global_id(0);
    uint l = get_local_id(0);
    if (g >= ntasks) return;
    LobeQuery q = load_task(tasks + g, mats);
    uint v = 0;
    float3 r = gather_local(nodes, masks, use_masks, leaves, &q, threshold, ldepth + l * NPIX, lindex + l * NPIX, &v);
    out[3 * g] = r.x; out[3 * g + 1] = r.y; out[3 * g + 2] = r.z;
    visits[g] = v;
}
