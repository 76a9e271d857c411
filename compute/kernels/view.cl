/* Primary visibility of the frame renderer; numpy reference: compute/view.py (hf_hits_reference,
 * mesh_hits_reference, primary_reference). One work-item per pixel: the pixel's triangles (its
 * screen bin) by Moller-Trumbore, then the height field's bilinear surface up to the nearest
 * triangle by a quadtree march over the max pyramid of the cells, each level-0 cell solved exactly. */
#include "layouts.h" /* VIEW_*, PYRAMID_LEVEL_*, POINT_PIXEL_*: compute/layouts.py */
#include "sh_exp.h"
#include "points_vis.h"
#include "shade_common.h"

#ifndef START_LEVEL
#define START_LEVEL 4
#endif

/* min and max with plain compares: PoCL keeps fmin, fmax, clamp, floor, isnan as calls (about 3 ns each
 * here) in the per-pixel marches (FLOOR_INT: pyramid_sample.h); as fmin and fmax when a is a number, b
 * NaN gives a */
#define MINF(a, b) ((b) < (a) ? (b) : (a))
#define MAXF(a, b) ((b) > (a) ? (b) : (a))
#define CLAMPI(x, lo, hi) ((x) < (lo) ? (lo) : ((x) > (hi) ? (hi) : (x)))

/* First s in [0, len] where c0 + c1 s + c2 s^2 falls to zero (c0 > 0); -1 if none (view.py:_patch_roots). */
inline float patch_root(const float c0, const float c1, const float c2, const float len)
{
    if (c0 <= 0.0f) return 0.0f;
    float s = -1.0f;
    const float a2 = c2 < 0.0f ? -c2 : c2, a1 = c1 < 0.0f ? -c1 : c1;
    if (a2 * len <= 1e-7f * (a1 + 1e-30f)) {
        if (c1 < 0.0f) s = -c0 / c1;
    } else {
        const float disc = c1 * c1 - 4.0f * c2 * c0;
        if (disc >= 0.0f) {
            const float sq = __builtin_sqrtf(disc);
            const float q = -0.5f * (c1 + (c1 >= 0.0f ? sq : -sq));
            const float r1 = q / c2, r2 = c0 / q;
            const bool ok1 = r1 >= 0.0f && r1 <= len, ok2 = r2 >= 0.0f && r2 <= len;
            s = ok1 && ok2 ? MINF(r1, r2) : (ok1 ? r1 : (ok2 ? r2 : -1.0f));
        }
    }
    return s >= 0.0f && s <= len ? s : -1.0f;
}

/* Slab clip of a cell-space ray to u in [0, W-1], v in [0, H-1]. */
inline void slab(const float o, const float d, const float hi, float *t0, float *t1)
{
    if (d == 0.0f) {
        if (o < -1e-4f || o > hi + 1e-4f) { *t0 = INFINITY; *t1 = -INFINITY; } /* view.py:EDGE_CELLS */
        return;
    }
    const float a = (0.0f - o) / d, b = (hi - o) / d;
    *t0 = fmax(*t0, fmin(a, b));
    *t1 = fmin(*t1, fmax(a, b));
}

