/* Exact horizons by the convex-hull line sweep (Timonen & Westerholm 2010) on the DEM's
 * bilinear surface; numpy reference: compute/horizon.py:exact_reference (same line layout,
 * same arithmetic). One work-item per line of one azimuth; the hull stack lives in global
 * scratch, n_lines x 2 major_len float2 (s, h): the line's points and the midpoints between them
 * (obstacles only, horizon.py:line_midpoints). The horizon of each line point goes to
 * line_t (n_lines x major_len); horizon_gather then interpolates it to the pixels. */
#include "layouts.h" /* NO_SLOPE, EDGE_PX and the sample layouts: compute/layouts.py */

/* The point of a line at major step j (numpy: horizon.py:line_points): its height on the bilinear
 * surface (NaN when a tap leaves the raster or is nodata), and its position s along the azimuth. */
inline float line_point(__global const float *height, __global const float *dx, __global const float *ys,
                        __global const int *ioff, __global const float *frac, const int line, const int base,
                        const int j, const int rows, const int cols, const int major_is_col, const float de,
                        const float dn, float *s_out)
{
    const int ln = major_is_col ? rows : cols;
    const float cx = 0.5f * (float)(cols - 1);
    const int i0 = line + base + ioff[j];
    const float f = frac[j];
    const int i1 = i0 + (f > 0.0f ? 1 : 0);
    if (i0 < 0 || i1 > ln - 1) return NAN;
    float ha, hb, x, y;
    if (major_is_col) {
        ha = height[(size_t)i0 * cols + j];
        hb = height[(size_t)i1 * cols + j];
        x = ((float)j - cx) * ((1.0f - f) * dx[i0] + f * dx[i1]);
        y = (1.0f - f) * ys[i0] + f * ys[i1];
    } else {
        ha = height[(size_t)j * cols + i0];
        hb = height[(size_t)j * cols + i1];
        x = ((float)i0 + f - cx) * dx[j];
        y = ys[j];
    }
    *s_out = x * de + y * dn;
    return (1.0f - f) * ha + f * hb;
}

/* Pop the hull vertices that the new point (s, h) hides, then push it (numpy: horizon.py:hull_push). */
inline void hull_push(__global float2 *st, int *sp, const float s, const float h)
{
    int n = *sp;
    while (n >= 2) {
        const float2 top = st[n - 1];
        const float2 sec = st[n - 2];
        if ((sec.y - h) * (top.x - s) >= (top.y - h) * (sec.x - s)) --n;
        else break;
    }
    st[n++] = (float2)(s, h);
    *sp = n;
}

