/* Compiled loops of the navigation model: pre-integration of an epoch's samples and the
 * model's per-state operations (propagation, retraction, difference, manifold mean, the EKF's
 * transition and noise factor, the second-order moments) on batches of states.
 *
 * Each function is the scalar form of an equation documented in sinsd/models/kernels.py and
 * where it is used (sinsd.models.preintegration, sinsd.models.nav, sinsd.filters.ekf_nav).
 * Arrays come from numpy as C-contiguous float64 buffers; outputs are preallocated by the
 * Python wrappers. A batch row is computed by the same code as a single state, so a state
 * gives the same bits alone or in a batch. Plain C99, no allocation beyond the work arrays of
 * the pre-integration, no global state; the GIL is released while a kernel runs.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <string.h>

/* ------------------------------------------------------------------ buffers */

typedef struct {
    Py_buffer view[24];
    int n;
} Bufs;

static void release(Bufs *b) {
    for (int i = 0; i < b->n; i++) PyBuffer_Release(&b->view[i]);
    b->n = 0;
}

/* A float64 C-contiguous buffer of exactly `len` elements (writable if asked). */
static double *dbuf(Bufs *b, PyObject *o, Py_ssize_t len, int writable, const char *name) {
    Py_buffer *v = &b->view[b->n];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(o, v, flags) != 0) return NULL;
    b->n++;
    if (v->format == NULL || strcmp(v->format, "d") != 0 || v->itemsize != 8) {
        PyErr_Format(PyExc_TypeError, "%s: expected a float64 array", name);
        return NULL;
    }
    if (v->len != len * 8) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd elements, got %zd", name, len,
                     v->len / 8);
        return NULL;
    }
    return (double *)v->buf;
}

/* ------------------------------------------------------------------ small helpers */

static inline void qmul(const double *p, const double *q, double *o) {
    double o0 = p[0] * q[0] - p[1] * q[1] - p[2] * q[2] - p[3] * q[3];
    double o1 = p[0] * q[1] + p[1] * q[0] + p[2] * q[3] - p[3] * q[2];
    double o2 = p[0] * q[2] - p[1] * q[3] + p[2] * q[0] + p[3] * q[1];
    double o3 = p[0] * q[3] + p[1] * q[2] - p[2] * q[1] + p[3] * q[0];
    o[0] = o0; o[1] = o1; o[2] = o2; o[3] = o3;
}

/* [cos(θ/2), sin(θ/2) φ/θ]; sin(θ/2)/θ = ½ − θ²/48 below θ = 1e-6. */
static inline void qexp(double x, double y, double z, double *q) {
    double th2 = x * x + y * y + z * z, th = sqrt(th2);
    double k = th < 1e-6 ? 0.5 - th2 / 48.0 : sin(0.5 * th) / th;
    q[0] = cos(0.5 * th); q[1] = k * x; q[2] = k * y; q[3] = k * z;
}