__kernel void primary(__global const float *restrict h, __global const float *restrict pyr,
                      __global const int *restrict lay, const int n_levels, const int rows, const int cols,
                      __global const float *restrict cam,        /* VIEW_CAMERA */
                      __global const float *restrict tri,        /* T x 9 corners, local metres */
                      __global const int *restrict bin_start, __global const int *restrict bin_items,
                      const int bins_x, const int bin_px,
                      __global float *restrict out,              /* VIEW_HIT per pixel */
                      const int width, const int height)
{
    const int j = get_global_id(0), i = get_global_id(1);
    if (j >= width || i >= height) return;
    const float x = 2.0f * ((float)j + 0.5f) / (float)width - 1.0f;
    const float y = 1.0f - 2.0f * ((float)i + 0.5f) / (float)height;
    const float3 pos = vload3(0, cam + VIEW_CAMERA_POS), fw = vload3(0, cam + VIEW_CAMERA_FWD);
    const float3 rt = vload3(0, cam + VIEW_CAMERA_RIGHT), up = vload3(0, cam + VIEW_CAMERA_UP);
    float3 o, d;
    if (cam[VIEW_CAMERA_ORTHO] > 0.5f) { o = pos + x * rt + y * up; d = fw; }
    else { o = pos; d = normalize(fw + x * rt + y * up); }
    __global float *res = out + (size_t)(i * width + j) * VIEW_HIT_STRIDE;

    /* triangles of the pixel's bin */
    float tm = INFINITY, b1m = 0.0f, b2m = 0.0f;
    int face = -1;
    const int bin = (i / bin_px) * bins_x + j / bin_px;
    for (int it = bin_start[bin]; it < bin_start[bin + 1]; ++it) {
        const int k = bin_items[it];
        __global const float *t9 = tri + 9 * (size_t)k;
        const float3 p0 = vload3(0, t9), e1 = vload3(1, t9) - p0, e2 = vload3(2, t9) - p0;
        const float3 pv = cross(d, e2);
        const float det = dot(e1, pv);
        if (fabs(det) < 1e-12f) continue;
        const float inv = 1.0f / det;
        const float3 tv = o - p0;
        const float b1 = dot(tv, pv) * inv;
        if (b1 < 0.0f || b1 > 1.0f) continue;
        const float3 qv = cross(tv, e1);
        const float b2 = dot(d, qv) * inv;
        if (b2 < 0.0f || b1 + b2 > 1.0f) continue;
        const float t = dot(e2, qv) * inv;
        if (t > 0.0f && t < tm) { tm = t; face = k; b1m = b1; b2m = b2; }
    }

    /* the height field, in cell space, up to the nearest triangle */
    const float iu = cam[VIEW_CAMERA_CELL], iv = cam[VIEW_CAMERA_CELL + 1];
    const float ou = o.x * iu + cam[VIEW_CAMERA_CELL + 2], ov = (cam[VIEW_CAMERA_CELL + 3] - o.y) * iv, oz = o.z;
    const float du = d.x * iu, dv = -d.y * iv, dz = d.z;
    const float hmax = cam[VIEW_CAMERA_HMAX];
    float t = 0.0f, t1 = tm;
    slab(ou, du, (float)(cols - 1), &t, &t1);
    slab(ov, dv, (float)(rows - 1), &t, &t1);
    if (dz < 0.0f) t = fmax(t, (hmax - oz) / dz);
    else if (dz > 0.0f) t1 = fmin(t1, (hmax - oz) / dz);
    else if (oz > hmax) t1 = -INFINITY;
    /* below the lowest height a ray over the raster is under the surface: at most one more cell to test */
    if (dz < 0.0f) t1 = fmin(t1, fmax(t, (cam[VIEW_CAMERA_HMIN] - oz) / dz) + 1.0f);
    float thit = -1.0f, hu = NAN, hv = NAN;
    int level = min(START_LEVEL, n_levels - 1), steps = 0;
    const float nu = du > 0.0f ? 1e-4f : (du < 0.0f ? -1e-4f : 0.0f);
    const float nv = dv > 0.0f ? 1e-4f : (dv < 0.0f ? -1e-4f : 0.0f);
    const float idu = du != 0.0f ? 1.0f / du : 0.0f, idv = dv != 0.0f ? 1.0f / dv : 0.0f;
    const float su = du > 0.0f ? 1.0f : 0.0f, sv = dv > 0.0f ? 1.0f : 0.0f;
    const int max_steps = (int)cam[VIEW_CAMERA_MAX_STEPS]; /* 4 (rows + cols) + 32 levels: a grazing ray */
    while (t <= t1 && steps < max_steps) {
        ++steps;
        const float pu = ou + du * t, pv = ov + dv * t;
        __global const int *l = lay + PYRAMID_LEVEL_STRIDE * level;
        const int lr = l[PYRAMID_LEVEL_ROWS], lc = l[PYRAMID_LEVEL_COLS];
        const float scale = (float)(1 << level), inv_scale = 1.0f / scale;
        const float fu_ = (pu + nu) * inv_scale, fv_ = (pv + nv) * inv_scale;
        const int cu = CLAMPI(FLOOR_INT(fu_), 0, lc - 1);
        const int cv = CLAMPI(FLOOR_INT(fv_), 0, lr - 1);
        const float tx = du != 0.0f ? (((float)cu + su) * scale - ou) * idu : INFINITY;
        const float ty = dv != 0.0f ? (((float)cv + sv) * scale - ov) * idv : INFINITY;
        const float tn = MAXF(MINF(MINF(tx, ty), t1), t);
        const float zm = pyr[l[PYRAMID_LEVEL_OFFSET] + cv * lc + cu];
        const float zlo = MINF(oz + dz * t, oz + dz * tn);
        const float tnext = MAXF(tn, t + 1e-5f * (1.0f + t));
        /* leaving through a face of the parent too: climb while the face is one of the coarser level's */
        int face = tx <= ty ? cu + (int)su : cv + (int)sv;
        if (zm != zm || zlo > zm) { /* NaN: no data under this cell */
            t = tnext;
            while (level < n_levels - 1 && (face & 1) == 0) { face >>= 1; ++level; }
            continue;
        }
        if (level > 0) { --level; continue; }
        const size_t c00 = (size_t)cv * cols + cu;
        const float h00 = h[c00], h10 = h[c00 + 1], h01 = h[c00 + cols], h11 = h[c00 + cols + 1];
        const float a0 = pu - (float)cu, b0 = pv - (float)cv, z0 = oz + dz * t;
        const float bb = h10 - h00, cc = h01 - h00, dd = h00 - h10 - h01 + h11;
        const float c0 = z0 - (h00 + bb * a0 + cc * b0 + dd * a0 * b0); /* the ray above the surface */
        const float c1 = dz - (bb * du + cc * dv + dd * (a0 * dv + b0 * du));
        const float s = patch_root(c0, c1, -dd * du * dv, tn - t);
        if (s >= 0.0f) { thit = t + s; hu = ou + du * thit; hv = ov + dv * thit; break; }
        t = tnext;
        while (level < n_levels - 1 && (face & 1) == 0) { face >>= 1; ++level; }
    }
    res[VIEW_HIT_T_HF] = thit;
    res[VIEW_HIT_U] = hu;
    res[VIEW_HIT_V] = hv;
    res[VIEW_HIT_T_MESH] = face >= 0 && !(thit >= 0.0f && thit <= tm) ? tm : -1.0f;
    res[VIEW_HIT_FACE] = (float)face;
    res[VIEW_HIT_B1] = b1m;
    res[VIEW_HIT_B2] = b2m;
    res[VIEW_HIT_STEPS] = (float)steps;
}

