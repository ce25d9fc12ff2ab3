/*
 * RCCI engine cycle model: fmu_plant/engine.py in C (see engine.h). Each function names the
 * engine.py method it implements; expressions keep engine.py's order of operations.
 */
#include "engine.h"
#include "vec_math.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

#define N_INT ENGINE_N_INTERVALS
#define N_NODES ENGINE_N_NODES
#define DEG ENGINE_MOT_DEG
#define PI 3.141592653589793

/* EngineParameters (engine.py; sources in MODEL.md) */
static const double BORE = 0.086, STROKE = 0.086, ROD = 0.1455, CR = 9.2; /* [m], [-] */
static const double THETA_IVC = -132.0, THETA_EVO = 132.0, DTHETA = 1.0;  /* [CAD aTDC] */
static const double X_R = 0.04, P_EXH = 101.3, KAPPA_EXH = 0.75;         /* [-], [kPa], [-] */
static const double GAMMA0 = 1.38, GAMMA1 = 7.0e-5;                       /* gamma(T) = g0 - g1 (T - 300) */
static const double T_WALL = 420.0, C_WHT = 1.3;                          /* [K], Woschni multiplier */
static const double A0 = 3.4e-8, N_P = 1.0, E_IGN = 10000.0;              /* [s], [-], [K] */
static const double PR_REF = 20.0, PHI_REF = 0.65, SOI_REF = 40.0;        /* [%], [-], [CAD bTDC] */
static const double K_PR = 0.02, K_PHI = 0.2, K_SOI = 1.3, SOI_OFF = 5.0;
static const double THETA_SOC_LATE = 20.0;                                /* [CAD aTDC] */
static const double WIEBE_A = 6.908, WIEBE_M = 2.0; /* fired() writes z^(WIEBE_M + 1) as z * z * z */
static const double DUR_REF = 18.0, T_DUR_REF = 740.0, E_DUR = 6000.0, K_DUR_PHI = 0.3; /* [CAD], [K], [K] */
static const double ETA_MAX = 0.86, PHI_ETA = 0.15;
static const double THETA_QUENCH = 35.0, W_QUENCH = 3.0, MISFIRE_BF = 0.5; /* [CAD aTDC], [CAD], [-] */
static const double CV_SHARE_TIVC = 0.5;
static const double CA50_MISFIRE = 30.0; /* [CAD aTDC] reported for a cycle without SOC */
static const double R_GAS = 287.0;       /* [J/(kg K)] */
static const double AFR_ST_ISO = 15.05, AFR_ST_HEP = 15.13, LHV_ISO = 44.3e6, LHV_HEP = 44.6e6; /* [J/kg] */
static const double C1 = 2.28, C2 = 3.24e-3 / 6.0; /* Woschni */

/* The functions of one cycle are inlined into cycle(), which is compiled twice on x86_64 with gcc or
   clang: for SSE2 and for AVX2, chosen at run time. Without FMA contraction (ISO C mode) both do the
   same IEEE operations, so they give the same bits. */
#if defined(__GNUC__) && defined(__x86_64__)
#define CYCLE_PART static inline __attribute__((always_inline))
#else
#define CYCLE_PART static
#endif

/* max/min of finite numbers (inlined, unlike fmax/fmin) */
CYCLE_PART double max_of(double a, double b) { return a > b ? a : b; }
CYCLE_PART double min_of(double a, double b) { return a < b ? a : b; }

#define G300 (GAMMA0 + 300.0 * GAMMA1) /* gamma of the linear fit at 0 K */

/* engine.py _gamma: specific-heat ratio at T [K], floored at 1.2 */
CYCLE_PART double gamma_of(double T)
{
    return max_of(G300 - GAMMA1 * T, 1.2);
}

/* engine.py vol(): cylinder volume [m^3] at crank angle t [CAD] */
static double volume(double t, double A_p, double V_c)
{
    double a = STROKE / 2.0, r = t * (PI / 180.0), as = a * sin(r);
    double s = a * cos(r) + sqrt(pow(ROD, 2.0) - as * as);
    return V_c + A_p * (ROD + a - s);
}

