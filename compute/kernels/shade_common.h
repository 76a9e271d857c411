/* Shading helpers shared by shade.cl and view.cl; numpy: compute/sun.py (disc fractions) and
 * compute/brdf.py (lh_lookup). */
#ifndef TERRASHADE_SHADE_COMMON_H
#define TERRASHADE_SHADE_COMMON_H

#include "sh_common.h"

/* Visible fraction of a disc whose centre is gap / radius radii above a straight edge. */
inline float disc_fraction_above(const float gap_over_r)
{
    const float d = clamp(gap_over_r, -1.0f, 1.0f);
    return 1.0f - (acos(d) - d * sqrt(fmax(1.0f - d * d, 0.0f))) / SH_PI;
}

/* Fraction of the sun's disc (radius r) covered by a blocker disc of radius b at separation d
 * (radians). A blocker far larger than the sun is a straight edge across it (float-safe). */
inline float disc_covered(const float d, const float r, const float b)
{
    if (d >= b + r) return 0.0f;
    if (b > 16.0f * r) return 1.0f - disc_fraction_above((d - b) / r);
    if (d <= fabs(b - r)) return b >= r ? 1.0f : (b / r) * (b / r);
    const float c1 = clamp(((d - b) * (d + b) + r * r) / (2.0f * d * r), -1.0f, 1.0f);
    const float c2 = clamp(((d - r) * (d + r) + b * b) / (2.0f * d * b), -1.0f, 1.0f);
    const float k = fmax((-d + r + b) * (d + r - b) * (d - r + b) * (d + r + b), 0.0f);
    return (r * r * acos(c1) + b * b * acos(c2) - 0.5f * sqrt(k)) / (SH_PI * r * r);
}

/* Whether a sphere seen at cos(gamma) = cg from the sun's centre, subtending asin(sb), can reach the sun's
 * disc of radius rs: gamma < beta + rs, tested as cos(gamma) > cos(beta + rs) without trigonometry
 * (a small margin keeps the spheres at the edge for disc_covered to decide). */
inline bool sun_may_cover(const float cg, const float sb, const float cos_rs, const float sin_rs)
{
    const float c2 = 1.0f - sb * sb;
    const float cb = __builtin_sqrtf(c2 > 0.0f ? c2 : 0.0f); /* (plain: PoCL keeps sqrt and fmax as calls) */
    return cg > cb * cos_rs - sb * sin_rs - 1e-6f;
}

/* Bilinear lookup of the hemi-octahedral L*H(n) table (size x size nodes of 3 x 16) into lh. */
inline void lh_lookup(__global const float *restrict table, const int size, const float nx, const float ny,
                      const float nz, float *lh)
{
    const float s = fabs(nx) + fabs(ny) + fmax(nz, 0.0f);
    const float px = nx / s, py = ny / s;
    const float fu = clamp((px + py + 1.0f) * 0.5f * (float)(size - 1), 0.0f, (float)(size - 1));
    const float fv = clamp((px - py + 1.0f) * 0.5f * (float)(size - 1), 0.0f, (float)(size - 1));
    const int i0 = min((int)floor(fu), size - 2), j0 = min((int)floor(fv), size - 2);
    const float a = fu - (float)i0, b = fv - (float)j0;
    const float w00 = (1.0f - a) * (1.0f - b), w10 = a * (1.0f - b), w01 = (1.0f - a) * b, w11 = a * b;
    __global const float *t00 = table + ((size_t)i0 * size + j0) * 3 * SH_N;
    __global const float *t10 = t00 + (size_t)size * 3 * SH_N;
    __global const float *t01 = t00 + 3 * SH_N;
    __global const float *t11 = t10 + 3 * SH_N;
    for (int k = 0; k < 3 * SH_N; ++k) lh[k] = w00 * t00[k] + w10 * t10[k] + w01 * t01[k] + w11 * t11[k];
}

#endif
