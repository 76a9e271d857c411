/* Shading points on meshes: terrain cast visibility by offset marching plus sphere blockers;
 * numpy reference: compute/points.py:shade_reference. One work-item per point. */
#include "layouts.h" /* POINT_PIXEL: compute/layouts.py */
#include "sh_exp.h"
#include "points_vis.h"

__kernel void shade_points(__global const float *restrict pyr, __constant const int *lay,
                           __global const float *restrict pts,   /* N x 3 local metres */
                           __global const float *restrict nrm,   /* N x 3 unit normals */
                           __global const float *restrict pix,   /* N POINT_PIXEL records: col, row, dx there */
                           __constant const float *samples,      /* MARCH_SAMPLE records (dist m, level) */
                           __global const float *restrict dirs,  /* D x 2 (de, dn) */
                           __global const float *restrict tent,  /* D x 16 x 4 */
                           __global const float4 *restrict spheres,
                           __global const int *restrict sphere_owner, __global const int *restrict owners,
                           const int n_spheres,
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
    point_log(pyr, lay, n_levels, samples, n_samples, rows, cols, col0, row0, dxp, dy, inv2r, px, py, pz, nx, ny,
              nz, dirs, tent, ndir, log_eps, spheres, sphere_owner, owners[i], n_spheres, table, n_table,
              inv_step_deg, v);
    sh_exp_vec(v, threshold, max_k, SH_EXP_PS2);
    for (int k = 0; k < SH_N; ++k) vis_out[(size_t)i * SH_N + k] = v[k];
    ao_out[i] = sh_ao(v, nx, ny, nz);
}