/* engine.py _precompute */
static void precompute(EngineModel *m)
{
    const EngineSettings *c = &m->settings;
    double A_p = PI * pow(BORE, 2.0) / 4.0, V_c, lnV[N_NODES], x_p = c->PR / 100.0;
    double dt = DTHETA / (6.0 * c->N_e), h_pref = C_WHT * 3.26 * pow(BORE, -0.2);
    long double a300; /* exp(G300 dlnV) to the extended precision's 64 bits where long double has them */
    int j;
    m->V_d = A_p * STROKE;
    V_c = m->V_d / (CR - 1.0);
    for (j = 0; j < N_NODES; j++) {
        m->theta[j] = THETA_IVC + DTHETA * (double)j;
        m->V[j] = volume(m->theta[j], A_p, V_c);
        lnV[j] = log(m->V[j]);
    }
    for (j = 0; j < N_INT; j++) {
        double Vm = volume(0.5 * (m->theta[j] + m->theta[j + 1]), A_p, V_c);
        double Aw = 2.0 * A_p + 4.0 * Vm / BORE;
        m->lnVm[j] = log(Vm);
        m->dlnV[j] = lnV[j] - lnV[j + 1];
        m->dlnVm1[j] = m->lnVm[j] - lnV[j + 1];
        m->dV[j] = m->V[j + 1] - m->V[j];
        m->ln_hA[j] = log(h_pref * pow(1e-3, 0.8) * Aw * dt);
        m->b300[j] = exp(G300 * m->dlnVm1[j] - m->lnVm[j]);
        a300 = expl((long double)(G300 * m->dlnV[j]));
        m->a300[j] = (double)a300;
        m->a300_lo[j] = (double)(a300 - m->a300[j]);
    }
    m->Sp = 2.0 * STROKE * c->N_e / 60.0;
    m->V_ivc = m->V[0];
    for (m->i_late = 0; m->i_late < N_NODES && m->theta[m->i_late] < THETA_SOC_LATE; m->i_late++)
        ;
    m->LHV = x_p * LHV_ISO + (1.0 - x_p) * LHV_HEP;
    m->AFR_st = x_p * AFR_ST_ISO + (1.0 - x_p) * AFR_ST_HEP;
    m->P_ivc = c->P_in * 1e3;
    m->frac50 = pow(log(2.0) / WIEBE_A, 1.0 / (WIEBE_M + 1.0));
    m->P_exh_Pa = P_EXH * 1e3;
    m->lnA_base = log(A0) + K_PR * (c->PR - PR_REF);
    m->ln6N_patm = log(6.0 * c->N_e) + N_P * log(101325.0);
}

/* engine.py _solve_p: p [Pa] at nodes j0..n (p[0] = p0) for interval gamma and heat input dQ [J]
   (arrays over intervals j0..n-1, index 0 = interval j0); returns the work [J] of p over them (work()). engine.py's exp(g dlnV) and exp(g dlnVm1 - lnVm)
   are exp(G300 dlnV) and exp(G300 dlnVm1 - lnVm) (precompute) times 1 + expm1((g - G300) dlnV) and
   1 + expm1((g - G300) dlnVm1), whose arguments are below 0.006 in magnitude (vm_expm1_small); with
   exp(G300 dlnV) in two parts (a300 + a300_lo) the factors of P come out correctly rounded but for a small
   fraction of them, as numpy's exp gives them, so that the running product P follows engine.py's. */
CYCLE_PART double solve_p(const EngineModel *m, double p0, const double *gam, const double *dQ, int j0, double *p)
{
    double P = 1.0, s = 0.0, W = 0.0, a[N_INT], b[N_INT];
    uint64_t outside = 0;
    int i, n = N_INT - j0;
    for (i = 0; i < n; i++) {
        double ra = (gam[i] - G300) * m->dlnV[j0 + i], rb = (gam[i] - G300) * m->dlnVm1[j0 + i];
        outside |= vm_expm1_small_outside(ra) | vm_expm1_small_outside(rb);
        a[i] = m->a300[j0 + i] + (m->a300[j0 + i] * vm_expm1_small(ra) + m->a300_lo[j0 + i]);
        b[i] = (gam[i] - 1.0) * dQ[i] * (m->b300[j0 + i] + m->b300[j0 + i] * vm_expm1_small(rb));
    }
    for (i = 0; outside && i < n; i++) { /* libm's expm1 where the series does not cover the argument */
        double ra = (gam[i] - G300) * m->dlnV[j0 + i], rb = (gam[i] - G300) * m->dlnVm1[j0 + i];
        a[i] = m->a300[j0 + i] + (m->a300[j0 + i] * expm1(ra) + m->a300_lo[j0 + i]);
        b[i] = (gam[i] - 1.0) * dQ[i] * (m->b300[j0 + i] + m->b300[j0 + i] * expm1(rb));
    }
    p[0] = p0;
    for (i = 0; i < n; i++) { /* P = cumprod(exp(g dlnV)), s = cumsum(b / P) and W in one loop: they overlap */
        P *= a[i];
        s += b[i] / P;
        p[i + 1] = (s + p0) * P;
        W += 0.5 * (p[i] + p[i + 1]) * m->dV[j0 + i];
    }
    return W;
}