/* The exact highest slope of the bilinear surface h (rows x cols) seen from (col0, row0, pz) along (ax, ay)
 * cells per metre, up to near metres: along the march the surface is quadratic in each cell, A t^2 + B t + C,
 * so (h - pz) / t peaks at a grid-line crossing or at t^2 = (C - pz) / A inside the cell; every one is
 * evaluated (sunlight.py:near_slopes_reference). */
inline float near_slope(__global const float *restrict h, const int rows, const int cols, const float col0,
                        const float row0, const float pz, const float ax, const float ay, const float near,
                        const float hmax, const float lit_below, const float dark_above)
{
    /* (the march stops once the sun is wholly hidden, best >= dark_above, or once no height up to hmax
     * further on can reach lit_below: the disc's fraction is then decided, whatever the exact maximum) */
    float best = 0.0f, t0 = 0.0f;
    float tc = INFINITY, tr = INFINITY, dtc = INFINITY, dtr = INFINITY;
    if (ax > 0.0f) { tc = (floor(col0) + 1.0f - col0) / ax; dtc = 1.0f / ax; }
    else if (ax < 0.0f) { tc = (ceil(col0) - 1.0f - col0) / ax; dtc = -1.0f / ax; }
    if (ay > 0.0f) { tr = (floor(row0) + 1.0f - row0) / ay; dtr = 1.0f / ay; }
    else if (ay < 0.0f) { tr = (ceil(row0) - 1.0f - row0) / ay; dtr = -1.0f / ay; }
    const int most = (int)((fabs(ax) + fabs(ay)) * near) + 4;
    for (int step = 0; step < most; ++step) {
        const float t1 = MINF(MINF(tc, tr), near);
        if (best >= dark_above || (t0 > 0.0f && (hmax - pz) < lit_below * t0)) break;
        if (t1 > t0) {
            const float tm = 0.5f * (t0 + t1);
            const float cm = col0 + ax * tm, rm = row0 + ay * tm;
            if (!(cm >= 0.0f && cm < (float)(cols - 1) && rm >= 0.0f && rm < (float)(rows - 1))) break;
            const int j = (int)cm, i = (int)rm;
            const size_t q = (size_t)i * cols + j;
            const float h00 = h[q], h01 = h[q + 1], h10 = h[q + cols], h11 = h[q + cols + 1];
            if (h00 == h00 && h01 == h01 && h10 == h10 && h11 == h11) { /* no NaN corner */
                const float u0 = col0 - (float)j, v0 = row0 - (float)i;
                const float b = h01 - h00, c = h10 - h00, d = h00 - h01 - h10 + h11;
                const float qa = d * ax * ay, qb = b * ax + c * ay + d * (u0 * ay + v0 * ax);
                const float qc = h00 + b * u0 + c * v0 + d * u0 * v0 - pz;
                best = MAXF(best, ((qa * t1 + qb) * t1 + qc) / t1);
                if (qa != 0.0f && qc / qa > 0.0f) {
                    const float ts = __builtin_sqrtf(qc / qa);
                    if (ts > t0 && ts < t1) best = MAXF(best, ((qa * ts + qb) * ts + qc) / ts);
                }
            }
        }
        if (t1 >= near) break;
        if (tc <= tr) tc += dtc; else tr += dtr;
        t0 = t1;
    }
    return best;
}