/* R ← C(q), row-major (body → NED). */
static inline void dcm(const double *q, double *R) {
    double q0 = q[0], q1 = q[1], q2 = q[2], q3 = q[3];
    R[0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3;
    R[1] = 2.0 * (q1 * q2 - q0 * q3);
    R[2] = 2.0 * (q1 * q3 + q0 * q2);
    R[3] = 2.0 * (q1 * q2 + q0 * q3);
    R[4] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3;
    R[5] = 2.0 * (q2 * q3 - q0 * q1);
    R[6] = 2.0 * (q1 * q3 - q0 * q2);
    R[7] = 2.0 * (q2 * q3 + q0 * q1);
    R[8] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3;
}

/* Rotation vector of a unit quaternion, shortest rotation: 2 atan2(s, |q₀|) q_v/s · sign(q₀),
 * s = |q_v| (2 q_v below s = 1e-12). */
static inline void rotvec(const double *q, double *f) {
    double s = sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    double k = s > 1e-12 ? 2.0 * atan2(s, fabs(q[0])) / s : 2.0;
    if (q[0] < 0.0) k = -k;
    f[0] = k * q[1]; f[1] = k * q[2]; f[2] = k * q[3];
}

/* (β, γ) of J_l(φ) = I + β [φ×] + γ [φ×]²: (1 − cos θ)/θ², (θ − sin θ)/θ³, series below
 * θ² = 1e-10. */
static inline void jl_coef(double th2, double *b, double *c) {
    if (th2 < 1e-10) {
        *b = 0.5 - th2 / 24.0; *c = 1.0 / 6.0 - th2 / 120.0;
    } else {
        double th = sqrt(th2);
        *b = (1.0 - cos(th)) / th2; *c = (th - sin(th)) / (th * th2);
    }
}

/* c of J_l(φ)⁻¹ = I − ½ [φ×] + c [φ×]²: 1/θ² − cot(θ/2)/(2θ), series below θ² = 1e-8. */
static inline double jl_inv_coef(double th2) {
    if (th2 < 1e-8) return 1.0 / 12.0 + th2 / 720.0;
    double th = sqrt(th2);
    return 1.0 / th2 - cos(0.5 * th) / (2.0 * th * sin(0.5 * th));
}

static inline void cross(const double *a, const double *b, double *o) {
    double o0 = a[1] * b[2] - a[2] * b[1];
    double o1 = a[2] * b[0] - a[0] * b[2];
    double o2 = a[0] * b[1] - a[1] * b[0];
    o[0] = o0; o[1] = o1; o[2] = o2;
}

static inline void matvec3(const double *R, const double *v, double *o) {
    double o0 = R[0] * v[0] + R[1] * v[1] + R[2] * v[2];
    double o1 = R[3] * v[0] + R[4] * v[1] + R[5] * v[2];
    double o2 = R[6] * v[0] + R[7] * v[1] + R[8] * v[2];
    o[0] = o0; o[1] = o1; o[2] = o2;
}

static inline void skew(const double *v, double *S) {
    S[0] = 0.0;   S[1] = -v[2]; S[2] = v[1];
    S[3] = v[2];  S[4] = 0.0;   S[5] = -v[0];
    S[6] = -v[1]; S[7] = v[0];  S[8] = 0.0;
}

/* C (n × p) = A (n × m) B (m × p), row-major. */
static void mm(const double *A, const double *B, double *C, int n, int m, int p) {
    for (int i = 0; i < n * p; i++) C[i] = 0.0;
    for (int i = 0; i < n; i++)
        for (int k = 0; k < m; k++) {
            double a = A[i * m + k];
            for (int j = 0; j < p; j++) C[i * p + j] += a * B[k * p + j];
        }
}

/* ------------------------------------------------------------------ pre-integration */

/* See sinsd.models.preintegration: two passes over the K intervals. The first integrates
 * R_k, V_k, P_k and the moments Δm, Δn; the second, which needs the end values Δv, Δp, R_K,
 * accumulates the gyro noise map B_g = [R_Kᵀ Γ; −[(Δv − V_{k+1})×] Γ; −[lever×] Γ]
 * (Γ_k = R_{k+1} J_r(θ_k)) and the accelerometer's B_a = [R_k; wpa R_k] into Σ, and the
 * sensor-error Jacobians Σ_k M_k diag(d_k). */
static int preint_core(int K, const double *tt, const double *gyro, const double *accel,
                       const double *start0, const double *lin_g, const double *lin_a,
                       const double *gpsd, const double *apsd, int point, double *dRo,
                       double *dqo, double *dvo, double *dpo, double *dmo, double *dno,
                       double *Jo, double *cov) {
    double kg[3], ka[3];
    for (int i = 0; i < 3; i++) {
        kg[i] = 1.0 / (1.0 + lin_g[3 + i]);
        ka[i] = 1.0 / (1.0 + lin_a[3 + i]);
    }
    double T = tt[K] - tt[0];
    double *work = (double *)malloc(sizeof(double) * ((size_t)K * (3 + 3 + 9 + 3 + 3) +
                                                      (size_t)(K + 1) * 9));
    if (work == NULL) return -1;
    double *wb = work, *ab = wb + 3 * K, *G = ab + 3 * K, *Vn = G + 9 * K, *Pn = Vn + 3 * K;
    double *Rk = Pn + 3 * K;
    double q[4] = {1.0, 0.0, 0.0, 0.0}, e[4], Jr[9];
    dcm(q, Rk);
    double v[3] = {0, 0, 0}, p[3] = {0, 0, 0}, dm[3] = {0, 0, 0}, dn[3] = {0, 0, 0};
    double sg[3], sa[3], hg[3], ha[3], c[3], s_in[3], x[3], y[3], u[3], z[3], dw[3], da[3];
    for (int k = 0; k < K; k++) {
        double dt = tt[k + 1] - tt[k];
        for (int i = 0; i < 3; i++) {
            hg[i] = (gyro[3 * k + i] - lin_g[i]) * kg[i];
            ha[i] = (accel[3 * k + i] - lin_a[i]) * ka[i];
        }
        double *w = wb + 3 * k, *a = ab + 3 * k;
        if (point) {
            if (k == 0)
                for (int i = 0; i < 3; i++) { sg[i] = start0[i]; sa[i] = start0[3 + i]; }
            for (int i = 0; i < 3; i++) { w[i] = 0.5 * (sg[i] + hg[i]); a[i] = 0.5 * (sa[i] + ha[i]); }
        } else {
            for (int i = 0; i < 3; i++) { w[i] = hg[i]; a[i] = ha[i]; }
        }
        double dt2 = dt * dt;
        double t0 = w[0] * dt, t1 = w[1] * dt, t2 = w[2] * dt;
        if (point) { /* coning: (ω_start × ω_end) dt²/12 */
            cross(sg, hg, x);
            t0 += x[0] * dt2 / 12.0; t1 += x[1] * dt2 / 12.0; t2 += x[2] * dt2 / 12.0;
        }
        double th2 = t0 * t0 + t1 * t1 + t2 * t2, be, ga;
        jl_coef(th2, &be, &ga);
        /* J_r(θ) = I − β [θ×] + γ [θ×]², [θ×]² = θθᵀ − θ² I */
        double d = 1.0 - ga * th2;
        Jr[0] = d + ga * t0 * t0;  Jr[4] = d + ga * t1 * t1;  Jr[8] = d + ga * t2 * t2;
        Jr[1] = be * t2 + ga * t0 * t1;  Jr[2] = -be * t1 + ga * t0 * t2;
        Jr[3] = -be * t2 + ga * t0 * t1; Jr[5] = be * t0 + ga * t1 * t2;
        Jr[6] = be * t1 + ga * t0 * t2;  Jr[7] = -be * t0 + ga * t1 * t2;
        /* the interval's velocity increment in its own body frame, and its displacement */
        cross(w, a, x);
        cross(w, x, y);
        double c3 = dt2 * dt / 6.0;
        for (int i = 0; i < 3; i++) {
            c[i] = a[i] * dt + 0.5 * dt2 * x[i] + c3 * y[i];
            s_in[i] = 0.5 * dt2 * a[i] + c3 * x[i];
        }
        if (point) { /* sculling (dt²/12)(ω̄ × Δa − Δω × ā); the displacement's − dt² Δa/12 */
            for (int i = 0; i < 3; i++) { da[i] = ha[i] - sa[i]; dw[i] = hg[i] - sg[i]; }
            cross(w, da, u);
            cross(dw, a, z);
            double c12 = dt2 / 12.0;
            for (int i = 0; i < 3; i++) {
                c[i] += c12 * (u[i] - z[i]);
                s_in[i] -= c12 * da[i];
            }
        }
        const double *R = Rk + 9 * k;
        double mid = tt[k] - tt[0] + 0.5 * dt;
        for (int i = 0; i < 3; i++) {
            double rc = R[3 * i] * c[0] + R[3 * i + 1] * c[1] + R[3 * i + 2] * c[2];
            double rs = R[3 * i] * s_in[0] + R[3 * i + 1] * s_in[1] + R[3 * i + 2] * s_in[2];
            p[i] += v[i] * dt + rs;
            v[i] += rc;
            dm[i] += rc * mid;
            dn[i] += rc * ((T - mid) * mid);
            Vn[3 * k + i] = v[i];
            Pn[3 * k + i] = p[i];
        }
        qexp(t0, t1, t2, e);
        qmul(q, e, q);
        double nq = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
        for (int i = 0; i < 4; i++) q[i] /= nq;
        double *Rn = Rk + 9 * (k + 1);
        dcm(q, Rn);
        double *Gk = G + 9 * k;
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                Gk[3 * i + j] = Rn[3 * i] * Jr[j] + Rn[3 * i + 1] * Jr[3 + j] + Rn[3 * i + 2] * Jr[6 + j];
        for (int i = 0; i < 3; i++) { sg[i] = hg[i]; sa[i] = ha[i]; }
    }

    const double *RK = Rk + 9 * K;
    memset(cov, 0, sizeof(double) * 81);
    memset(Jo, 0, sizeof(double) * 90);
    double B[27], vA[9], vW[9], lev[3], g[3];
    for (int k = 0; k < K; k++) {
        double dt = tt[k + 1] - tt[k];
        double h2 = 0.5 * dt * dt;
        double tau1 = tt[k + 1] - tt[0];
        double wpa = T - tau1 + 0.5 * dt;
        const double *Gk = G + 9 * k, *R = Rk + 9 * k, *w = wb + 3 * k, *a = ab + 3 * k;
        for (int i = 0; i < 3; i++) {
            u[i] = Vn[3 * k + i] - v[i];
            lev[i] = p[i] - Pn[3 * k + i] - Vn[3 * k + i] * (T - tau1);
        }
        for (int j = 0; j < 3; j++) {
            g[0] = Gk[j]; g[1] = Gk[3 + j]; g[2] = Gk[6 + j];
            for (int i = 0; i < 3; i++) B[3 * i + j] = RK[i] * g[0] + RK[3 + i] * g[1] + RK[6 + i] * g[2];
            cross(u, g, x);
            B[9 + j] = x[0]; B[12 + j] = x[1]; B[15 + j] = x[2];
            cross(lev, g, x);
            B[18 + j] = -x[0]; B[21 + j] = -x[1]; B[24 + j] = -x[2];
        }
        /* Σ += B_g diag(N_g dt) B_gᵀ + B_a diag(N_a dt) B_aᵀ (lower triangle) */
        for (int j = 0; j < 3; j++) {
            double gd = gpsd[j] * dt;
            for (int r = 0; r < 9; r++) {
                double br = B[3 * r + j] * gd;
                for (int s = 0; s <= r; s++) cov[9 * r + s] += br * B[3 * s + j];
            }
            double ad = apsd[j] * dt;
            for (int r = 0; r < 3; r++) {
                double ar = R[3 * r + j] * ad;
                for (int s = 0; s <= r; s++) {
                    double m = ar * R[3 * s + j];
                    cov[9 * (3 + r) + 3 + s] += m;
                    cov[9 * (6 + r) + 6 + s] += wpa * wpa * m;
                }
                for (int s = 0; s < 3; s++) cov[9 * (6 + s) + 3 + r] += wpa * ar * R[3 * s + j];
            }
        }
        /* R_k [ā×] and R_k [ω̄×]: each row of R_k crossed with the vector */
        for (int i = 0; i < 3; i++) {
            const double *r = R + 3 * i;
            vA[3 * i] = r[1] * a[2] - r[2] * a[1];
            vA[3 * i + 1] = r[2] * a[0] - r[0] * a[2];
            vA[3 * i + 2] = r[0] * a[1] - r[1] * a[0];
            vW[3 * i] = r[1] * w[2] - r[2] * w[1];
            vW[3 * i + 1] = r[2] * w[0] - r[0] * w[2];
            vW[3 * i + 2] = r[0] * w[1] - r[1] * w[0];
        }
        /* Jacobians (J^R_g, J^v_g, J^v_a, J^p_g, J^p_a), each 3 × 6 over (b, s) */
        double *JR = Jo, *Jvg = Jo + 18, *Jva = Jo + 36, *Jpg = Jo + 54, *Jpa = Jo + 72;
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) {
                double bg = kg[j], sgj = w[j] * kg[j], ba = ka[j], saj = a[j] * ka[j];
                double Bt = B[3 * i + j], Bv = B[9 + 3 * i + j], Bp = B[18 + 3 * i + j];
                double A_ = vA[3 * i + j], W_ = vW[3 * i + j], Rij = R[3 * i + j];
                JR[6 * i + j] -= Bt * bg * dt;
                JR[6 * i + 3 + j] -= Bt * sgj * dt;
                Jvg[6 * i + j] += -Bv * bg * dt + A_ * bg * h2;
                Jvg[6 * i + 3 + j] += -Bv * sgj * dt + A_ * sgj * h2;
                Jpg[6 * i + j] += -Bp * bg * dt + A_ * bg * h2 * wpa;
                Jpg[6 * i + 3 + j] += -Bp * sgj * dt + A_ * sgj * h2 * wpa;
                Jva[6 * i + j] += -Rij * ba * dt - W_ * ba * h2;
                Jva[6 * i + 3 + j] += -Rij * saj * dt - W_ * saj * h2;
                Jpa[6 * i + j] += -Rij * ba * dt * wpa - W_ * ba * h2 * wpa;
                Jpa[6 * i + 3 + j] += -Rij * saj * dt * wpa - W_ * saj * h2 * wpa;
            }
    }
    for (int r = 0; r < 9; r++)
        for (int s = 0; s < r; s++) cov[9 * s + r] = cov[9 * r + s];
    memcpy(dRo, RK, sizeof(double) * 9);
    if (q[0] < 0.0) for (int i = 0; i < 4; i++) q[i] = -q[i];
    memcpy(dqo, q, sizeof(double) * 4);
    memcpy(dvo, v, sizeof(double) * 3);
    memcpy(dpo, p, sizeof(double) * 3);
    memcpy(dmo, dm, sizeof(double) * 3);
    memcpy(dno, dn, sizeof(double) * 3);
    free(work);
    return 0;
}

