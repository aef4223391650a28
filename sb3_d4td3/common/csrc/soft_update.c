/* The soft update of a target network's float32 weights, optionally writing the target's copy (bfloat16, or
 * float32) in the same pass: the kernels behind sb3_d4td3.common.soft_update.soft_update.
 *
 * Polyak averaging (Lillicrap et al. 2016), with SB3's polyak_update's two roundings:
 *
 *     t = t (1 - tau)          (torch's mul_)
 *     t = fma(tau, p, t)       (torch's add(t, p, alpha=tau): a fused multiply-add, in its vector and tail loops)
 *     copy = bfloat16(t)       (rounded to nearest even as torch rounds), or float32(t)
 *
 * SB3's two passes and the copy's refresh read and write the target three times; here once. Built and called as
 * adam_bf16.c (ctypes, bf16.h; -ffp-contract=off: the only fused multiply-add is the explicit one).
 */
#include <math.h>
#include <stdint.h>

#include "bf16.h"

/* The version of these kernels' argument lists: the Python side checks it before any call, so that a build left
 * from another checkout is never called with the wrong arguments. Raise it with every change of them. */
int soft_update_abi(void) { return 1; }

/* The new target value of element i. */
static inline float polyak(const float *restrict param, const float *restrict target, long i, float tau,
                           float one_minus_tau) {
    return fmaf(tau, param[i], target[i] * one_minus_tau);
}

/* t = t (1 - tau) + tau p (a target without a copy). */
VECTOR_CLONES
void soft_update(const float *restrict param, float *restrict target, long n, float tau, float one_minus_tau) {
    for (long i = 0; i < n; ++i) target[i] = polyak(param, target, i, tau, one_minus_tau);
}

/* t = t (1 - tau) + tau p; copy = bfloat16(t). */
VECTOR_CLONES
void soft_update_bf16(const float *restrict param, float *restrict target, uint16_t *restrict copy, long n,
                      float tau, float one_minus_tau) {
    for (long i = 0; i < n; ++i) {
        const float t = polyak(param, target, i, tau, one_minus_tau);
        target[i] = t;
        copy[i] = float_to_bf16(t);
    }
}

/* t = t (1 - tau) + tau p; copy = t. */
VECTOR_CLONES
void soft_update_f32(const float *restrict param, float *restrict target, float *restrict copy, long n, float tau,
                     float one_minus_tau) {
    for (long i = 0; i < n; ++i) {
        const float t = polyak(param, target, i, tau, one_minus_tau);
        target[i] = t;
        copy[i] = t;
    }
}
