// Hot loops compiled for today's CPUs without giving up older ones, and vectorised erf / exp.
#pragma once

#include <cstddef>

// GCC compiles a function marked SPLATRAY_SIMD_CLONES twice, for x86-64-v3 (AVX2, FMA) and for baseline x86-64,
// and picks the clone for the CPU at load time, so one wheel serves every machine.
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define SPLATRAY_SIMD_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define SPLATRAY_SIMD_CLONES
#endif
// For what a SPLATRAY_SIMD_CLONES function calls in its loops: called, not inlined, it would be compiled for
// baseline x86-64 alone.
#if defined(__GNUC__)
#define SPLATRAY_INLINE inline __attribute__((always_inline))
#else
#define SPLATRAY_INLINE inline
#endif

namespace splatray {

// erf, or exp, of each of `count` values, in place. With GCC on glibc >= 2.35 the loops call glibc's vector
// maths (libmvec: four doubles per AVX2 call, within 4 ulp, about six times faster than one by one);
// elsewhere they are the scalar functions.
void erf_each(double* values, size_t count);
void exp_each(double* values, size_t count);

}  // namespace splatray
