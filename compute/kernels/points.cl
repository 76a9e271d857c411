/* Shading points on meshes: terrain cast visibility by offset marching plus sphere blockers;
 * numpy reference: compute/points.py:shade_reference. One work-item per point. */
#include "layouts.h" /* EDGE_PX, MARCH_SAMPLE, POINT_PIXEL: compute/layouts.py */
#include "sh_exp.h"
#include "sphere_log.h"
#include "pyramid_sample.h"

#define EDGE (0.5f - EDGE_PX) /* geometry.py:inside_raster */

__kernel void shade_points(__global const float *restrict pyr, __constant const int *lay,
                           __global const float *restrict pts,   /* N x 3 local metres */
                           __global const float *restrict nrm,   /* N x 3 unit normals */
                           __global const float *restrict pix,   /* N POINT_PIXEL records: col, row, dx there */
                           __constant const float *samples,      /* MARCH_SAMPLE records (dist m, level) */
                           __global const float *restrict dirs,  /* D x 2 (de, dn) */
                           __global const float *restrict tent,  /* D x 16 x 4 */
                           __global const float4 *restrict spheres, const int n_spheres,
                           __global const float *restrict table, const int n_table, const float inv_step_deg,
                           __global float *restrict vis_out,     /* N x 16 */
                           __global float *restrict ao_out,      /* N */
                           const int n_points, const int ndir, const int n_samples, const int rows,
                           const int cols, const int n_levels, const float dy, const float inv2r,
                           const float log_eps, const float threshold, const int max_k)
{
    const int i = get_global_id(0);
    if (i >= n_points) return;
    const float px = pts[3 * i], py = pts[3 * i + 1], pz = pts[3 * i + 2];
    const float nx = nrm[3 * i], ny = nrm[3 * i + 1], nz = nrm[3 * i + 2];
    __global const float *px_i = pix + POINT_PIXEL_STRIDE * i;
    const float col0 = px_i[POINT_PIXEL_COL], row0 = px_i[POINT_PIXEL_ROW], dxp = px_i[POINT_PIXEL_DX];
    float v[SH_N];
    for (int k = 0; k < SH_N; ++k) v[k] = 0.0f;
    for (int j = 0; j < ndir; ++j) {
        const float sx = dirs[2 * j] / dxp, sy = -dirs[2 * j + 1] / dy;
        float best = 0.0f; /* sigma >= 0: an infinite base plane */
        for (int k = 0; k < n_samples; ++k) {
            __constant const float *sk = samples + MARCH_SAMPLE_STRIDE * k;
            const float dist = sk[MARCH_SAMPLE_DIST], lev = sk[MARCH_SAMPLE_LEVEL];
            const float col = col0 + sx * dist, row = row0 + sy * dist;
            if (!(col > -EDGE && col < (float)cols - 1.0f + EDGE && row > -EDGE && row < (float)rows - 1.0f + EDGE))
                continue;
            const float val = pyr_trilinear(pyr, lay, n_levels, lev, col, row);
            if (isnan(val)) continue;
            best = fmax(best, (val - pz - dist * dist * inv2r) / dist);
        }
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
        const float d = sqrt(vx * vx + vy * vy + vz * vz);
        if (d <= sp.w) continue; /* the point's own mesh */
        const float sin_t = sp.w / d;
        if (sin_t < SIN_MIN || vx * nx + vy * ny + vz * nz < -sp.w) continue;
        sphere_add_log(table, n_table, inv_step_deg, sin_t, vx / d, vy / d, vz / d, v);
    }
    sh_exp_vec(v, threshold, max_k, SH_EXP_PS2);
    for (int k = 0; k < SH_N; ++k) vis_out[(size_t)i * SH_N + k] = v[k];
    ao_out[i] = sh_ao(v, nx, ny, nz);
}