static PyObject *py_preintegrate(PyObject *self, PyObject *args) {
    PyObject *o[16];
    int point;
    Py_ssize_t K;
    if (!PyArg_ParseTuple(args, "nOOOOOOOOpOOOOOOOO", &K, &o[0], &o[1], &o[2], &o[3], &o[4],
                          &o[5], &o[6], &o[7], &point, &o[8], &o[9], &o[10], &o[11], &o[12],
                          &o[13], &o[14], &o[15]))
        return NULL;
    if (K < 1) return PyErr_Format(PyExc_ValueError, "need at least one sample, got %zd", K);
    Bufs b = {.n = 0};
    static const char *nm[] = {"tt", "gyro", "accel", "start0", "lin_g", "lin_a", "gpsd",
                               "apsd", "dR", "dq", "dv", "dp", "dm", "dn", "J", "cov"};
    Py_ssize_t len[] = {K + 1, 3 * K, 3 * K, 6, 6, 6, 3, 3, 9, 4, 3, 3, 3, 3, 90, 81};
    double *d[16];
    for (int i = 0; i < 16; i++)
        if ((d[i] = dbuf(&b, o[i], len[i], i >= 8, nm[i])) == NULL) { release(&b); return NULL; }
    int rc;
    Py_BEGIN_ALLOW_THREADS
    rc = preint_core((int)K, d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7], point, d[8], d[9],
                     d[10], d[11], d[12], d[13], d[14], d[15]);
    Py_END_ALLOW_THREADS
    release(&b);
    if (rc != 0) return PyErr_NoMemory();
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ propagation */

