/* Hand-written batch evaluator linked beside the generated CasADi code (not generated).
 *
 * A plan describes one call of a CasADi-generated function over a batch: input i starts at
 * in[i] and advances in_stride[i] doubles per batch element (0: shared by all elements);
 * outputs likewise. The Python loader fills a plan once per function for single calls, so a
 * call crosses into C once with two arguments.
 */
#include <math.h>

typedef long long int biped_int;
typedef int (*biped_fn)(const double** arg, double** res, biped_int* iw, double* w, int mem);

#define BIPED_MAX_IN 8
#define BIPED_MAX_OUT 4

typedef struct {
    biped_fn f;
    int n_in;
    int n_out;
    const double* in[BIPED_MAX_IN];
    long long in_size[BIPED_MAX_IN];
    long long in_stride[BIPED_MAX_IN];
    double* out[BIPED_MAX_OUT];
    long long out_stride[BIPED_MAX_OUT];
    biped_int* iw;
    double* w;
    const double** arg;
    double** res;
} biped_plan;

/* Returns 0 on success; -(i+1) when input i holds a NaN or infinity (checked first, nothing
 * evaluated); k+1 when the function reported failure on batch element k. */
long long biped_run(biped_plan* plan, long long n, int check) {
    int i;
    long long k, j;
    if (check) {
        for (i = 0; i < plan->n_in; ++i) {
            long long count = plan->in_stride[i] ? n * plan->in_stride[i] : plan->in_size[i];
            const double* v = plan->in[i];
            for (j = 0; j < count; ++j) {
                if (!isfinite(v[j])) return -(long long)(i + 1);
            }
        }
    }
    for (k = 0; k < n; ++k) {
        for (i = 0; i < plan->n_in; ++i) plan->arg[i] = plan->in[i] + k * plan->in_stride[i];
        for (i = 0; i < plan->n_out; ++i) plan->res[i] = plan->out[i] + k * plan->out_stride[i];
        if (plan->f(plan->arg, plan->res, plan->iw, plan->w, 0)) return k + 1;
    }
    return 0;
}