/* The horizon slope in the sun's azimuth from (col0, row0, pz): the exact near field (near_slope, bounded by
 * the highest block it crosses), then the far samples of the offset march past it
 * (sunlight.py:sun_points_reference, sun_mesh_reference). */
inline float sun_slope(__global const float *restrict pyr, __constant const int *lay, __global const float *restrict h,
                       __constant const float *samples, const int n_samples, __global const float *restrict sun,
                       const int rows, const int cols, const int n_levels, const float col0, const float row0,
                       const float dxp, const float dy, const float near, const float hmax,
                       __global const float *restrict bmax, const int bpx, const float pz)
{
    const float ax = sun[VIEW_SUN_STEP] / dxp, ay = -sun[VIEW_SUN_STEP + 1] / dy;
    /* the highest height the near march can meet: the blocks (bpx px) under its bounding box */
    const int bcols = (cols + bpx - 1) / bpx, brows = (rows + bpx - 1) / bpx;
    const float c1 = col0 + ax * near, r1 = row0 + ay * near;
    const int bc0 = clamp((int)floor(fmin(col0, c1)) / bpx, 0, bcols - 1), bc1 = clamp((int)ceil(fmax(col0, c1)) / bpx, 0, bcols - 1);
    const int br0 = clamp((int)floor(fmin(row0, r1)) / bpx, 0, brows - 1), br1 = clamp((int)ceil(fmax(row0, r1)) / bpx, 0, brows - 1);
    float hnear = -INFINITY;
    for (int br = br0; br <= br1; ++br)
        for (int bc = bc0; bc <= bc1; ++bc) hnear = fmax(hnear, bmax[br * bcols + bc]);
    const float lit_below = tan(radians(sun[VIEW_SUN_ELEV_DEG] - sun[VIEW_SUN_RAD_DEG]));
    const float dark_above = sun[VIEW_SUN_ELEV_DEG] + sun[VIEW_SUN_RAD_DEG] >= 90.0f ? INFINITY :
                             tan(radians(sun[VIEW_SUN_ELEV_DEG] + sun[VIEW_SUN_RAD_DEG]));
    float slope = near_slope(h, rows, cols, col0, row0, pz, ax, ay, near, hnear, lit_below, dark_above);
    if (slope < dark_above && (hmax - pz) >= lit_below * near)
        slope = fmax(slope, point_slope(pyr, lay, n_levels, samples, n_samples, rows, cols, col0, row0, pz, ax, ay,
                                        0.0f));
    return slope;
}

/* Mesh pixels; numpy reference: compute/frame.py:shade_mesh_reference. One work-item per point: the
 * log-SH of shade_points (points_vis.h), sh_exp, diffuse and Phong by triple products (V * H(n), V * F(r))
 * and the directional sun: its horizon by sun_slope (the exact near field, the offset march past it)
 * and ray tests against every sphere that does not contain the point. */