__kernel void horizon_exact(__global const float *height, /* rows x cols, NaN = nodata */
                            __global const float *dx,     /* per-row east-west spacing, m */
                            __global const float *ys,     /* per-row northing, m */
                            __global const int *ioff,     /* integer minor offset per major step */
                            __global const float *frac,   /* fractional minor offset per major step */
                            __global float2 *stack,       /* n_lines x major_len scratch */
                            __global float *line_t,       /* n_lines x major_len horizon slopes */
                            const int rows, const int cols, const int major_is_col,
                            const int base, const int n_lines, const int forward,
                            const float de, const float dn, const float inv2r)
{
    const int line = get_global_id(0);
    if (line >= n_lines) return;
    const int lm = major_is_col ? cols : rows;
    const int ln = major_is_col ? rows : cols;
    const float cx = 0.5f * (float)(cols - 1);
    __global float2 *st = stack + (size_t)line * (size_t)(2 * lm);
    __global float *lt = line_t + (size_t)line * (size_t)lm;
    int sp = 0;
    for (int step = 0; step < lm; ++step) {
        const int j = forward > 0 ? lm - 1 - step : step;
        if (step > 0) {
            /* the bilinear surface half-way between this step and the previous one (numpy:
             * horizon.py:line_midpoints): an obstacle only, pushed in order of s */
            const int jm = forward > 0 ? j : j - 1;
            const float mu = (float)(line + base) + 0.5f * (((float)ioff[jm] + frac[jm]) + ((float)ioff[jm + 1] + frac[jm + 1]));
            const float m0 = floor(mu + 1e-9f);
            int a0 = (int)m0;
            float g = clamp(mu - m0, 0.0f, 1.0f);
            if (g < 1e-6f) g = 0.0f;
            const int a1 = a0 + (g > 0.0f ? 1 : 0);
            if (a0 >= 0 && a1 <= ln - 1) {
                float hm, xm, ym;
                if (major_is_col) {
                    hm = 0.5f * (((1.0f - g) * height[(size_t)a0 * cols + jm] + g * height[(size_t)a1 * cols + jm])
                                 + ((1.0f - g) * height[(size_t)a0 * cols + jm + 1] + g * height[(size_t)a1 * cols + jm + 1]));
                    xm = ((float)jm + 0.5f - cx) * ((1.0f - g) * dx[a0] + g * dx[a1]);
                    ym = (1.0f - g) * ys[a0] + g * ys[a1];
                } else {
                    hm = 0.5f * (((1.0f - g) * height[(size_t)jm * cols + a0] + g * height[(size_t)jm * cols + a1])
                                 + ((1.0f - g) * height[(size_t)(jm + 1) * cols + a0] + g * height[(size_t)(jm + 1) * cols + a1]));
                    xm = ((float)a0 + g - cx) * (0.5f * (dx[jm] + dx[jm + 1]));
                    ym = 0.5f * (ys[jm] + ys[jm + 1]);
                }
                if (!isnan(hm)) {
                    const float sm = xm * de + ym * dn;
                    hull_push(st, &sp, sm, hm - sm * sm * inv2r);
                }
            }
        }
        float s;
        const float hp = line_point(height, dx, ys, ioff, frac, line, base, j, rows, cols, major_is_col, de, dn, &s);
        if (isnan(hp)) { lt[j] = NAN; continue; }
        const float hh = hp - s * s * inv2r;
        hull_push(st, &sp, s, hh); /* pops what the receiver hides: its tangent is the vertex below it */
        float t = 0.0f;
        if (sp >= 2) {
            const float2 top = st[sp - 2];
            t = (top.y - hh) / (top.x - s) + 2.0f * inv2r * s;
        }
        lt[j] = t;
    }
}

/* Pixel horizons from the two lines around each pixel (numpy: horizon.py:_gather). */
__kernel void horizon_gather(__global const float *height, __global const float *line_t,
                             __global const int *ioff, __global const float *frac,
                             __global float *slopes, const int dir, const int rows, const int cols,
                             const int major_is_col, const int base)
{
    const int c = get_global_id(0), r = get_global_id(1);
    if (c >= cols || r >= rows) return;
    const size_t idx = (size_t)r * (size_t)cols + (size_t)c;
    __global float *out = slopes + (size_t)dir * (size_t)rows * (size_t)cols;
    if (isnan(height[idx])) { out[idx] = NAN; return; }
    const int lm = major_is_col ? cols : rows;
    const int j = major_is_col ? c : r;
    const int i = major_is_col ? r : c;
    const int la = i - base - ioff[j];
    const float f = frac[j];
    const float ta = line_t[(size_t)la * lm + j];
    const float tb = line_t[(size_t)(la - 1) * lm + j];
    const float wa = isnan(ta) ? 0.0f : 1.0f - f;
    const float wb = (isnan(tb) || f <= 0.0f) ? 0.0f : f;
    const float w = wa + wb;
    out[idx] = w > 0.0f ? ((wa > 0.0f ? wa * ta : 0.0f) + (wb > 0.0f ? wb * tb : 0.0f)) / w : 0.0f;
}

#include "pyramid_sample.h"

#ifndef HAS_NODATA
#define HAS_NODATA 1
#endif

/* Bilinear sample of one level (offset, rows, cols) with clamp-to-edge taps, for rasters
 * without nodata. Inside the raster's half-pixel border this equals the reference's
 * exclude-and-renormalise of outside taps. */
