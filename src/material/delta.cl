// Materials without lobes (mirror, smooth conductor and dielectric, thin dielectric, null): their
// delta parts are followed by recursion on the host, so a gather point on them makes no lobe
// task. The entry points exist so that such scenes build; they sample nothing.

static inline int delta_lobe_sample(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float2 u,
                             float3* wi, float3* weight, float* pdf) {
    return 0;
}
static inline float delta_lobe_pdf(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi) {
    return 0.0f;
}
static inline int delta_lobe_inverse(__global const GpuMaterial* m, float3 albedo, uint lobe, float3 wo, float3 wi, float2* u) {
    return 0;
}