/* engine.py _wall_heat: Woschni heat loss [J] per interval j0..n-1 on the trace (pp [Pa], TT [K]),
   p_mot the motored pressure on the same nodes */
CYCLE_PART void wall_heat(const EngineModel *m, const double *pp, const double *TT, const double *p_mot,
                          double T_ivc, int j0, double *dQw)
{
    double scale = C2 * m->V_d * T_ivc / (m->P_ivc * m->V_ivc), base = C1 * m->Sp;
    double pw[N_INT], Tm[N_INT], ln_pw[N_INT], ln_Tm[N_INT], arg[N_INT], h[N_INT];
    int i, n = N_INT - j0;
    for (i = 0; i < n; i++) {
        double pm = 0.5 * (pp[i] + pp[i + 1]), pmm = 0.5 * (p_mot[i] + p_mot[i + 1]);
        double w = base + scale * max_of(pm - pmm, 0.0);
        pw[i] = pm * w;
        Tm[i] = 0.5 * (TT[i] + TT[i + 1]);
    }
    vec_log(pw, ln_pw, n);
    vec_log(Tm, ln_Tm, n);
    for (i = 0; i < n; i++)
        arg[i] = (0.8 * ln_pw[i] - 0.55 * ln_Tm[i]) + m->ln_hA[j0 + i];
    vec_exp(arg, h, n);
    for (i = 0; i < n; i++)
        dQw[i] = h[i] * (Tm[i] - T_WALL);
}

/* engine.py _motored_direct: motored cycle with wall heat (Picard sweeps) */
static void motored_direct(const EngineModel *m, double T_ivc, double *pm, double *Tm, double *dQw)
{
    double mR = m->P_ivc * m->V_ivc / T_ivc, gam[N_INT], negQ[N_INT];
    int i, j, sweep;
    for (i = 0; i < N_INT; i++) {
        gam[i] = gamma_of(T_ivc) - 0.02;
        negQ[i] = 0.0;
    }
    solve_p(m, m->P_ivc, gam, negQ, 0, pm);
    for (j = 0; j < N_NODES; j++)
        Tm[j] = pm[j] * m->V[j] / mR;
    for (sweep = 0; sweep < 2; sweep++) {
        for (i = 0; i < N_INT; i++)
            gam[i] = gamma_of(0.5 * (Tm[i] + Tm[i + 1]));
        wall_heat(m, pm, Tm, pm, T_ivc, 0, dQw);
        for (i = 0; i < N_INT; i++)
            negQ[i] = -dQw[i];
        solve_p(m, m->P_ivc, gam, negQ, 0, pm);
        for (j = 0; j < N_NODES; j++)
            Tm[j] = pm[j] * m->V[j] / mR;
    }
}

/* engine.py _build_motored_table: Chebyshev table of the motored trace in T_ivc (the samples are
   stored in the coefficient arrays, then replaced by the coefficients, engine.py _chebyshev_coefficients:
   c_i = sum over k in order of (w_i T_i(x_k)) f_k, w_0 = 1 / (DEG + 1), w_i = 2 / (DEG + 1)) */
