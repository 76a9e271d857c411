/* Height-field slices to SH (technique 4.5-4.6); numpy: compute/visibility.py. */
#ifndef TERRASHADE_HF_LOG_H
#define TERRASHADE_HF_LOG_H

#include "sh_common.h"

/* v = sum_j A_j p(sigma_j), the occluded-set SH of one pixel's horizons (times log eps: the
 * log-visibility; UNIT minus it: the primal visibility). slopes: ndir x npix; tent: ndir x 16 x 4. */
inline void hf_slices(__global const float *slopes, __global const float *tent, const size_t npix,
                      const size_t p, const int ndir, float *v)
{
    for (int i = 0; i < SH_N; ++i) v[i] = 0.0f;
    for (int j = 0; j < ndir; ++j) {
        const float t = slopes[(size_t)j * npix + p];
        const float c2 = 1.0f / (1.0f + t * t);
        const float s = t * sqrt(c2);
        const float q0 = 0.70710678118654752f * (1.0f + s);
        const float q1 = -0.61237243569579452f * c2;
        const float q2 = -0.79056941504209483f * s * c2;
        const float q3 = 0.23385358667337133f * c2 * (5.0f * c2 - 4.0f);
        __global const float *a = tent + (size_t)j * SH_N * 4;
        for (int i = 0; i < SH_N; ++i)
            v[i] += a[4 * i] * q0 + a[4 * i + 1] * q1 + a[4 * i + 2] * q2 + a[4 * i + 3] * q3;
    }
}

#endif