__kernel void shade_mesh(__global const float *restrict pyr, __constant const int *lay,
                         __global const float *restrict pts,    /* N x 3 local metres */
                         __global const float *restrict nrm,    /* N x 3 unit normals */
                         __global const float *restrict eye,    /* N x 3 unit, towards the viewer */
                         __global const int *restrict mat_of,   /* N material indices */
                         __global const float *restrict mats,   /* VIEW_MATERIAL records */
                         __global const float *restrict pix,    /* N POINT_PIXEL records */
                         __constant const float *samples, __global const float *restrict dirs,
                         __global const float *restrict tent, __global const float4 *restrict spheres,
                         __global const int *restrict sphere_owner, __global const int *restrict owners,
                         const int n_spheres, __global const float *restrict table, const int n_table,
                         const float inv_step_deg, __global const float *restrict light,  /* 3 x 16 SH radiance */
                         __global const float *restrict sun,    /* VIEW_SUN */
                         __global float *restrict rgb_out,      /* N x 3 */
                         __global float *restrict vis_out,      /* N x 16 */
                         const int n_points, const int ndir, const int n_samples, const int rows,
                         const int cols, const int n_levels, const float dy, const float inv2r,
                         const float log_eps, const float threshold, const int max_k,
                         __global const float *restrict hts, __constant const float *far_samples, const int n_far,
                         const float near, const float hmax, __global const float *restrict bmax, const int bpx)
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

    __global const float *m = mats + VIEW_MATERIAL_STRIDE * mat_of[i];
    /* diffuse: <L, V * H(n)>, the transfer of any normal (meshes face every way) */
    const float hz[4] = {0.886226925f, 1.023326708f, 0.495415912f, 0.0f};
    float hn[SH_N], tr[SH_N];
    for (int k = 0; k < SH_N; ++k) hn[k] = 0.0f;
    sh_add_rotated_zh(hz, nx, ny, nz, hn);
    sh_product(v, hn, tr);
    float rgb[3];
    for (int c = 0; c < 3; ++c) {
        float e = 0.0f;
        for (int k = 0; k < SH_N; ++k) e += light[c * SH_N + k] * tr[k];
        rgb[c] = m[VIEW_MATERIAL_ALBEDO + c] / SH_PI * fmax(e, 0.0f); /* (no negative sky light: SH ringing) */
    }
    const float vx = eye[3 * i], vy = eye[3 * i + 1], vz = eye[3 * i + 2];
    const float ndv = nx * vx + ny * vy + nz * vz;
    float rx = 2.0f * ndv * nx - vx, ry = 2.0f * ndv * ny - vy, rz = 2.0f * ndv * nz - vz;
    const float rn = rsqrt(rx * rx + ry * ry + rz * rz);
    rx *= rn; ry *= rn; rz *= rn;
    const bool specular = m[VIEW_MATERIAL_SPEC] > 0.0f || m[VIEW_MATERIAL_SPEC + 1] > 0.0f ||
                          m[VIEW_MATERIAL_SPEC + 2] > 0.0f;
    if (specular) {
        const float lobe[4] = {m[VIEW_MATERIAL_LOBE], m[VIEW_MATERIAL_LOBE + 1], m[VIEW_MATERIAL_LOBE + 2],
                               m[VIEW_MATERIAL_LOBE + 3]};
        float f[SH_N], g[SH_N];
        for (int k = 0; k < SH_N; ++k) f[k] = 0.0f;
        sh_add_rotated_zh(lobe, rx, ry, rz, f);
        sh_product(v, f, g);
        for (int c = 0; c < 3; ++c) {
            float e = 0.0f;
            for (int k = 0; k < SH_N; ++k) e += light[c * SH_N + k] * g[k];
            rgb[c] += m[VIEW_MATERIAL_SPEC + c] * fmax(e, 0.0f);
        }
    }
    const float sx = sun[VIEW_SUN_DIR], sy = sun[VIEW_SUN_DIR + 1], sz = sun[VIEW_SUN_DIR + 2];
    const float nds = nx * sx + ny * sy + nz * sz;
    if (sun[VIEW_SUN_RAD] > 0.0f && nds > 0.0f) {
        const float slope = sun_slope(pyr, lay, hts, far_samples, n_far, sun, rows, cols, n_levels, col0, row0, dxp,
                                      dy, near, hmax, bmax, bpx, pz);
        float sv = disc_fraction_above((sun[VIEW_SUN_ELEV_DEG] - degrees(atan(slope))) / sun[VIEW_SUN_RAD_DEG]);
        const float rs = sun[VIEW_SUN_RAD], cos_rs = cos(rs), sin_rs = sin(rs);
        for (int k = 0; k < n_spheres && sv > 0.0f; ++k) {
            const float4 sp = spheres[k];
            const float ddx = sp.x - px, ddy = sp.y - py, ddz = sp.z - pz;
            const float dist = __builtin_sqrtf(ddx * ddx + ddy * ddy + ddz * ddz);
            if (dist <= sp.w) continue; /* inside: the point's own mesh */
            if (owners[i] >= 0 && sphere_owner[k] == owners[i] &&
                ddx * nx + ddy * ny + ddz * nz < 0.0f) continue; /* blockers.py:is_own */
            const float sb = sp.w / dist, cg = (ddx * sx + ddy * sy + ddz * sz) / dist;
            if (!sun_may_cover(cg, sb, cos_rs, sin_rs)) continue;
            sv *= 1.0f - disc_covered(acos(clamp(cg, -1.0f, 1.0f)), rs, asin(sb));
        }
        float spec = 0.0f;
        if (specular) {
            const float a = m[VIEW_MATERIAL_ALPHA];
            spec = (a + 1.0f) / (2.0f * SH_PI) * pow(fmax(rx * sx + ry * sy + rz * sz, 0.0f), a);
        }
        for (int c = 0; c < 3; ++c)
            rgb[c] += sun[VIEW_SUN_IRR + c] * sv * (m[VIEW_MATERIAL_ALBEDO + c] / SH_PI * nds +
                                                   m[VIEW_MATERIAL_SPEC + c] * spec);
    }
    for (int c = 0; c < 3; ++c) rgb_out[(size_t)i * 3 + c] = rgb[c];
}

