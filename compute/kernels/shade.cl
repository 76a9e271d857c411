/* Per-pixel shading and diffuse transfer; numpy references: compute/shading.py
 * (shade_reference, sun_visibility_reference, transfer_reference) and compute/brdf.py (lh_lookup).
 * One work-item per pixel; every per-pixel array is band-major (band x npix). */
#include "layouts.h" /* SHADE_* flags (compute/layouts.py:ShadeFlag) and the SHADE_P_* parameter block
                       * (compute/layouts.py:SHADE_PARAMS, filled by compute/shading.py:_shade_params) */
#include "sh_exp.h"
#include "shade_common.h"

__kernel void shade(__global const float *restrict vis,      /* 16 x npix */
                    __global const float *restrict logvis,   /* 16 x npix (glossy log route) */
                    __global const float *restrict normals,  /* 3 x npix */
                    __global const float *restrict albedo,   /* 3 x npix, or 3 */
                    __global const float *restrict table, const int table_size,
                    __global const float *restrict light,    /* 3 x 16 SH radiance */
                    __global const float *restrict prm,      /* SHADE_P_STRIDE floats */
                    __global const float *restrict sun_slopes, /* npix: horizon slope in the sun's azimuth */
                    __global const float *restrict height, __global const float *restrict dx,
                    __global const float *restrict ys,
                    __global const float4 *restrict spheres, const int n_spheres,
                    __global float *restrict out,            /* 3 x npix */
                    const int rows, const int cols, const int flags,
                    const float threshold, const int max_k)
{
    const size_t p = get_global_id(0);
    const size_t npix = (size_t)rows * (size_t)cols;
    if (p >= npix) return;
    const float nx = normals[p], ny = normals[npix + p], nz = normals[2 * npix + p];
    if (isnan(vis[p]) || isnan(nz)) {
        for (int c = 0; c < 3; ++c) out[c * npix + p] = NAN;
        return;
    }
    float v[SH_N];
    if (flags & SHADE_VIS_FROM_LOG) {
        for (int i = 0; i < SH_N; ++i) v[i] = logvis[i * npix + p];
        sh_exp_vec(v, threshold, max_k, SH_EXP_PS2);
    } else {
        for (int i = 0; i < SH_N; ++i) v[i] = vis[i * npix + p];
    }
    float alb[3];
    for (int c = 0; c < 3; ++c) alb[c] = (flags & SHADE_ALBEDO_RASTER) ? albedo[c * npix + p] : albedo[c];

    float lh[3 * SH_N];
    lh_lookup(table, table_size, nx, ny, nz, lh);
    float rgb[3];
    for (int c = 0; c < 3; ++c) {
        float e = 0.0f;
        for (int i = 0; i < SH_N; ++i) e += v[i] * lh[c * SH_N + i];
        rgb[c] = alb[c] * fmax(e, 0.0f); /* order 4 rings below zero where V is sharp: radiance is not negative */
    }

    /* mirror direction of the view about the normal */
    const float vx = prm[SHADE_P_VIEW], vy = prm[SHADE_P_VIEW + 1], vz = prm[SHADE_P_VIEW + 2];
    const float ndv = nx * vx + ny * vy + nz * vz;
    float rx = 2.0f * ndv * nx - vx, ry = 2.0f * ndv * ny - vy, rz = 2.0f * ndv * nz - vz;
    const float rn = rsqrt(rx * rx + ry * ry + rz * rz);
    rx *= rn; ry *= rn; rz *= rn;

    if (flags & SHADE_SPECULAR) {
        const float lobe[4] = {prm[SHADE_P_LOBE], prm[SHADE_P_LOBE + 1], prm[SHADE_P_LOBE + 2], prm[SHADE_P_LOBE + 3]};
        float f[SH_N], g[SH_N];
        for (int i = 0; i < SH_N; ++i) f[i] = 0.0f;
        sh_add_rotated_zh(lobe, rx, ry, rz, f);
        if (flags & SHADE_GLOSSY_LOG) {
            for (int i = 0; i < SH_N; ++i) g[i] = logvis[i * npix + p] + f[i];
            sh_exp_vec(g, threshold, max_k, SH_EXP_PS2);
        } else {
            sh_product(v, f, g);
        }
        for (int c = 0; c < 3; ++c) {
            float e = 0.0f;
            for (int i = 0; i < SH_N; ++i) e += light[c * SH_N + i] * g[i];
            rgb[c] += prm[SHADE_P_SPEC + c] * fmax(e, 0.0f);
        }
    }

    if (flags & SHADE_SUN) {
        const float sx = prm[SHADE_P_SUN_DIR], sy = prm[SHADE_P_SUN_DIR + 1], sz = prm[SHADE_P_SUN_DIR + 2];
        const float sigma = degrees(atan(sun_slopes[p]));
        float sv = disc_fraction_above((prm[SHADE_P_SUN_ELEV_DEG] - sigma) / prm[SHADE_P_SUN_RAD_DEG]);
        if (n_spheres > 0 && sv > 0.0f) {
            const int r = (int)(p / (size_t)cols), c = (int)(p % (size_t)cols);
            const float px = ((float)c - 0.5f * (float)(cols - 1)) * dx[r], py = ys[r], pz = height[p];
            const float rs = prm[SHADE_P_SUN_RAD], cos_rs = cos(rs), sin_rs = sin(rs);
            for (int k = 0; k < n_spheres && sv > 0.0f; ++k) {
                const float4 sp = spheres[k];
                const float ddx = sp.x - px, ddy = sp.y - py, ddz = sp.z - pz;
                const float dist = sqrt(ddx * ddx + ddy * ddy + ddz * ddz);
                if (dist <= sp.w) { sv = 0.0f; break; }
                const float sb = sp.w / dist, cg = (ddx * sx + ddy * sy + ddz * sz) / dist;
                if (!sun_may_cover(cg, sb, cos_rs, sin_rs)) continue;
                sv *= 1.0f - disc_covered(acos(clamp(cg, -1.0f, 1.0f)), rs, asin(sb));
            }
        }
        const float nds = nx * sx + ny * sy + nz * sz;
        float spec = 0.0f;
        if ((flags & SHADE_SPECULAR) && nds > 0.0f) {
            const float a = prm[SHADE_P_ALPHA];
            const float rds = fmax(rx * sx + ry * sy + rz * sz, 0.0f);
            spec = (a + 1.0f) / (2.0f * SH_PI) * pow(rds, a);
        }
        for (int c = 0; c < 3; ++c)
            rgb[c] += prm[SHADE_P_SUN_IRR + c] * sv * (alb[c] / SH_PI * fmax(nds, 0.0f) + prm[SHADE_P_SPEC + c] * spec);
    }
    for (int c = 0; c < 3; ++c) out[c * npix + p] = rgb[c];
}

/* T = V * max(n . w, 0): the diffuse transfer (16 x npix). */
__kernel void transfer(__global const float *restrict vis, __global const float *restrict normals,
                       __global float *restrict out, const uint npix)
{
    const size_t p = get_global_id(0);
    if (p >= npix) return;
    const float nx = normals[p], ny = normals[npix + p], nz = normals[2 * npix + p];
    if (isnan(vis[p]) || isnan(nz)) {
        for (int i = 0; i < SH_N; ++i) out[i * npix + p] = NAN;
        return;
    }
    const float hz[4] = {0.886226925f, 1.023326708f, 0.495415912f, 0.0f};
    float h[SH_N], v[SH_N], t[SH_N];
    for (int i = 0; i < SH_N; ++i) { h[i] = 0.0f; v[i] = vis[i * npix + p]; }
    sh_add_rotated_zh(hz, nx, ny, nz, h);
    sh_product(v, h, t);
    for (int i = 0; i < SH_N; ++i) out[i * npix + p] = t[i];
}
