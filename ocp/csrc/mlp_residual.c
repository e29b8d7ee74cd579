/*
 * A learned residual (ocrl.models.MLPResidual) for every interval of the RTI at once: batched.
 *
 * The MLP r(z) = m_out + s_out * b * tanh(net((z - m_in) * s_in) / b) and its Jacobian dr/dz are
 * evaluated at the N nodes of the plan in one pass of dense matrix-matrix products over the batch
 * (the nodes are the contiguous dimension, padded to a multiple of NB): the forward pass layer by
 * layer, then the Jacobian by reverse mode, all n_out outputs at once (W_l^T G with N * n_out
 * columns). The weights are read from theta at every call (runtime data: a new theta is a new
 * parameter value, not a new build), laid out as MLPResidual.theta:
 *   [m_in, s_in, W_1, b_1, ..., W_L, b_L, m_out, s_out], W_l row-major (out, in).
 *
 * Compiled as its own translation unit (ocrl.ocp.kernel): -O3 -fno-trapping-math with the CPU's
 * AVX2/FMA where the builder found them; tanh is computed here (vtanh, vectorised), not by libm;
 * no -ffast-math (no flush-to-zero, IEEE semantics and NaN propagation kept).
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>


#define NB 8 /* the batch is padded to a multiple of NB (of the micro-kernel's 2 VL columns) */
#define MR 4 /* rows per micro-kernel call */

typedef struct mlp {
    int L, act, n_in, n_out, nz, N, Np, wmax;
    int *w, *idx;
    double bound;
    double *Zn, *Y, *c, *G, *G2, *Jz;
    double **A, **H, **D; /* per hidden layer: pre-activation, activation, derivative (w x Np) */
} mlp_t;

static void *xcalloc(size_t n) {
    void *p = calloc(1, n ? n : 1);
    if (!p) abort();
    return p;
}

/* C(M x n) = [bias] + sum_k A(i, k) B(k, :), A(i, k) = A[i * rs + k * cs], B and C row stride n
 * (a multiple of NB): register-blocked MR x NB tiles in GCC's vector types (4 doubles, AVX where
 * the build enables it, two SSE registers otherwise) */
#ifdef __AVX__
#define VL 4
#else
#define VL 2
#endif
typedef double v4d __attribute__((vector_size(8 * VL)));
typedef double v4du __attribute__((vector_size(8 * VL), aligned(8), may_alias)); /* unaligned access */

#define ld4(p) (*(const v4du *)(p))
#define st4(p, v) (*(v4du *)(p) = (v))
#define ZERO ((v4d){0})

static void gemm(int M, int n, int K, const double *A, int rs, int cs, const double *B, double *C,
                 const double *bias) {
    int i = 0;
    for (; i + MR <= M; i += MR) {
        const double *a0 = A + (size_t)i * rs;
        for (int j0 = 0; j0 < n; j0 += 2 * VL) {
            v4d c00, c01, c10, c11, c20, c21, c30, c31;
            c00 = c01 = ZERO + (bias ? bias[i] : 0.0);
            c10 = c11 = ZERO + (bias ? bias[i + 1] : 0.0);
            c20 = c21 = ZERO + (bias ? bias[i + 2] : 0.0);
            c30 = c31 = ZERO + (bias ? bias[i + 3] : 0.0);
            const double *b = B + j0;
            for (int k = 0; k < K; k++, b += n) {
                v4d b0 = ld4(b), b1 = ld4(b + VL);
                const double *ak = a0 + (size_t)k * cs;
                double x0 = ak[0], x1 = ak[rs], x2 = ak[2 * (size_t)rs], x3 = ak[3 * (size_t)rs];
                c00 += x0 * b0; c01 += x0 * b1;
                c10 += x1 * b0; c11 += x1 * b1;
                c20 += x2 * b0; c21 += x2 * b1;
                c30 += x3 * b0; c31 += x3 * b1;
            }
            double *c = C + (size_t)i * n + j0;
            st4(c, c00); st4(c + VL, c01);
            st4(c + n, c10); st4(c + n + VL, c11);
            st4(c + 2 * (size_t)n, c20); st4(c + 2 * (size_t)n + VL, c21);
            st4(c + 3 * (size_t)n, c30); st4(c + 3 * (size_t)n + VL, c31);
        }
    }
    for (; i < M; i++) {
        const double *a0 = A + (size_t)i * rs;
        for (int j0 = 0; j0 < n; j0 += 2 * VL) {
            v4d c0, c1;
            c0 = c1 = ZERO + (bias ? bias[i] : 0.0);
            const double *b = B + j0;
            for (int k = 0; k < K; k++, b += n) {
                double x = a0[(size_t)k * cs];
                c0 += x * ld4(b); c1 += x * ld4(b + VL);
            }
            st4(C + (size_t)i * n + j0, c0); st4(C + (size_t)i * n + j0 + VL, c1);
        }
    }
}