static void build_motored_table(EngineModel *m)
{
    double T_in = m->settings.T_in, lo, hi, xk, t[DEG + 1], w[DEG + 1][DEG + 1], lnmR[DEG + 1];
    int i, k, j;
    lo = (1.0 - X_R) * T_in + X_R * 250.0 - 80.0;
    hi = (1.0 - X_R) * T_in + X_R * 2600.0 + 80.0;
    lo = max_of(lo, 150.0);
    m->mot_lo = lo, m->mot_hi = hi;
    for (k = 0; k <= DEG; k++) {
        double pm[N_NODES], Tm[N_NODES], dQw[N_INT], T_k;
        xk = cos(PI * (double)(2 * k + 1) / (double)(2 * (DEG + 1)));
        T_k = 0.5 * (lo + hi) + 0.5 * (hi - lo) * xk;
        motored_direct(m, T_k, pm, Tm, dQw);
        for (j = 0; j < N_NODES; j++)
            m->cLP[k][j] = log(pm[j]);
        for (j = 0; j < N_INT; j++)
            m->cQW[k][j] = dQw[j];
        lnmR[k] = log(m->P_ivc * m->V_ivc / T_k);
        t[0] = 1.0, t[1] = xk;
        for (i = 2; i <= DEG; i++)
            t[i] = t[i - 1] * (2.0 * xk) - t[i - 2];
        for (i = 0; i <= DEG; i++)
            w[i][k] = (i ? 2.0 : 1.0) / (DEG + 1) * t[i];
    }
    for (i = 0; i <= DEG; i++) {
        m->c_lnmR[i] = 0.0;
        for (k = 0; k <= DEG; k++)
            m->c_lnmR[i] += w[i][k] * lnmR[k];
    }
    for (j = 0; j < N_NODES; j++) { /* in place, column by column */
        double lp[DEG + 1], qw[DEG + 1];
        for (i = 0; i <= DEG; i++) {
            lp[i] = qw[i] = 0.0;
            for (k = 0; k <= DEG; k++) {
                lp[i] += w[i][k] * m->cLP[k][j];
                if (j < N_INT)
                    qw[i] += w[i][k] * m->cQW[k][j];
            }
        }
        for (i = 0; i <= DEG; i++) {
            m->cLP[i][j] = lp[i];
            if (j < N_INT)
                m->cQW[i][j] = qw[i];
        }
    }
}

/* A cycle in progress (engine.py _cycle's locals). */
typedef struct {
    double T_ivc, mR, mf, phi, SOI, FQ, th_start;
    double p_mot[N_NODES], T_mot[N_NODES], lnp_mot[N_NODES];
    double W_mot[N_NODES]; /* [J] motored work over the intervals before node j, j <= i_late + 1 */
    double t[DEG + 1];     /* the Chebyshev basis at T_ivc, if tabled */
    double dQw_mot[N_INT]; /* [J] the motored wall heat, if not tabled (motored_wall_heat) */
    int tabled, ignited;
} Cycle;

/* engine.py _motored: motored trace at T_ivc [K] from the table (direct outside its range), and ln p
   (the table's value, which engine.py's knock integral recovers as log(exp(.))); T = p V / (m R) with
   ln(m R) from its own table. The wall heat: motored_wall_heat. */
CYCLE_PART void motored(const EngineModel *m, double T_ivc, Cycle *cy)
{
    double x, *t = cy->t, lnmR = 0.0, inv_mR;
    int k, j;
    cy->tabled = m->mot_lo <= T_ivc && T_ivc <= m->mot_hi;
    if (!cy->tabled) {
        motored_direct(m, T_ivc, cy->p_mot, cy->T_mot, cy->dQw_mot);
        vec_log(cy->p_mot, cy->lnp_mot, N_NODES);
        return;
    }
    x = (2.0 * T_ivc - m->mot_lo - m->mot_hi) / (m->mot_hi - m->mot_lo);
    t[0] = 1.0, t[1] = x;
    for (k = 2; k <= DEG; k++)
        t[k] = 2.0 * x * t[k - 1] - t[k - 2];
    vec_rows(t, DEG + 1, &m->cLP[0][0], N_NODES, cy->lnp_mot, N_NODES);
    for (k = 0; k <= DEG; k++)
        lnmR += t[k] * m->c_lnmR[k];
    inv_mR = exp(-lnmR);
    vec_exp(cy->lnp_mot, cy->p_mot, N_NODES);
    for (j = 0; j < N_NODES; j++)
        cy->T_mot[j] = cy->p_mot[j] * m->V[j] * inv_mR;
}

/* engine.py _motored's wall heat [J] of the intervals j0..n-1 (only the fired trace needs it) */
CYCLE_PART void motored_wall_heat(const EngineModel *m, const Cycle *cy, int j0, double *dQw)
{
    if (cy->tabled)
        vec_rows(cy->t, DEG + 1, &m->cQW[0][j0], N_INT, dQw, N_INT - j0);
    else
        memcpy(dQw, cy->dQw_mot + j0, (size_t)(N_INT - j0) * sizeof *dQw);
}

/* engine.py _cycle, SOC part: modified Livengood-Wu knock integral on the motored trace from the node js before
   theta_start (KI[0] = 0 there); also the motored work up to each node before the late limit (W_mot) */