inline float level_bilinear(__global const float *restrict p, const int rows, const int cols,
                            const float u, const float v)
{
    const float uc = clamp(u, 0.0f, (float)(cols - 1)), vc = clamp(v, 0.0f, (float)(rows - 1));
    const float fu0 = floor(uc), fv0 = floor(vc);
    const int c0 = (int)fu0, r0 = (int)fv0;
    const int c1 = min(c0 + 1, cols - 1), r1 = min(r0 + 1, rows - 1);
    const float fu = uc - fu0, fv = vc - fv0;
    const float top = mix(p[r0 * cols + c0], p[r0 * cols + c1], fu);
    const float bot = mix(p[r1 * cols + c0], p[r1 * cols + c1], fu);
    return mix(top, bot, fv);
}

/* SN08 multi-resolution march for one azimuth (numpy reference: horizon.py:multires_reference).
 * samples: MARCH_SAMPLE records (distance m, fractional level). One work-item per pixel. Built with
 * HAS_NODATA=0 for rasters without nodata: uniform control flow, no NaN tests. */
#ifndef N_SAMPLES
#define N_SAMPLES n_samples
#endif

__kernel void horizon_multires(__global const float *restrict pyr, __constant const int *lay,
                               __constant const float *samples, __global const float *restrict dx,
                               __global float *restrict slopes, const int dir, const int rows, const int cols,
                               const int n_levels, const int n_samples, const float de, const float dn,
                               const float dy, const float inv2r)
{
    const int c = get_global_id(0), r = get_global_id(1);
    if (c >= cols || r >= rows) return;
    const size_t idx = (size_t)r * (size_t)cols + (size_t)c;
    __global float *out = slopes + (size_t)dir * (size_t)rows * (size_t)cols;
    const float hp = pyr[idx];
#if HAS_NODATA
    if (isnan(hp)) { out[idx] = NAN; return; }
#endif
    const float sx = de / dx[r], sy = -dn / dy;
    const float none = NO_SLOPE;
    float best = none;
    for (int k = 0; k < N_SAMPLES; ++k) {
        __constant const float *sk = samples + MARCH_SAMPLE_STRIDE * k;
        const float dist = sk[MARCH_SAMPLE_DIST], lev = sk[MARCH_SAMPLE_LEVEL];
        const float col = (float)c + sx * dist, row = (float)r + sy * dist;
        const float e = 0.5f - EDGE_PX; /* geometry.py:inside_raster */
        const int inside = col > -e && col < (float)cols - 1.0f + e && row > -e && row < (float)rows - 1.0f + e;
        const int l0 = (int)floor(lev);
        const int l1 = min(l0 + 1, n_levels - 1);
        const float f = lev - (float)l0;
        const float s0 = 1.0f / (float)(1 << l0), s1 = 1.0f / (float)(1 << l1);
#if HAS_NODATA
        if (!inside) continue;
        const float val = pyr_trilinear(pyr, lay, n_levels, lev, col, row);
        if (isnan(val)) continue;
#else
        __constant const int *la = lay + PYRAMID_LEVEL_STRIDE * l0, *lb = lay + PYRAMID_LEVEL_STRIDE * l1;
        float val = level_bilinear(pyr + la[PYRAMID_LEVEL_OFFSET], la[PYRAMID_LEVEL_ROWS], la[PYRAMID_LEVEL_COLS],
                                   (col + 0.5f) * s0 - 0.5f, (row + 0.5f) * s0 - 0.5f);
        if (f > 0.0f) /* uniform across work-items: the same sample k */
            val = mix(val, level_bilinear(pyr + lb[PYRAMID_LEVEL_OFFSET], lb[PYRAMID_LEVEL_ROWS],
                                          lb[PYRAMID_LEVEL_COLS],
                                          (col + 0.5f) * s1 - 0.5f, (row + 0.5f) * s1 - 0.5f), f);
#endif
        const float slope = (val - hp - dist * dist * inv2r) / dist;
        best = inside ? fmax(best, slope) : best;
    }
    out[idx] = best == none ? 0.0f : best;
}

