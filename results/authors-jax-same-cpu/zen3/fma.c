/* Per-vCPU speed probe: 10 independent FMA chains in registers for 4e8 iterations; prints
   this thread's GFLOP/s. AVX2 (zen3/): gcc -O3 -mavx2 -mfma -o fma fma.c
   AVX-512 (zen5/): gcc -O3 -mavx512f -o fma512 fma.c
   Run alone, or on both vCPUs at once: taskset -c 0 ./fma cpu0 & taskset -c 1 ./fma cpu1; wait */
#include <immintrin.h>
#include <stdio.h>
#include <time.h>
#ifdef __AVX512F__
#define VEC __m512
#define SET1 _mm512_set1_ps
#define FMADD _mm512_fmadd_ps
#define ADD _mm512_add_ps
#define STOREU _mm512_storeu_ps
#define LANES 16
#else
#define VEC __m256
#define SET1 _mm256_set1_ps
#define FMADD _mm256_fmadd_ps
#define ADD _mm256_add_ps
#define STOREU _mm256_storeu_ps
#define LANES 8
#endif
int main(int argc, char **argv) {
  VEC b = SET1(0.999999f), c = SET1(1e-7f);
  VEC a0 = SET1(1), a1 = SET1(2), a2 = SET1(3), a3 = SET1(4), a4 = SET1(5), a5 = SET1(6),
      a6 = SET1(7), a7 = SET1(8), a8 = SET1(9), a9 = SET1(10);
  struct timespec t0, t1;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  const long n = 400000000;
  for (long k = 0; k < n; k++) {
    a0 = FMADD(a0, b, c); a1 = FMADD(a1, b, c); a2 = FMADD(a2, b, c); a3 = FMADD(a3, b, c);
    a4 = FMADD(a4, b, c); a5 = FMADD(a5, b, c); a6 = FMADD(a6, b, c); a7 = FMADD(a7, b, c);
    a8 = FMADD(a8, b, c); a9 = FMADD(a9, b, c);
  }
  clock_gettime(CLOCK_MONOTONIC, &t1);
  double s = (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec);
  VEC sum = ADD(ADD(ADD(a0, a1), ADD(a2, a3)), ADD(ADD(a4, a5), ADD(ADD(a6, a7), ADD(a8, a9))));
  float v[LANES];
  STOREU(v, sum);
  printf("%s %.1f GFLOP/s (%.2f s) [%g]\n", argc > 1 ? argv[1] : "", n * 10 * 2.0 * LANES / s / 1e9, s, v[0]);
  return 0;
}