/* Terrain and sky pixels of a frame; numpy reference: compute/frame.py (terrain_lookup, sky_radiance).
 * A terrain hit takes the NaN-aware bilinear blend of the DEM-space radiance at its (u, v); a miss the
 * sky's SH radiance along the ray; mesh pixels are left at zero (shade_mesh fills them). */
__kernel void resolve(__global const float *restrict hits, __global const float *restrict tex, const int rows,
                      const int cols, __global const float *restrict light, __global const float *restrict cam,
                      __global float *restrict rgb, const int width, const int height)
{
    const int j = get_global_id(0), i = get_global_id(1);
    if (j >= width || i >= height) return;
    const size_t p = (size_t)i * width + j, npx = (size_t)width * height;
    __global const float *h = hits + p * VIEW_HIT_STRIDE;
    float out[3] = {0.0f, 0.0f, 0.0f};
    if (h[VIEW_HIT_T_MESH] >= 0.0f) {
        /* a mesh pixel */
    } else if (h[VIEW_HIT_T_HF] >= 0.0f && isfinite(h[VIEW_HIT_U])) {
        const float u = h[VIEW_HIT_U], v = h[VIEW_HIT_V];
        const int c0 = (int)floor(u), r0 = (int)floor(v);
        const float fu = u - (float)c0, fv = v - (float)r0;
        const size_t plane = (size_t)rows * cols;
        float wsum = 0.0f;
        for (int dr = 0; dr < 2; ++dr)
            for (int dc = 0; dc < 2; ++dc) {
                const int rr = r0 + dr, cc = c0 + dc;
                const float w = (dr ? fv : 1.0f - fv) * (dc ? fu : 1.0f - fu);
                if (rr < 0 || rr >= rows || cc < 0 || cc >= cols || w <= 0.0f) continue;
                const size_t q = (size_t)rr * cols + cc;
                if (isnan(tex[q])) continue;
                for (int c = 0; c < 3; ++c) out[c] += w * tex[c * plane + q];
                wsum += w;
            }
        for (int c = 0; c < 3; ++c) out[c] = wsum > 0.0f ? out[c] / wsum : NAN;
    } else {
        const float x = 2.0f * ((float)j + 0.5f) / (float)width - 1.0f;
        const float y = 1.0f - 2.0f * ((float)i + 0.5f) / (float)height;
        const float3 fw = vload3(0, cam + VIEW_CAMERA_FWD), rt = vload3(0, cam + VIEW_CAMERA_RIGHT);
        const float3 up = vload3(0, cam + VIEW_CAMERA_UP);
        const float3 d = cam[VIEW_CAMERA_ORTHO] > 0.5f ? fw : normalize(fw + x * rt + y * up);
        float b[SH_N];
        sh_eval_basis(d.x, d.y, d.z, b);
        for (int c = 0; c < 3; ++c) {
            float e = 0.0f;
            for (int k = 0; k < SH_N; ++k) e += light[c * SH_N + k] * b[k];
            out[c] = fmax(e, 0.0f);
        }
    }
    for (int c = 0; c < 3; ++c) rgb[c * npx + p] = out[c];
}

