/*
 * The core's hot loops, compiled: a line-for-line transcription of the Python kernels
 *
 *   arm.accel, integrate._deriv / rk4_hold / advance, delay_line.ring_push / ring_get / split_samples,
 *   laws.law_command / law_pushed / law_sent, controllers.law_step / hold_periods / set_window,
 *   sensing.quantise / lowpass / measure / actuate, delay_estimator._push / _estimate / _fit / _follow,
 *   simulate._run_one / _run_auto, replay.replay_loop
 *
 * with the same operations in the same order, so that the three ways of running them
 * (this file, numba, plain Python) give the same numbers to rounding; the tests check
 * it.  The Python functions stay the reference and the documentation: read them first.
 * One exception to "the same order": the delay estimator's reference is numpy, whose dot products
 * and correlations sum in BLAS's order; here every sum runs k = 0, 1, ... (several shifts at once),
 * so the two agree to rounding (about 1e-16 relative), not bit for bit.
 *
 * No Python API is used: the library is loaded with ctypes (delay_control.core._native),
 * so it builds without Python headers, and ctypes releases the GIL around every call,
 * which lets Python threads run independent simulations on all cores.
 *
 * Build flags keep IEEE semantics: no fast-math, no contraction of a*b+c into FMA.
 */

#include <math.h>
#include <stdint.h>

/* The packed gain and state rows (G_*, S_*, NG, NS), the law codes (LAW_*), the replay
 * plan and status codes (P_*, ...) and the delay estimator's rows (E_*, ES_*, EB_*, LAG), generated
 * at build time from delay_control/core/laws.py, replay.py and delay_estimator.py, where they are
 * declared (setup.py, core/layout_header.py). */
#include "dc_layout.h"

/* Metrics row (simulate.M_*). */
enum { M_SQ1, M_SQ2, M_MAX1, M_MAX2, M_PK1, M_PK2, M_N, NM };
/* Sensing parameter and state rows (sensing.N_*). */
enum { N_ON, N_LSB, N_FILT, N_NOISE, N_RA1, N_RA2, N_RN1, N_RN2, NN };
enum { N_Q1, N_Q2, N_V1, N_V2, N_STARTED, NNS };

#define DC_ABI 7

typedef struct {
    double a, b;
} dc_pair;

/* Every layout constant by name, for the loader to compare with the Python ones. */
#define DC_ENTRY(name) {#name, name},
static const struct {
    const char *name;
    int64_t value;
} dc_consts[] = {
    {"ABI", DC_ABI},
    DC_LAYOUT(DC_ENTRY)
    DC_ENTRY(NM) DC_ENTRY(M_SQ1) DC_ENTRY(M_SQ2) DC_ENTRY(M_MAX1) DC_ENTRY(M_MAX2) DC_ENTRY(M_PK1)
    DC_ENTRY(M_PK2) DC_ENTRY(M_N) DC_ENTRY(NN) DC_ENTRY(NNS) DC_ENTRY(N_ON) DC_ENTRY(N_LSB) DC_ENTRY(N_FILT)
    DC_ENTRY(N_NOISE) DC_ENTRY(N_RA1) DC_ENTRY(N_RA2) DC_ENTRY(N_RN1) DC_ENTRY(N_RN2) DC_ENTRY(N_Q1)
    DC_ENTRY(N_Q2) DC_ENTRY(N_V1) DC_ENTRY(N_V2) DC_ENTRY(N_STARTED)
};

int64_t dc_layout_size(void) { return (int64_t)(sizeof dc_consts / sizeof dc_consts[0]); }
const char *dc_layout_name(int64_t i) { return dc_consts[i].name; }
int64_t dc_layout_value(int64_t i) { return dc_consts[i].value; }

/* Python's max(a, b) and min(a, b): the first argument unless the second compares
 * greater (smaller); a NaN second argument is ignored, as there. */
static inline double py_max(double a, double b) { return b > a ? b : a; }
static inline double py_min(double a, double b) { return b < a ? b : a; }
static inline double clamp(double x, double lim) { return py_min(py_max(x, -lim), lim); }

/* --- arm.accel ------------------------------------------------------------------ */

