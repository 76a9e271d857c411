/* Shading points above the terrain: the offset march's horizons and the spheres' log-SH; shared by
 * points.cl:shade_points and view.cl:shade_mesh. numpy: compute/points.py. */
#ifndef TERRASHADE_POINTS_VIS_H
#define TERRASHADE_POINTS_VIS_H

#include "layouts.h" /* EDGE_PX, MARCH_SAMPLE, SIN_MIN: compute/layouts.py */
#include "sphere_log.h"
#include "pyramid_sample.h"

#define POINT_EDGE (0.5f - EDGE_PX) /* geometry.py:inside_raster */

/* Horizon slope (>= 0: an infinite base plane) seen from (col0, row0) at height pz along the pixel-space
 * step (sx, sy) per metre: SN08 samples of the max pyramid (points.py:slopes_reference). */
inline float point_slope(__global const float *restrict pyr, __constant const int *lay, const int n_levels,
                         __constant const float *samples, const int n_samples, const int rows, const int cols,
                         const float col0, const float row0, const float pz, const float sx, const float sy,
                         const float inv2r)
{
    float best = 0.0f;
    for (int k = 0; k < n_samples; ++k) {
        __constant const float *sk = samples + MARCH_SAMPLE_STRIDE * k;
        const float dist = sk[MARCH_SAMPLE_DIST], lev = sk[MARCH_SAMPLE_LEVEL];
        const float col = col0 + sx * dist, row = row0 + sy * dist;
        if (!(col > -POINT_EDGE && col < (float)cols - 1.0f + POINT_EDGE && row > -POINT_EDGE &&
              row < (float)rows - 1.0f + POINT_EDGE))
            continue;
        const float val = pyr_trilinear(pyr, lay, n_levels, lev, col, row);
        const float t = (val - pz - dist * dist * inv2r) / dist;
        best = t > best ? t : best; /* a NaN sample (no valid tap) compares false */
    }
    return best;
}

/* v = the log-SH visibility of a point: log eps times the NLP slices of its ndir horizons, plus the
 * fitted log-ZH of every sphere that is not its own (points.py:shade_reference, blockers.py:is_own). */
inline void point_log(__global const float *restrict pyr, __constant const int *lay, const int n_levels,
                      __constant const float *samples, const int n_samples, const int rows, const int cols,
                      const float col0, const float row0, const float dxp, const float dy, const float inv2r,
                      const float px, const float py, const float pz, const float nx, const float ny,
                      const float nz, __global const float *restrict dirs, __global const float *restrict tent,
                      const int ndir, const float log_eps, __global const float4 *restrict spheres,
                      __global const int *restrict sphere_owner, const int owner, const int n_spheres,
                      __global const float *restrict table, const int n_table, const float inv_step_deg, float *v)
{
    for (int k = 0; k < SH_N; ++k) v[k] = 0.0f;
    for (int j = 0; j < ndir; ++j) {
        const float best = point_slope(pyr, lay, n_levels, samples, n_samples, rows, cols, col0, row0, pz,
                                       dirs[2 * j] / dxp, -dirs[2 * j + 1] / dy, inv2r);
        const float c2 = 1.0f / (1.0f + best * best), s = best * sqrt(c2);
        const float q0 = 0.70710678118654752f * (1.0f + s), q1 = -0.61237243569579452f * c2;
        const float q2 = -0.79056941504209483f * s * c2, q3 = 0.23385358667337133f * c2 * (5.0f * c2 - 4.0f);
        __global const float *a = tent + (size_t)j * SH_N * 4;
        for (int k = 0; k < SH_N; ++k)
            v[k] += log_eps * (a[4 * k] * q0 + a[4 * k + 1] * q1 + a[4 * k + 2] * q2 + a[4 * k + 3] * q3);
    }
    for (int b = 0; b < n_spheres; ++b) {
        const float4 sp = spheres[b];
        const float vx = sp.x - px, vy = sp.y - py, vz = sp.z - pz;
        const float d = __builtin_sqrtf(vx * vx + vy * vy + vz * vz); /* the intrinsic, not a call */
        const float vn = vx * nx + vy * ny + vz * nz;
        if (d <= sp.w) continue; /* inside: the point's own mesh */
        if (owner >= 0 && sphere_owner[b] == owner && vn < 0.0f) continue; /* blockers.py:is_own */
        const float sin_t = sp.w / d;
        if (sin_t < SIN_MIN || vn < -sp.w) continue;
        sphere_add_log(table, n_table, inv_step_deg, sin_t, vx / d, vy / d, vz / d, v);
    }
}

#endif
