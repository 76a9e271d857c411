/* Exact horizons, each from the pixel's own position and height (numpy reference:
 * compute/horizon.py:exact_reference, same arithmetic): the near field is the pixel's own ray over
 * the DEM's bilinear surface, maximised in closed form in each cell it crosses (horizon_near); the
 * far field is the convex-hull line sweep (Timonen & Westerholm 2010) with delayed insertion, each
 * line's hull queried from its two pixels' own points, whose own rays are then sampled at the
 * tangents' steps (horizon_exact). */
#include "layouts.h" /* NO_SLOPE, EDGE_PX, NEAR_SEG and the sample layouts: compute/layouts.py */

/* PoCL keeps plain inline helpers as calls, and a call in a loop stops LLVM's loop vectoriser */
#define ALWAYS_INLINE inline __attribute__((always_inline))

/* max of a and b where b may be NaN (then a), with plain compares (vectorisable on CPUs) */
#define MAXN(a, b) ((b) > (a) ? (b) : (a))

/* The point of a line at major step j (numpy: horizon.py:line_points): its height on the bilinear
 * surface (NaN when a tap leaves the raster or is nodata), and its position s along the azimuth. */
ALWAYS_INLINE float line_point(__global const float *height, __global const float *dx, __global const float *ys,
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

/* Whether hull vertex u is seen from the viewer (s, hh) at a larger slope than vertex v (both ahead). */
#define SEEN_ABOVE(hull, u, v, s, hh) \
    (((hull)[u].y - (hh)) * ((hull)[v].x - (s)) > ((hull)[v].y - (hh)) * ((hull)[u].x - (s)))

/* The tangent from a viewer (s, hh) behind every vertex of the hull hull[0..sp): the slopes from the
 * viewer are unimodal along the hull, so the tangent is the nearest vertex k (largest stack index) with
 * "vertex k - 1 is not seen above k" (numpy: horizon.py:hull_tangent, a binary search). Searched from
 * k0, the previous step's tangent of the same pixel slot (-1: none): a few vertices' walk each way, as
 * consecutive pixels' tangents sit close, and a binary search over the side it leads into when the walk
 * runs long, O(log n) at worst. Returns the stack index of the tangent vertex. */
ALWAYS_INLINE int hull_tangent_in(__global const float2 *hull, int lo, int hi, const float s, const float hh)
{
    while (lo < hi) { /* the largest k in [lo, hi] whose farther neighbour is not seen above it */
        const int mid = (lo + hi + 1) >> 1;
        if (SEEN_ABOVE(hull, mid - 1, mid, s, hh)) hi = mid - 1;
        else lo = mid;
    }
    return lo;
}

#define TANGENT_WALK 4

ALWAYS_INLINE int hull_tangent(__global const float2 *hull, const int sp, const float s, const float hh, const int k0)
{
    int k = (k0 < 0 || k0 > sp - 1) ? sp - 1 : k0;
    if (k > 0 && SEEN_ABOVE(hull, k - 1, k, s, hh)) { /* the tangent is farther */
        for (int n = 0; n < TANGENT_WALK; ++n) {
            --k;
            if (!(k > 0 && SEEN_ABOVE(hull, k - 1, k, s, hh))) return k;
        }
        return hull_tangent_in(hull, 0, k - 1, s, hh);
    }
    for (int n = 0; n < TANGENT_WALK; ++n) { /* k or nearer */
        if (k + 1 > sp - 1 || SEEN_ABOVE(hull, k, k + 1, s, hh)) return k;
        ++k;
    }
    return hull_tangent_in(hull, k, sp - 1, s, hh);
}

/* Raise the running best slope bn/bd (bd > 0; bd = 0 and bn = -1: none yet) to the candidate n/d (d > 0)
 * where that is larger, compared crosswise (no division); a NaN candidate compares false and is dropped. */
#define RAISE(bn, bd, n, d)                          \
    do {                                             \
        const float n_ = (n), d_ = (d);              \
        const int up_ = n_ * (bd) > (bn) * d_;       \
        (bn) = up_ ? n_ : (bn);                      \
        (bd) = up_ ? d_ : (bd);                      \
    } while (0)

/* Raise the best slope bn/bd (RAISE) from the pixel at major step jp, minor ip, its own s0 and height h0,
 * to the point of its own ray at major step jc (numpy: horizon.py:ray_slope_at), where there is one
 * ahead: the sweep lines' parallel through the pixel, its minor position at jc the pixel's plus the
 * lines' offset from jp to jc (pj = ioff[jp], fj = frac[jp]). Branch-free, for the vectorised loop of
 * horizon_near: every index is clamped into the raster and a point that is not there, or not ahead,
 * gives a NaN candidate, which RAISE drops. */
ALWAYS_INLINE void ray_raise(float *bn, float *bd, __global const float *height, __global const float *dx,
                             __global const float *ys, __global const int *ioff, __global const float *frac,
                             const int rows, const int cols, const int major_is_col, const int ip, const int pj,
                             const float fj, const int jc, const float s0, const float h0, const float de,
                             const float dn, const float inv2r)
{
    const int lm = major_is_col ? cols : rows, ln = major_is_col ? rows : cols;
    const int inside = jc >= 0 && jc <= lm - 1;
    const int jq = inside ? jc : 0;
    const float g = frac[jq] - fj;
    const int neg = g < 0.0f;
    int i0 = ip + ioff[jq] - pj - neg;
    float f = neg ? 1.0f + g : g;
    f = f < 1e-6f ? 0.0f : f;
    const int up = f > 1.0f - 1e-6f;
    i0 += up;
    f = up ? 0.0f : f;
    const int i1 = i0 + (f > 0.0f);
    const int ok = inside && i0 >= 0 && i1 <= ln - 1;
    const int a0 = ok ? i0 : 0, a1 = ok ? i1 : 0;
    const float cx = 0.5f * (float)(cols - 1);
    float hv, x, y;
    if (major_is_col) {
        hv = (1.0f - f) * height[(size_t)a0 * cols + jq] + f * height[(size_t)a1 * cols + jq];
        x = ((float)jq - cx) * ((1.0f - f) * dx[a0] + f * dx[a1]);
        y = (1.0f - f) * ys[a0] + f * ys[a1];
    } else {
        hv = (1.0f - f) * height[(size_t)jq * cols + a0] + f * height[(size_t)jq * cols + a1];
        x = ((float)a0 + f - cx) * dx[jq];
        y = ys[jq];
    }
    const float d = x * de + y * dn - s0;
    const int ahead = ok && d > 0.0f;
    RAISE(*bn, *bd, ahead ? hv - h0 - inv2r * d * d : NAN, ahead ? d : 1.0f);
}

/* The visited points of a line not yet in its hull: a ring in private memory. A point waits there while
 * it lies less than min_dist ahead of the queries (about near_steps + 1 steps); once FAR_FIFO steps old it
 * is due for every later query (far_query), so it enters the hull at once when the ring is full: the same
 * hull as waiting for the next query (horizon.py:far_reference inserts at queries only). */
#define FAR_FIFO 64
#define FAR_FIFO_MASK (FAR_FIFO - 1)

/* Pop the hull vertices that the point p (at major step pj) hides, then push it. */
ALWAYS_INLINE void hull_push_j(__global float2 *hull, __global int *hull_j, int *sp_io, const float2 p, const int pj)
{
    int m = *sp_io;
    while (m >= 2) {
        const float2 top = hull[m - 1], sec = hull[m - 2];
        if ((sec.y - p.y) * (top.x - p.x) >= (top.y - p.y) * (sec.x - p.x)) --m;
        else break;
    }
    hull[m] = p;
    hull_j[m] = pj;
    *sp_io = m + 1;
}

/* One pixel's far-field query (numpy: horizon.py:far_reference): the delayed insertion of the visited
 * points at least min_dist ahead of the pixel's own s, then the tangent from its own point (s, hh = h -
 * s^2/2R) to the hull, searched from the slot's previous tangent *k_io (only if it is a receiver: ask).
 * Returns the tangent vertex's major step, -1 while the hull is empty or without ask. */
ALWAYS_INLINE int far_query(const float2 *fifo, const int *fifo_j, __global float2 *hull, __global int *hull_j,
                            int *ins_io, int *sp_io, int *k_io, const int nv, const float s, const float hh,
                            const float min_dist, const int ask)
{
    int ins = *ins_io;
    while (ins < nv && fifo[ins & FAR_FIFO_MASK].x >= s + min_dist) { /* delayed insertion, popping */
        hull_push_j(hull, hull_j, sp_io, fifo[ins & FAR_FIFO_MASK], fifo_j[ins & FAR_FIFO_MASK]);
        ++ins;
    }
    *ins_io = ins;
    const int sp = *sp_io;
    if (sp < 1 || !ask) return -1; /* (a pixel outside the receivers inserts as the whole raster's would) */
    const int k = hull_tangent(hull, sp, s, hh, *k_io);
    *k_io = k;
    return hull_j[k];
}

/* The far field of the exact horizons for one azimuth (numpy: horizon.py:far_reference). One work-item
 * per line; scratch per line major_len float2 (the hull of the visited points (s, h - s^2/2R)) and
 * major_len ints (the hull vertices' major steps); the visited points wait in a private ring. A visited
 * point enters the hull once the sweep is min_dist behind it; at each major step the line's two pixels
 * (minor i = line + base + ioff[j]: this line is their "a" line; i + 1: their "b" line), in order of
 * decreasing s, find their tangents from their own points. far_ja, far_jb: the receiver block's (br0,
 * bnr, bc0, bnc: rows br0 + [0, bnr), columns bc0 + [0, bnc); the whole raster, or the tile inside its
 * halo) tangent vertices' major steps, bnr x bnc (-1: nodata pixel or none that far), where horizon_near
 * samples each pixel's own ray (vectorised there); pixels outside the block only feed the hulls. The steps where neither pixel is inside the raster do nothing (skipped at
 * once: diagonal azimuths have twice the lines, each inside the raster for part of its length); the loop
 * calls no OpenCL builtin (PoCL keeps them as calls, about 3 ns each here): plain compares instead. */
__kernel void horizon_exact(__global const float *height, /* rows x cols, NaN = nodata */
                            __global const float *dx,     /* per-row east-west spacing, m */
                            __global const float *ys,     /* per-row northing, m */
                            __global const int *ioff,     /* integer minor offset per major step */
                            __global const float *frac,   /* fractional minor offset per major step */
                            __global float2 *scratch,     /* n_lines x major_len */
                            __global int *scratch_j,      /* n_lines x major_len */
                            __global int *far_ja, __global int *far_jb,
                            const int rows, const int cols, const int major_is_col,
                            const int base, const int n_lines, const int forward,
                            const float de, const float dn, const float inv2r, const float min_dist,
                            const int br0, const int bnr, const int bc0, const int bnc)
{
    const int line = get_global_id(0);
    if (line >= n_lines) return;
    const int lm = major_is_col ? cols : rows;
    const int ln = major_is_col ? rows : cols;
    const float cx = 0.5f * (float)(cols - 1);
    __global float2 *hull = scratch + (size_t)line * (size_t)lm;
    __global int *hull_j = scratch_j + (size_t)line * (size_t)lm;
    /* the receivers' major steps jb0..jb1 and minor indices ib0..ib1: a line that passes no receiver does
     * nothing, and a line stops once the sweep is behind every receiver (ioff is monotone in j: the line's
     * pixels over jb0..jb1 lie between its pixels at the two ends) */
    const int jb0 = major_is_col ? bc0 : br0, jb1 = jb0 + (major_is_col ? bnc : bnr) - 1;
    const int ib0 = major_is_col ? br0 : bc0, ib1 = ib0 + (major_is_col ? bnr : bnc) - 1;
    const int e0 = line + base + ioff[jb0], e1 = line + base + ioff[jb1];
    const int lo = e0 < e1 ? e0 : e1, hi = e0 < e1 ? e1 : e0; /* the a pixels' minor range; b pixels: +1 */
    if (hi < ib0 - 1 || lo > ib1) return;
    float2 fifo[FAR_FIFO];
    int fifo_j[FAR_FIFO];
    int nv = 0, ins = 0, sp = 0, ka = -1, kb = -1;
    for (int step = 0; step < lm; ++step) {
        const int j = forward > 0 ? lm - 1 - step : step;
        if (forward > 0 ? j < jb0 : j > jb1) break; /* behind every receiver */
        const int ia = line + base + ioff[j];
        if (ia < -1 || ia > ln - 1) continue; /* neither pixel inside, and no line point */
        /* the two pixels: a (minor ia, this is their a line) and b (ia + 1, their b line) */
        const int va = ia >= 0, vb = ia + 1 <= ln - 1;
        const int ca = va ? ia : 0, cb = vb ? ia + 1 : ln - 1;
        const size_t pa = major_is_col ? (size_t)ca * cols + j : (size_t)j * cols + ca;
        const size_t pb = major_is_col ? (size_t)cb * cols + j : (size_t)j * cols + cb;
        const float ha = height[pa], hb = height[pb];
        const float xa = major_is_col ? ((float)j - cx) * dx[ca] : ((float)ca - cx) * dx[j];
        const float xb = major_is_col ? ((float)j - cx) * dx[cb] : ((float)cb - cx) * dx[j];
        const float ya = major_is_col ? ys[ca] : ys[j], yb = major_is_col ? ys[cb] : ys[j];
        const float sa = xa * de + ya * dn, sb = xb * de + yb * dn;
        /* the receivers (the block br0 + [0, bnr) x bc0 + [0, bnc)) ask; every pixel feeds the hull */
        const int ra = major_is_col ? ca : j, ka_ = major_is_col ? j : ca;
        const int rb = major_is_col ? cb : j, kb_ = major_is_col ? j : cb;
        const int ina = va && ra >= br0 && ra < br0 + bnr && ka_ >= bc0 && ka_ < bc0 + bnc;
        const int inb = vb && rb >= br0 && rb < br0 + bnr && kb_ >= bc0 && kb_ < bc0 + bnc;
        /* every valid pixel inserts (its s decides what is due: the hull at a receiver's query is then the
         * whole raster's); only the receivers search their tangents */
        const int oka = va && ha == ha, okb = vb && hb == hb; /* x == x: not NaN */
        int ja = -1, jb = -1;
        /* in order of decreasing s: the hull only grows towards the viewers */
        if (sa >= sb) {
            if (oka) ja = far_query(fifo, fifo_j, hull, hull_j, &ins, &sp, &ka, nv, sa, ha - sa * sa * inv2r, min_dist,
                                    ina);
            if (okb) jb = far_query(fifo, fifo_j, hull, hull_j, &ins, &sp, &kb, nv, sb, hb - sb * sb * inv2r, min_dist,
                                    inb);
        } else {
            if (okb) jb = far_query(fifo, fifo_j, hull, hull_j, &ins, &sp, &kb, nv, sb, hb - sb * sb * inv2r, min_dist,
                                    inb);
            if (oka) ja = far_query(fifo, fifo_j, hull, hull_j, &ins, &sp, &ka, nv, sa, ha - sa * sa * inv2r, min_dist,
                                    ina);
        }
        if (ina) far_ja[(size_t)(ra - br0) * bnc + (ka_ - bc0)] = ja;
        if (inb) far_jb[(size_t)(rb - br0) * bnc + (kb_ - bc0)] = jb;
        /* this step's line point (horizon.py:line_points): the line runs between the two pixels, at f past a */
        const float f = frac[j];
        const float hp = f > 0.0f ? (va && vb ? (1.0f - f) * ha + f * hb : NAN) : (va ? ha : NAN);
        const float s = f > 0.0f ? (1.0f - f) * sa + f * sb : sa;
        if (hp == hp) {
            if (nv - ins == FAR_FIFO) { /* the oldest is due for every later query: into the hull now */
                hull_push_j(hull, hull_j, &sp, fifo[ins & FAR_FIFO_MASK], fifo_j[ins & FAR_FIFO_MASK]);
                ++ins;
            }
            fifo[nv & FAR_FIFO_MASK] = (float2)(s, hp - s * s * inv2r);
            fifo_j[nv & FAR_FIFO_MASK] = j;
            ++nv;
        }
    }
}

/* s of the fractional position (row, col) (numpy: horizon.py:near_reference, dist). */
ALWAYS_INLINE float metric_s(__global const float *dx, __global const float *ys, const int rows, const float cx,
                      const float row, const float col, const float de, const float dn)
{
    const int r0 = clamp((int)floor(row), 0, rows - 1);
    const int r1 = min(r0 + 1, rows - 1);
    const float f = row - (float)r0;
    return (col - cx) * mix(dx[r0], dx[r1], f) * de + mix(ys[r0], ys[r1], f) * dn;
}

/* The exact horizon of one raster row of pixels in one azimuth (numpy: horizon.py:exact_reference):
 * the near field over the pieces of each pixel's own ray (segs: NEAR_SEG records,
 * horizon.py:near_segments; the first starts at the pixel), raised by the far field that
 * horizon_exact sampled on its own ray (horizon.py:far_from_tangents). One work-item per row; the
 * pieces' cells sit at the same offsets from every pixel, so for one piece the row's pixels read two
 * contiguous runs of the raster: the inner loop over columns is a stream (vectorised on CPUs), without
 * clamps inside the columns where the piece stays in the raster. A piece whose cell leaves the raster
 * is skipped (a ray that leaves never comes back); a cell with a nodata corner gives NaN, which RAISE
 * drops. The inner loops call no OpenCL builtin (PoCL keeps them as calls, which stop LLVM's loop
 * vectoriser): plain compares and __builtin_sqrtf instead.
 *
 * Distances are counted in major steps u (d = u step): the largest n/d over the pieces is the largest
 * n/u divided by the pixel's step once, and each piece's candidates n/u are kept as fractions (the row
 * of the output holds the numerator of the running best, den its denominator), so a piece costs one
 * division (its roots) where n/d took five (numpy: horizon.py:segment_max, in metres). */
ALWAYS_INLINE void piece_raise(float *bn, float *bd, const float z00, const float z10, const float z01,
                               const float z11, const float pa, const float qa, const float pb, const float qb,
                               const float ua, const float ub, const float ml2, const float h0, const float kk,
                               const int first)
{
    /* the rise n(tau) = na + (nb - na) tau + cc tau (tau - 1) over the piece, its distance ua + (ub - ua) tau
     * steps; kk = inv2r step^2 turns the curvature drop inv2r d^2 into steps */
    const float a = z10 - z00, b = z01 - z00, t = z00 - z10 - z01 + z11;
    const float na = (z00 + a * pa + b * qa + t * pa * qa) - h0 - kk * ua * ua;
    const float nb = (z00 + a * pb + b * qb + t * pb * qb) - h0 - kk * ub * ub;
    const float dd = ub - ua;
    const float cc = t * ml2 - kk * dd * dd;
    /* the first piece starts at the pixel (ua = 0): its limit there is the surface's own slope (nb - cc)/ub;
     * branch-free (a branch stops the vectoriser), its other candidates dropped as NaN */
    RAISE(*bn, *bd, first ? MAXN(nb, nb - cc) : nb, ub);
    RAISE(*bn, *bd, first ? NAN : na, ua);
    /* an interior maximum needs a concave rise (cc < 0): then the roots of the derivative's quadratic
     * cc dd tau^2 + 2 cc ua tau + (ua (nb - na - cc) - dd na) = 0, clamped into the piece (a clamped root is
     * a point of the piece: its value never exceeds the true maximum) */
    const float q2 = cc * dd, q1 = 2.0f * cc * ua, q0 = ua * (nb - na - cc) - dd * na;
    const float disc = q1 * q1 - 4.0f * q2 * q0;
    const float sq = __builtin_sqrtf(disc > 0.0f ? disc : 0.0f); /* the intrinsic: vectorisable */
    const float i2 = 0.5f / q2;
    float t1 = (-q1 + sq) * i2, t2 = (-q1 - sq) * i2;
    t1 = t1 > 0.0f ? (t1 < 1.0f ? t1 : 1.0f) : 0.0f;
    t2 = t2 > 0.0f ? (t2 < 1.0f ? t2 : 1.0f) : 0.0f;
    const int inner = !first && cc < 0.0f && disc >= 0.0f;
    RAISE(*bn, *bd, inner ? na + (nb - na) * t1 + cc * t1 * (t1 - 1.0f) : NAN, ua + dd * t1);
    RAISE(*bn, *bd, inner ? na + (nb - na) * t2 + cc * t2 * (t2 - 1.0f) : NAN, ua + dd * t2);
}

/* The loop over a row's columns that samples each pixel's own ray at its far tangent steps (ja, jb; see
 * horizon_near) and writes the row's horizons: major axis MC (a literal), the pixel's major and minor
 * indices JP, IP. */
#define FAR_SAMPLES_LOOP(MC, JP, IP)                                                                            \
    _Pragma("clang loop vectorize(enable) vectorize_width(8)")                                              \
    for (int c = cb0; c <= cb1; ++c) {                                                                      \
        const int o = c - cb0;                                                                              \
        const float hc = hrow[c];                                                                           \
        const float nf = bden[o] > 0.0f ? best[o] / (bden[o] * ((float)c * st1 + st0)) : NO_SLOPE;          \
        const int pj = ioff[JP];                                                                            \
        const float fj = frac[JP];                                                                          \
        const float s0 = ((float)c - cx) * dx_r * de + y_r * dn;                                            \
        const int jn = fj <= 0.5f ? ja[o] : jb[o];                                                          \
        float bn = -1.0f, bd = 0.0f;                                                                        \
        ray_raise(&bn, &bd, height, dx, ys, ioff, frac, rows, cols, MC, IP, pj, fj, ja[o], s0, hc, de, dn,   \
                  inv2r);                                                                                   \
        ray_raise(&bn, &bd, height, dx, ys, ioff, frac, rows, cols, MC, IP, pj, fj, jb[o], s0, hc, de, dn,   \
                  inv2r);                                                                                   \
        ray_raise(&bn, &bd, height, dx, ys, ioff, frac, rows, cols, MC, IP, pj, fj, jn < 0 ? -1 : jn - 1, s0, \
                  hc, de, dn, inv2r);                                                                       \
        ray_raise(&bn, &bd, height, dx, ys, ioff, frac, rows, cols, MC, IP, pj, fj, jn < 0 ? -1 : jn + 1, s0, \
                  hc, de, dn, inv2r);                                                                       \
        const float b = MAXN(nf, bd > 0.0f ? bn / bd : NO_SLOPE);                                           \
        best[o] = hc != hc ? NAN : (b == NO_SLOPE ? 0.0f : b);                                              \
    }

__kernel void horizon_near(__global const float *restrict height, __global const float *restrict dx,
                           __global const float *restrict ys, __global const float *restrict frac,
                           __global const int *restrict ioff, __constant const float *segs, const int n_segs,
                           __global const int *restrict far_ja, __global const int *restrict far_jb,
                           __global float *restrict slopes,
                           __global float *restrict den, const int dir,
                           const int rows, const int cols, const int major_is_col, const float de, const float dn,
                           const float dr, const float dc, const float inv2r, const int br0, const int bnr,
                           const int bc0, const int bnc)
{
    const int g = get_global_id(0);
    if (g >= bnr) return;
    const int r = br0 + g; /* the receiver block's rows and columns (horizon_exact); the output is bnr x bnc,
                            * its rows indexed by the raster's column c less cb0 */
    const int cb0 = bc0, cb1 = bc0 + bnc - 1;
    /* the block's row g of the output, indexed by c - cb0 */
    __global float *best = slopes + (size_t)dir * (size_t)bnr * (size_t)bnc + (size_t)g * (size_t)bnc;
    __global const float *hrow = height + (size_t)r * (size_t)cols;
    const float cx = 0.5f * (float)(cols - 1);
    /* metres along the azimuth per major step of the ray, linear in the column (numpy:
     * horizon.py:near_step_m): s(r + dr, c + dc) - s(r, c), or the step behind at the far edge */
    const float rr = (float)r + dr;
    const int back = rr < -1e-4f || rr > (float)(rows - 1) + 1e-4f;
    const float sg_ = back ? -1.0f : 1.0f;
    const float r2 = (float)r + sg_ * dr;
    const int q0 = clamp((int)floor(r2), 0, rows - 1), q1 = min(q0 + 1, rows - 1);
    const float fq = r2 - (float)q0;
    const float dx2 = mix(dx[q0], dx[q1], fq), y2 = mix(ys[q0], ys[q1], fq);
    /* step(c) = sg * [((c + sg dc - cx) dx2 - (c - cx) dx[r]) de + (y2 - ys[r]) dn] = st0 + st1 c */
    const float st1 = sg_ * (dx2 - dx[r]) * de;
    const float st0 = sg_ * (((sg_ * dc - cx) * dx2 + cx * dx[r]) * de + (y2 - ys[r]) * dn);
    __global float *bden = den + (size_t)g * (size_t)bnc; /* the running best's denominators */
    for (int c = cb0; c <= cb1; ++c) {
        best[c - cb0] = -1.0f;
        bden[c - cb0] = 0.0f;
    }
    const float kk1 = inv2r * st1 * st1, kk0 = 2.0f * inv2r * st0 * st1, kkc = inv2r * st0 * st0; /* kk(c) */
    for (int k = 0; k < n_segs; ++k) {
        __constant const float *sg = segs + NEAR_SEG_STRIDE * k;
        const int dj = (int)sg[NEAR_SEG_DJ], di = (int)sg[NEAR_SEG_DI];
        const float pa = sg[NEAR_SEG_PA], qa = sg[NEAR_SEG_QA], pb = sg[NEAR_SEG_PB], qb = sg[NEAR_SEG_QB];
        const float ua = sg[NEAR_SEG_UA], ub = sg[NEAR_SEG_UB], ml2 = sg[NEAR_SEG_ML2];
        const int on_line = qa == 0.0f && qb == 0.0f, first = k == 0;
        /* the cell's rows (ra, rb) and its first column offset co, columns co and co + 1 */
        int ra, rb, co, c_lo, c_hi, cstep;
        if (major_is_col) { /* major = columns: cell at row r + di (minor), column c + dj (major) */
            ra = r + di; rb = ra + 1; co = dj;
            if (ra < 0 || ra > rows - 1 || (rb > rows - 1 && !on_line)) continue;
            rb = on_line ? ra : rb; /* a piece on the row line reads that row only */
            c_lo = max(cb0, -dj); c_hi = min(cb1, cols - 2 - dj); cstep = 1;
        } else { /* major = rows: cell at row r + dj, column c + di */
            ra = r + dj; rb = ra + 1; co = di;
            if (ra < 0 || rb > rows - 1) continue;
            c_lo = max(cb0, -di); c_hi = min(cb1, cols - 2 - di); cstep = 1;
            if (on_line) c_hi = min(cb1, cols - 1 - di);
        }
        __global const float *A = height + (size_t)ra * (size_t)cols + co;
        __global const float *B = height + (size_t)rb * (size_t)cols + co;
        if (major_is_col) {
            /* z00 = A[c], z10 = A[c+1] (next column = next major), z01 = B[c], z11 = B[c+1] */
            for (int c = c_lo; c <= c_hi; ++c) {
                float bn = best[c - cb0], bd = bden[c - cb0];
                const float fc = (float)c;
                piece_raise(&bn, &bd, A[c], A[c + 1], B[c], B[c + 1], pa, qa, pb, qb, ua, ub, ml2, hrow[c],
                            (kk1 * fc + kk0) * fc + kkc, first);
                best[c - cb0] = bn;
                bden[c - cb0] = bd;
            }
        } else if (on_line) {
            /* z00 = A[c], z10 = B[c] (next row = next major), z01 = z00, z11 = z10 (the piece stays on column c + di) */
            for (int c = c_lo; c <= c_hi; ++c) {
                float bn = best[c - cb0], bd = bden[c - cb0];
                const float fc = (float)c;
                piece_raise(&bn, &bd, A[c], B[c], A[c], B[c], pa, qa, pb, qb, ua, ub, ml2, hrow[c],
                            (kk1 * fc + kk0) * fc + kkc, first);
                best[c - cb0] = bn;
                bden[c - cb0] = bd;
            }
        } else {
            /* z00 = A[c], z10 = B[c], z01 = A[c+1] (next column = next minor), z11 = B[c+1] */
            for (int c = c_lo; c <= c_hi; ++c) {
                float bn = best[c - cb0], bd = bden[c - cb0];
                const float fc = (float)c;
                piece_raise(&bn, &bd, A[c], B[c], A[c + 1], B[c + 1], pa, qa, pb, qb, ua, ub, ml2, hrow[c],
                            (kk1 * fc + kk0) * fc + kkc, first);
                best[c - cb0] = bn;
                bden[c - cb0] = bd;
            }
        }
        (void)cstep;
    }
    /* the far field: the pixel's own ray at its two lines' tangent steps (horizon_exact), and beside the
     * nearer line's (a where the pixel's offset f from it is <= 1/2; numpy: horizon.py:far_from_tangents);
     * one loop per major axis, so that each samples with the axis a constant (vectorised with gathers,
     * which LLVM's cost model declines unless asked) */
    __global const int *ja = far_ja + (size_t)g * bnc, *jb = far_jb + (size_t)g * bnc;
    const float y_r = ys[r], dx_r = dx[r];
    if (major_is_col) {
        FAR_SAMPLES_LOOP(1, c, r)
    } else {
        FAR_SAMPLES_LOOP(0, r, c)
    }
}

/* Pixel horizons from the two lines around each pixel (the line march; numpy: horizon.py:gather_lines). */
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

/* SN08 multi-resolution march for one azimuth (numpy reference: multires.py:multires_reference).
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

/* SN08 marching along one sweep line (numpy reference: multires.py:multires_lines_reference).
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
    int nv = 0, ins = 0, sp = 0, kt = -1;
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
                kt = hull_tangent(hull, sp, s, hh, kt);
                const float2 v = hull[kt];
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
    if (t != t) return; /* nodata; plain compares below, no builtins (PoCL keeps them as calls) */
    const float hp = height[(size_t)R * cols + C];
    const int dirs = get_global_size(2);
    float best = t;
    for (int l = 0; l < n_levels; ++l) {
        __global const float *tb = table + 8 * l;
        const int off = (int)tb[0], n = (int)tb[1], m = (int)tb[2];
        const float qr = tb[3] * (float)r + tb[4], qc = tb[5] * (float)c + tb[6];
        /* the bilinear taps around (qr, qc), clamped into the level */
        const int ar = FLOOR_INT(qr), bc = FLOOR_INT(qc);
        const int a0 = ar < 0 ? 0 : (ar > n - 1 ? n - 1 : ar), b0 = bc < 0 ? 0 : (bc > m - 1 ? m - 1 : bc);
        const int a1 = a0 + 1 > n - 1 ? n - 1 : a0 + 1, b1 = b0 + 1 > m - 1 ? m - 1 : b0 + 1;
        const float gr = qr - (float)a0, gc = qc - (float)b0;
        const float fr = gr < 0.0f ? 0.0f : (gr > 1.0f ? 1.0f : gr), fc = gc < 0.0f ? 0.0f : (gc > 1.0f ? 1.0f : gc);
        __global const float *u = uw + off + (size_t)d * n * m;
        __global const float *w = u + (size_t)dirs * n * m;
        const int ia[4] = {a0 * m + b0, a0 * m + b1, a1 * m + b0, a1 * m + b1};
        const float k[4] = {(1.0f - fr) * (1.0f - fc), (1.0f - fr) * fc, fr * (1.0f - fc), fr * fc};
        float ks = 0.0f, su = 0.0f, sw = 0.0f;
        for (int i = 0; i < 4; ++i) {
            const float uu = u[ia[i]], ww = w[ia[i]];
            const int ok = uu == uu && ww == ww;
            ks += ok ? k[i] : 0.0f;
            su += ok ? k[i] * uu : 0.0f;
            sw += ok ? k[i] * ww : 0.0f;
        }
        const float v = (su - hp * sw) / ks;
        best = ks > 1e-9f && v > best ? v : best;
    }
    slopes[idx] = best;
}