typedef struct {
    const double *lin, *Jg, *Ja, *inc, *q_dR, *q_e, *w_ie, *gm_mean, *decay, *grav;
    double T;
} Epoch;

/* One state over the epoch (sinsd.models.nav, module docstring):
 *   v_j = v + R Δv' + g T − ω_ie × (R Δm + 2 (v T + R Δp' + ½ g T²))
 *   p_j = p + v T + ½ g T² + R Δp' − ω_ie × (R Δn + (v + (R Δv' + g T)/3) T²)
 *   q_j = q_e ⊗ q_i ⊗ q_ΔR ⊗ Exp(φ_g), normalised;  e_j = ē + φ (e_i − ē)
 * with Δv' = Δv + J^v_g δg + J^v_a δa, Δp' likewise, φ_g = J^R_g δg. */
static void prop_one(const Epoch *E, const double *x, double *out, double *R, double *dv,
                     double *dp, double *phig, double *gam_o) {
    const double *lin = E->lin, *Jg = E->Jg, *Ja = E->Ja, *inc = E->inc, *grav = E->grav;
    double T = E->T, dg[6], da[6];
    for (int i = 0; i < 3; i++) {
        dg[i] = x[19 + i] - lin[i];
        dg[3 + i] = x[13 + i] - lin[3 + i];
        da[i] = x[16 + i] - lin[6 + i];
        da[3 + i] = x[10 + i] - lin[9 + i];
    }
    for (int i = 0; i < 3; i++) {
        double sR = 0.0, sv = 0.0, sp = 0.0, av = 0.0, ap = 0.0;
        for (int j = 0; j < 6; j++) {
            sR += dg[j] * Jg[9 * j + i];
            sv += dg[j] * Jg[9 * j + 3 + i];
            sp += dg[j] * Jg[9 * j + 6 + i];
        }
        for (int j = 0; j < 6; j++) {
            av += da[j] * Ja[6 * j + i];
            ap += da[j] * Ja[6 * j + 3 + i];
        }
        phig[i] = sR;
        dv[i] = inc[i] + sv + av;
        dp[i] = inc[3 + i] + sp + ap;
    }
    dcm(x + 6, R);
    double h = grav[2] - x[2];
    h = h < grav[4] ? grav[4] : (h > grav[5] ? grav[5] : h);
    double gm = grav[0] * (1.0 - grav[1] * h + 3.0 * h * h / (grav[3] * grav[3]));
    *gam_o = gm;
    double Rdv[3], Rdp[3], Rm[3], Rn[3], bb[3], cc[3];
    matvec3(R, dv, Rdv);
    matvec3(R, dp, Rdp);
    matvec3(R, inc + 6, Rm);
    matvec3(R, inc + 9, Rn);
    double vx = x[3], vy = x[4], vz = x[5], gT = gm * T, T2 = T * T;
    bb[0] = Rm[0] + 2.0 * (vx * T + Rdp[0]);
    bb[1] = Rm[1] + 2.0 * (vy * T + Rdp[1]);
    bb[2] = Rm[2] + 2.0 * (vz * T + Rdp[2] + 0.5 * gm * T2);
    cross(E->w_ie, bb, cc);
    out[3] = vx + Rdv[0] - cc[0];
    out[4] = vy + Rdv[1] - cc[1];
    out[5] = vz + Rdv[2] + gT - cc[2];
    bb[0] = Rn[0] + (vx + Rdv[0] / 3.0) * T2;
    bb[1] = Rn[1] + (vy + Rdv[1] / 3.0) * T2;
    bb[2] = Rn[2] + (vz + (Rdv[2] + gT) / 3.0) * T2;
    cross(E->w_ie, bb, cc);
    out[0] = x[0] + vx * T + Rdp[0] - cc[0];
    out[1] = x[1] + vy * T + Rdp[1] - cc[1];
    out[2] = x[2] + vz * T + 0.5 * gm * T2 + Rdp[2] - cc[2];
    double e[4];
    qexp(phig[0], phig[1], phig[2], e);
    qmul(E->q_dR, e, e);
    qmul(x + 6, e, e);
    qmul(E->q_e, e, e);
    double nq = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2] + e[3] * e[3]);
    for (int i = 0; i < 4; i++) out[6 + i] = e[i] / nq;
    for (int i = 0; i < 12; i++)
        out[10 + i] = E->gm_mean[i] + E->decay[i] * (x[10 + i] - E->gm_mean[i]);
}

/* The epoch's constants, in the order of both Python signatures. */
static int epoch_bufs(Bufs *b, PyObject **o, double T, Epoch *E) {
    static const char *nm[] = {"lin", "Jg", "Ja", "inc", "q_dR", "q_e", "w_ie", "gm_mean",
                               "decay", "grav"};
    Py_ssize_t len[] = {12, 54, 36, 12, 4, 4, 3, 12, 12, 6};
    const double *d[10];
    for (int i = 0; i < 10; i++)
        if ((d[i] = dbuf(b, o[i], len[i], 0, nm[i])) == NULL) return -1;
    E->lin = d[0]; E->Jg = d[1]; E->Ja = d[2]; E->inc = d[3]; E->q_dR = d[4]; E->q_e = d[5];
    E->w_ie = d[6]; E->gm_mean = d[7]; E->decay = d[8]; E->grav = d[9]; E->T = T;
    return 0;
}

