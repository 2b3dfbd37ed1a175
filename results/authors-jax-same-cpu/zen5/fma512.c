/* Per-vCPU speed probe: 10 independent AVX-512 FMA chains in registers for 4e8 iterations;
   prints this thread's GFLOP/s. Build: gcc -O3 -mavx512f -o fma512 fma512.c
   Run alone, or on both vCPUs at once: taskset -c 0 ./fma512 cpu0 & taskset -c 1 ./fma512 cpu1; wait */
#include <immintrin.h>
#include <stdio.h>
#include <time.h>
int main(int argc, char **argv) {
  __m512 b = _mm512_set1_ps(0.999999f), c = _mm512_set1_ps(1e-7f);
  __m512 a0 = _mm512_set1_ps(1), a1 = _mm512_set1_ps(2), a2 = _mm512_set1_ps(3), a3 = _mm512_set1_ps(4),
         a4 = _mm512_set1_ps(5), a5 = _mm512_set1_ps(6), a6 = _mm512_set1_ps(7), a7 = _mm512_set1_ps(8),
         a8 = _mm512_set1_ps(9), a9 = _mm512_set1_ps(10);
  struct timespec t0, t1;
  clock_gettime(CLOCK_MONOTONIC, &t0);
  const long n = 400000000;
  for (long k = 0; k < n; k++) {
    a0 = _mm512_fmadd_ps(a0, b, c); a1 = _mm512_fmadd_ps(a1, b, c); a2 = _mm512_fmadd_ps(a2, b, c);
    a3 = _mm512_fmadd_ps(a3, b, c); a4 = _mm512_fmadd_ps(a4, b, c); a5 = _mm512_fmadd_ps(a5, b, c);
    a6 = _mm512_fmadd_ps(a6, b, c); a7 = _mm512_fmadd_ps(a7, b, c); a8 = _mm512_fmadd_ps(a8, b, c);
    a9 = _mm512_fmadd_ps(a9, b, c);
  }
  clock_gettime(CLOCK_MONOTONIC, &t1);
  double s = (t1.tv_sec - t0.tv_sec) + 1e-9 * (t1.tv_nsec - t0.tv_nsec);
  __m512 sum = _mm512_add_ps(_mm512_add_ps(_mm512_add_ps(a0, a1), _mm512_add_ps(a2, a3)),
                             _mm512_add_ps(_mm512_add_ps(a4, a5), _mm512_add_ps(_mm512_add_ps(a6, a7), _mm512_add_ps(a8, a9))));
  float v[16];
  _mm512_storeu_ps(v, sum);
  printf("%s %.1f GFLOP/s (%.2f s) [%g]\n", argc > 1 ? argv[1] : "", n * 10 * 32 / s / 1e9, s, v[0]);
  return 0;
}