/* tanh of n values without libm, in plain arithmetic that the compiler vectorises:
 * tanh|x| = -(e - 1) / (2 + (e - 1)), e = exp(-2 min(|x|, 20)) by Cody-Waite reduction (2^k exactly,
 * from the bits of a rounded double) and a degree-13 Taylor polynomial of exp(r) - 1 on
 * |r| <= ln2 / 2 (so that small |x| keep their relative accuracy); the sign restored. Needs
 * -fno-trapping-math to vectorise the clamp (NaN propagates; tanh 20 = 1 in double). */
static void vtanh(int n, const double *x, double *y) {
    const double log2e = 1.4426950408889634, ln2hi = 6.93147180369123816490e-01,
                 ln2lo = 1.90821492927058770002e-10, magic = 6755399441055744.0; /* 1.5 * 2^52 */
    int64_t mbits;
    memcpy(&mbits, &magic, sizeof mbits);
    for (int i = 0; i < n; i++) {
        double t = fabs(x[i]);
        t = t > 20.0 ? 20.0 : t; /* a NaN stays NaN */
        double a = -2.0 * t;
        double kd = a * log2e + magic; /* k = round(a / ln2) in the low bits */
        double k = kd - magic;
        double r = (a - k * ln2hi) - k * ln2lo;
        double p = 1.0 / 6227020800.0;
        p = p * r + 1.0 / 479001600.0;
        p = p * r + 1.0 / 39916800.0;
        p = p * r + 1.0 / 3628800.0;
        p = p * r + 1.0 / 362880.0;
        p = p * r + 1.0 / 40320.0;
        p = p * r + 1.0 / 5040.0;
        p = p * r + 1.0 / 720.0;
        p = p * r + 1.0 / 120.0;
        p = p * r + 1.0 / 24.0;
        p = p * r + 1.0 / 6.0;
        p = p * r + 0.5;
        p = p * r + 1.0;
        p = p * r; /* exp(r) - 1 */
        int64_t kb;
        memcpy(&kb, &kd, sizeof kb);
        kb = (kb - mbits + 1023) << 52; /* 2^k, k in [-58, 0] */
        double scale;
        memcpy(&scale, &kb, sizeof scale);
        double em1 = p * scale + (scale - 1.0); /* e - 1, accurate for small |x| (k = 0) */
        y[i] = copysign(-em1 / (2.0 + em1), x[i]);
    }
}

/* activation (0 tanh, 1 softplus as torch.nn.Softplus: linear above 20) and its derivative */
static void activate(int act, int n, const double *a, double *h, double *d) {
    if (act == 0) {
        vtanh(n, a, h);
        for (int i = 0; i < n; i++) d[i] = 1.0 - h[i] * h[i];
    } else {
        for (int i = 0; i < n; i++) {
            double e = exp(fmin(a[i], 20.0));
            h[i] = a[i] > 20.0 ? a[i] : log1p(e);
            d[i] = a[i] > 20.0 ? 1.0 : e / (1.0 + e);
        }
    }
}

/* widths[0..L]: n_in, hidden..., n_out; idx: the inputs' indices into a node's [x, u] (stride nz) */
mlp_t *ocrl_mlp_create(int L, const int *widths, int act, double bound, int N, int nz, const int *idx) {
    if (L < 1 || L > 64) return NULL;
    mlp_t *m = xcalloc(sizeof(mlp_t));
    m->L = L; m->act = act; m->bound = bound; m->N = N; m->nz = nz;
    m->Np = (N + NB - 1) / NB * NB;
    m->w = xcalloc(sizeof(int) * (L + 1));
    memcpy(m->w, widths, sizeof(int) * (L + 1));
    m->n_in = widths[0]; m->n_out = widths[L];
    m->idx = xcalloc(sizeof(int) * m->n_in);
    memcpy(m->idx, idx, sizeof(int) * m->n_in);
    int wmax = 0;
    for (int l = 0; l <= L; l++) wmax = widths[l] > wmax ? widths[l] : wmax;
    m->wmax = wmax;
    size_t Np = m->Np, cols = (size_t)m->n_out * Np;
    m->Zn = xcalloc(sizeof(double) * m->n_in * Np);
    m->Y = xcalloc(sizeof(double) * m->n_out * Np);
    m->c = xcalloc(sizeof(double) * m->n_out * Np);
    m->G = xcalloc(sizeof(double) * wmax * cols);
    m->G2 = xcalloc(sizeof(double) * wmax * cols);
    m->Jz = xcalloc(sizeof(double) * m->n_in * cols);
    m->A = xcalloc(sizeof(double *) * (L + 1));
    m->H = xcalloc(sizeof(double *) * (L + 1));
    m->D = xcalloc(sizeof(double *) * (L + 1));
    for (int l = 0; l + 1 < L; l++) {
        m->A[l] = xcalloc(sizeof(double) * widths[l + 1] * Np);
        m->H[l] = xcalloc(sizeof(double) * widths[l + 1] * Np);
        m->D[l] = xcalloc(sizeof(double) * widths[l + 1] * Np);
    }
    return m;
}