static PyObject *py_propagate(PyObject *self, PyObject *args) {
    Py_ssize_t N;
    PyObject *x, *o[10], *out[6];
    double T;
    if (!PyArg_ParseTuple(args, "nOOOOOOOOdOOOOOOOOO", &N, &x, &o[0], &o[1], &o[2], &o[3],
                          &o[4], &o[5], &o[6], &T, &o[7], &o[8], &o[9], &out[0], &out[1],
                          &out[2], &out[3], &out[4], &out[5]))
        return NULL;
    Bufs b = {.n = 0};
    Epoch E;
    double *X = dbuf(&b, x, 22 * N, 0, "x");
    if (X == NULL || epoch_bufs(&b, o, T, &E) != 0) { release(&b); return NULL; }
    static const char *nm[] = {"out", "R_i", "dv", "dp", "phi_g", "gam"};
    Py_ssize_t len[] = {22 * N, 9 * N, 3 * N, 3 * N, 3 * N, N};
    double *d[6];
    for (int i = 0; i < 6; i++)
        if ((d[i] = dbuf(&b, out[i], len[i], 1, nm[i])) == NULL) { release(&b); return NULL; }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t n = 0; n < N; n++)
        prop_one(&E, X + 22 * n, d[0] + 22 * n, d[1] + 9 * n, d[2] + 3 * n, d[3] + 3 * n,
                 d[4] + 3 * n, d[5] + n);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ ⊕, ⊖ */

/* x ⊕ ξ: R Exp(φ), v + R J_l(φ) ρ_v, p + R J_l(φ) ρ_p, e + δe (quaternion not normalised). */
static void retract_one(const double *x, const double *dx, double *out) {
    double R[9], be, ga, pr[3], ss[3], j[3], e[4];
    const double *f = dx + 6;
    jl_coef(f[0] * f[0] + f[1] * f[1] + f[2] * f[2], &be, &ga);
    dcm(x + 6, R);
    for (int b = 0; b < 2; b++) {
        const double *r = dx + 3 * b;
        cross(f, r, pr);
        cross(f, pr, ss);
        for (int i = 0; i < 3; i++) j[i] = r[i] + be * pr[i] + ga * ss[i];
        for (int i = 0; i < 3; i++)
            out[3 * b + i] = x[3 * b + i] + (R[3 * i] * j[0] + R[3 * i + 1] * j[1] + R[3 * i + 2] * j[2]);
    }
    qexp(f[0], f[1], f[2], e);
    qmul(x + 6, e, out + 6);
    for (int i = 0; i < 12; i++) out[10 + i] = x[10 + i] + dx[9 + i];
}

/* x ⊖ y: φ = Log(q_y⁻¹ ⊗ q_x), ρ = J_l(φ)⁻¹ R_yᵀ Δp (likewise v), δe = e_x − e_y. */
static void difference_one(const double *x, const double *y, double *out) {
    double qc[4] = {y[6], -y[7], -y[8], -y[9]}, qd[4], R[9], w[3], pw[3], ss[3];
    qmul(qc, x + 6, qd);
    double *f = out + 6;
    rotvec(qd, f);
    double c = jl_inv_coef(f[0] * f[0] + f[1] * f[1] + f[2] * f[2]);
    dcm(y + 6, R);
    for (int b = 0; b < 2; b++) {
        double d0 = x[3 * b] - y[3 * b], d1 = x[3 * b + 1] - y[3 * b + 1],
               d2 = x[3 * b + 2] - y[3 * b + 2];
        w[0] = R[0] * d0 + R[3] * d1 + R[6] * d2;
        w[1] = R[1] * d0 + R[4] * d1 + R[7] * d2;
        w[2] = R[2] * d0 + R[5] * d1 + R[8] * d2;
        cross(f, w, pw);
        cross(f, pw, ss);
        for (int i = 0; i < 3; i++) out[3 * b + i] = w[i] - 0.5 * pw[i] + c * ss[i];
    }
    for (int i = 0; i < 12; i++) out[9 + i] = x[10 + i] - y[10 + i];
}

