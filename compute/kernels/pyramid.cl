/* One pyramid reduction, level L -> L+1, within one flat buffer; numpy reference:
 * compute/pyramid.py:build_reference. kind: PYRAMID_KIND_MAX, _MEAN or _BLEND (w max + (1-w) mean),
 * compute/layouts.py:PyramidKind. */
#include "layouts.h"

__kernel void reduce_level(__global float *pyr, const int src_off, const int src_rows, const int src_cols,
                           const int dst_off, const int dst_rows, const int dst_cols,
                           const int kind, const float weight)
{
    const int c = get_global_id(0), r = get_global_id(1);
    if (c >= dst_cols || r >= dst_rows) return;
    float mx = -INFINITY, sum = 0.0f;
    int n = 0;
    for (int dr = 0; dr < 2; ++dr)
        for (int dc = 0; dc < 2; ++dc) {
            const int rr = 2 * r + dr, cc = 2 * c + dc;
            if (rr >= src_rows || cc >= src_cols) continue;
            const float v = pyr[src_off + rr * src_cols + cc];
            if (isnan(v)) continue;
            mx = fmax(mx, v);
            sum += v;
            ++n;
        }
    float out = NAN;
    if (n > 0) {
        const float mean = sum / (float)n;
        out = kind == PYRAMID_KIND_MAX ? mx : (kind == PYRAMID_KIND_MEAN ? mean : weight * mx + (1.0f - weight) * mean);
    }
    pyr[dst_off + r * dst_cols + c] = out;
}