/* The sun's visible fraction at a point that owns no sphere (a terrain point): the exact near field, the
 * far samples of the offset march past it, the disc above that horizon, then every sphere's disc overlap
 * (inside a sphere: none, the shaded product's rule); numpy reference: sunlight.py:sun_points_reference. */
inline float sun_seen(__global const float *restrict pyr, __constant const int *lay, __global const float *restrict h,
                      __constant const float *samples, const int n_samples, __global const float4 *restrict spheres,
                      __global const int *restrict idx, const int n_idx, __global const float *restrict sun,
                      const int rows, const int cols,
                      const int n_levels, const float col0, const float row0, const float dxp, const float dy,
                      const float near, const float hmax, __global const float *restrict bmax, const int bpx,
                      const float px, const float py, const float pz)
{
    if (!(sun[VIEW_SUN_RAD] > 0.0f)) return 0.0f;
    const float slope = sun_slope(pyr, lay, h, samples, n_samples, sun, rows, cols, n_levels, col0, row0, dxp, dy, near,
                                  hmax, bmax, bpx, pz);
    float sv = disc_fraction_above((sun[VIEW_SUN_ELEV_DEG] - degrees(atan(slope))) / sun[VIEW_SUN_RAD_DEG]);
    const float sx = sun[VIEW_SUN_DIR], sy = sun[VIEW_SUN_DIR + 1], sz = sun[VIEW_SUN_DIR + 2];
    const float rs = sun[VIEW_SUN_RAD], cos_rs = cos(rs), sin_rs = sin(rs);
    for (int k = 0; k < n_idx && sv > 0.0f; ++k) {
        const float4 sp = spheres[idx[k]];
        const float ddx = sp.x - px, ddy = sp.y - py, ddz = sp.z - pz;
        const float dist = __builtin_sqrtf(ddx * ddx + ddy * ddy + ddz * ddz);
        if (dist <= sp.w) return 0.0f;
        const float sb = sp.w / dist, cg = (ddx * sx + ddy * sy + ddz * sz) / dist;
        if (!sun_may_cover(cg, sb, cos_rs, sin_rs)) continue;
        sv *= 1.0f - disc_covered(acos(clamp(cg, -1.0f, 1.0f)), rs, asin(sb));
    }
    return sv;
}

__kernel void sun_points(__global const float *restrict pyr, __constant const int *lay,
                         __global const float *restrict h,      /* rows x cols heights */
                         __global const float *restrict pts,    /* N x 3 local metres */
                         __global const float *restrict pix,    /* N POINT_PIXEL records */
                         __constant const float *samples,       /* the far samples (MARCH_SAMPLE) */
                         __global const float4 *restrict spheres, __global const int *restrict idx,
                         const int n_spheres,
                         __global const float *restrict sun,    /* VIEW_SUN */
                         __global float *restrict sv_out, const int n_points, const int n_samples,
                         const int rows, const int cols, const int n_levels, const float dy, const float near,
                         const float hmax, __global const float *restrict bmax, const int bpx)
{
    const int i = get_global_id(0);
    if (i >= n_points) return;
    __global const float *px_i = pix + POINT_PIXEL_STRIDE * i;
    sv_out[i] = sun_seen(pyr, lay, h, samples, n_samples, spheres, idx, n_spheres, sun, rows, cols, n_levels,
                         px_i[POINT_PIXEL_COL], px_i[POINT_PIXEL_ROW], px_i[POINT_PIXEL_DX], dy, near, hmax, bmax, bpx,
                         pts[3 * i],
                         pts[3 * i + 1], pts[3 * i + 2]);
}

/* The sun's radiance added to the terrain pixels of a frame, decided at each hit on the bilinear surface
 * (numpy reference: frame.py:FrameRenderer.terrain_sun with sunlight.py): the point, its normal and albedo
 * by bilinear blends of the DEM-space rasters, the sun's visible fraction (sun_seen), then the shaded
 * product's sun term. mat: albedo (3), specular (3), Phong exponent, view (3), albedo raster flag. */