CYCLE_PART void start_of_combustion(const EngineModel *m, Cycle *cy, double lnth, EngineCycle *out)
{
    double lnA, rate0, cum = 0.0, W = 0.0, KI[N_NODES], KI_start, target, fs, fr, SOC;
    double lnrate[N_NODES], rate[N_NODES];
    int il = m->i_late + 1, i, js, jf, n;
    lnA = m->lnA_base + K_SOI * (1.0 - (SOI_REF + SOI_OFF) / (cy->SOI + SOI_OFF)) -
          K_PHI * log(max_of(cy->phi, 1e-3) / PHI_REF);
    cy->th_start = max_of(THETA_IVC, -cy->SOI);
    js = (int)((cy->th_start - THETA_IVC) / DTHETA);
    if (js > il - 2)
        js = il - 2;
    n = il - js; /* nodes js..il-1 */
    for (i = 0; i < n; i++)
        lnrate[i] = min_of(N_P * cy->lnp_mot[js + i] - E_IGN / cy->T_mot[js + i] - (lnA + m->ln6N_patm), 50.0);
    vec_exp(lnrate, rate, n);
    rate0 = rate[0];
    cy->W_mot[0] = 0.0;
    for (i = 0; i < js; i++) {
        W += 0.5 * (cy->p_mot[i] + cy->p_mot[i + 1]) * m->dV[i];
        cy->W_mot[i + 1] = W;
    }
    for (i = 0; i < n; i++) { /* two running sums in one loop: their latencies overlap */
        cum += rate[i];
        KI[i] = (cum - 0.5 * (rate[i] + rate0)) * DTHETA;
        W += 0.5 * (cy->p_mot[js + i] + cy->p_mot[js + i + 1]) * m->dV[js + i];
        cy->W_mot[js + i + 1] = W;
    }
    fs = (cy->th_start - m->theta[js]) / DTHETA;
    KI_start = KI[0] + fs * (KI[1] - KI[0]);
    target = KI_start + exp(lnth);
    cy->ignited = cy->FQ > 0.0 && KI[n - 1] >= target;
    if (cy->ignited) {
        int j = 0, hi = n;
        double f;
        while (j < hi) { /* numpy searchsorted, side left: its binary search */
            int mid = j + ((hi - j) >> 1);
            if (KI[mid] < target)
                j = mid + 1;
            else
                hi = mid;
        }
        j = j < 1 ? 1 : (j > n - 1 ? n - 1 : j);
        f = (target - KI[j - 1]) / max_of(KI[j] - KI[j - 1], 1e-300);
        SOC = max_of(m->theta[js + j - 1] + f * DTHETA, cy->th_start);
    } else {
        SOC = THETA_SOC_LATE;
    }
    jf = (int)((SOC - THETA_IVC) / DTHETA);
    fr = (SOC - m->theta[jf]) / DTHETA;
    out->SOC = SOC;
    out->T_soc = cy->T_mot[jf] + fr * (cy->T_mot[jf + 1] - cy->T_mot[jf]);
    out->P_soc = (cy->p_mot[jf] + fr * (cy->p_mot[jf + 1] - cy->p_mot[jf])) * 1e-3;
}

/* W0 plus the work [J] of the trace p (nodes j0..j1) over intervals j0..j1-1 (trapezoids, summed in order) */
CYCLE_PART double work(const EngineModel *m, const double *p, int j0, int j1, double W0)
{
    double W = W0;
    int i;
    for (i = j0; i < j1; i++)
        W += 0.5 * (p[i - j0] + p[i - j0 + 1]) * m->dV[i];
    return W;
}

/* combustion.py _solve_fired_p: the fired trace pp [Pa] (nodes j0..n) for the heat input dQc - dQw [J], with
   the wall heat of an interval at most the gas's sensible energy above T_WALL at its start, none if the gas
   is colder (dQw cut in place where it is more); returns the work [J] of pp (work()) */
