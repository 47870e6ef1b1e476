/* cpu.h: CPU feature tests that GCC and clang both compile.
 *
 * __builtin_cpu_supports knows "f16c" in GCC but not in clang 14 (Debian
 * 12's), so the F16C bit is read from CPUID leaf 1 (ECX bit 29) directly.
 * F16C instructions are VEX-encoded: callers also need the OS to save the
 * AVX state, which __builtin_cpu_supports ("avx") checks in both.
 */
#ifndef FACTURE_CPU_H
#define FACTURE_CPU_H

#include <stdbool.h>

#if defined(__x86_64__) || defined(__i386__)
#include <cpuid.h>

static inline bool
fct_cpu_has_f16c (void)
{
  unsigned a, b, c, d;
  return __get_cpuid (1, &a, &b, &c, &d) && (c & (1u << 29)) != 0
         && __builtin_cpu_supports ("avx");
}
#else
static inline bool
fct_cpu_has_f16c (void)
{
  return false;
}
#endif

#endif