void ocrl_mlp_free(mlp_t *m) {
    if (!m) return;
    for (int l = 0; l + 1 < m->L; l++) { free(m->A[l]); free(m->H[l]); free(m->D[l]); }
    free(m->A); free(m->H); free(m->D);
    free(m->Zn); free(m->Y); free(m->c); free(m->G); free(m->G2); free(m->Jz); free(m->w); free(m->idx);
    free(m);
}

/* The residual at nodes n = 0..N-1 of the packed plan wz (node n's [x, u] at wz + n * nz):
 * R (n_out x N, column-major) and J = dr/dz (n_out x n_in per node, column-major, node after node). */
void ocrl_mlp_eval(mlp_t *m, const double *theta, const double *wz, double *R, double *J) {
    const int L = m->L, N = m->N, Np = m->Np, n_in = m->n_in, n_out = m->n_out;
    const int *w = m->w;
    const double *m_in = theta, *s_in = theta + n_in;
    const double *Wl[64], *bl[64];
    const double *t = theta + 2 * n_in;
    for (int l = 0; l < L; l++) {
        Wl[l] = t; t += (size_t)w[l + 1] * w[l];
        bl[l] = t; t += w[l + 1];
    }
    const double *m_out = t, *s_out = t + n_out;
    /* normalised inputs (padding columns stay 0) */
    for (int k = 0; k < n_in; k++) {
        double *zk = m->Zn + (size_t)k * Np;
        for (int n = 0; n < N; n++) zk[n] = (wz[(size_t)n * m->nz + m->idx[k]] - m_in[k]) * s_in[k];
    }
    /* forward */
    const double *in = m->Zn;
    for (int l = 0; l < L; l++) {
        double *out = l + 1 < L ? m->A[l] : m->Y;
        gemm(w[l + 1], Np, w[l], Wl[l], w[l], 1, in, out, bl[l]);
        if (l + 1 < L) {
            activate(m->act, w[l + 1] * Np, m->A[l], m->H[l], m->D[l]);
            in = m->H[l];
        }
    }
    const double b = m->bound;
    for (int o = 0; o < n_out; o++) {
        double *y = m->Y + (size_t)o * Np, *c = m->c + (size_t)o * Np;
        for (int n = 0; n < Np; n++) y[n] = y[n] / b;
        vtanh(Np, y, y);
        for (int n = 0; n < Np; n++) c[n] = s_out[o] * (1.0 - y[n] * y[n]);
        for (int n = 0; n < N; n++) R[o + (size_t)n * n_out] = m_out[o] + s_out[o] * b * y[n];
    }
    /* reverse mode, all outputs at once: the columns are (output o, node n) -> o * Np + n */
    const size_t cols = (size_t)n_out * Np;
    if (L == 1) {
        for (int o = 0; o < n_out; o++)
            for (int k = 0; k < n_in; k++) {
                double wk = Wl[0][(size_t)o * n_in + k] * s_in[k];
                const double *c = m->c + (size_t)o * Np;
                for (int n = 0; n < N; n++) J[o + (size_t)k * n_out + (size_t)n * n_out * n_in] = wk * c[n];
            }
        return;
    }
    /* the last hidden layer's adjoint: G(j, (o, n)) = W_L(o, j) c(o, n) act'(j, n) */
    int wl = w[L - 1];
    double *G = m->G, *G2 = m->G2;
    for (int j = 0; j < wl; j++) {
        const double *d = m->D[L - 2] + (size_t)j * Np;
        for (int o = 0; o < n_out; o++) {
            double wo = Wl[L - 1][(size_t)o * wl + j];
            const double *c = m->c + (size_t)o * Np;
            double *g = G + (size_t)j * cols + (size_t)o * Np;
            for (int n = 0; n < Np; n++) g[n] = wo * c[n] * d[n];
        }
    }
    for (int l = L - 2; l >= 1; l--) {
        /* G2 = W_l^T G (w[l] x cols), times act' of layer l-1 */
        gemm(w[l], (int)cols, w[l + 1], Wl[l], 1, w[l], G, G2, NULL);
        for (int j = 0; j < w[l]; j++) {
            const double *d = m->D[l - 1] + (size_t)j * Np;
            for (int o = 0; o < n_out; o++) {
                double *g = G2 + (size_t)j * cols + (size_t)o * Np;
                for (int n = 0; n < Np; n++) g[n] *= d[n];
            }
        }
        double *tmp = G; G = G2; G2 = tmp;
    }
    /* dr/dz = (W_1^T G) * s_in */
    gemm(n_in, (int)cols, w[1], Wl[0], 1, n_in, G, m->Jz, NULL);
    for (int k = 0; k < n_in; k++)
        for (int o = 0; o < n_out; o++) {
            const double *jz = m->Jz + (size_t)k * cols + (size_t)o * Np;
            for (int n = 0; n < N; n++) J[o + (size_t)k * n_out + (size_t)n * n_out * n_in] = jz[n] * s_in[k];
        }
}
