/* Per-pixel products from horizon slopes; numpy references in compute/visibility.py.
 * slopes: directions x rows x cols (t = tan sigma), NaN for nodata. One work-item per pixel. */
#include "layouts.h" /* VIS_DOMAIN_*: compute/layouts.py:VisDomain */
#include "sh_exp.h"
#include "hf_log.h"

__kernel void svf(__global const float *slopes, __global float *out, const uint npix, const int ndir)
{
    const size_t p = get_global_id(0);
    if (p >= npix) return;
    float acc = 0.0f;
    /* plain compares and the sqrt intrinsic: PoCL keeps fmax and rsqrt as calls, which stop the
     * vectoriser over work-items (a NaN slope compares false and adds 0: the pixel is NaN below) */
    for (int j = 0; j < ndir; ++j) {
        const float s = slopes[(size_t)j * npix + p];
        const float t = s > 0.0f ? s : 0.0f;
        acc += t / __builtin_sqrtf(1.0f + t * t);
    }
    const float t0 = slopes[p];
    out[p] = t0 != t0 ? NAN : 1.0f - acc / (float)ndir;
}

/* cosphi, sinphi: SH azimuth of each direction. normals: 3 x npix (east, north, up). */
__kernel void ao(__global const float *slopes, __global const float *normals,
                 __global const float *cosphi, __global const float *sinphi,
                 __global float *out, const uint npix, const int ndir)
{
    const size_t p = get_global_id(0);
    if (p >= npix) return;
    const float nx = normals[p], ny = normals[npix + p], nz = normals[2 * (size_t)npix + p];
    float acc = 0.0f;
    const float inv_nz = 1.0f / nz; /* nz > 0 for a height field */
    for (int j = 0; j < ndir; ++j) {
        const float a = nx * cosphi[j] + ny * sinphi[j];
        /* sigma' = max(sigma, tangent-plane elevation) compared as slopes (atan is monotone) */
        const float t = fmax(slopes[(size_t)j * npix + p], -a * inv_nz);
        const float c2 = 1.0f / (1.0f + t * t); /* cos^2 sigma', and sin cos = t c2 */
        acc += a * (0.25f * SH_PI - 0.5f * atan(t) - 0.5f * t * c2) + 0.5f * nz * c2;
    }
    const float t0 = slopes[p];
    out[p] = (isnan(t0) || isnan(nz)) ? NAN : acc * 2.0f / (float)ndir;
}

/* tent: ndir x 16 x 4 matrices A_j. out: 16 x npix (band-major, like the raster). */
__kernel void sh_visibility(__global const float *slopes, __global const float *tent,
                            __global float *out, const uint npix, const int ndir,
                            const int domain, const float log_eps,
                            const float threshold, const int max_k, const int method)
{
    const size_t p = get_global_id(0);
    if (p >= npix) return;
    float v[SH_N];
    hf_slices(slopes, tent, npix, p, ndir, v);
    if (isnan(slopes[p])) {
        for (int i = 0; i < SH_N; ++i) out[(size_t)i * npix + p] = NAN;
        return;
    }
    if (domain == VIS_DOMAIN_PRIMAL) {
        for (int i = 0; i < SH_N; ++i) v[i] = -v[i];
        v[0] += SH_SQRT_4PI;
    } else {
        for (int i = 0; i < SH_N; ++i) v[i] *= log_eps;
        if (domain == VIS_DOMAIN_EXP) sh_exp_vec(v, threshold, max_k, method);
    }
    for (int i = 0; i < SH_N; ++i) out[(size_t)i * npix + p] = v[i];
}