/* NaN-aware linear sample of a 1-D profile p[0..n) at texel coordinate q. */
inline float profile_sample(__global const float *restrict p, const int n, const float q)
{
    const float q0 = floor(q);
    const int i0 = (int)q0;
    const float f = q - q0;
    const float a = (i0 >= 0 && i0 < n) ? p[i0] : NAN;
    const float b = (i0 + 1 >= 0 && i0 + 1 < n) ? p[i0 + 1] : NAN;
    const float wa = isnan(a) ? 0.0f : 1.0f - f;
    const float wb = isnan(b) ? 0.0f : f;
    const float w = wa + wb;
    return w > 0.0f ? ((wa > 0.0f ? wa * a : 0.0f) + (wb > 0.0f ? wb * b : 0.0f)) / w : NAN;
}

/* SN08 marching along one sweep line (numpy reference: horizon.py:multires_lines_reference).
 * One work-item per line: the line's profile (the bilinear surface at every major step, in
 * "ahead" order), its 1-D max pyramid and the points' running maxima go to scratch (at most
 * 3 lm + n_levels floats per line); every point then marches ahead. samples: LINE_SAMPLE records. */
__kernel void horizon_multires_lines(__global const float *restrict height, __global const float *restrict dx,
                                     __global const float *restrict ys, __global const int *restrict ioff,
                                     __global const float *restrict frac, __global float *restrict scratch,
                                     __global float *restrict line_t, __constant const float *samples,
                                     const int n_samples, const int n_levels,
                                     const int rows, const int cols, const int major_is_col,
                                     const int base, const int n_lines, const int forward, const float inv2r)
{
    const int line = get_global_id(0);
    if (line >= n_lines) return;
    const int lm = major_is_col ? cols : rows;
    const int ln = major_is_col ? rows : cols;
    __global float *p = scratch + (size_t)line * (size_t)(3 * lm + n_levels);
    __global float *lt = line_t + (size_t)line * (size_t)lm;
    /* level 0: the profile, index q = steps ahead-order */
    for (int q = 0; q < lm; ++q) {
        const int j = forward > 0 ? q : lm - 1 - q;
        const int i0 = line + base + ioff[j];
        const float f = frac[j];
        const int i1 = i0 + (f > 0.0f ? 1 : 0);
        float v = NAN;
        if (i0 >= 0 && i1 <= ln - 1) {
            const float ha = major_is_col ? height[(size_t)i0 * cols + j] : height[(size_t)j * cols + i0];
            const float hb = major_is_col ? height[(size_t)i1 * cols + j] : height[(size_t)j * cols + i1];
            v = (1.0f - f) * ha + f * hb;
        }
        p[q] = v;
    }
    /* 1-D max pyramid */
    int off = 0, n = lm;
    for (int l = 1; l < n_levels; ++l) {
        const int n2 = (n + 1) / 2;
        for (int i = 0; i < n2; ++i) {
            const float a = p[off + 2 * i];
            const float b = 2 * i + 1 < n ? p[off + 2 * i + 1] : NAN;
            p[off + n + i] = isnan(a) ? b : (isnan(b) ? a : fmax(a, b));
        }
        off += n;
        n = n2;
    }
    /* march, sample-major: for one sample k every point shares level, offsets and fraction, so
     * the inner loop is a stream over the line. Per sample k (a LINE_SAMPLE record of the host table):
     * tau (steps), dist (m), level fraction, 1/2^l0, (offset, length) of levels l0 and l0+1, l0, l1. */
    __global float *best = p + off + n; /* after the pyramid: lm floats */
    int qa = lm, qb = -1; /* the line's valid points, qa..qb */
    for (int q = 0; q < lm; ++q) {
        best[q] = NO_SLOPE;
        if (!isnan(p[q])) { qa = min(qa, q); qb = q; }
    }
    for (int k = 0; k < n_samples; ++k) {
        __constant const float *sk = samples + LINE_SAMPLE_STRIDE * k;
        const float tau = sk[LINE_SAMPLE_TAU], dist = sk[LINE_SAMPLE_DIST], fl = sk[LINE_SAMPLE_FRAC];
        const float s0 = sk[LINE_SAMPLE_SCALE];
        const int o0 = (int)sk[LINE_SAMPLE_OFF0], n0 = (int)sk[LINE_SAMPLE_LEN0];
        const int o1 = (int)sk[LINE_SAMPLE_OFF1], n1 = (int)sk[LINE_SAMPLE_LEN1];
        const int l0 = (int)sk[LINE_SAMPLE_L0], l1 = (int)sk[LINE_SAMPLE_L1];
        const float inv_d = 1.0f / dist, drop = dist * dist * inv2r;
        const int qmax = min(qb, (int)floor((float)(lm - 1) + 1e-6f - tau)); /* sample still on the line */
#if !HAS_NODATA
        /* no nodata inside the line: NaN texels lie only outside qa..qb at every level, so clamping
         * taps to the valid texels equals the reference's NaN-aware renormalisation */
        const int lo0 = qa >> l0, hi0 = qb >> l0, lo1 = qa >> l1, hi1 = qb >> l1;
#endif
        int q = max(qa, 0);
#if !HAS_NODATA
        if (l0 == 0 && fl == 0.0f) {
            /* level 0: the sample sits tau steps ahead at a fixed fraction, a contiguous stream.
             * Both taps valid while q + t0 + 1 <= qb; at q = qb - t0 only the tap qb is. */
            const int t0 = (int)floor(tau);
            const float fr = tau - (float)t0;
            const int qfast = min(qmax, qb - t0 - 1);
            for (; q <= qfast; ++q)
                best[q] = fmax(best[q], (mix(p[q + t0], p[q + t0 + 1], fr) - p[q] - drop) * inv_d);
            if (q <= qmax && q == qb - t0) {
                best[q] = fmax(best[q], (p[qb] - p[q] - drop) * inv_d);
            }
            continue;
        }
#endif
#if !HAS_NODATA
        /* interior: both taps of both levels inside lo..hi, no clamps or validity tests needed;
         * the bounds are shrunk by one so that float rounding cannot step outside */
        int qin0 = (int)ceil(((float)lo0 + 0.5f) / s0 - tau - 0.5f) + 1;
        int qin1 = (int)floor(((float)hi0 - 0.5f) / s0 - tau - 0.5f) - 1;
        if (fl > 0.0f) {
            const float s1 = 0.5f * s0;
            qin0 = max(qin0, (int)ceil(((float)lo1 + 0.5f) / s1 - tau - 0.5f) + 1);
            qin1 = min(qin1, (int)floor(((float)hi1 - 0.5f) / s1 - tau - 0.5f) - 1);
        }
        qin0 = max(qin0, q);
        qin1 = min(qin1, qmax);
        const int qgen_end = min(qin0 - 1, qmax);
#else
        const int qgen_end = qmax;
#endif
        for (int pass = 0; pass < 2; ++pass) {
#if !HAS_NODATA
            if (pass == 1) {
                if (qin0 <= qin1) {
                    const float ua0 = (tau + 0.5f) * s0 - 0.5f;
                    if (fl > 0.0f) {
                        const float s1 = 0.5f * s0, ub0 = (tau + 0.5f) * s1 - 0.5f;
                        for (int qq = qin0; qq <= qin1; ++qq) {
                            const float u = mad((float)qq, s0, ua0), v = mad((float)qq, s1, ub0);
                            const int i0 = (int)u, k0 = (int)v;
                            const float a = mix(p[o0 + i0], p[o0 + i0 + 1], u - (float)i0);
                            const float b = mix(p[o1 + k0], p[o1 + k0 + 1], v - (float)k0);
                            best[qq] = fmax(best[qq], (mix(a, b, fl) - p[qq] - drop) * inv_d);
                        }
                    } else {
                        for (int qq = qin0; qq <= qin1; ++qq) {
                            const float u = mad((float)qq, s0, ua0);
                            const int i0 = (int)u;
                            const float a = mix(p[o0 + i0], p[o0 + i0 + 1], u - (float)i0);
                            best[qq] = fmax(best[qq], (a - p[qq] - drop) * inv_d);
                        }
                    }
                    q = qin1 + 1;
                }
            }
            const int qend = pass == 0 ? qgen_end : qmax;
#else
            if (pass == 1) break;
            const int qend = qgen_end;
#endif
            for (; q <= qend; ++q) {
                const float qs = (float)q + tau;
#if HAS_NODATA
                const float a = profile_sample(p + o0, n0, (qs + 0.5f) * s0 - 0.5f);
                float val = a;
                if (fl > 0.0f) {
                    const float b = profile_sample(p + o1, n1, (qs + 0.5f) * (0.5f * s0) - 0.5f);
                    val = isnan(a) ? b : (isnan(b) ? a : (1.0f - fl) * a + fl * b);
                }
                if (isnan(val)) continue;
#else
                /* a level's sample is NaN in the reference iff both taps lie outside lo..hi */
                const float ur = (qs + 0.5f) * s0 - 0.5f;
                const int va = ur >= (float)(lo0 - 1) && ur < (float)(hi0 + 1);
                const float u = clamp(ur, (float)lo0, (float)hi0);
                const float u0 = floor(u);
                const int i0 = (int)u0, i1 = min(i0 + 1, hi0);
                const float a = mix(p[o0 + i0], p[o0 + i1], u - u0);
                float val = a;
                if (fl > 0.0f) {
                    const float vr = (qs + 0.5f) * (0.5f * s0) - 0.5f;
                    const int vb = vr >= (float)(lo1 - 1) && vr < (float)(hi1 + 1);
                    const float v = clamp(vr, (float)lo1, (float)hi1);
                    const float v0 = floor(v);
                    const int k0 = (int)v0, k1 = min(k0 + 1, hi1);
                    const float b = mix(p[o1 + k0], p[o1 + k1], v - v0);
                    if (!va && !vb) continue;
                    val = !va ? b : (!vb ? a : mix(a, b, fl));
                } else if (!va) {
                    continue;
                }
#endif
                best[q] = fmax(best[q], (val - p[q] - drop) * inv_d);
            }
        }
    }
    for (int q = 0; q < lm; ++q) {
        const int j = forward > 0 ? q : lm - 1 - q;
        const float b = best[q];
        lt[j] = isnan(p[q]) ? NAN : (b == NO_SLOPE ? 0.0f : b);
    }
}

