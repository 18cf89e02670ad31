// Two pieces of work on two OpenMP threads (src/two_cores.rs): a parallel region of the
// intra-op team (two threads; without a num_threads clause, as ATen's own regions, pytorch
// #32008), the calling thread running the first piece and the other thread the second. Each
// thread first sets its own nthreads ICV to 1, so that inside the region ATen, oneDNN and MKL
// plan for one thread as well as run on one (oneDNN's weight gradients planned for two threads
// and run by one sum a partial buffer nobody wrote). at::get_num_threads() before it does
// ATen's lazy per-thread initialisation, which would otherwise reset the ICV on the thread's
// first ATen op. With one thread granted the calling thread runs both pieces, in order.

#include <omp.h>

extern "C" void mawm_two_cores(void (*run_first)(void*), void* first,
                               void (*run_second)(void*), void* second) {
#pragma omp parallel
  {
    (void)at::get_num_threads();
    omp_set_num_threads(1);
    const int n = omp_get_num_threads(), id = omp_get_thread_num();
    if (n < 2) {
      run_first(first);
      run_second(second);
    } else if (id == 0) {
      run_first(first);
    } else if (id == 1) {
      run_second(second);
    }
  }
}
