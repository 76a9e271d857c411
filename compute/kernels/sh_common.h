/* Shared SH definitions for every terrashade kernel (conventions: compute/README.md).
 * Real orthonormal SH of order 4 (l = 0..3), no Condon-Shortley phase, index l(l+1)+m,
 * theta from +z (up), phi from +x (east) towards +y (north). Kernels compute in float. */
#ifndef TERRASHADE_SH_COMMON_H
#define TERRASHADE_SH_COMMON_H

#define SH_ORDER 4
#define SH_N 16
#define SH_SQRT_4PI 3.5449077018110318f
#define SH_INV_SQRT_4PI 0.28209479177387814f
#define SH_PI 3.14159265358979323846f

inline int sh_index(int l, int m) { return l * (l + 1) + m; }

/* y[0..15] = basis at the unit vector (x, y, z) */
inline void sh_eval_basis(float x, float y, float z, float *o)
{
    o[0] = 0.28209479177387814f;
    o[1] = 0.4886025119029199f * y;
    o[2] = 0.4886025119029199f * z;
    o[3] = 0.4886025119029199f * x;
    o[4] = 1.0925484305920792f * x * y;
    o[5] = 1.0925484305920792f * y * z;
    o[6] = 0.31539156525252005f * (3.0f * z * z - 1.0f);
    o[7] = 1.0925484305920792f * x * z;
    o[8] = 0.5462742152960396f * (x * x - y * y);
    o[9] = 0.5900435899266435f * y * (3.0f * x * x - y * y);
    o[10] = 2.890611442640554f * x * y * z;
    o[11] = 0.4570457994644658f * y * (5.0f * z * z - 1.0f);
    o[12] = 0.3731763325901154f * z * (5.0f * z * z - 3.0f);
    o[13] = 0.4570457994644658f * x * (5.0f * z * z - 1.0f);
    o[14] = 1.445305721320277f * z * (x * x - y * y);
    o[15] = 0.5900435899266435f * x * (x * x - 3.0f * y * y);
}

/* o += rotation of the ZH 4-vector z (about +z) to the unit axis (x, y, z): SLS05,
 * f_lm = sqrt(4 pi / (2l+1)) z_l y_lm(axis). */
inline void sh_add_rotated_zh(const float *zh, float x, float y, float z, float *o)
{
    float b[SH_N];
    sh_eval_basis(x, y, z, b);
    const float z0 = 3.5449077018110318f * zh[0];
    const float z1 = 2.0466534158929770f * zh[1];
    const float z2 = 1.5853309190424045f * zh[2];
    const float z3 = 1.3398491713011126f * zh[3];
    o[0] += z0 * b[0];
    for (int i = 1; i < 4; ++i) o[i] += z1 * b[i];
    for (int i = 4; i < 9; ++i) o[i] += z2 * b[i];
    for (int i = 9; i < 16; ++i) o[i] += z3 * b[i];
}

#include "sh_tensor.h"

#endif