/* (Nx, x, Ny, y, out): rows of x against rows of y, a side with one row broadcast. */
static PyObject *pair_kernel(PyObject *args, int wx, int wy, int wo,
                             void (*f)(const double *, const double *, double *)) {
    Py_ssize_t Nx, Ny;
    PyObject *ox, *oy, *oo;
    if (!PyArg_ParseTuple(args, "nOnOO", &Nx, &ox, &Ny, &oy, &oo)) return NULL;
    Py_ssize_t N = Nx > Ny ? Nx : Ny;
    if ((Nx != N && Nx != 1) || (Ny != N && Ny != 1))
        return PyErr_Format(PyExc_ValueError, "batches of %zd and %zd rows", Nx, Ny);
    Bufs b = {.n = 0};
    double *X = dbuf(&b, ox, wx * Nx, 0, "x"), *Y = X ? dbuf(&b, oy, wy * Ny, 0, "y") : NULL;
    double *O = Y ? dbuf(&b, oo, wo * N, 1, "out") : NULL;
    if (O == NULL) { release(&b); return NULL; }
    Py_BEGIN_ALLOW_THREADS
    for (Py_ssize_t n = 0; n < N; n++)
        f(X + (Nx > 1 ? wx * n : 0), Y + (Ny > 1 ? wy * n : 0), O + wo * n);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

static PyObject *py_retract(PyObject *self, PyObject *args) {
    return pair_kernel(args, 22, 21, 22, retract_one);
}

static PyObject *py_difference(PyObject *self, PyObject *args) {
    return pair_kernel(args, 22, 22, 21, difference_one);
}

/* ------------------------------------------------------------------ manifold mean */

/* A⁻¹ B for A (3 × 3) and B (3 × 2) by Gaussian elimination with partial pivoting. */
static void solve3(const double *A, const double *B, double *X) {
    double M[9];
    memcpy(M, A, sizeof M);
    memcpy(X, B, sizeof(double) * 6);
    for (int c = 0; c < 3; c++) {
        int piv = c;
        for (int r = c + 1; r < 3; r++)
            if (fabs(M[3 * r + c]) > fabs(M[3 * piv + c])) piv = r;
        if (piv != c) {
            for (int j = 0; j < 3; j++) { double t = M[3 * c + j]; M[3 * c + j] = M[3 * piv + j]; M[3 * piv + j] = t; }
            for (int j = 0; j < 2; j++) { double t = X[2 * c + j]; X[2 * c + j] = X[2 * piv + j]; X[2 * piv + j] = t; }
        }
        for (int r = c + 1; r < 3; r++) {
            double f = M[3 * r + c] / M[3 * c + c];
            for (int j = c; j < 3; j++) M[3 * r + j] -= f * M[3 * c + j];
            for (int j = 0; j < 2; j++) X[2 * r + j] -= f * X[2 * c + j];
        }
    }
    for (int c = 2; c >= 0; c--)
        for (int j = 0; j < 2; j++) {
            double acc = X[2 * c + j];
            for (int k = c + 1; k < 3; k++) acc -= M[3 * c + k] * X[2 * k + j];
            X[2 * c + j] = acc / M[3 * c + c];
        }
}

/* The weighted manifold mean (sinsd.models.nav.NavModel._mean): Gauss–Newton on the attitude
 * from the sign-aligned chordal mean (at most ten iterations, to |step|² < 1e-24 rad²), then
 * p̄ = R̄ W⁻¹ Σ wᵢ J_l(φᵢ)⁻¹ R̄ᵀ pᵢ (likewise v̄) with W = Σ wᵢ J_l(φᵢ)⁻¹, the sensor errors
 * the arithmetic mean; the deviations X ⊖ x̄ into D if asked. phi, cs, Jb: work (N × 3, N,
 * N × 6). */
static void mean_core(Py_ssize_t N, const double *X, const double *w, int dev, double *out,
                      double *D, double *phi, double *cs, double *Jb) {
    for (int i = 0; i < 22; i++) out[i] = 0.0;
    Py_ssize_t imax = 0;
    for (Py_ssize_t n = 0; n < N; n++) {
        for (int i = 0; i < 22; i++) out[i] += w[n] * X[22 * n + i];
        if (w[n] > w[imax]) imax = n;
    }
    double m[4] = {0, 0, 0, 0};
    const double *qm = X + 22 * imax + 6;
    for (Py_ssize_t n = 0; n < N; n++) {
        const double *q = X + 22 * n + 6;
        double dot = q[0] * qm[0] + q[1] * qm[1] + q[2] * qm[2] + q[3] * qm[3];
        double s = dot < 0.0 ? -w[n] : w[n];
        for (int i = 0; i < 4; i++) m[i] += s * q[i];
    }
    double nq = sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2] + m[3] * m[3]);
    for (int i = 0; i < 4; i++) m[i] /= nq;
    double mc[4], qd[4], e[4];
    for (int it = 0; it <= 10; it++) {
        mc[0] = m[0]; mc[1] = -m[1]; mc[2] = -m[2]; mc[3] = -m[3];
        for (Py_ssize_t n = 0; n < N; n++) {
            qmul(mc, X + 22 * n + 6, qd);
            rotvec(qd, phi + 3 * n);
        }
        if (it == 10) break;  /* the final φᵢ at the last iterate */
        double d0 = 0.0, d1 = 0.0, d2 = 0.0;
        for (Py_ssize_t n = 0; n < N; n++) {
            d0 += w[n] * phi[3 * n]; d1 += w[n] * phi[3 * n + 1]; d2 += w[n] * phi[3 * n + 2];
        }
        qexp(d0, d1, d2, e);
        qmul(m, e, m);
        nq = sqrt(m[0] * m[0] + m[1] * m[1] + m[2] * m[2] + m[3] * m[3]);
        for (int i = 0; i < 4; i++) m[i] /= nq;
        if (d0 * d0 + d1 * d1 + d2 * d2 < 1e-24) it = 9;  /* one more pass for the final φᵢ */
    }
    double Rm[9], W[9] = {0, 0, 0, 0, 0, 0, 0, 0, 0}, rhs[6] = {0, 0, 0, 0, 0, 0}, sol[6];
    dcm(m, Rm);
    double sw = 0.0, wp[3] = {0, 0, 0}, r[3], pr[3], ss[3];
    for (Py_ssize_t n = 0; n < N; n++) {
        const double *f = phi + 3 * n, *xn = X + 22 * n;
        double th2 = f[0] * f[0] + f[1] * f[1] + f[2] * f[2];
        double c = jl_inv_coef(th2);
        cs[n] = c;
        double wn = w[n], wc = wn * c;
        sw += wn - wn * c * th2;
        for (int i = 0; i < 3; i++) wp[i] += wn * f[i];
        for (int i = 0; i < 3; i++)
            for (int j = i; j < 3; j++) W[3 * i + j] += wc * f[i] * f[j];
        for (int b = 0; b < 2; b++) {
            const double *pv = xn + 3 * b;
            for (int i = 0; i < 3; i++) r[i] = Rm[i] * pv[0] + Rm[3 + i] * pv[1] + Rm[6 + i] * pv[2];
            cross(f, r, pr);
            cross(f, pr, ss);
            double *jb = Jb + 6 * n + 3 * b;
            for (int i = 0; i < 3; i++) {
                jb[i] = r[i] - 0.5 * pr[i] + c * ss[i];
                rhs[2 * i + b] += wn * jb[i];
            }
        }
    }
    W[3] = W[1]; W[6] = W[2]; W[7] = W[5];
    for (int i = 0; i < 3; i++) W[4 * i] += sw;
    W[1] += 0.5 * wp[2]; W[2] -= 0.5 * wp[1]; W[3] -= 0.5 * wp[2];
    W[5] += 0.5 * wp[0]; W[6] += 0.5 * wp[1]; W[7] -= 0.5 * wp[0];
    solve3(W, rhs, sol);  /* (3 × 2): R̄ᵀ p̄, R̄ᵀ v̄ */
    for (int b = 0; b < 2; b++)
        for (int i = 0; i < 3; i++)
            out[3 * b + i] = Rm[3 * i] * sol[b] + Rm[3 * i + 1] * sol[2 + b] + Rm[3 * i + 2] * sol[4 + b];
    for (int i = 0; i < 4; i++) out[6 + i] = m[i];
    if (!dev) return;
    for (Py_ssize_t n = 0; n < N; n++) {
        const double *f = phi + 3 * n;
        double c = cs[n];
        double *Dn = D + 21 * n;
        for (int b = 0; b < 2; b++) {
            r[0] = sol[b]; r[1] = sol[2 + b]; r[2] = sol[4 + b];
            cross(f, r, pr);
            cross(f, pr, ss);
            for (int i = 0; i < 3; i++)
                Dn[3 * b + i] = Jb[6 * n + 3 * b + i] - (r[i] - 0.5 * pr[i] + c * ss[i]);
        }
        Dn[6] = f[0]; Dn[7] = f[1]; Dn[8] = f[2];
        for (int i = 0; i < 12; i++) Dn[9 + i] = X[22 * n + 10 + i] - out[10 + i];
    }
}

