/* SH exponentiation of one vector (technique 3.7); numpy reference: compute/exp.py:sh_exp. */
#ifndef TERRASHADE_SH_EXP_H
#define TERRASHADE_SH_EXP_H

#include "layouts.h" /* SH_EXP_PS2, SH_EXP_OL: compute/layouts.py:ExpMethod */
#include "sh_common.h"

/* exp of one log vector in place (technique 3.7); returns nothing, never fails:
 * the caller validates finiteness before the enqueue. */
inline void sh_exp_vec(float *f, const float threshold, const int max_k, const int method)
{
    const float dc = f[0];
    f[0] = 0.0f;
    float m2 = 0.0f;
    for (int i = 1; i < SH_N; ++i) m2 += f[i] * f[i];
    const float m = sqrt(m2);
    int k = 0;
    if (m > threshold) k = min(max_k, (int)ceil(log2(m / threshold)));
    const float s = ldexp(1.0f, -k);
    for (int i = 1; i < SH_N; ++i) f[i] *= s;
    float e[SH_N];
    if (method == SH_EXP_PS2) {
        sh_square(f, e);
        for (int i = 0; i < SH_N; ++i) e[i] = 0.5f * e[i] + f[i];
        e[0] += SH_SQRT_4PI;
    } else {
        for (int i = 0; i < SH_N; ++i) e[i] = f[i];
        e[0] = (1.0f + m2 * s * s / (8.0f * SH_PI)) * SH_SQRT_4PI;
    }
    for (int it = 0; it < k; ++it) {
        float t[SH_N];
        sh_square(e, t);
        for (int i = 0; i < SH_N; ++i) e[i] = t[i];
    }
    const float scale = exp(dc * SH_INV_SQRT_4PI);
    for (int i = 0; i < SH_N; ++i) f[i] = e[i] * scale;
    f[0] = fmax(f[0], 0.0f);
}

#endif
