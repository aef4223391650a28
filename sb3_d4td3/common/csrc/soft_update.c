/* The soft update of a target network's float32 weights, writing the target's copy (bfloat16, or float32) in the
 * same pass: the kernels behind sb3_d4td3.common.soft_update.soft_update.
 *
 * Polyak averaging (Lillicrap et al. 2016), with SB3's polyak_update's two roundings:
 *
 *     t = t (1 - tau)          (torch's mul_)
 *     t = fma(tau, p, t)       (torch's add(t, p, alpha=tau): a fused multiply-add, in its vector and tail loops)
 *     copy = bfloat16(t)       (rounded to nearest even as torch rounds), or float32(t)
 *
 * SB3's two passes and the copy's refresh read and write the target three times; here once. Built and called as
 * adam_bf16.c (ctypes, target_clones, no -march; -ffp-contract=off: the only fused multiply-add is the explicit one).
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

static inline uint16_t float_to_bf16(float f) {
    uint32_t bits;
    memcpy(&bits, &f, sizeof(bits));
    const uint32_t rounded = (bits + 0x7FFFu + ((bits >> 16) & 1u)) >> 16; /* round to nearest, ties to even */
    return (uint16_t)((bits & 0x7FFFFFFFu) > 0x7F800000u ? 0x7FC0u : rounded); /* NaN as torch; no branch */
}

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define VECTOR_CLONES __attribute__((target_clones("arch=x86-64-v4", "avx2", "default"), optimize("tree-vectorize")))
#else
#define VECTOR_CLONES
#endif

/* t = t (1 - tau) + tau p; copy = bfloat16(t) (copy may be NULL: none). */
VECTOR_CLONES
void soft_update_bf16(const float *restrict param, float *restrict target, uint16_t *restrict copy, long n,
                      float tau, float one_minus_tau) {
    if (copy == NULL) {
        for (long i = 0; i < n; ++i) target[i] = fmaf(tau, param[i], target[i] * one_minus_tau);
        return;
    }
    for (long i = 0; i < n; ++i) {
        const float t = fmaf(tau, param[i], target[i] * one_minus_tau);
        target[i] = t;
        copy[i] = float_to_bf16(t);
    }
}

/* t = t (1 - tau) + tau p; copy = t (copy may be NULL: none). */
VECTOR_CLONES
void soft_update_f32(const float *restrict param, float *restrict target, float *restrict copy, long n, float tau,
                     float one_minus_tau) {
    if (copy == NULL) {
        for (long i = 0; i < n; ++i) target[i] = fmaf(tau, param[i], target[i] * one_minus_tau);
        return;
    }
    for (long i = 0; i < n; ++i) {
        const float t = fmaf(tau, param[i], target[i] * one_minus_tau);
        target[i] = t;
        copy[i] = t;
    }
}