CYCLE_PART double solve_fired_p(const EngineModel *m, const Cycle *cy, const double *gam, const double *dQc,
                                double *dQw, int j0, double *pp)
{
    double net[N_INT], W;
    int i, n = N_INT - j0, above = 0;
    for (i = 0; i < n; i++)
        net[i] = dQc[i] - dQw[i];
    W = solve_p(m, cy->p_mot[j0], gam, net, j0, pp);
    for (i = 0; i < n; i++) /* dQw > max((p V - m R T_WALL) / (gamma - 1), 0) with gamma > 1: no division */
        above |= dQw[i] * (gam[i] - 1.0) > max_of(pp[i] * m->V[j0 + i] - cy->mR * T_WALL, 0.0);
    if (!above)
        return W;
    for (i = 0; i < n; i++) { /* p[j+1] = a p[j] + c (dQc - dQw), the recurrence of solve_p */
        double a = exp(gam[i] * m->dlnV[j0 + i]);
        double c = (gam[i] - 1.0) * exp(gam[i] * m->dlnVm1[j0 + i] - m->lnVm[j0 + i]);
        if (dQw[i] > 0.0)
            dQw[i] = min_of(dQw[i], max_of((pp[i] * m->V[j0 + i] - cy->mR * T_WALL) / (gam[i] - 1.0), 0.0));
        pp[i + 1] = a * pp[i] + c * (dQc[i] - dQw[i]);
    }
    return work(m, pp, j0, N_INT, 0.0);
}

/* engine.py _cycle, fired part from interval j0: Wiebe burn and Picard sweeps; returns work [J] and
   (p, T, gamma) at EVO */
CYCLE_PART double fired(const EngineModel *m, const Cycle *cy, int j0, double SOC, double dur, double eta_c,
                        double CA50, double *bf, double evo[3])
{
    double arg[N_NODES], xb[N_NODES], dQc[N_INT], dQw[N_INT], gam[N_INT], pp[N_NODES], TT[N_NODES], q;
    double Qtot, inv_mR = 1.0 / cy->mR, W = 0.0;
    int i, it, n = N_INT - j0, burning;
    q = 1.0 / (1.0 + exp(min_of((CA50 - THETA_QUENCH) / W_QUENCH, 50.0)));
    for (i = 0; i <= n; i++) {
        double z = max_of(m->theta[j0 + i] - SOC, 0.0) * (1.0 / dur);
        arg[i] = -WIEBE_A * (z * z * z); /* z^(wiebe_m + 1), wiebe_m = 2 */
    }
    for (burning = 0; burning <= n && !(arg[burning] < -40.0); burning++) /* arg falls with the crank angle */
        ;
    vec_expm1(arg, xb, burning);
    for (i = burning; i <= n; i++) /* expm1 of anything below -37.5 is -1 exactly (libm's too) */
        xb[i] = -1.0;
    for (i = 0; i <= n; i++)
        xb[i] = -xb[i] * q;
    *bf = xb[n];
    Qtot = eta_c * cy->mf * m->LHV;
    for (i = 0; i < n; i++) {
        dQc[i] = Qtot * (xb[i + 1] - xb[i]);
        gam[i] = gamma_of(0.5 * (cy->T_mot[j0 + i] + cy->T_mot[j0 + i + 1]));
    }
    motored_wall_heat(m, cy, j0, dQw);
    for (it = 0; it < 3; it++) {
        W = solve_fired_p(m, cy, gam, dQc, dQw, j0, pp);
        for (i = 0; i <= n; i++)
            TT[i] = pp[i] * m->V[j0 + i] * inv_mR;
        if (it < 2) {
            for (i = 0; i < n; i++)
                gam[i] = gamma_of(0.5 * (TT[i] + TT[i + 1]));
            wall_heat(m, pp, TT, cy->p_mot + j0, cy->T_ivc, j0, dQw);
        }
    }
    evo[0] = pp[n], evo[1] = TT[n], evo[2] = gam[n - 1];
    return cy->W_mot[j0] + W; /* j0 <= i_late */
}

/* engine.py _cycle: one closed cycle from the residual temperature T_res_prev [K];
   eps = (dT_ivc [K], ln knock threshold, relative efficiency) */
