/* Sphere blockers cast onto the terrain; numpy reference: compute/blockers.py:
 * cast_reference. One work-item per pixel: the pixel's height-field log-SH plus the log-ZH of
 * every sphere in its bin (fitted table, ZH-rotated to the sphere), then sh_exp and, for ao,
 * the dot product with the clamped cosine about the normal. */
#include "layouts.h" /* CAST_OUT_*: compute/layouts.py:CastOutput */
#include "sh_exp.h"
#include "sphere_log.h"
#include "hf_log.h"

/* The terrain's log-SH comes either ready (logvis, 16 x npix; ndir = 0) or as horizon slopes
 * (ndir x npix, with the tent matrices and log eps), built here in the same pass. */
__kernel void cast_blockers(__global const float *restrict logvis,  /* 16 x npix, or slopes */
                            __global const float *restrict tent, const int ndir, const float log_eps,
                            __global const float *restrict height,  /* npix */
                            __global const float *restrict normals, /* 3 x npix */
                            __global const float *restrict dx, __global const float *restrict ys,
                            __global const float4 *restrict spheres, /* x, y, z, r (local metres) */
                            __global const int *restrict bin_start, __global const int *restrict bin_items,
                            const int bins_x, const int bin_size,
                            __global const float *restrict table, const int n_table, const float inv_step_deg,
                            __global float *restrict out, const int rows, const int cols, const int mode,
                            const float threshold, const int max_k)
{
    const int c = get_global_id(0), r = get_global_id(1);
    if (c >= cols || r >= rows) return;
    const size_t npix = (size_t)rows * (size_t)cols;
    const size_t idx = (size_t)r * (size_t)cols + (size_t)c;
    const int nbands = mode == CAST_OUT_AO ? 1 : SH_N;
    const float h = height[idx];
    if (isnan(h)) {
        for (int i = 0; i < nbands; ++i) out[i * npix + idx] = NAN;
        return;
    }
    const float px = ((float)c - 0.5f * (float)(cols - 1)) * dx[r], py = ys[r];
    const float nx = normals[idx], ny = normals[npix + idx], nz = normals[2 * npix + idx];
    float v[SH_N];
    if (ndir > 0) {
        hf_slices(logvis, tent, npix, idx, ndir, v);
        for (int i = 0; i < SH_N; ++i) v[i] *= log_eps;
    } else {
        for (int i = 0; i < SH_N; ++i) v[i] = logvis[i * npix + idx];
    }
    const int bin = (r / bin_size) * bins_x + c / bin_size;
    for (int it = bin_start[bin]; it < bin_start[bin + 1]; ++it) {
        const float4 s = spheres[bin_items[it]];
        const float vx = s.x - px, vy = s.y - py, vz = s.z - h;
        const float d = sqrt(vx * vx + vy * vy + vz * vz);
        float sin_t, ax, ay, az;
        if (d <= s.w) { sin_t = 1.0f; ax = nx; ay = ny; az = nz; } /* inside: a full hemisphere */
        else { sin_t = s.w / d; ax = vx / d; ay = vy / d; az = vz / d; }
        if (sin_t < SIN_MIN || vx * nx + vy * ny + vz * nz < -s.w) continue;
        sphere_add_log(table, n_table, inv_step_deg, sin_t, ax, ay, az, v);
    }
    if (mode == CAST_OUT_LOGVIS) {
        for (int i = 0; i < SH_N; ++i) out[i * npix + idx] = v[i];
        return;
    }
    sh_exp_vec(v, threshold, max_k, SH_EXP_PS2);
    if (mode == CAST_OUT_VIS) {
        for (int i = 0; i < SH_N; ++i) out[i * npix + idx] = v[i];
        return;
    }
    out[idx] = sh_ao(v, nx, ny, nz);
}