__kernel void terrain_sun(__global const float *restrict hits, __global const float *restrict pyr,
                          __constant const int *lay, __global const float *restrict h,
                          __global const float *restrict nrm,   /* 3 x rows x cols unit normals */
                          __global const float *restrict alb,   /* 3 x rows x cols, or unused */
                          __global const float *restrict dxs, __global const float *restrict ys,
                          __constant const float *samples, __global const float4 *restrict spheres,
                          __global const int *restrict bin_start, __global const int *restrict bin_spheres,
                          const int bin_px, const int bins_across, __global const float *restrict sun,
                          __global const float *restrict mat,
                          __global float *restrict rgb, const int width, const int height, const int n_samples,
                          const int rows, const int cols, const int n_levels, const float dy, const float near,
                          const float hmax, __global const float *restrict bmax, const int bpx, const float bias)
{
    const int j = get_global_id(0), i = get_global_id(1);
    if (j >= width || i >= height) return;
    const size_t p = (size_t)i * width + j, npx = (size_t)width * height, plane = (size_t)rows * cols;
    __global const float *hit = hits + p * VIEW_HIT_STRIDE;
    if (hit[VIEW_HIT_T_MESH] >= 0.0f || !(hit[VIEW_HIT_T_HF] >= 0.0f) || !isfinite(hit[VIEW_HIT_U])) return;
    const float u = clamp(hit[VIEW_HIT_U], 0.0f, (float)(cols - 1)), v = clamp(hit[VIEW_HIT_V], 0.0f, (float)(rows - 1));
    const int c0 = min((int)u, cols - 2), r0 = min((int)v, rows - 2);
    const float fu = u - (float)c0, fv = v - (float)r0;
    const size_t q = (size_t)r0 * cols + c0;
    const float w00 = (1.0f - fu) * (1.0f - fv), w01 = fu * (1.0f - fv), w10 = (1.0f - fu) * fv, w11 = fu * fv;
#define BLEND(a, o) (w00 * (a)[(o) + q] + w01 * (a)[(o) + q + 1] + w10 * (a)[(o) + q + cols] + w11 * (a)[(o) + q + cols + 1])
    const float dxp = dxs[r0] + fv * (dxs[r0 + 1] - dxs[r0]);
    const float px = (u - 0.5f * (float)(cols - 1)) * dxp, py = ys[r0] + fv * (ys[r0 + 1] - ys[r0]);
    const float pz = BLEND(h, 0) + bias;
    if (isnan(pz)) return;
    float nx = BLEND(nrm, 0), ny = BLEND(nrm, plane), nz = BLEND(nrm, 2 * plane);
    const float nl = rsqrt(nx * nx + ny * ny + nz * nz);
    nx *= nl; ny *= nl; nz *= nl;
    const float sx = sun[VIEW_SUN_DIR], sy = sun[VIEW_SUN_DIR + 1], sz = sun[VIEW_SUN_DIR + 2];
    const float nds = nx * sx + ny * sy + nz * sz;
    if (!(nds > 0.0f)) return;
    const int bin = (r0 / bin_px) * bins_across + c0 / bin_px;  /* the spheres whose shadow may reach the bin */
    const int first = bin_start[bin];
    const float sv = sun_seen(pyr, lay, h, samples, n_samples, spheres, bin_spheres + first, bin_start[bin + 1] - first,
                              sun, rows, cols, n_levels, u, v, dxp, dy, near, hmax, bmax, bpx, px, py, pz);
    if (!(sv > 0.0f)) return;
    float spec = 0.0f;
    const float a = mat[6];
    if (mat[3] > 0.0f || mat[4] > 0.0f || mat[5] > 0.0f) {
        const float vx = mat[7], vy = mat[8], vz = mat[9], ndv = nx * vx + ny * vy + nz * vz;
        const float rds = fmax((2.0f * ndv * nx - vx) * sx + (2.0f * ndv * ny - vy) * sy + (2.0f * ndv * nz - vz) * sz, 0.0f);
        spec = (a + 1.0f) / (2.0f * SH_PI) * pow(rds, a);
    }
    for (int c = 0; c < 3; ++c) {
        const float albedo = mat[10] > 0.5f ? BLEND(alb, (size_t)c * plane) : mat[c];
        rgb[c * npx + p] += sun[VIEW_SUN_IRR + c] * sv * (albedo / SH_PI * nds + mat[3 + c] * spec);
    }
#undef BLEND
}
