/* Sphere blockers' log-ZH from the fitted table (compute/blockers.py, tables/sphere_log_zh.npz). */
#ifndef TERRASHADE_SPHERE_LOG_H
#define TERRASHADE_SPHERE_LOG_H

#include "layouts.h" /* SIN_MIN */
#include "sh_common.h"

/* v += the log-SH of a sphere subtending asin(sin_t), ZH-rotated to the unit axis (ax, ay, az);
 * table: n_table rows of 4 ZH coefficients, one every 1 / inv_step_deg degrees from 0. */
inline void sphere_add_log(__global const float *table, const int n_table, const float inv_step_deg,
                           const float sin_t, const float ax, const float ay, const float az, float *v)
{
    /* (plain compares and arithmetic around asin: PoCL keeps fmin, floor, min, mix as calls) */
    const float t = asin(sin_t < 1.0f ? sin_t : 1.0f) * (180.0f / SH_PI) * inv_step_deg;
    const int it = (int)t; /* t >= 0: truncation is floor */
    const int i0 = it < n_table - 2 ? it : n_table - 2;
    const float f = t - (float)i0;
    float z[4];
    for (int k = 0; k < 4; ++k) z[k] = table[4 * i0 + k] + (table[4 * (i0 + 1) + k] - table[4 * i0 + k]) * f;
    sh_add_rotated_zh(z, ax, ay, az, v);
}

/* <V, clamped cosine about the unit normal n> / pi: the cosine-weighted visible fraction. */
inline float sh_ao(const float *v, const float nx, const float ny, const float nz)
{
    const float hz[4] = {0.886226925f / SH_PI, 1.023326708f / SH_PI, 0.495415912f / SH_PI, 0.0f};
    float hn[SH_N];
    for (int k = 0; k < SH_N; ++k) hn[k] = 0.0f;
    sh_add_rotated_zh(hz, nx, ny, nz, hn);
    float e = 0.0f;
    for (int k = 0; k < SH_N; ++k) e += v[k] * hn[k];
    return e;
}

#endif