CYCLE_PART void cycle_body(const EngineModel *m, double T_res_prev, double SOI, double FQ, const double eps[3],
                           EngineCycle *out)
{
    Cycle cy;
    double m_cyl, m_air, phil, dur, CA50, eta_c, bf = 0.0, W, evo[3], comb_eff, T_bd;
    const EngineSettings *c = &m->settings;
    int jf;
    cy.SOI = SOI, cy.FQ = FQ;
    cy.T_ivc = max_of((1.0 - X_R) * c->T_in + X_R * T_res_prev + eps[0], 150.0); /* _ivc_state */
    m_cyl = m->P_ivc * m->V_ivc / (R_GAS * cy.T_ivc);
    cy.mR = m_cyl * R_GAS;
    cy.mf = FQ * 1e-6;
    m_air = max_of(m_cyl * (1.0 - X_R) - cy.mf * c->PR / 100.0, 1e-9);
    cy.phi = cy.mf * m->AFR_st / m_air;
    motored(m, cy.T_ivc, &cy);
    start_of_combustion(m, &cy, eps[1], out);
    phil = max_of(cy.phi, 1e-3);
    dur = DUR_REF * exp(E_DUR * (1.0 / out->T_soc - 1.0 / T_DUR_REF) - K_DUR_PHI * log(phil / PHI_REF));
    dur = min_of(dur, 1000.0);
    CA50 = out->SOC + m->frac50 * dur;
    eta_c = ETA_MAX * pow(cy.phi, 2.0) / (pow(cy.phi, 2.0) + pow(PHI_ETA, 2.0)) * (1.0 + eps[2]);
    if (cy.phi > 1.0)
        eta_c /= cy.phi;
    eta_c = min_of(max_of(eta_c, 0.0), 1.0);
    jf = (int)((out->SOC - THETA_IVC) / DTHETA);
    if (cy.ignited && eta_c > 0.0) {
        W = fired(m, &cy, jf, out->SOC, dur, eta_c, CA50, &bf, evo);
    } else {
        W = work(m, cy.p_mot + m->i_late + 1, m->i_late + 1, N_INT, cy.W_mot[m->i_late + 1]);
        evo[0] = cy.p_mot[N_INT], evo[1] = cy.T_mot[N_INT], evo[2] = gamma_of(evo[1]);
    }
    comb_eff = cy.ignited ? eta_c * bf : 0.0;
    out->misfire = !cy.ignited || comb_eff < MISFIRE_BF * ETA_MAX;
    if (!cy.ignited)
        CA50 = CA50_MISFIRE;
    out->CA50_true = out->CA50 = min_of(CA50, THETA_EVO);
    out->IMEP_true = out->IMEP = W / m->V_d * 1e-3;
    T_bd = evo[1] * pow(m->P_exh_Pa / evo[0], (evo[2] - 1.0) / evo[2]);
    out->T_res = T_WALL + KAPPA_EXH * (T_bd - T_WALL);
}

#if defined(__GNUC__) && defined(__x86_64__)
static void cycle_sse2(const EngineModel *m, double T_res_prev, double SOI, double FQ, const double eps[3],
                       EngineCycle *out)
{
    cycle_body(m, T_res_prev, SOI, FQ, eps, out);
}

__attribute__((target("avx2"))) static void cycle_avx2(const EngineModel *m, double T_res_prev, double SOI,
                                                      double FQ, const double eps[3], EngineCycle *out)
{
    cycle_body(m, T_res_prev, SOI, FQ, eps, out);
}

static void cycle(const EngineModel *m, double T_res_prev, double SOI, double FQ, const double eps[3],
                  EngineCycle *out)
{
    if (__builtin_cpu_supports("avx2"))
        cycle_avx2(m, T_res_prev, SOI, FQ, eps, out);
    else
        cycle_sse2(m, T_res_prev, SOI, FQ, eps, out);
}
#else
#define cycle cycle_body
#endif

/* engine.py _fixed_point: iterate the noise-free cycle map from T_res = 1150 K */
static void fixed_point(const EngineModel *m, double SOI, double FQ, EngineCycle *r)
{
    static const double no_eps[3] = {0.0, 0.0, 0.0};
    double Tr = 1150.0;
    int it;
    for (it = 0; it < 200; it++) {
        cycle(m, Tr, SOI, FQ, no_eps, r);
        if (fabs(r->T_res - Tr) < 1e-7)
            break;
        Tr = r->T_res;
    }
}