/* Far-field horizons: the hull sweep with delayed insertion (numpy reference:
 * farfield.py:far_lines_reference). One work-item per line line0 + g; a visited point enters the
 * hull once the sweep is min_dist behind it, and each receiver of major steps j0..j1 finds its
 * tangent on the hull by binary search. scratch: per line 2 lm float2, the visited points
 * (s, h - s^2/2R) in visit order, then the hull stack; uw: per line lm (u, w), u = t + h w and
 * w = 1/d* (NaN: not a receiver, or nothing min_dist ahead). The sweep stops behind the receivers. */
__kernel void horizon_far(__global const float *height, __global const float *dx, __global const float *ys,
                          __global const int *ioff, __global const float *frac, __global float2 *scratch,
                          __global float2 *uw, const int rows, const int cols, const int major_is_col,
                          const int base, const int line0, const int n_run, const int forward,
                          const int j0, const int j1, const float de, const float dn, const float inv2r,
                          const float min_dist, const int out0)
{
    const int g = get_global_id(0);
    if (g >= n_run) return;
    const int line = line0 + g;
    const int lm = major_is_col ? cols : rows;
    __global float2 *pts = scratch + (size_t)g * (size_t)(2 * lm); /* visited points, in visit order */
    __global float2 *hull = pts + lm;
    __global float2 *out = uw + (size_t)out0 + (size_t)g * (size_t)lm; /* this azimuth's run of uw */
    int nv = 0, ins = 0, sp = 0;
    for (int step = 0; step < lm; ++step) {
        const int j = forward > 0 ? lm - 1 - step : step;
        if (forward > 0 ? j < j0 : j > j1) break; /* behind every receiver */
        const int recv = j >= j0 && j <= j1;
        if (recv) out[j] = (float2)(NAN, NAN);
        float s;
        const float hp = line_point(height, dx, ys, ioff, frac, line, base, j, rows, cols, major_is_col, de, dn, &s);
        if (isnan(hp)) continue;
        const float hh = hp - s * s * inv2r;
        if (recv) {
            while (ins < nv && pts[ins].x >= s + min_dist) {
                hull_push(hull, &sp, pts[ins].x, pts[ins].y);
                ++ins;
            }
            if (sp >= 1) {
                int lo = 0, hi = sp - 1; /* i-th hull vertex from the nearest: stack index sp-1-i */
                while (lo < hi) {
                    const int mid = (lo + hi) >> 1;
                    const float2 a = hull[sp - 1 - mid], b = hull[sp - 2 - mid];
                    if ((b.y - hh) * (a.x - s) > (a.y - hh) * (b.x - s)) lo = mid + 1;
                    else hi = mid;
                }
                const float2 v = hull[sp - 1 - lo];
                const float d = v.x - s;
                const float t = (v.y - hh) / d + 2.0f * inv2r * s;
                out[j] = (float2)(t + hp / d, 1.0f / d);
            }
        }
        pts[nv++] = (float2)(s, hh);
    }
}

