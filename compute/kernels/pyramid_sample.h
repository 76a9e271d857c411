/* Sampling the flat height pyramid of compute/pyramid.py:layout. */
#ifndef TERRASHADE_PYRAMID_SAMPLE_H
#define TERRASHADE_PYRAMID_SAMPLE_H

#include "layouts.h" /* PYRAMID_LEVEL_*: compute/layouts.py:PYRAMID_LEVEL */

/* floor of a float within int range, without the builtin (PoCL keeps floor, isnan, fmax, min as calls,
 * about 3 ns each, and a call stops the vectoriser): truncation, one down for negative non-integers */
#define FLOOR_INT(x) ((int)(x) - ((float)(int)(x) > (x)))

/* NaN-aware bilinear sample of pyramid level `lev` at texel coordinates (u, v);
 * returns NAN when no tap is valid. lay: PYRAMID_LEVEL records (offset, rows, cols), one per level. */
inline float pyr_bilinear(__global const float *pyr, __constant const int *lay, const int lev,
                          const float u, const float v)
{
    __constant const int *l = lay + PYRAMID_LEVEL_STRIDE * lev;
    const int off = l[PYRAMID_LEVEL_OFFSET], rows = l[PYRAMID_LEVEL_ROWS], cols = l[PYRAMID_LEVEL_COLS];
    const int c0 = FLOOR_INT(u), r0 = FLOOR_INT(v);
    const float fu = u - (float)c0, fv = v - (float)r0;
    float acc = 0.0f, wsum = 0.0f;
    for (int dr = 0; dr < 2; ++dr) {
        const int rr = r0 + dr;
        const float wr = dr ? fv : 1.0f - fv;
        for (int dc = 0; dc < 2; ++dc) {
            const int cc = c0 + dc;
            const float w = wr * (dc ? fu : 1.0f - fu);
            if (rr < 0 || rr >= rows || cc < 0 || cc >= cols || w <= 0.0f) continue;
            const float val = pyr[off + rr * cols + cc];
            if (val != val) continue; /* NaN */
            acc += w * val;
            wsum += w;
        }
    }
    return wsum > 0.0f ? acc / wsum : NAN;
}

/* NaN-aware trilinear sample at fractional level `lev` (linear between levels l0 and l0 + 1,
 * either alone where the other is NaN) of the level-0 position (col, row). */
inline float pyr_trilinear(__global const float *pyr, __constant const int *lay, const int n_levels,
                           const float lev, const float col, const float row)
{
    const int l0 = FLOOR_INT(lev), l1 = l0 + 1 < n_levels - 1 ? l0 + 1 : n_levels - 1;
    const float f = lev - (float)l0;
    const float s0 = 1.0f / (float)(1 << l0), s1 = 1.0f / (float)(1 << l1);
    const float a = pyr_bilinear(pyr, lay, l0, (col + 0.5f) * s0 - 0.5f, (row + 0.5f) * s0 - 0.5f);
    if (!(f > 0.0f)) return a;
    const float b = pyr_bilinear(pyr, lay, l1, (col + 0.5f) * s1 - 0.5f, (row + 0.5f) * s1 - 0.5f);
    return a != a ? b : (b != b ? a : (1.0f - f) * a + f * b);
}

#endif
