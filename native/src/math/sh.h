// Real spherical harmonics of degree 0-3 with the basis and signs of the 3DGS reference implementation.
#pragma once

#include "math/vec.h"

namespace splatray {

constexpr float kShC0 = 0.28209479177387814f;
constexpr float kShC1 = 0.4886025119029199f;
constexpr float kShC2[5] = {1.0925484305920792f, -1.0925484305920792f, 0.31539156525252005f,
                            -1.0925484305920792f, 0.5462742152960396f};
constexpr float kShC3[7] = {-0.5900435899266435f, 2.890611442640554f, -0.4570457994644658f, 0.3731763325901154f,
                            -0.4570457994644658f, 1.445305721320277f, -0.5900435899266435f};

// Fills basis[0 .. (degree+1)^2) for the unit direction d.
inline void sh_basis(int degree, Vec3 d, float* basis) {
    basis[0] = kShC0;
    if (degree < 1) return;
    const float x = d.x, y = d.y, z = d.z;
    basis[1] = -kShC1 * y;
    basis[2] = kShC1 * z;
    basis[3] = -kShC1 * x;
    if (degree < 2) return;
    const float xx = x * x, yy = y * y, zz = z * z, xy = x * y, yz = y * z, xz = x * z;
    basis[4] = kShC2[0] * xy;
    basis[5] = kShC2[1] * yz;
    basis[6] = kShC2[2] * (2 * zz - xx - yy);
    basis[7] = kShC2[3] * xz;
    basis[8] = kShC2[4] * (xx - yy);
    if (degree < 3) return;
    basis[9] = kShC3[0] * y * (3 * xx - yy);
    basis[10] = kShC3[1] * xy * z;
    basis[11] = kShC3[2] * y * (4 * zz - xx - yy);
    basis[12] = kShC3[3] * z * (2 * zz - 3 * xx - 3 * yy);
    basis[13] = kShC3[4] * x * (4 * zz - xx - yy);
    basis[14] = kShC3[5] * z * (xx - yy);
    basis[15] = kShC3[6] * x * (xx - 3 * yy);
}

// Colour max(0, 0.5 + sum_k c_k Y_k(d)) of coefficients laid out (K, 3).
// The same colour from the basis of its direction (sh_basis), for many Gaussians seen along one direction.
inline Vec3 sh_color_from_basis(int degree, const float* coefficients, const float* basis) {
    const int count = (degree + 1) * (degree + 1);
    Vec3 c(0.5f, 0.5f, 0.5f);
    for (int k = 0; k < count; ++k) c += Vec3(coefficients + 3 * k) * basis[k];
    return max(c, 0.0f);
}

inline Vec3 sh_color(int degree, const float* coefficients, Vec3 d) {
    float basis[16];
    sh_basis(degree, d, basis);
    return sh_color_from_basis(degree, coefficients, basis);
}

}  // namespace splatray
