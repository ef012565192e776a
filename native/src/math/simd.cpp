#include "math/simd.h"

#include <cmath>

// glibc's <math.h> declares the vector variants only under -ffast-math, which would also break the NaN tests
// the tracer relies on: declaring them here gives the vectoriser libmvec and nothing else.
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && defined(__GLIBC__) && \
    __GLIBC_PREREQ(2, 35)
extern "C" {
double erf(double) noexcept __attribute__((simd("notinbranch")));
double exp(double) noexcept __attribute__((simd("notinbranch")));
}
#endif

namespace splatray {

SPLATRAY_SIMD_CLONES void erf_each(double* values, size_t count) {
    for (size_t i = 0; i < count; ++i) values[i] = std::erf(values[i]);
}

SPLATRAY_SIMD_CLONES void exp_each(double* values, size_t count) {
    for (size_t i = 0; i < count; ++i) values[i] = std::exp(values[i]);
}

}  // namespace splatray
