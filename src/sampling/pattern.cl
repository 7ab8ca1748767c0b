// OpenCL twins of sampling/pattern.rs (same names, same integer steps): micro-buffer pixel samples.

static inline uint scramble(uint x, uint mask, uint seed) {
    x ^= seed & mask;
    x = (x * 0x2545f491u) & mask;
    x ^= x >> 1;
    x = (x + (seed >> 8)) & mask;
    x = (x * ((seed >> 15) | 1u)) & mask;
    x ^= x >> 2;
    x ^= (seed >> 21) & mask;
    x = (x * 0x9e3779b9u) & mask;
    x ^= x >> 3;
    return x;
}

static inline uint permute(uint i, uint len, uint seed) {
    if (len <= 1u) return 0u;
    uint mask = 0xffffffffu >> clz(len - 1u);
    uint x = i;
    do { x = scramble(x, mask, seed); } while (x >= len);
    return x;
}

// Seeds of the two permutations (sub-columns along rows, sub-rows along columns).
static inline uint pattern_seed_x(uint seed) { return seed; }
static inline uint pattern_seed_y(uint seed) { return rotate(seed, 16u) ^ 0x68e31da5u; }

// Sample of cell (i, j) given its sub-column (permute(j)) and sub-row (permute(i)).
static inline float2 multi_jittered_at(uint i, uint j, uint n, uint sub_col, uint sub_row, float2 jitter) {
    float nn = (float)(n * n);
    return (float2)(((float)(i * n + sub_col) + jitter.x) / nn, ((float)(j * n + sub_row) + jitter.y) / nn);
}

static inline float2 multi_jittered(uint i, uint j, uint n, uint seed, float2 jitter) {
    return multi_jittered_at(i, j, n, permute(j, n, pattern_seed_x(seed)), permute(i, n, pattern_seed_y(seed)), jitter);
}
