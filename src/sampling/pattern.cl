// OpenCL twins of sampling/pattern.rs (same names, same integer steps): micro-buffer pixel samples.

inline uint scramble(uint x, uint mask, uint seed) {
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

inline uint permute(uint i, uint len, uint seed) {
    if (len <= 1u) return 0u;
    uint mask = 0xffffffffu >> clz(len - 1u);
    uint x = i;
    do { x = scramble(x, mask, seed); } while (x >= len);
    return x;
}

inline float2 multi_jittered(uint i, uint j, uint n, uint seed, float2 jitter) {
    uint sx = seed, sy = rotate(seed, 16u) ^ 0x68e31da5u;
    float nn = (float)(n * n);
    return (float2)(((float)(i * n + permute(j, n, sx)) + jitter.x) / nn,
                    ((float)(j * n + permute(i, n, sy)) + jitter.y) / nn);
}