static PyObject *py_mean(PyObject *self, PyObject *args) {
    Py_ssize_t N;
    int dev;
    PyObject *ox, *ow, *oo, *od;
    if (!PyArg_ParseTuple(args, "nOOpOO", &N, &ox, &ow, &dev, &oo, &od)) return NULL;
    if (N < 1) return PyErr_Format(PyExc_ValueError, "the mean of %zd states", N);
    Bufs b = {.n = 0};
    double *X = dbuf(&b, ox, 22 * N, 0, "X"), *w = X ? dbuf(&b, ow, N, 0, "w") : NULL;
    double *out = w ? dbuf(&b, oo, 22, 1, "out") : NULL;
    double *D = out ? dbuf(&b, od, dev ? 21 * N : 0, 1, "D") : NULL;
    if (PyErr_Occurred()) { release(&b); return NULL; }
    double *work = (double *)malloc(sizeof(double) * (size_t)N * 10);
    if (work == NULL) { release(&b); return PyErr_NoMemory(); }
    Py_BEGIN_ALLOW_THREADS
    mean_core(N, X, w, dev, out, D, work, work + 3 * N, work + 4 * N);
    Py_END_ALLOW_THREADS
    free(work);
    release(&b);
    Py_RETURN_NONE;
}

/* ------------------------------------------------------------------ EKF blocks */

/* (x⁺, F, G) for one state (sinsd.filters.ekf_nav.propagate_jacobian_noise): F_NED with
 *   F_pp = I (+ ½ T² ∂γ/∂p_D at [2, 2]),  F_pv = T I − T² [ω_ie×],
 *   F_pθ = −R_i [Δp×] + [ω_ie×] R_i ([Δn×] + T²/3 [Δv×]),
 *   F_vv = I − 2 T [ω_ie×] (+ T ∂γ/∂p_D at [5, 2]),
 *   F_vθ = −R_i [Δv×] + [ω_ie×] R_i [Δm×] + 2 [ω_ie×] R_i [Δp×],
 *   F_θθ = (ΔR Exp(φ_g))ᵀ,  F_θ,g = J_r(φ_g) J^R_g,
 *   F_p,e = R_i J^p_e − T²/3 [ω_ie×] R_i J^v_e,  F_v,e = R_i J^v_e − 2 [ω_ie×] R_i J^p_e,
 *   F_e,e = diag(e^(−T/τ)),
 * then F = T(x⁺)⁻¹ F_NED T(x) (p, v rows by R_jᵀ, columns by R_i); G rows L_θ, R_jᵀ R_i L_v,
 * R_jᵀ R_i L_p and the Gauss–Markov SDs on the diagonal. */
static void transition_core(const Epoch *E, const double *x, const double *dR,
                            const double *JRg, const double *Jpe, const double *Jve,
                            const double *L, const double *msd, double dgam_in, double *out,
                            double *F, double *G) {
    double Ri[9], dv[3], dp[3], pg[3], gam, Rj[9], W[9], WR[9], S[9];
    double RSp[9], WRSp[9], RSv[9], WRSv[9], WRSn[9], WRSm[9];
    double T = E->T;
    prop_one(E, x, out, Ri, dv, dp, pg, &gam);
    dcm(out + 6, Rj);
    double h = E->grav[2] - x[2];
    double dgam = (E->grav[4] < h && h < E->grav[5]) ? dgam_in : 0.0;
    skew(E->w_ie, W);
    mm(W, Ri, WR, 3, 3, 3);
    memset(F, 0, sizeof(double) * 441);
    for (int i = 0; i < 3; i++) {
        F[21 * i + i] = 1.0;
        F[21 * (3 + i) + 3 + i] = 1.0;
        for (int j = 0; j < 3; j++) {
            F[21 * i + 3 + j] = -W[3 * i + j] * T * T;
            F[21 * (3 + i) + 3 + j] -= 2.0 * W[3 * i + j] * T;
        }
        F[21 * i + 3 + i] += T;
    }
    F[21 * 2 + 2] += 0.5 * T * T * dgam;
    F[21 * 5 + 2] = T * dgam;
    skew(dp, S); mm(Ri, S, RSp, 3, 3, 3); mm(WR, S, WRSp, 3, 3, 3);
    skew(dv, S); mm(Ri, S, RSv, 3, 3, 3); mm(WR, S, WRSv, 3, 3, 3);
    skew(E->inc + 9, S); mm(WR, S, WRSn, 3, 3, 3);
    skew(E->inc + 6, S); mm(WR, S, WRSm, 3, 3, 3);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            int k = 3 * i + j;
            F[21 * i + 6 + j] = -RSp[k] + WRSn[k] + WRSv[k] * (T * T / 3.0);
            F[21 * (3 + i) + 6 + j] = -RSv[k] + WRSm[k] + 2.0 * WRSp[k];
        }
    double th2 = pg[0] * pg[0] + pg[1] * pg[1] + pg[2] * pg[2], ea, eb, rb, rc;
    if (th2 < 1e-12) {
        ea = 1.0 - th2 / 6.0; eb = 0.5 - th2 / 24.0;
    } else {
        double th = sqrt(th2);
        ea = sin(th) / th; eb = (1.0 - cos(th)) / th2;
    }
    jl_coef(th2, &rb, &rc);
    double K2[9], Ex[9], Jr[9], dRE[9], JrJ[18], RJp[36], RJv[36], WRJp[36], WRJv[36];
    skew(pg, S);
    mm(S, S, K2, 3, 3, 3);
    for (int k = 0; k < 9; k++) {
        double d = (k % 4 == 0) ? 1.0 : 0.0;
        Ex[k] = d + ea * S[k] + eb * K2[k];
        Jr[k] = d - rb * S[k] + rc * K2[k];
    }
    mm(dR, Ex, dRE, 3, 3, 3);
    mm(Jr, JRg, JrJ, 3, 3, 6);
    mm(Ri, Jpe, RJp, 3, 3, 12);
    mm(Ri, Jve, RJv, 3, 3, 12);
    mm(W, RJp, WRJp, 3, 3, 12);
    mm(W, RJv, WRJv, 3, 3, 12);
    for (int i = 0; i < 3; i++) {
        for (int j = 0; j < 3; j++) {
            F[21 * (6 + i) + 6 + j] = dRE[3 * j + i];
            F[21 * (6 + i) + 18 + j] = JrJ[6 * i + j];      /* b_g */
            F[21 * (6 + i) + 12 + j] = JrJ[6 * i + 3 + j];  /* s_g */
        }
        for (int j = 0; j < 12; j++) {
            F[21 * i + 9 + j] = RJp[12 * i + j] - (T * T / 3.0) * WRJv[12 * i + j];
            F[21 * (3 + i) + 9 + j] = RJv[12 * i + j] - 2.0 * WRJp[12 * i + j];
        }
    }
    for (int i = 0; i < 12; i++) F[21 * (9 + i) + 9 + i] = E->decay[i];
    /* into the left-invariant tangent: p, v rows by R_jᵀ, then p, v columns by R_i */
    double row[63];
    for (int b = 0; b < 2; b++) {
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 21; j++)
                row[21 * i + j] = Rj[i] * F[21 * (3 * b) + j] + Rj[3 + i] * F[21 * (3 * b + 1) + j]
                                  + Rj[6 + i] * F[21 * (3 * b + 2) + j];
        memcpy(F + 21 * 3 * b, row, sizeof row);
    }
    for (int b = 0; b < 2; b++)
        for (int i = 0; i < 21; i++) {
            double *f = F + 21 * i + 3 * b;
            double c0 = f[0] * Ri[0] + f[1] * Ri[3] + f[2] * Ri[6];
            double c1 = f[0] * Ri[1] + f[1] * Ri[4] + f[2] * Ri[7];
            double c2 = f[0] * Ri[2] + f[1] * Ri[5] + f[2] * Ri[8];
            f[0] = c0; f[1] = c1; f[2] = c2;
        }
    /* G: A = R_jᵀ R_i */
    double A[9];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            A[3 * i + j] = Rj[i] * Ri[j] + Rj[3 + i] * Ri[3 + j] + Rj[6 + i] * Ri[6 + j];
    memset(G, 0, sizeof(double) * 441);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 9; j++) {
            G[21 * (6 + i) + j] = L[9 * i + j];
            G[21 * (3 + i) + j] = A[3 * i] * L[27 + j] + A[3 * i + 1] * L[36 + j] + A[3 * i + 2] * L[45 + j];
            G[21 * i + j] = A[3 * i] * L[54 + j] + A[3 * i + 1] * L[63 + j] + A[3 * i + 2] * L[72 + j];
        }
    for (int i = 0; i < 12; i++) G[21 * (9 + i) + 9 + i] = msd[i];
}

