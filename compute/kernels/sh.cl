/* Batched SH algebra over (n, 16) float buffers; numpy references in compute/sh.py and
 * compute/exp.py. One work-item per vector. */
#include "sh_exp.h"

inline void sh_load(__global const float *src, size_t row, float *v)
{
    __global const float *p = src + row * SH_N;
    for (int i = 0; i < SH_N; ++i) v[i] = p[i];
}

inline void sh_store(__global float *dst, size_t row, const float *v)
{
    __global float *p = dst + row * SH_N;
    for (int i = 0; i < SH_N; ++i) p[i] = v[i];
}

__kernel void sh_product_batch(__global const float *a, __global const float *b,
                               __global float *out, const uint n)
{
    const size_t gid = get_global_id(0);
    if (gid >= n) return;
    float va[SH_N], vb[SH_N], vo[SH_N];
    sh_load(a, gid, va);
    sh_load(b, gid, vb);
    sh_product(va, vb, vo);
    sh_store(out, gid, vo);
}

__kernel void sh_square_batch(__global const float *a, __global float *out, const uint n)
{
    const size_t gid = get_global_id(0);
    if (gid >= n) return;
    float va[SH_N], vo[SH_N];
    sh_load(a, gid, va);
    sh_square(va, vo);
    sh_store(out, gid, vo);
}

__kernel void sh_exp_batch(__global const float *f, __global float *out, const uint n,
                           const float threshold, const int max_k, const int method)
{
    const size_t gid = get_global_id(0);
    if (gid >= n) return;
    float v[SH_N];
    sh_load(f, gid, v);
    sh_exp_vec(v, threshold, max_k, method);
    sh_store(out, gid, v);
}