/* engine.py _calibrate_variability: perturbation amplitudes from the requested std. devs */
static void calibrate_variability(EngineModel *m)
{
    static const double d[3] = {1.0, 0.02, 0.01};
    const EngineSettings *v = &m->settings;
    double S[3][2], var_I, rest, share = CV_SHARE_TIVC;
    EngineCycle ss, rp, rm;
    int i;
    if (v->cv_CA50 == 0.0 && v->cv_IMEP == 0.0)
        return;
    fixed_point(m, SOI0, FQ0, &ss);
    for (i = 0; i < 3; i++) {
        double e_p[3] = {0.0, 0.0, 0.0}, e_m[3] = {0.0, 0.0, 0.0};
        e_p[i] = d[i], e_m[i] = -d[i];
        cycle(m, ss.T_res, SOI0, FQ0, e_p, &rp);
        cycle(m, ss.T_res, SOI0, FQ0, e_m, &rm);
        S[i][0] = (rp.CA50_true - rm.CA50_true) / (2 * d[i]);
        S[i][1] = (rp.IMEP_true - rm.IMEP_true) / (2 * d[i]);
    }
    if (ss.misfire || fabs(S[0][0]) < 0.05 || fabs(S[1][0]) < 1.0 || fabs(S[2][1]) < 50.0) {
        /* the nominal point misfires here: the default-condition sensitivities (MODEL.md) */
        static const double fallback[3][2] = {{-0.53, -0.23}, {10.2, 1.05}, {0.0, 552.0}};
        memcpy(S, fallback, sizeof S);
    }
    m->sigma_Tivc = sqrt(share) * v->cv_CA50 / max_of(fabs(S[0][0]), 1e-9);
    m->sigma_lnth = sqrt(1.0 - share) * v->cv_CA50 / max_of(fabs(S[1][0]), 1e-9);
    var_I = pow(S[0][1] * m->sigma_Tivc, 2.0) + pow(S[1][1] * m->sigma_lnth, 2.0);
    rest = pow(v->cv_IMEP, 2.0) - var_I;
    m->sigma_eta = rest > 0 ? sqrt(rest) / max_of(fabs(S[2][1]), 1e-9) : 0.0;
}

/* One check of engine.py's validate: finite, and within [lo, hi] (or >= lo if hi is NaN). */
static int check(const char *name, double value, const char *unit, double lo, double hi, char *message,
                 size_t size)
{
    if (isfinite(value) && value >= lo && (isnan(hi) || value <= hi))
        return 1;
    if (isnan(hi))
        snprintf(message, size, "%s = %.17g %s: must be a finite number >= %g %s", name, value, unit, lo, unit);
    else
        snprintf(message, size, "%s = %.17g %s: must be a finite number within [%g, %g] %s", name, value, unit, lo,
                 hi, unit);
    return 0;
}

const char *engine_check_settings(const EngineSettings *s, char *message, size_t size)
{
    int ok = check("PR", s->PR, "%", 0.0, 100.0, message, size) &&
             check("T_in", s->T_in, "K", 200.0, 600.0, message, size) &&
             check("P_in", s->P_in, "kPa", 20.0, 400.0, message, size) &&
             check("N_e", s->N_e, "rpm", 300.0, 6000.0, message, size) &&
             check("cv_CA50", s->cv_CA50, "CAD", 0.0, NAN, message, size) &&
             check("cv_IMEP", s->cv_IMEP, "kPa", 0.0, NAN, message, size) &&
             check("noise_CA50", s->noise_CA50, "CAD", 0.0, NAN, message, size) &&
             check("noise_IMEP", s->noise_IMEP, "kPa", 0.0, NAN, message, size) &&
             check("seed", s->seed, "", 0.0, NAN, message, size);
    return ok ? NULL : message;
}

void engine_reset(EngineModel *m, double SOI, double FQ, EngineCycle *steady)
{
    fixed_point(m, SOI, FQ, steady);
    m->T_res = steady->T_res;
    pcg64_seed(&m->rng, (uint64_t)m->settings.seed);
    m->cycle = 0;
}

void engine_init(EngineModel *m, const EngineSettings *s, double SOI, double FQ, EngineCycle *steady)
{
    memset(m, 0, sizeof *m);
    m->settings = *s;
    precompute(m);
    build_motored_table(m);
    calibrate_variability(m);
    engine_reset(m, SOI, FQ, steady);
}

void engine_step(EngineModel *m, double SOI, double FQ, EngineCycle *out)
{
    double z[5], eps[3];
    int i;
    for (i = 0; i < 5; i++) /* engine.py _draw */
        z[i] = random_standard_normal(&m->rng);
    eps[0] = m->sigma_Tivc * z[0], eps[1] = m->sigma_lnth * z[1], eps[2] = m->sigma_eta * z[2];
    cycle(m, m->T_res, SOI, FQ, eps, out);
    m->T_res = out->T_res;
    m->cycle++;
    out->CA50 = out->CA50_true + m->settings.noise_CA50 * z[3];
    out->IMEP = out->IMEP_true + m->settings.noise_IMEP * z[4];
}
