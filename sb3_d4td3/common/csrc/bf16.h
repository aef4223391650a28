/* What the bfloat16 kernels share (adam_bf16.c, soft_update.c): bfloat16 <-> float32 as torch converts, and the
 * attribute that compiles a kernel for each vector unit.
 *
 * The build has no -march (wheels run elsewhere): target_clones picks the widest unit at load time, AVX-512 as
 * x86-64-v4 (with the 16-bit lanes of AVX512BW: AVX512F alone packs bfloat16 four times slower than AVX2).
 */
#ifndef SB3_D4TD3_BF16_H
#define SB3_D4TD3_BF16_H

#include <stdint.h>
#include <string.h>

static inline float bf16_to_float(uint16_t h) {
    const uint32_t bits = (uint32_t)h << 16;
    float f;
    memcpy(&f, &bits, sizeof(f));
    return f;
}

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

#endif