static inline dc_pair accel(const double *p, double q2, double dq1, double dq2, double u1, double u2)
{
    const double c2 = cos(q2);
    const double s2 = p[2] * sin(q2);
    const double m11 = p[0] + 2.0 * p[2] * c2;
    const double m12 = p[1] + p[2] * c2;
    const double m22 = p[1];
    const double h1 = -s2 * dq2 * dq1 - s2 * (dq1 + dq2) * dq2;
    const double h2 = s2 * dq1 * dq1;
    const double r1 = u1 - h1 - p[3] * dq1 - p[5] * tanh(dq1);
    const double r2 = u2 - h2 - p[4] * dq2 - p[6] * tanh(dq2);
    const double det = m11 * m22 - m12 * m12;
    dc_pair out = {(m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det};
    return out;
}

/* --- integrate ------------------------------------------------------------------ */

#define TWO_PI (2.0 * 3.141592653589793)

static inline dc_pair deriv(const double *p, const double *dist, double t, double q2, double dq1,
                            double dq2, double u1, double u2)
{
    if (dist[0] != 0.0)
        u1 -= dist[0] * sin(TWO_PI * dist[2] * t + dist[4]);
    if (dist[1] != 0.0)
        u2 -= dist[1] * sin(TWO_PI * dist[3] * t + dist[5]);
    return accel(p, q2, dq1, dq2, u1, u2);
}

void dc_rk4_hold(const double *p, const double *dist, double *x, double t, double duration,
                 double u1, double u2, int64_t substeps)
{
    if (duration <= 0.0)
        return;
    const double h = duration / (double)substeps;
    double q1 = x[0], q2 = x[1], v1 = x[2], v2 = x[3];
    for (int64_t i = 0; i < substeps; ++i) {
        const double ts = t + (double)i * h;
        const dc_pair a = deriv(p, dist, ts, q2, v1, v2, u1, u2);
        const double k2q1 = v1 + 0.5 * h * a.a, k2q2 = v2 + 0.5 * h * a.b;
        const dc_pair b = deriv(p, dist, ts + 0.5 * h, q2 + 0.5 * h * v2, k2q1, k2q2, u1, u2);
        const double k3q1 = v1 + 0.5 * h * b.a, k3q2 = v2 + 0.5 * h * b.b;
        const dc_pair c = deriv(p, dist, ts + 0.5 * h, q2 + 0.5 * h * k2q2, k3q1, k3q2, u1, u2);
        const double k4q1 = v1 + h * c.a, k4q2 = v2 + h * c.b;
        const dc_pair e = deriv(p, dist, ts + h, q2 + h * k3q2, k4q1, k4q2, u1, u2);
        q1 += h / 6.0 * (v1 + 2.0 * k2q1 + 2.0 * k3q1 + k4q1);
        q2 += h / 6.0 * (v2 + 2.0 * k2q2 + 2.0 * k3q2 + k4q2);
        v1 += h / 6.0 * (a.a + 2.0 * b.a + 2.0 * c.a + e.a);
        v2 += h / 6.0 * (a.b + 2.0 * b.b + 2.0 * c.b + e.b);
    }
    x[0] = q1;
    x[1] = q2;
    x[2] = v1;
    x[3] = v2;
}

void dc_advance(const double *p, const double *dist, double *x, double t, double h, double frac,
                double ue1, double ue2, double ul1, double ul2, int64_t substeps)
{
    if (frac > 0.0) {
        /* nearbyint rounds half to even, as Python's round() */
        int64_t n_early = (int64_t)nearbyint((double)substeps * frac);
        if (n_early < 1)
            n_early = 1;
        int64_t n_late = substeps - n_early;
        if (n_late < 1)
            n_late = 1;
        dc_rk4_hold(p, dist, x, t, frac * h, ue1, ue2, n_early);
        dc_rk4_hold(p, dist, x, t + frac * h, (1.0 - frac) * h, ul1, ul2, n_late);
    } else {
        dc_rk4_hold(p, dist, x, t, h, ul1, ul2, substeps);
    }
}

/* --- delay_line ring: hist is (H, 2), *count the number of pushes ---------------- */

static inline void ring_push(double *hist, int64_t H, double *count, double u1, double u2)
{
    const int64_t n = (int64_t)count[0];
    const int64_t i = n % H;
    hist[2 * i] = u1;
    hist[2 * i + 1] = u2;
    count[0] = (double)(n + 1);
}

static inline dc_pair ring_get(const double *hist, int64_t H, const double *count, int64_t j)
{
    const int64_t n = (int64_t)count[0];
    dc_pair out = {0.0, 0.0};
    if (j >= n || j >= H)
        return out;
    const int64_t i = (n - 1 - j) % H;
    out.a = hist[2 * i];
    out.b = hist[2 * i + 1];
    return out;
}

/* delay_line.split_samples */
static inline void split_samples(double samples, double snap, int64_t *d, double *f)
{
    double dd = floor(samples);
    double ff = samples - dd;
    if (ff < snap) {
        ff = 0.0;
    } else if (ff > 1.0 - snap) {
        dd += 1.0;
        ff = 0.0;
    }
    *d = (int64_t)dd;
    *f = ff;
}

/* --- laws.law_command / law_pushed / law_sent, controllers.law_step / hold_periods --- */

static inline dc_pair law_command(const double *g, double *s, const double *hist, int64_t H, double h, double t,
                                  double e1, double e2, double de1, double de2)
{
    const int64_t code = (int64_t)g[G_KIND];
    dc_pair u = {NAN, NAN};
    if (code == LAW_PID || code == LAW_PID_CTR) {
        const double r1 = de1 + g[G_A1] * e1;
        const double r2 = de2 + g[G_A2] * e2;
        if (s[S_STARTED] == 0.0) {
            s[S_E01] = r1;
            s[S_E02] = r2;
        } else {
            const double dt = t - s[S_TPREV];
            s[S_I1] += dt * s[S_G1];
            s[S_I2] += dt * s[S_G2];
        }
        u.a = g[G_K1] * (r1 + s[S_I1]) - g[G_K1] * s[S_E01];
        u.b = g[G_K2] * (r2 + s[S_I2]) - g[G_K2] * s[S_E02];
    } else if (code == LAW_PD || code == LAW_PD_CTR) {
        double w1 = 0.0, w2 = 0.0;
        if (code == LAW_PD_CTR) {
            const dc_pair a = ring_get(hist, H, s + S_COUNT, (int64_t)g[G_DHAT]);
            w1 = h * (s[S_W1] + g[G_FHAT] * a.a);
            w2 = h * (s[S_W2] + g[G_FHAT] * a.b);
        }
        u.a = g[G_K1] * (de1 + g[G_A1] * e1 - (g[G_B11] * w1 + g[G_B12] * w2));
        u.b = g[G_K2] * (de2 + g[G_A2] * e2 - (g[G_B21] * w1 + g[G_B22] * w2));
    }
    return u;
}

static inline void law_pushed(const double *g, double *s, const double *hist, int64_t H, double u1, double u2)
{
    const int64_t dhat = (int64_t)g[G_DHAT];
    if ((int64_t)g[G_KIND] == LAW_PD_CTR && dhat > 0) {
        const dc_pair a = ring_get(hist, H, s + S_COUNT, dhat);
        s[S_W1] += u1 - a.a;
        s[S_W2] += u2 - a.b;
    }
}

static inline void law_sent(const double *g, double *s, const double *hist, int64_t H, double q2, double e1,
                            double e2, double de1, double de2, double u1, double u2)
{
    const int64_t code = (int64_t)g[G_KIND];
    if (code == LAW_PID || code == LAW_PID_CTR) {
        s[S_G1] = g[G_C1] * (de1 + g[G_A1] * e1);
        s[S_G2] = g[G_C2] * (de2 + g[G_A2] * e2);
        if (code == LAW_PID_CTR) {
            const int64_t dhat = (int64_t)g[G_DHAT];
            const double fhat = g[G_FHAT];
            const dc_pair a = ring_get(hist, H, s + S_COUNT, dhat);
            const dc_pair c = ring_get(hist, H, s + S_COUNT, dhat + 1);
            const double x1 = (1.0 - fhat) * a.a + fhat * c.a - u1;
            const double x2 = (1.0 - fhat) * a.b + fhat * c.b - u2;
            /* arm.inverse_inertia */
            const double c2 = cos(q2);
            const double m11 = g[G_MP1] + 2.0 * g[G_MP3] * c2;
            const double m12 = g[G_MP2] + g[G_MP3] * c2;
            const double det = m11 * g[G_MP2] - m12 * m12;
            const double i11 = g[G_MP2] / det, i12 = -m12 / det, i22 = m11 / det;
            s[S_G1] += i11 * x1 + i12 * x2;
            s[S_G2] += i12 * x1 + i22 * x2;
        }
    }
}

dc_pair dc_law_step(const double *g, double *s, double *hist, int64_t H, double h, double t,
                    double q1, double q2, double dq1, double dq2, double qd1, double qd2,
                    double dqd1, double dqd2)
{
    dc_pair u = {0.0, 0.0};
    if (s[S_ABORTED] > 0.0)
        return u;
    const double e1 = qd1 - q1;
    const double e2 = qd2 - q2;
    const double de1 = dqd1 - dq1;
    const double de2 = dqd2 - dq2;
    u = law_command(g, s, hist, H, h, t, e1, e2, de1, de2);
    const double lim1 = g[G_LIM1];
    const double lim2 = g[G_LIM2];
    const int finite = isfinite(u.a) && isfinite(u.b);
    if (fabs(u.a) >= lim1 || fabs(u.b) >= lim2 || !finite) {
        s[S_HITS] += 1.0;
        if (g[G_POLICY] > 0.0 || !finite) {
            s[S_ABORTED] = 1.0;
            s[S_ABORT_T] = t;
            s[S_STARTED] = 1.0;
            s[S_TPREV] = t;
            u.a = 0.0;
            u.b = 0.0;
            return u;
        }
        u.a = py_min(py_max(u.a, -lim1), lim1);
        u.b = py_min(py_max(u.b, -lim2), lim2);
    }
    ring_push(hist, H, s + S_COUNT, u.a, u.b);
    law_pushed(g, s, hist, H, u.a, u.b);
    law_sent(g, s, hist, H, q2, e1, e2, de1, de2, u.a, u.b);
    s[S_STARTED] = 1.0;
    s[S_TPREV] = t;
    return u;
}

/* controllers.set_window */
void dc_set_window(double *g, double *s, const double *hist, int64_t H, int64_t d, double f)
{
    const int same = (int64_t)g[G_DHAT] == d;
    g[G_DHAT] = (double)d;
    g[G_FHAT] = f;
    const int64_t n = (int64_t)g[G_SN];
    if (n > 0) {
        const double x = (double)d + f;
        int64_t i = 0;
        while (i + 1 < n && g[G_SCHED + (i + 1) * G_SCHED_WIDTH] <= x)
            ++i;
        const int64_t p0 = G_SCHED + i * G_SCHED_WIDTH;
        int64_t p1 = p0;
        double w = 0.0;
        if (i + 1 < n && x > g[p0]) {
            p1 = p0 + G_SCHED_WIDTH;
            w = (x - g[p0]) / (g[p1] - g[p0]);
        }
        for (int64_t j = 0; j < G_SCHED_WIDTH - 1; ++j) {
            const double a = g[p0 + 1 + j], b = g[p1 + 1 + j];
            g[G_K1 + j] = g[G_BASE + j] * (a + (b - a) * w);
        }
    }
    if ((int64_t)g[G_KIND] == LAW_PD_CTR && !same) {
        double w1 = 0.0, w2 = 0.0;
        for (int64_t j = 0; j < d; ++j) {
            const dc_pair a = ring_get(hist, H, s + S_COUNT, j);
            w1 += a.a;
            w2 += a.b;
        }
        s[S_W1] = w1;
        s[S_W2] = w2;
    }
}

static void hold_periods(const double *g, double *s, double *hist, int64_t H, int64_t periods, double u1, double u2)
{
    if (s[S_ABORTED] > 0.0)
        return;
    for (int64_t k = 0; k < periods; ++k) {
        ring_push(hist, H, s + S_COUNT, u1, u2);
        law_pushed(g, s, hist, H, u1, u2);
    }
}

/* --- sensing ------------------------------------------------------------------------ */

static inline double quantise(double q, double lsb)
{
    if (lsb > 0.0)
        return floor(q / lsb + 0.5) * lsb;
    return q;
}

static inline double lowpass(double y, double x, double a) { return a * y + (1.0 - a) * x; }

typedef struct {
    double q1, q2, v1, v2;
} dc_quad;

static inline dc_quad measure(const double *sp, double *ss, double h, double q1, double q2, double dq1,
                              double dq2)
{
    const double m1 = quantise(q1, sp[N_LSB]);
    const double m2 = quantise(q2, sp[N_LSB]);
    if (ss[N_STARTED] == 0.0) {
        ss[N_V1] = dq1;
        ss[N_V2] = dq2;
        ss[N_STARTED] = 1.0;
    } else {
        ss[N_V1] = lowpass(ss[N_V1], (m1 - ss[N_Q1]) / h, sp[N_FILT]);
        ss[N_V2] = lowpass(ss[N_V2], (m2 - ss[N_Q2]) / h, sp[N_FILT]);
    }
    ss[N_Q1] = m1;
    ss[N_Q2] = m2;
    dc_quad out = {m1, m2, ss[N_V1], ss[N_V2]};
    return out;
}

static inline dc_pair actuate(const double *sp, double q1, double q2, double u1, double u2, double n1, double n2)
{
    if (sp[N_RA1] != 0.0)
        u1 += sp[N_RA1] * sin(sp[N_RN1] * q1);
    if (sp[N_RA2] != 0.0)
        u2 += sp[N_RA2] * sin(sp[N_RN2] * q2);
    dc_pair out = {u1 + n1, u2 + n2};
    return out;
}

/* The two commands in effect over step k (the earlier a, the later c) as the arm gets them: clamped to the
   torque limits, then through the actuator of the sensing model when it is on (one rule for every loop). */
static inline void to_arm(const double *plim, const double *sp, const double *noise, int64_t k, const double *x,
                          dc_pair *a, dc_pair *c)
{
    a->a = clamp(a->a, plim[0]);
    a->b = clamp(a->b, plim[1]);
    c->a = clamp(c->a, plim[0]);
    c->b = clamp(c->b, plim[1]);
    if (sp[N_ON] > 0.0) {
        double n1 = 0.0, n2 = 0.0;
        if (sp[N_NOISE] > 0.0) {
            n1 = noise[2 * k];
            n2 = noise[2 * k + 1];
        }
        *a = actuate(sp, x[0], x[1], a->a, a->b, n1, n2);
        *c = actuate(sp, x[0], x[1], c->a, c->b, n1, n2);
    }
}

/* --- delay_estimator: _push, _estimate, _fit, _follow, estimator_step ------------- */

typedef struct {
    int ok;
    double delay, conf, shift, valid;
} dc_fit;

static inline double dot(const double *a, const double *b, int64_t n)
{
    double acc = 0.0;
    for (int64_t k = 0; k < n; ++k)
        acc += a[k] * b[k];
    return acc;
}

/* numpy.correlate(u, y, 'valid') and correlate(u * u, w, 'valid') at shifts m0 .. m0 + nb - 1 (nb <= LAGS):
 * one pass over the window for LAGS shifts, each its own sum in the order k = 0, 1, ... */
enum { LAGS = 8 };

static void correlate_lags(const double *u, const double *y, const double *w, int64_t n, int64_t m0, int64_t nb,
                           double *cross, double *energy)
{
    double c[LAGS] = {0.0}, e[LAGS] = {0.0};
    if (nb == LAGS) {
        for (int64_t k = 0; k < n; ++k) {
            const double yk = y[k], wk = w[k];
            const double *uk = u + m0 + k;
            for (int64_t b = 0; b < LAGS; ++b) {
                const double v = uk[b];
                c[b] += v * yk;
                e[b] += v * v * wk;
            }
        }
    } else {
        for (int64_t k = 0; k < n; ++k) {
            const double yk = y[k], wk = w[k];
            const double *uk = u + m0 + k;
            for (int64_t b = 0; b < nb; ++b) {
                const double v = uk[b];
                c[b] += v * yk;
                e[b] += v * v * wk;
            }
        }
    }
    for (int64_t b = 0; b < nb; ++b) {
        cross[b] = c[b];
        energy[b] = e[b];
    }
}

static dc_fit est_fit(const double *ep, const double *es, double *eb, int64_t lo, int64_t hi)
{
    dc_fit out = {0, 0.0, 0.0, 0.0, 0.0};
    const int64_t n = (int64_t)ep[E_WINDOW], size = (int64_t)ep[E_SIZE], L = 2 * size;
    const int64_t end = (int64_t)es[ES_COUNT] % size + size; /* one past the newest sample */
    const double *w = eb + EB_W * L + end - n;
    double nv = 0.0;
    for (int64_t k = 0; k < n; ++k)
        nv += w[k];
    const int64_t nvalid = (int64_t)nv;
    if (nvalid < n / 2)
        return out;
    const int64_t M = hi - lo; /* e_sum[i] <-> shift lo + i */
    double *e_sum = eb + EB_SCRATCH * L;
    for (int64_t i = 0; i <= M; ++i)
        e_sum[i] = 0.0;
    const double *useg[2], *y[2];
    double scale[2];
    int any = 0;
    for (int64_t j = 0; j < 2; ++j) {
        useg[j] = eb + (EB_U1 + j) * L + end - n - hi; /* u_{k-s} for s in [lo, hi] */
        y[j] = eb + (EB_Y1 + j) * L + end - n;
    }
    for (int64_t j = 0; j < 2; ++j) {
        const double *uj = useg[j], *uw = useg[j] + M;
        double x = 0.0;
        for (int64_t k = 0; k + 1 < n; ++k) {
            const double du = uw[k + 1] - uw[k];
            x += du * du;
        }
        if (x <= ep[E_MINEXC] * ep[E_MINEXC] * (double)(n - 1)) {
            scale[j] = 0.0;
            continue;
        }
        const double a = dot(y[j], y[j], n);
        for (int64_t m0 = 0; m0 <= M; m0 += LAGS) {
            const int64_t nb = M + 1 - m0 < LAGS ? M + 1 - m0 : LAGS;
            double cross[LAGS], energy[LAGS];
            correlate_lags(uj, y[j], w, n, m0, nb, cross, energy);
            for (int64_t b = 0; b < nb; ++b)
                e_sum[M - (m0 + b)] += (a - 2.0 * cross[b] + energy[b]) / x;
        }
        scale[j] = 1.0 / x;
        any = 1;
    }
    if (!any)
        return out;
    int64_t mi = 0;
    for (int64_t i = 1; i <= M; ++i)
        if (e_sum[i] < e_sum[mi])
            mi = i;
    const int64_t s = lo + mi;
    double res = INFINITY, shift = (double)s;
    for (int64_t s0 = s - 1; s0 <= s; ++s0) { /* the intervals [s0, s0 + 1] beside the best whole shift */
        if (s0 < lo || s0 + 1 > hi)
            continue;
        double p = 0.0, q = 0.0, r0 = 0.0;
        for (int64_t j = 0; j < 2; ++j) {
            const double *a = useg[j] + hi - s0, *c = useg[j] + hi - s0 - 1;
            for (int64_t k = 0; k < n; ++k) {
                const double d0 = y[j][k] - w[k] * a[k];
                const double ya = d0 * scale[j];
                const double dc = w[k] * (c[k] - a[k]);
                p += ya * dc;
                q += dc * scale[j] * dc;
                r0 += ya * d0;
            }
        }
        const double f = q > 0.0 ? py_min(py_max(p / q, 0.0), 1.0) : 0.0;
        const double r = r0 - 2.0 * f * p + f * f * q;
        if (r < res) {
            res = r;
            shift = (double)s0 + f;
        }
    }
    if (!isfinite(res)) {
        res = e_sum[mi];
        shift = (double)s;
    }
    double e_far = 0.0, e_max = e_sum[0];
    int far = 0;
    for (int64_t i = 0; i <= M; ++i) {
        e_max = py_max(e_max, e_sum[i]);
        if (fabs((double)(lo + i) - shift) >= 2.0 && (!far || e_sum[i] < e_far)) {
            e_far = e_sum[i];
            far = 1;
        }
    }
    if (!far)
        e_far = e_max;
    double conf = e_far > 0.0 ? 1.0 - py_max(res, 0.0) / e_far : 0.0;
    conf = py_min(py_max(conf, 0.0), 1.0);
    out.ok = 1;
    out.delay = (shift - (double)LAG) * ep[E_PERIOD];
    out.conf = conf;
    out.shift = shift;
    out.valid = (double)nvalid;
    return out;
}

static int est_estimate(const double *ep, double *es, double *eb)
{
    const int64_t smin = (int64_t)ep[E_SMIN], top = (int64_t)ep[E_SMAX], track = (int64_t)ep[E_TRACK];
    if ((int64_t)es[ES_COUNT] < (int64_t)ep[E_WINDOW] + top)
        return 0;
    int64_t lo = smin, hi = top;
    if (track && es[ES_HAVE] > 0.0 && es[ES_CONF] >= ep[E_MINCONF]) {
        const int64_t c = (int64_t)nearbyint(es[ES_SHIFT]);
        lo = c - track > smin ? c - track : smin;
        hi = c + track < top ? c + track : top;
    }
    dc_fit got = est_fit(ep, es, eb, lo, hi);
    if (got.ok && (lo != smin || hi != top)) {
        const int64_t r = (int64_t)nearbyint(got.shift);
        if (!(lo < r && r < hi))
            got = est_fit(ep, es, eb, smin, top); /* the best is on the edge: it may lie outside */
    }
    es[ES_ESTIMATES] += 1.0;
    if (!got.ok) {
        es[ES_NOEXC] += 1.0;
        es[ES_HAVE] = 0.0;
    } else {
        es[ES_HAVE] = 1.0;
        es[ES_DELAY] = got.delay;
        es[ES_CONF] = got.conf;
        es[ES_SHIFT] = got.shift;
        es[ES_VALID] = got.valid;
    }
    return 1;
}

static int est_push(const double *ep, double *es, double *eb, double u1, double u2, double y1, double y2, int valid)
{
    const int ok = valid && isfinite(y1) && isfinite(y2) && fabs(y1) < ep[E_LIM1] && fabs(y2) < ep[E_LIM2];
    const int64_t size = (int64_t)ep[E_SIZE], L = 2 * size;
    int64_t count = (int64_t)es[ES_COUNT];
    const int64_t i = count % size, j = i + size;
    eb[EB_U1 * L + i] = eb[EB_U1 * L + j] = u1;
    eb[EB_U2 * L + i] = eb[EB_U2 * L + j] = u2;
    eb[EB_Y1 * L + i] = eb[EB_Y1 * L + j] = ok ? y1 : 0.0;
    eb[EB_Y2 * L + i] = eb[EB_Y2 * L + j] = ok ? y2 : 0.0;
    eb[EB_W * L + i] = eb[EB_W * L + j] = ok ? 1.0 : 0.0;
    count += 1;
    es[ES_COUNT] = (double)count;
    if (count % (int64_t)ep[E_EVERY] || count < (int64_t)ep[E_WINDOW] + (int64_t)ep[E_SMAX])
        return 0;
    return est_estimate(ep, es, eb);
}

static inline double follow_law(double tau_hat, int have, double confidence, double delay, double min_confidence,
                                double rate, double lo, double hi, double elapsed)
{
    const double target = have && confidence >= min_confidence ? delay : tau_hat;
    const double step = rate * elapsed;
    const double moved = tau_hat + py_min(py_max(target - tau_hat, -step), step);
    return py_min(py_max(moved, lo), hi);
}

int64_t dc_estimator_push(const double *ep, double *es, double *eb, double u1, double u2, double y1, double y2,
                          int64_t valid)
{
    return est_push(ep, es, eb, u1, u2, y1, y2, valid != 0);
}

int64_t dc_estimator_estimate(const double *ep, double *es, double *eb) { return est_estimate(ep, es, eb); }

int64_t dc_estimator_step(const double *ep, double *es, double *eb, double u1, double u2, double y1, double y2,
                          int64_t valid, int64_t tau_ns, double elapsed)
{
    est_push(ep, es, eb, u1, u2, y1, y2, valid != 0);
    const double moved = follow_law((double)tau_ns * 1e-9, es[ES_HAVE] > 0.0, es[ES_CONF], es[ES_DELAY],
                                    ep[E_MINCONF], ep[E_RATE], ep[E_MIN_DELAY], ep[E_MAX_DELAY], elapsed);
    return (int64_t)nearbyint(moved * 1e9);
}

/* --- simulate._run_one: run b of a batch, to its end or its abort ---------------- */

void dc_run_one(int64_t b, int64_t nsteps, const double *ref, const double *p, const double *dist,
                const double *plim, double *x, const double *gains, double *cstate, double *chist,
                int64_t Hc, double *dstate, double *dhist, int64_t Hd, const int64_t *dd,
                const double *df, double h, int64_t substeps, int64_t rec_every, double *rec,
                int64_t nrec, double *metrics, const double *sense, double *sstate, const double *noise,
                int64_t Hn)
{
    p += 7 * b;
    dist += 6 * b;
    plim += 2 * b;
    x += 4 * b;
    const double *g = gains + NG * b;
    double *s = cstate + NS * b;
    chist += 2 * Hc * b;
    dstate += b;
    dhist += 2 * Hd * b;
    const int64_t d = dd[b];
    const double f = df[b];
    rec += 8 * nrec * b;
    double *m = metrics + NM * b;
    const double *sp = sense + NN * b;
    double *ss = sstate + NNS * b;
    noise += 2 * Hn * b;
    for (int64_t k = 0; k < nsteps; ++k) {
        const double t = (double)k * h;
        const double *r = ref + 4 * k;
        const double qd1 = r[0], qd2 = r[1];
        const double e1 = qd1 - x[0];
        const double e2 = qd2 - x[1];
        dc_quad y = {x[0], x[1], x[2], x[3]};
        if (sp[N_ON] > 0.0)
            y = measure(sp, ss, h, x[0], x[1], x[2], x[3]);
        const dc_pair u = dc_law_step(g, s, chist, Hc, h, t, y.q1, y.q2, y.v1, y.v2, qd1, qd2, r[2], r[3]);
        m[M_SQ1] += e1 * e1;
        m[M_SQ2] += e2 * e2;
        m[M_MAX1] = py_max(m[M_MAX1], fabs(e1));
        m[M_MAX2] = py_max(m[M_MAX2], fabs(e2));
        m[M_N] += 1.0;
        if (s[S_ABORTED] > 0.0)
            return;
        m[M_PK1] = py_max(m[M_PK1], fabs(u.a));
        m[M_PK2] = py_max(m[M_PK2], fabs(u.b));
        ring_push(dhist, Hd, dstate, u.a, u.b);
        dc_pair a = ring_get(dhist, Hd, dstate, d);
        dc_pair c = ring_get(dhist, Hd, dstate, d + 1);
        to_arm(plim, sp, noise, k, x, &a, &c);
        if (rec_every > 0 && k % rec_every == 0) {
            double *o = rec + 8 * (k / rec_every);
            o[0] = x[0], o[1] = x[1], o[2] = x[2], o[3] = x[3];
            o[4] = u.a, o[5] = u.b, o[6] = a.a, o[7] = a.b;
        }
        dc_advance(p, dist, x, t, h, f, c.a, c.b, a.a, a.b, substeps);
    }
}

/* --- simulate._run_auto: one run whose predictor follows the delay estimate, or whose delay follows a schedule */

int64_t dc_run_auto(int64_t nsteps, const double *ref, const double *p, const double *dist, const double *plim,
                    double *x, double *g, double *s, double *chist, int64_t Hc, double *dstate, double *dhist,
                    int64_t Hd, int64_t d, double f, const int64_t *due, int64_t ndue, double *sent, double h,
                    int64_t substeps, double *rec, double *m, const double *sp, double *ss, const double *noise,
                    const double *ep, double *es, double *eb, int64_t tau_ns, int64_t estimating, double snap)
{
    double applied1 = 0.0, applied2 = 0.0, o1 = 0.0, o2 = 0.0;
    int64_t next = 0;
    for (int64_t k = 0; k < nsteps; ++k) {
        const double t = (double)k * h;
        const double *r = ref + 4 * k;
        double *o = rec + 11 * k;
        const double qd1 = r[0], qd2 = r[1];
        const double e1 = qd1 - x[0];
        const double e2 = qd2 - x[1];
        dc_quad y = {x[0], x[1], x[2], x[3]};
        if (sp[N_ON] > 0.0)
            y = measure(sp, ss, h, x[0], x[1], x[2], x[3]);
        o[8] = (double)tau_ns * 1e-9;
        if (estimating) {
            int64_t wd;
            double wf;
            split_samples((double)tau_ns * 1e-9 / h, snap, &wd, &wf);
            dc_set_window(g, s, chist, Hc, wd, wf);
        }
        const dc_pair u = dc_law_step(g, s, chist, Hc, h, t, y.q1, y.q2, y.v1, y.v2, qd1, qd2, r[2], r[3]);
        m[M_SQ1] += e1 * e1;
        m[M_SQ2] += e2 * e2;
        m[M_MAX1] = py_max(m[M_MAX1], fabs(e1));
        m[M_MAX2] = py_max(m[M_MAX2], fabs(e2));
        m[M_N] += 1.0;
        if (estimating)
            tau_ns = dc_estimator_step(ep, es, eb, u.a, u.b, applied1, applied2, 1, tau_ns, h);
        if (s[S_ABORTED] > 0.0)
            return tau_ns;
        m[M_PK1] = py_max(m[M_PK1], fabs(u.a));
        m[M_PK2] = py_max(m[M_PK2], fabs(u.b));
        dc_pair a, c;
        double frac;
        if (ndue == 0) {
            ring_push(dhist, Hd, dstate, u.a, u.b);
            a = ring_get(dhist, Hd, dstate, d);
            c = ring_get(dhist, Hd, dstate, d + 1);
            frac = f;
        } else {
            sent[2 * k] = u.a;
            sent[2 * k + 1] = u.b;
            while (next <= k && due[next] <= k) {
                o1 = sent[2 * next];
                o2 = sent[2 * next + 1];
                next += 1;
            }
            a.a = c.a = o1;
            a.b = c.b = o2;
            frac = 0.0;
        }
        to_arm(plim, sp, noise, k, x, &a, &c);
        o[0] = x[0], o[1] = x[1], o[2] = x[2], o[3] = x[3];
        o[4] = u.a, o[5] = u.b, o[6] = a.a, o[7] = a.b;
        o[9] = es[ES_HAVE] > 0.0 ? es[ES_DELAY] : NAN;
        dc_advance(p, dist, x, t, h, frac, c.a, c.b, a.a, a.b, substeps);
        applied1 = frac * c.a + (1.0 - frac) * a.a;
        applied2 = frac * c.b + (1.0 - frac) * a.b;
    }
    return tau_ns;
}

/* --- replay.replay_loop ---------------------------------------------------------- */

int64_t dc_replay_loop(double *g, double *s, double *hist, double *s_bak, double *hist_bak, int64_t H,
                       double h, int64_t n, const int64_t *stamps, const double *q, const double *dq,
                       const double *qr, const double *dqr, const int8_t *plan, const int64_t *held,
                       const int64_t *dhat, const double *fhat, double *out, int8_t *status)
{
    int64_t resets = 0;
    int faulted = 0;
    const int64_t never = -((int64_t)1 << 62);
    int64_t last = never;
    int64_t tb = never;
    for (int64_t i = 0; i < n; ++i) {
        if (held[i] > 0) {
            const dc_pair a = ring_get(hist, H, s + S_COUNT, 0);
            hold_periods(g, s, hist, H, held[i], a.a, a.b);
        }
        const int8_t p = plan[i];
        if (p == P_SKIP) {
            out[2 * i] = NAN;
            out[2 * i + 1] = NAN;
            status[i] = NOT_REPRODUCED;
            continue;
        }
        if (p == P_CHECK) {
            for (int64_t j = 0; j < NS; ++j)
                s_bak[j] = s[j];
            for (int64_t j = 0; j < 2 * H; ++j)
                hist_bak[j] = hist[j];
        }
        const int64_t was_resets = resets;
        if (p != P_ZERO) {
            if (p == P_RESET || stamps[i] < last) {
                for (int64_t j = 0; j < NS; ++j)
                    s[j] = 0.0;
                for (int64_t j = 0; j < 2 * H; ++j)
                    hist[j] = 0.0;
                if (last > never)
                    resets += 1;
                faulted = 0;
            }
            if (faulted) {
                s[S_I1] = 0.0;
                s[S_I2] = 0.0;
                s[S_E01] = 0.0;
                s[S_E02] = 0.0;
                s[S_G1] = 0.0;
                s[S_G2] = 0.0;
                s[S_TPREV] = 0.0;
                s[S_STARTED] = 0.0;
            }
            if (dhat[i] >= 0)
                dc_set_window(g, s, hist, H, dhat[i], fhat[i]);
            const int64_t t0 = tb == never ? stamps[i] : tb;
            const double t = (double)(stamps[i] - t0) * 1e-9;
            const dc_pair u = dc_law_step(g, s, hist, H, h, t, q[2 * i], q[2 * i + 1], dq[2 * i], dq[2 * i + 1],
                                          qr[2 * i], qr[2 * i + 1], dqr[2 * i], dqr[2 * i + 1]);
            if (p != P_CHECK || (u.a == 0.0 && u.b == 0.0)) {
                out[2 * i] = u.a;
                out[2 * i + 1] = u.b;
                status[i] = COMPUTED;
                faulted = 0;
                last = stamps[i];
                tb = t0;
                continue;
            }
            for (int64_t j = 0; j < NS; ++j)
                s[j] = s_bak[j];
            for (int64_t j = 0; j < 2 * H; ++j)
                hist[j] = hist_bak[j];
            resets = was_resets;
        }
        hold_periods(g, s, hist, H, 1, 0.0, 0.0);
        out[2 * i] = 0.0;
        out[2 * i + 1] = 0.0;
        status[i] = last == never ? NO_INPUT : FAULT_ZERO;
        faulted = 1;
    }
    return resets;
}
