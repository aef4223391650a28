/* One Adam step of float32 master weights from bfloat16 gradients, writing the weights' new bfloat16 copy in the
 * same pass (and the same step from float32 gradients, without a copy): the kernels behind
 * sb3_d4td3.common.bf16_adam.adam_step.
 *
 * torch.optim.Adam's update (Kingma & Ba 2015; decoupled weight decay for AdamW, Loshchilov & Hutter 2019), in
 * float32 and in torch's order of operations:
 *
 *     g = +-grad (+ weight_decay p, unless decoupled: then p = p (1 - lr weight_decay))
 *     m = lerp(m, g, 1 - beta1),  v = beta2 v + (1 - beta2) g g
 *     p = p - step_size m / (sqrt(v) / sqrt(bias_correction2) + eps),  step_size = lr / bias_correction1
 *     (the kernels multiply by 1 / sqrt(bias_correction2): an ulp from torch's division, and one division less)
 *     shadow = bfloat16(p), rounded to nearest even as torch rounds
 *
 * Against torch's own fused Adam after a cast of the gradient to float32 and of the weights back to bfloat16, one
 * pass reads 2 bytes of gradient instead of 2 + 4 and writes 2 of copy instead of 4 + 2. Called through ctypes
 * (no Python API); compiled for each vector unit (bf16.h).
 */
#include <math.h>
#include <stdint.h>

#include "bf16.h"

/* The version of these kernels' argument lists: the Python side checks it before any call, so that a build left
 * from another checkout is never called with the wrong arguments. Raise it with every change of them. */
int adam_bf16_abi(void) { return 1; }

/* Adam's hyperparameters of one step, with the weight-decay and sign terms resolved. */
typedef struct {
    float sign, l2, decay, beta1, beta2, eps, step_size, inv_bias_correction2_sqrt;
} Hyper;

static Hyper hyper(float lr, float beta1, float beta2, float eps, float weight_decay, int decoupled, int maximize,
                   float step_size, float bias_correction2_sqrt) {
    const Hyper h = {maximize ? -1.0f : 1.0f, decoupled ? 0.0f : weight_decay,
                     decoupled ? 1.0f - lr * weight_decay : 1.0f, beta1, beta2, eps, step_size,
                     1.0f / bias_correction2_sqrt};
    return h;
}

/* One element from its gradient g: updates m and v, returns the new weight. lerp_from_start is a constant of each
 * loop below, so that every loop vectorizes without a branch. */
static inline float update(float p, float g, float *restrict exp_avg, float *restrict exp_avg_sq, long i,
                           int lerp_from_start, const Hyper *h) {
    const float w1 = 1.0f - h->beta1, w2 = 1.0f - h->beta2, m0 = exp_avg[i];
    g = h->sign * g + h->l2 * p;
    /* torch's lerp: start + w (end - start) for w < 0.5, else end - (end - start)(1 - w) */
    const float m = lerp_from_start ? m0 + w1 * (g - m0) : g - (g - m0) * h->beta1;
    const float v = exp_avg_sq[i] * h->beta2 + w2 * g * g;
    exp_avg[i] = m;
    exp_avg_sq[i] = v;
    /* sqrt(v) / sqrt(bias_correction2) as a product with its reciprocal: one division per element, not two */
    return p * h->decay + (-h->step_size * m) / (sqrtf(v) * h->inv_bias_correction2_sqrt + h->eps);
}

/* Adam from bfloat16 gradients; shadow = bfloat16(new weights). */
VECTOR_CLONES
void adam_bf16_step(float *restrict param, const uint16_t *restrict grad, float *restrict exp_avg,
                    float *restrict exp_avg_sq, uint16_t *restrict shadow, long n, float lr, float beta1, float beta2,
                    float eps, float weight_decay, int decoupled, int maximize, float step_size,
                    float bias_correction2_sqrt) {
    const Hyper h = hyper(lr, beta1, beta2, eps, weight_decay, decoupled, maximize, step_size, bias_correction2_sqrt);
    if (1.0f - beta1 < 0.5f) {
        for (long i = 0; i < n; ++i) {
            param[i] = update(param[i], bf16_to_float(grad[i]), exp_avg, exp_avg_sq, i, 1, &h);
            shadow[i] = float_to_bf16(param[i]);
        }
    } else {
        for (long i = 0; i < n; ++i) {
            param[i] = update(param[i], bf16_to_float(grad[i]), exp_avg, exp_avg_sq, i, 0, &h);
            shadow[i] = float_to_bf16(param[i]);
        }
    }
}

/* Adam from float32 gradients (the parameters left in float32: output layers), no shadow. */
VECTOR_CLONES
void adam_f32_step(float *restrict param, const float *restrict grad, float *restrict exp_avg,
                   float *restrict exp_avg_sq, long n, float lr, float beta1, float beta2, float eps,
                   float weight_decay, int decoupled, int maximize, float step_size, float bias_correction2_sqrt) {
    const Hyper h = hyper(lr, beta1, beta2, eps, weight_decay, decoupled, maximize, step_size, bias_correction2_sqrt);
    if (1.0f - beta1 < 0.5f) {
        for (long i = 0; i < n; ++i) param[i] = update(param[i], grad[i], exp_avg, exp_avg_sq, i, 1, &h);
    } else {
        for (long i = 0; i < n; ++i) param[i] = update(param[i], grad[i], exp_avg, exp_avg_sq, i, 0, &h);
    }
}