/* Horizons raised by a far field of coarser levels, in place (numpy reference:
 * farfield.py:lift_reference). Work-item (c, r, d): receiver (r0 + r, c0 + c) of the block, direction d.
 * uw: per level, u then w, each dirs x n x m; table: per level 8 floats (offset, n, m, row scale, row
 * offset, col scale, col offset, unused): the receiver sits at region coordinates (ar r + br, ac c + bc).
 * Per level, the NaN-aware bilinear (u, w) give t = u - h w; the maximum over levels raises the near
 * field's horizon (NaN horizons: nodata, kept). */
__kernel void horizon_far_lift(__global float *slopes, __global const float *height, __global const float *uw,
                               __global const float *table, const int n_levels, const int rows, const int cols,
                               const int r0, const int c0, const int nr, const int nc)
{
    const int c = get_global_id(0), r = get_global_id(1), d = get_global_id(2);
    if (c >= nc || r >= nr) return;
    const int R = r0 + r, C = c0 + c;
    const size_t idx = ((size_t)d * (size_t)rows + (size_t)R) * (size_t)cols + (size_t)C;
    const float t = slopes[idx];
    if (isnan(t)) return;
    const float hp = height[(size_t)R * cols + C];
    const int dirs = get_global_size(2);
    float best = t;
    for (int l = 0; l < n_levels; ++l) {
        __global const float *tb = table + 8 * l;
        const int off = (int)tb[0], n = (int)tb[1], m = (int)tb[2];
        const float qr = tb[3] * (float)r + tb[4], qc = tb[5] * (float)c + tb[6];
        const int a0 = clamp((int)floor(qr), 0, n - 1), b0 = clamp((int)floor(qc), 0, m - 1);
        const int a1 = min(a0 + 1, n - 1), b1 = min(b0 + 1, m - 1);
        const float fr = clamp(qr - (float)a0, 0.0f, 1.0f), fc = clamp(qc - (float)b0, 0.0f, 1.0f);
        __global const float *u = uw + off + (size_t)d * n * m;
        __global const float *w = u + (size_t)dirs * n * m;
        const int ia[4] = {a0 * m + b0, a0 * m + b1, a1 * m + b0, a1 * m + b1};
        const float k[4] = {(1.0f - fr) * (1.0f - fc), (1.0f - fr) * fc, fr * (1.0f - fc), fr * fc};
        float ks = 0.0f, su = 0.0f, sw = 0.0f;
        for (int i = 0; i < 4; ++i) {
            const float uu = u[ia[i]], ww = w[ia[i]];
            if (!isnan(uu) && !isnan(ww)) { ks += k[i]; su += k[i] * uu; sw += k[i] * ww; }
        }
        if (ks > 1e-9f) best = fmax(best, (su - hp * sw) / ks);
    }
    slopes[idx] = best;
}