static PyObject *py_transition_noise(PyObject *self, PyObject *args) {
    PyObject *ox, *o[10], *q[6], *r[3];
    double T, dgam;
    if (!PyArg_ParseTuple(args, "OOOOOOOOdOOOOOOOOOdOOO", &ox, &o[0], &o[1], &o[2], &o[3],
                          &o[4], &o[5], &o[6], &T, &o[7], &o[8], &o[9], &q[0], &q[1], &q[2],
                          &q[3], &q[4], &q[5], &dgam, &r[0], &r[1], &r[2]))
        return NULL;
    Bufs b = {.n = 0};
    Epoch E;
    double *x = dbuf(&b, ox, 22, 0, "x");
    if (x == NULL || epoch_bufs(&b, o, T, &E) != 0) { release(&b); return NULL; }
    static const char *nm[] = {"dR", "J_R_g", "Jp_e", "Jv_e", "L", "msd", "out", "F", "G"};
    Py_ssize_t len[] = {9, 18, 36, 36, 81, 12, 22, 441, 441};
    double *d[9];
    for (int i = 0; i < 9; i++)
        if ((d[i] = dbuf(&b, i < 6 ? q[i] : r[i - 6], len[i], i >= 6, nm[i])) == NULL) {
            release(&b); return NULL;
        }
    Py_BEGIN_ALLOW_THREADS
    transition_core(&E, x, d[0], d[1], d[2], d[3], d[4], d[5], dgam, d[6], d[7], d[8]);
    Py_END_ALLOW_THREADS
    release(&b);
    Py_RETURN_NONE;
}

/* μ_i = M_ijk S_ac[j, k], Q[i, l] = M_ijk M_lmn (S_aa[j, m] S_cc[k, n] + S_ac[j, n] S_ac[m, k])
 * over the n nonzero entries (idx (n × 3, as float64), val (n)) of M. */
static PyObject *py_bch2_moments(PyObject *self, PyObject *args) {
    Py_ssize_t n;
    PyObject *o[7];
    if (!PyArg_ParseTuple(args, "nOOOOOOO", &n, &o[0], &o[1], &o[2], &o[3], &o[4], &o[5],
                          &o[6]))
        return NULL;
    Bufs b = {.n = 0};
    static const char *nm[] = {"idx", "val", "Saa", "Sac", "Scc", "mu", "Q"};
    Py_ssize_t len[] = {3 * n, n, 81, 81, 81, 9, 81};
    double *d[7];
    for (int i = 0; i < 7; i++)
        if ((d[i] = dbuf(&b, o[i], len[i], i >= 5, nm[i])) == NULL) { release(&b); return NULL; }
    const double *idx = d[0], *val = d[1], *Saa = d[2], *Sac = d[3], *Scc = d[4];
    double *mu = d[5], *Q = d[6];
    memset(mu, 0, sizeof(double) * 9);
    memset(Q, 0, sizeof(double) * 81);
    for (Py_ssize_t p = 0; p < n; p++) {
        int i = (int)idx[3 * p], j = (int)idx[3 * p + 1], k = (int)idx[3 * p + 2];
        double vp = val[p];
        mu[i] += vp * Sac[9 * j + k];
        for (Py_ssize_t s = 0; s < n; s++) {
            int l = (int)idx[3 * s], m = (int)idx[3 * s + 1], nn = (int)idx[3 * s + 2];
            Q[9 * i + l] += vp * val[s] * (Saa[9 * j + m] * Scc[9 * k + nn] + Sac[9 * j + nn] * Sac[9 * m + k]);
        }
    }
    release(&b);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"preintegrate", py_preintegrate, METH_VARARGS, "Pre-integrate one epoch's samples."},
    {"propagate", py_propagate, METH_VARARGS, "Propagate a batch of nav states."},
    {"retract", py_retract, METH_VARARGS, "x ⊕ ξ for a batch."},
    {"difference", py_difference, METH_VARARGS, "x ⊖ y for a batch."},
    {"mean", py_mean, METH_VARARGS, "Weighted manifold mean (and deviations)."},
    {"transition_noise", py_transition_noise, METH_VARARGS, "(x⁺, F, G) of one state."},
    {"bch2_moments", py_bch2_moments, METH_VARARGS, "Second-order BCH moments."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_navkernels",
                                    "Compiled loops of the navigation model.", -1, methods};

PyMODINIT_FUNC PyInit__navkernels(void) { return PyModule_Create(&module); }
