/* The online law of the RCCI cycle controller (rcci_law.h): controller.py's CycleController.step in C99.
 * Each function names the Python it mirrors; the module docstrings of controller.py, pssc.py, dsmc.py,
 * kalman.py and steady_map.py give the equations. */
#if !defined(_WIN32) && !defined(_POSIX_C_SOURCE)
#define _POSIX_C_SOURCE 199309L
#endif
#include "rcci_law.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "api.h"
#include "constants.h"
#include "types.h"
#include "utils.h"

#ifdef _WIN32
#include <windows.h>
#else
#include <time.h>
#endif

#define M 2   /* inputs = outputs (checked against the design) */

/* A design matrix without its zeros (compressed rows): the same sums in the same order as the dense
 * product, fewer terms (the preview map Md is half zeros) */
typedef struct {
    int rows, *start, *col;
    double *val;
} Sparse;

/* The QP's vector map v = Mall p + call over the rows it writes (the non-zero rows of Mall, Md and Mu; the
 * others hold call from the workspace's set-up on).  The products over the distinct rows, in blocks of
 * COLUMNS_BLOCK rows summed in registers over the block's columns with a non-zero (per row the dense
 * product's sum in its order without the columns of zeros), then v by runs of consecutive rows. */
#define COLUMNS_BLOCK 8
typedef struct {
    int rows, cols, blocks;       /* distinct rows (padded to whole blocks), columns, blocks */
    int *start, *col;             /* block b's columns col[start[b] .. start[b + 1]) */
    double *AT, *t;               /* AT + k COLUMNS_BLOCK: column col[k] of its block; the rows' products */
    int runs, *run_v, *run_t, *run_n;   /* v[run_v + i] = t[run_t + i] + call[run_v + i], i < run_n */
} Columns;

/* A polygon's edges for Polygon.contains (polygon.py), prepared once: the non-horizontal edges, each with
 * its y range [lo, hi), start (x0, y0) and dx/dy, the very division contains() makes */
typedef struct {
    int n;
    double *lo, *hi, *x0, *y0, *slope;
} Edges;

/* The last argument and result of a function of a point alone (the projections onto the admissible and the
 * reachable outputs): a repeated point, as under a held target, is answered without the polygon's work */
typedef struct {
    double in[M], out[M];         /* in: NaN until the first call */
} Memo;

struct RcciLaw {
    const RcciLawDesign *d;
    double *x_prior, *x_post;       /* filter prior x(k+1|k) and posterior x(k|k) (na) */
    double u_last[M], u_before[M];  /* the last command returned, the one before it (deviation) */
    double ref_last[M];             /* the last valid reference (absolute) */
    double *plan;                   /* the last optimal plan U (nU, deviation), valid if has_plan */
    int has_plan, plan_pos;
    double y_adm_dev[M];            /* the last admissible reference of a solved QP, valid if has_y_adm */
    int has_y_adm;
    double *pending;                /* delay_cycles - 1 commands returned, not applied (oldest first) */
    double u_applied[M];            /* the command applied in the cycle of the last measurement */
    double *x_prev;                 /* posterior (state part) before the last correction (n) */
    long cycle;
    /* per-cycle work */
    double *p, *v, *x_law, *dx, *traj, *adm, *delta, *UU, *corr, *err, *E;
    /* DAQP */
    DAQPWorkspace *work;
    DAQPProblem qp;
    DAQPResult res;
    double *H, *Ag, *z, *lam;
    int *sense;
    Columns Mall;
    Sparse Md, Mu;
    Edges reach;                    /* the reachable outputs' polygon (R_V) for the published reference */
    Memo adm_memo, reach_memo;      /* admissible_target's, the published reference's */
};

static double clock_seconds(void)
{
#ifdef _WIN32
    LARGE_INTEGER c, f;
    QueryPerformanceCounter(&c);
    QueryPerformanceFrequency(&f);
    return (double)c.QuadPart / (double)f.QuadPart;
#else
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
#endif
}

/* y = A x (+ y if accumulate), A rows x cols row-major */
static void matvec(const double *A, const double *x, double *y, int rows, int cols, int accumulate)
{
    int i, j;
    for (i = 0; i < rows; i++) {
        double s = 0.0;
        for (j = 0; j < cols; j++) s += A[i * cols + j] * x[j];
        y[i] = accumulate ? y[i] + s : s;
    }
}

/* y = A x (+ y if accumulate) */
static void sparse_matvec(const Sparse *A, const double *x, double *y, int accumulate)
{
    int i, k;
    for (i = 0; i < A->rows; i++) {
        double s = 0.0;
        for (k = A->start[i]; k < A->start[i + 1]; k++) s += A->val[k] * x[A->col[k]];
        y[i] = accumulate ? y[i] + s : s;
    }
}

/* index of the row a (cols) among the n distinct rows of AT (stride ld), or -1 */
static int distinct_row(const double *AT, int ld, int n, const double *a, int cols)
{
    int r, j;
    for (r = 0; r < n; r++) {
        for (j = 0; j < cols && AT[j * ld + r] == a[j]; j++) {}
        if (j == cols) return r;
    }
    return -1;
}

/* C's runs from the rows of v it writes (out) and their distinct rows (src), n of them */
static void columns_runs(Columns *C, const int *out, const int *src, int n)
{
    int k;
    C->runs = 0;
    for (k = 0; k < n; k++) {
        int r = C->runs - 1;
        if (r >= 0 && out[k] == C->run_v[r] + C->run_n[r] && src[k] == C->run_t[r] + C->run_n[r]) {
            C->run_n[r]++;
            continue;
        }
        C->run_v[C->runs] = out[k], C->run_t[C->runs] = src[k], C->run_n[C->runs++] = 1;
    }
}

/* each block's columns with a non-zero in D (stride ld) into C->AT */
static void columns_blocks(Columns *C, const double *D, int ld)
{
    int b, i, j, k = 0;
    for (b = 0; b < C->blocks; b++) {
        const double *Db = D + b * COLUMNS_BLOCK;
        C->start[b] = k;
        for (j = 0; j < C->cols; j++) {
            int nonzero = 0;
            for (i = 0; i < COLUMNS_BLOCK; i++) nonzero = nonzero || Db[(size_t)j * ld + i] != 0.0;
            if (!nonzero) continue;
            for (i = 0; i < COLUMNS_BLOCK; i++) C->AT[(size_t)k * COLUMNS_BLOCK + i] = Db[(size_t)j * ld + i];
            C->col[k++] = j;
        }
    }
    C->start[C->blocks] = k;
}

/* the map of A (rows x cols) onto the rows where A or written (NULL: none; rows) is non-zero; 0 if out of
 * memory */
static int columns_init(Columns *C, const double *A, const int *written, int rows, int cols)
{
    int ld = rows + COLUMNS_BLOCK, n = 0, i, j, r, ok;
    int *out = (int *)calloc((size_t)rows + 1, sizeof(int)), *src = (int *)calloc((size_t)rows + 1, sizeof(int));
    double *D = (double *)calloc((size_t)ld * cols + 1, sizeof(double));
    memset(C, 0, sizeof *C);
    C->cols = cols;
    if (out != NULL && src != NULL && D != NULL)
        for (i = 0; i < rows; i++) {
            const double *a = A + (size_t)i * cols;
            int nonzero = written != NULL && written[i];
            for (j = 0; j < cols; j++) nonzero = nonzero || a[j] != 0.0;
            if (!nonzero) continue;
            r = distinct_row(D, ld, C->rows, a, cols);
            if (r < 0)
                for (r = C->rows++, j = 0; j < cols; j++) D[(size_t)j * ld + r] = a[j];
            out[n] = i, src[n++] = r;
        }
    C->blocks = (C->rows + COLUMNS_BLOCK - 1) / COLUMNS_BLOCK;
    C->rows = C->blocks * COLUMNS_BLOCK;
    C->start = (int *)calloc((size_t)C->blocks + 1, sizeof(int));
    C->col = (int *)calloc((size_t)C->blocks * cols + 1, sizeof(int));
    C->AT = (double *)calloc((size_t)C->rows * cols + 1, sizeof(double));
    C->t = (double *)calloc((size_t)C->rows + 1, sizeof(double));
    C->run_v = (int *)calloc((size_t)n + 1, sizeof(int));
    C->run_t = (int *)calloc((size_t)n + 1, sizeof(int));
    C->run_n = (int *)calloc((size_t)n + 1, sizeof(int));
    ok = out != NULL && src != NULL && D != NULL && C->start != NULL && C->col != NULL && C->AT != NULL
         && C->t != NULL && C->run_v != NULL && C->run_t != NULL && C->run_n != NULL;
    if (ok) columns_blocks(C, D, ld), columns_runs(C, out, src, n);
    free(out), free(src), free(D);
    return ok;
}

static void columns_free(Columns *C)
{
    free(C->start), free(C->col), free(C->AT), free(C->t), free(C->run_v), free(C->run_t), free(C->run_n);
}

/* y = A x + c on the rows the map writes */
static void columns_matvec(const Columns *C, const double *x, const double *c, double *y)
{
    int b, k, i;
    for (b = 0; b < C->blocks; b++) {
        double acc[COLUMNS_BLOCK] = {0.0};
        for (k = C->start[b]; k < C->start[b + 1]; k++) {
            const double *a = C->AT + (size_t)k * COLUMNS_BLOCK;
            double xk = x[C->col[k]];
            for (i = 0; i < COLUMNS_BLOCK; i++) acc[i] += a[i] * xk;
        }
        for (i = 0; i < COLUMNS_BLOCK; i++) C->t[b * COLUMNS_BLOCK + i] = acc[i];
    }
    for (k = 0; k < C->runs; k++) {
        const double *restrict t = C->t + C->run_t[k], *restrict cr = c + C->run_v[k];
        double *restrict yr = y + C->run_v[k];
        int n = C->run_n[k];
        for (i = 0; i < n; i++) yr[i] = t[i] + cr[i];
    }
}

/* the non-zeros of the dense rows x cols matrix A (NULL: none); 0 if out of memory */
static int sparse_init(Sparse *S, const double *A, int rows, int cols)
{
    int i, j, nnz = 0;
    S->rows = A != NULL ? rows : 0;
    for (i = 0; i < S->rows * cols; i++) nnz += A[i] != 0.0;
    S->start = (int *)calloc((size_t)S->rows + 1, sizeof(int));
    S->col = (int *)calloc((size_t)nnz + 1, sizeof(int));
    S->val = (double *)calloc((size_t)nnz + 1, sizeof(double));
    if (S->start == NULL || S->col == NULL || S->val == NULL) return 0;
    for (i = 0, nnz = 0; i < S->rows; i++) {
        for (j = 0; j < cols; j++)
            if (A[i * cols + j] != 0.0) S->col[nnz] = j, S->val[nnz++] = A[i * cols + j];
        S->start[i + 1] = nnz;
    }
    return 1;
}

static void sparse_free(Sparse *S)
{
    free(S->start), free(S->col), free(S->val);
}

static int all_finite(const double *x, int n)
{
    int i;
    for (i = 0; i < n; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

static int finite_dot(const double *x, int n)
{
    double s = 0.0;
    int i;
    for (i = 0; i < n; i++) s += x[i] * x[i];
    return isfinite(s);
}

/* ------------------------------------------------------------------ filter (kalman.py) */

/* _filter_predict: kf.predict with the command applied in the cycle now running */
static void filter_predict(RcciLaw *L, const double *u_new)
{
    const RcciLawDesign *d = L->d;
    const double *u = u_new;
    int na = d->na, i, j;
    double xu[64];
    if (d->delay_cycles > 1) {
        int q = d->delay_cycles - 1;
        L->u_applied[0] = L->pending[0];
        L->u_applied[1] = L->pending[1];
        memmove(L->pending, L->pending + M, (size_t)(q - 1) * M * sizeof(double));
        L->pending[(q - 1) * M] = u_new[0];
        L->pending[(q - 1) * M + 1] = u_new[1];
        memcpy(L->x_prev, L->x_post, (size_t)d->n * sizeof(double));
        u = L->u_applied;
    }
    for (i = 0; i < na; i++) xu[i] = L->x_post[i];
    for (j = 0; j < M; j++) xu[na + j] = u[j];
    matvec(d->kf_AB, xu, L->x_prior, na, na + M, 0);
}

/* kf.correct: x(k|k) = x(k|k-1) + M (y(k) - y0 - C x(k|k-1)) for the measurement (absolute) */
static void filter_correct(RcciLaw *L, double CA50, double IMEP)
{
    const RcciLawDesign *d = L->d;
    double r[M], Cx[M];
    int j;
    r[d->iy_ca50] = CA50 - d->y0[d->iy_ca50];
    r[d->iy_imep] = IMEP - d->y0[d->iy_imep];
    matvec(d->kf_C, L->x_prior, Cx, M, d->na, 0);
    r[0] -= Cx[0];
    r[1] -= Cx[1];
    matvec(d->kf_M, r, L->x_post, d->na, M, 0);
    for (j = 0; j < d->na; j++) L->x_post[j] += L->x_prior[j];
}

static void filter_reset(RcciLaw *L)
{
    memset(L->x_prior, 0, (size_t)L->d->na * sizeof(double));
    memset(L->x_post, 0, (size_t)L->d->na * sizeof(double));
}

/* _predict_through_delay: x(k+d-1|k) from x(k|k) through the pending commands, in increments */
static void predict_through_delay(RcciLaw *L, const double *x, double *x_pred)
{
    const RcciLawDesign *d = L->d;
    int n = d->n, q = d->delay_cycles - 1, i, k;
    double t[64], du[M];
    const double *ub = L->u_applied;
    for (i = 0; i < n; i++) {
        L->dx[i] = x[i] - L->x_prev[i];
        x_pred[i] = x[i];
    }
    for (k = 0; k < q; k++) {
        const double *u = L->pending + k * M;
        du[0] = u[0] - ub[0];
        du[1] = u[1] - ub[1];
        matvec(d->A, L->dx, t, n, n, 0);
        for (i = 0; i < n; i++) {
            double s = d->B[i * M] * du[0] + d->B[i * M + 1] * du[1];
            L->dx[i] = t[i] + s;
            x_pred[i] += L->dx[i];
        }
        ub = u;
    }
}

/* ------------------------------------------------------------------ steady-state map (steady_map.py) */

static int cell(const double *grid, int n, double u)
{
    int lo = 0, hi = n - 2;   /* searchsorted(grid[1:-1], u, "right"): the first i with grid[i + 1] > u */
    while (lo < hi) {
        int mid = (lo + hi) / 2;
        if (grid[mid + 1] <= u)
            lo = mid + 1;
        else
            hi = mid;
    }
    return lo;
}

/* SteadyStateMap.error of one absolute input (clipped to the grid) into e (M) */
static void map_error(const RcciLawDesign *d, const double *uabs, double *e)
{
    double u = uabs[0], w = uabs[1], s, t;
    int i, j, o, n0 = d->map_n0, n1 = d->map_n1;
    const double *C;
    u = fmin(fmax(u, d->map_grid0[0]), d->map_grid0[n0 - 1]);
    w = fmin(fmax(w, d->map_grid1[0]), d->map_grid1[n1 - 1]);
    i = cell(d->map_grid0, n0, u);
    j = cell(d->map_grid1, n1, w);
    s = (u - d->map_grid0[i]) * d->map_inv_width0[i];
    t = (w - d->map_grid1[j]) * d->map_inv_width1[j];
    C = d->map_cells + ((size_t)i * (n1 - 1) + j) * 4 * M;
    for (o = 0; o < M; o++) e[o] = C[o] + s * C[M + o] + t * (C[2 * M + o] + s * C[3 * M + o]);
}

/* _map_errors: the correction of the measurement (e_meas) and of y(k) .. y(k+Nl) (E, Nl + 1 rows) */
static void map_errors(RcciLaw *L, double *e_meas, double *E)
{
    const RcciLawDesign *d = L->d;
    int Nl = d->Nl, R = Nl + 2, r, o, i;
    double *UU = L->UU;
#define ROW(k) (UU + (k) * M)
    memcpy(ROW(1), L->u_last, sizeof L->u_last);
    for (i = 1; i <= Nl; i++) {
        const double *src = L->u_last;
        if (L->has_plan) {
            int k = i + L->plan_pos;
            src = L->plan + (k < d->N - 1 ? k : d->N - 1) * M;
        }
        memcpy(ROW(1 + i), src, M * sizeof(double));
    }
    memcpy(ROW(R + 1), L->u_before, sizeof L->u_before);
    for (i = 1; i <= Nl; i++) memcpy(ROW(R + 1 + i), ROW(i), M * sizeof(double));
    if (d->delay_cycles == 1) {
        memcpy(ROW(0), ROW(1), M * sizeof(double));
        memcpy(ROW(R), ROW(R + 1), M * sizeof(double));
    } else {
        memcpy(ROW(0), L->u_applied, M * sizeof(double));
        memcpy(ROW(R), L->u_applied, M * sizeof(double));
    }
    for (r = 0; r < 2 * R; r++) {   /* each input once: rows R + 1 + i are rows i, held commands repeat */
        double ua[M];
        int same = r > R + 1 ? r - R - 1 : r > 0 && memcmp(ROW(r), ROW(r - 1), M * sizeof(double)) == 0 ? r - 1 : -1;
        if (same >= 0) {
            memcpy(L->err + r * M, L->err + same * M, M * sizeof(double));
            continue;
        }
        ua[0] = ROW(r)[0] + d->u0[0];
        ua[1] = ROW(r)[1] + d->u0[1];
        map_error(d, ua, L->err + r * M);
    }
#undef ROW
    for (r = 0; r < R; r++)
        for (o = 0; o < M; o++) {
            double a = L->err[r * M + o], b = L->err[(R + r) * M + o];
            L->corr[r * M + o] = a + d->map_lag[o] * (b - a);
        }
    memcpy(e_meas, L->corr, M * sizeof(double));
    memcpy(E, L->corr + M, (size_t)(Nl + 1) * M * sizeof(double));
    memcpy(L->u_before, L->u_last, sizeof L->u_last);
}

/* ------------------------------------------------------------------ admissible targets (pssc.py) */

static int outside_Y(const RcciLawDesign *d, const double *y)
{
    int r;
    for (r = 0; r < d->n_Y_rows; r++)
        if (d->Y_F[r * M] * y[0] + d->Y_F[r * M + 1] * y[1] > d->Y_f[r] + 1e-9) return 1;
    return 0;
}

/* Polygon.closest_on_boundary (polygon.py): the c-weighted L1 nearest boundary point of the polygon of nv
 * vertices V (edges W, 1/edges iW, NaN where 0) to y, into out */
static void closest_on_boundary(const double *V, const double *W, const double *iW, int nv, const double *c,
                                const double *y, double *out)
{
    int i, ax;
    double best = 0.0;
    int have = 0;
    for (i = 0; i < nv; i++) {
        double cost = fabs(V[i * M] - y[0]) * c[0] + fabs(V[i * M + 1] - y[1]) * c[1];
        if (!have || cost < best) {
            best = cost, have = 1;
            out[0] = V[i * M], out[1] = V[i * M + 1];
        }
    }
    for (ax = 0; ax < M; ax++)
        for (i = 0; i < nv; i++) {
            double s = (y[ax] - V[i * M + ax]) * iW[i * M + ax], p0, p1, cost;
            if (!(s >= 0.0 && s <= 1.0)) continue;
            p0 = V[i * M] + s * W[i * M];
            p1 = V[i * M + 1] + s * W[i * M + 1];
            cost = fabs(p0 - y[0]) * c[0] + fabs(p1 - y[1]) * c[1];
            if (cost < best) {
                best = cost;
                out[0] = p0, out[1] = p1;
            }
        }
}

/* 1 and m's result in out if y is m's last argument (bit for bit), else 0 and y becomes it */
static int memo_hit(Memo *m, const double *y, double *out)
{
    if (memcmp(m->in, y, sizeof m->in) == 0) {
        out[0] = m->out[0], out[1] = m->out[1];
        return 1;
    }
    m->in[0] = y[0], m->in[1] = y[1];
    return 0;
}

static void memo_init(Memo *m)
{
    m->in[0] = m->in[1] = m->out[0] = m->out[1] = NAN;
}

/* PSSC.admissible_target: y itself if admissible, else the c-weighted L1 nearest point of the polygon */
static void admissible_target(const RcciLawDesign *d, Memo *m, const double *y, double *out)
{
    if (memo_hit(m, y, out)) return;
    out[0] = y[0];
    out[1] = y[1];
    if (outside_Y(d, y) && d->n_Y_vertices > 0)
        closest_on_boundary(d->Y_V, d->Y_W, d->Y_invW, d->n_Y_vertices, d->offset_weight, y, out);
    m->out[0] = out[0], m->out[1] = out[1];
}

static int edges_init(Edges *E, const double *V, int nv)
{
    int i;
    E->n = 0;
    E->lo = (double *)calloc((size_t)nv + 1, sizeof(double));
    E->hi = (double *)calloc((size_t)nv + 1, sizeof(double));
    E->x0 = (double *)calloc((size_t)nv + 1, sizeof(double));
    E->y0 = (double *)calloc((size_t)nv + 1, sizeof(double));
    E->slope = (double *)calloc((size_t)nv + 1, sizeof(double));
    if (E->lo == NULL || E->hi == NULL || E->x0 == NULL || E->y0 == NULL || E->slope == NULL) return 0;
    for (i = 0; i < nv; i++) {
        int j = i + 1 < nv ? i + 1 : 0;
        double x0 = V[i * M], y0 = V[i * M + 1], x1 = V[j * M], y1 = V[j * M + 1];
        if (y0 == y1) continue;
        E->lo[E->n] = y0 < y1 ? y0 : y1, E->hi[E->n] = y0 < y1 ? y1 : y0;
        E->x0[E->n] = x0, E->y0[E->n] = y0, E->slope[E->n++] = (x1 - x0) / (y1 - y0);
    }
    return 1;
}

static void edges_free(Edges *E)
{
    free(E->lo), free(E->hi), free(E->x0), free(E->y0), free(E->slope);
}

/* Polygon.contains: even-odd rule, an edge crossed where min(y0, y1) <= b < max(y0, y1) */
static int polygon_contains(const Edges *E, double a, double b)
{
    int i, n = 0;
    for (i = 0; i < E->n; i++)
        if (!(b < E->lo[i] || b >= E->hi[i]) && E->x0[i] + (b - E->y0[i]) * E->slope[i] > a) n++;
    return n & 1;
}

/* _trajectory: targets y_d(k) .. y_d(k+Nl) -> anchor y_d(k+Nl) (absolute, into anchor), delta (returns 1 if
 * any is non-zero); *bad = 1 if a preview value was rejected.  E: the map's errors (NULL without a map). */
static int trajectory(RcciLaw *L, const double *prev, const double *pc, const double *pi, int n_preview,
                      const double *E, double *anchor, int *bad)
{
    const RcciLawDesign *d = L->d;
    int ic = d->iy_ca50, ii = d->iy_imep, Nl = d->Nl, P = d->preview_used, j, o, any = 0;
    double c1 = L->ref_last[ic], i1 = L->ref_last[ii], c0 = c1, i0 = i1;
    const double *lim = d->ref_lims;
    double *traj = L->traj;
    *bad = 0;
    if (L->cycle) c0 = prev[0], i0 = prev[1];
    if (E == NULL && c0 == c1 && i0 == i1 && n_preview >= P) {
        int same = 1;
        for (j = 0; j < P; j++) same = same && pc[j] == c1 && pi[j] == i1;
        if (same) {
            memcpy(anchor, L->ref_last, sizeof L->ref_last);
            return 0;
        }
    }
    traj[ic] = c0, traj[ii] = i0;
    memcpy(traj + M, L->ref_last, sizeof L->ref_last);
    for (j = 1; j < Nl; j++) {
        double *row = traj + (j + 1) * M;
        memcpy(row, row - M, M * sizeof(double));
        if (j <= P && j - 1 < n_preview) {
            double ca = pc[j - 1], im = pi[j - 1];
            if (lim[0] <= ca && ca <= lim[1] && lim[2] <= im && im <= lim[3])
                row[ic] = ca, row[ii] = im;
            else
                *bad = 1;
        }
    }
    if (E != NULL)
        for (j = 0; j < (Nl + 1) * M; j++) traj[j] -= E[j];
    memcpy(anchor, traj + Nl * M, M * sizeof(double));
    if (d->law == 1) {
        for (j = 0; j < Nl * M; j++) L->delta[j] = traj[j] - anchor[j % M];
    } else {
        for (j = 0; j <= Nl; j++) {
            double y[M];
            for (o = 0; o < M; o++)
                y[o] = traj[j * M + o] - (d->y0[o] + (d->offset_free ? L->x_prior[d->n + o] : 0.0));
            admissible_target(d, &L->adm_memo, y, L->adm + j * M);
        }
        for (j = 0; j < Nl * M; j++) L->delta[j] = L->adm[j] - L->adm[Nl * M + j % M];
    }
    for (j = 0; j < Nl * M; j++) any = any || L->delta[j] != 0.0;
    return any;
}

/* ------------------------------------------------------------------ output and reset */

/* _reachable: the published reference y (CA50, IMEP) within the reachable outputs' polygon */
static void reachable(const RcciLaw *L, Memo *m, double *y)
{
    const RcciLawDesign *d = L->d;
    double r[M];
    if (memo_hit(m, y, r)) {
        y[0] = r[0], y[1] = r[1];
        return;
    }
    if (!polygon_contains(&L->reach, y[0], y[1])) {
        closest_on_boundary(d->R_V, d->R_W, d->R_invW, d->n_R_vertices, d->R_weight, y, r);
        y[0] = r[0], y[1] = r[1];
    }
    m->out[0] = y[0], m->out[1] = y[1];
}

/* _output; reach (NULL: published as it is): y_adm_dev is the law's admissible reference, published within
 * the reachable outputs */
static void output(const RcciLaw *L, const double *u_dev, const double *y_adm_dev, int status, double solve_time,
                   Memo *reach, RcciLawOutput *out)
{
    const RcciLawDesign *d = L->d;
    int ic = d->iy_ca50, ii = d->iy_imep;
    double y[M], t, p;
    y[0] = y_adm_dev[ic] + d->y0[ic], y[1] = y_adm_dev[ii] + d->y0[ii];
    if (!(isfinite(y[0]) && isfinite(y[1]))) y[0] = L->ref_last[ic], y[1] = L->ref_last[ii];
    else if (reach != NULL && d->n_R_vertices > 0) reachable(L, reach, y);
    t = d->ix_t >= 0 ? L->x_post[d->ix_t] + d->x0_T_soc : NAN;
    p = d->ix_p >= 0 ? L->x_post[d->ix_p] + d->x0_P_soc : NAN;
    if (!isfinite(t)) t = d->x0_T_soc;
    if (!isfinite(p)) p = d->x0_P_soc;
    out->SOI = u_dev[d->iu_soi] + d->u0[d->iu_soi];
    out->FQ = u_dev[d->iu_fq] + d->u0[d->iu_fq];
    out->CA50_adm = y[0];
    out->IMEP_adm = y[1];
    out->T_soc_est = t;
    out->P_soc_est = p;
    out->status = status;
    out->solve_time = solve_time;
}

void rcci_law_reset(RcciLaw *L)
{
    const RcciLawDesign *d = L->d;
    int j, k;
    filter_reset(L);
    for (j = 0; j < M; j++) {
        L->u_last[j] = fmin(fmax(d->u0[j], d->u_min[j]), d->u_max[j]) - d->u0[j];
        L->u_before[j] = L->u_last[j];
        L->ref_last[j] = d->y0[j];
        L->u_applied[j] = L->u_last[j];
        for (k = 0; k < d->delay_cycles - 1; k++) L->pending[k * M + j] = L->u_last[j];
    }
    L->has_plan = L->plan_pos = L->has_y_adm = 0;
    L->cycle = 0;
    memset(L->x_prev, 0, (size_t)d->n * sizeof(double));
}

void rcci_law_initial_output(const RcciLaw *L, RcciLawOutput *out)
{
    double ya[M];
    ya[0] = L->ref_last[0] - L->d->y0[0];
    ya[1] = L->ref_last[1] - L->d->y0[1];
    output(L, L->u_last, ya, 0, 0.0, NULL, out);
}

long rcci_law_cycle(const RcciLaw *L) { return L->cycle; }

/* ------------------------------------------------------------------ state (CycleController.get_state) */

/* the state's layout: a header of longs, then the doubles, each field (pointer, count) in this order */
#define STATE_HEADER 6   /* magic (the design's sizes), cycle, has_plan, plan_pos, has_y_adm, spare */

static int state_fields(RcciLaw *L, double **ptr, int *count)
{
    const RcciLawDesign *d = L->d;
    int k = 0;
#define FIELD(p, n) (ptr[k] = (p), count[k++] = (n))
    FIELD(L->x_prior, d->na), FIELD(L->x_post, d->na), FIELD(L->u_last, M), FIELD(L->u_before, M);
    FIELD(L->ref_last, M), FIELD(L->plan, d->nU), FIELD(L->y_adm_dev, M);
    FIELD(L->pending, (d->delay_cycles - 1) * M), FIELD(L->u_applied, M), FIELD(L->x_prev, d->n);
#undef FIELD
    return k;
}

static long state_magic(const RcciLawDesign *d)
{
    return 1000000L * d->law + 10000L * d->na + 100L * d->nU + d->delay_cycles;
}

/* PSSC._cold_start: DAQP's working set emptied */
static void cold_start(RcciLaw *L)
{
    if (L->work == NULL) return;
    memset(L->sense, 0, (size_t)L->d->nb * sizeof(int));
    L->qp.sense = L->sense;
    daqp_update_ldp(DAQP_UPDATE_sense, L->work, &L->qp);
}

size_t rcci_law_state_size(const RcciLaw *L)
{
    double *ptr[16];
    int count[16], k, nf = state_fields((RcciLaw *)L, ptr, count);
    size_t n = 0;
    for (k = 0; k < nf; k++) n += (size_t)count[k];
    return STATE_HEADER * sizeof(long) + n * sizeof(double);
}

void rcci_law_get_state(RcciLaw *L, void *bytes)
{
    double *ptr[16];
    int count[16], k, nf = state_fields(L, ptr, count);
    long head[STATE_HEADER] = {0};
    unsigned char *out = (unsigned char *)bytes;
    cold_start(L);
    head[0] = state_magic(L->d), head[1] = L->cycle, head[2] = L->has_plan, head[3] = L->plan_pos;
    head[4] = L->has_y_adm;
    memcpy(out, head, sizeof head);
    out += sizeof head;
    for (k = 0; k < nf; k++) {
        memcpy(out, ptr[k], (size_t)count[k] * sizeof(double));
        out += (size_t)count[k] * sizeof(double);
    }
}

int rcci_law_set_state(RcciLaw *L, const void *bytes)
{
    double *ptr[16];
    int count[16], k, nf = state_fields(L, ptr, count);
    long head[STATE_HEADER];
    const unsigned char *in = (const unsigned char *)bytes, *p;
    const RcciLawDesign *d = L->d;
    memcpy(head, in, sizeof head);
    if (head[0] != state_magic(d) || head[1] < 0 || head[3] < 0 || head[3] >= (d->N > 0 ? d->N : 1)) return 0;
    for (k = 0, p = in + sizeof head; k < nf; k++) {   /* the outputs stay finite only if these are */
        double v[64];
        int i, n = count[k];
        if (ptr[k] == L->x_prior || ptr[k] == L->x_post) {   /* a diverged filter is step()'s to reset */
            p += (size_t)n * sizeof(double);
            continue;
        }
        for (i = 0; i < n; i += 64) {
            int j, m = n - i < 64 ? n - i : 64;
            memcpy(v, p + (size_t)i * sizeof(double), (size_t)m * sizeof(double));
            for (j = 0; j < m; j++)
                if (!isfinite(v[j])) return 0;
        }
        p += (size_t)n * sizeof(double);
    }
    L->cycle = head[1], L->has_plan = (int)head[2] != 0, L->plan_pos = (int)head[3];
    L->has_y_adm = (int)head[4] != 0;
    for (k = 0, p = in + sizeof head; k < nf; k++) {
        memcpy(ptr[k], p, (size_t)count[k] * sizeof(double));
        p += (size_t)count[k] * sizeof(double);
    }
    cold_start(L);
    return 1;
}

/* ------------------------------------------------------------------ the law's solve (pssc.py, dsmc.py) */

/* DSMC Eq. 7 towards y_d (deviation) from x into u: u = Mall [x; y_d] */
static void dsmc_vector(const RcciLaw *L, const double *x, const double *y_d, double *u)
{
    const RcciLawDesign *d = L->d;
    int n = d->n, i, j;
    for (j = 0; j < M; j++) {
        const double *row = d->dsmc_Mall + j * (n + M);
        double s = 0.0;
        for (i = 0; i < n; i++) s += row[i] * x[i];
        u[j] = s + row[n] * y_d[0] + row[n + 1] * y_d[1];
    }
}

/* PSSC.solve_vectors on DAQP with the vectors in L->v: 1 and z in L->z if solved */
static int pssc_solve(RcciLaw *L)
{
    const RcciLawDesign *d = L->d;
    daqp_update_ldp(DAQP_UPDATE_v | DAQP_UPDATE_d, L->work, &L->qp);
    daqp_solve(&L->res, L->work);
    return L->res.exitflag > 0 && finite_dot(L->z, d->nz);
}

/* _fallback: the next move of the previous plan, else the DSMC towards the last admissible reference */
static int fallback(RcciLaw *L, const double *x, const double *target, double *u, double *y_adm, int *from_dsmc)
{
    const RcciLawDesign *d = L->d;
    if (L->has_plan && L->plan_pos + 1 < d->N) {
        L->plan_pos++;
        memcpy(u, L->plan + L->plan_pos * M, M * sizeof(double));
        memcpy(y_adm, L->y_adm_dev, sizeof L->y_adm_dev);
        *from_dsmc = 0;
        return RCCI_LAW_FALLBACK_SHIFTED;
    }
    L->has_plan = 0;
    memcpy(y_adm, L->has_y_adm ? L->y_adm_dev : target, M * sizeof(double));
    dsmc_vector(L, x, y_adm, u);
    *from_dsmc = 1;
    return RCCI_LAW_FALLBACK_DSMC;
}

/* the law vectors for x and target (PSSC: v = Mall p + call, DSMC: u_eq), the preview and move parts */
static void law_vectors(RcciLaw *L, const double *x, const double *target, int have_delta)
{
    const RcciLawDesign *d = L->d;
    int n = d->n;
    if (d->law == 1) {
        dsmc_vector(L, x, target, L->v);
        if (have_delta) matvec(d->dsmc_Md, L->delta, L->v, M, M, 1);
        return;
    }
    memcpy(L->p, x, (size_t)n * sizeof(double));
    L->p[n] = target[0];
    L->p[n + 1] = target[1];
    columns_matvec(&L->Mall, L->p, d->call, L->v);
    if (have_delta) sparse_matvec(&L->Md, L->delta, L->v, 1);
    if (d->uses_last_input) sparse_matvec(&L->Mu, L->u_last, L->v, 1);
}

/* the internal-error path of step(): hold the last command */
static void hold(RcciLaw *L, int status, double solve_time, RcciLawOutput *out)
{
    const RcciLawDesign *d = L->d;
    double ya[M];
    if (!all_finite(L->x_prior, d->na)) filter_reset(L);
    memcpy(L->x_post, L->x_prior, (size_t)d->na * sizeof(double));
    filter_predict(L, L->u_last);
    ya[0] = L->ref_last[0] - d->y0[0];
    ya[1] = L->ref_last[1] - d->y0[1];
    output(L, L->u_last, ya, status | RCCI_LAW_INTERNAL_ERROR, solve_time, NULL, out);
}

/* ------------------------------------------------------------------ step */

void rcci_law_step(RcciLaw *L, double CA50, double IMEP, double CA50_ref, double IMEP_ref,
                   const double *CA50_preview, const double *IMEP_preview, int n_preview, RcciLawOutput *out)
{
    const RcciLawDesign *d = L->d;
    const double *ml = d->meas_lims, *rl = d->ref_lims;
    int ic = d->iy_ca50, ii = d->iy_imep, n = d->n, na = d->na, Nl = d->Nl;
    int status = 0, meas_ok, ref_ok, have_delta = 0, have_E = 0, from_dsmc, sat = 0, j;
    double prev[M], anchor[M], target[M], e_meas[M], u_dev[M], y_adm[M], t1, solve_time;
    double *E = L->E, *x_law = L->x_post;
    meas_ok = ml[0] <= CA50 && CA50 <= ml[1] && ml[2] <= IMEP && IMEP <= ml[3];
    ref_ok = rl[0] <= CA50_ref && CA50_ref <= rl[1] && rl[2] <= IMEP_ref && IMEP_ref <= rl[3];
    if (n_preview < 0 || CA50_preview == NULL || IMEP_preview == NULL) n_preview = 0;
    /* 1. plausibility, the map's corrections, the target trajectory */
    prev[0] = L->ref_last[ic], prev[1] = L->ref_last[ii];   /* y_d(k) */
    if (ref_ok)
        L->ref_last[ic] = CA50_ref, L->ref_last[ii] = IMEP_ref;
    else
        status |= RCCI_LAW_REF_REJECTED;
    memcpy(anchor, L->ref_last, sizeof anchor);
    if (d->steady_map) {
        map_errors(L, e_meas, E);
        have_E = 1;
        if (meas_ok) CA50 -= e_meas[ic], IMEP -= e_meas[ii];
        if (!d->preview) prev[0] = L->ref_last[ic], prev[1] = L->ref_last[ii];
    }
    if (d->preview || have_E) {
        int bad;
        have_delta = trajectory(L, prev, CA50_preview, IMEP_preview, n_preview, have_E ? E : NULL, anchor, &bad);
        if (bad) status |= RCCI_LAW_REF_REJECTED;
    }
    /* 2. estimate x(k|k) and the law vectors */
    if (meas_ok)
        filter_correct(L, CA50, IMEP);
    else {
        memcpy(L->x_post, L->x_prior, (size_t)na * sizeof(double));
        status |= RCCI_LAW_MEAS_REJECTED;
    }
    for (j = 0; j < M; j++) target[j] = anchor[j] - d->y0[j] - (d->offset_free ? L->x_post[n + j] : 0.0);
    t1 = clock_seconds();
    if (d->delay_cycles > 1) {
        predict_through_delay(L, L->x_post, L->x_law);
        x_law = L->x_law;
    }
    law_vectors(L, x_law, target, have_delta);
    if (!finite_dot(L->x_post, na)) {
        double ya[M];
        filter_reset(L);
        L->has_plan = 0;
        memcpy(u_dev, L->u_last, sizeof u_dev);
        filter_predict(L, u_dev);
        ya[0] = L->ref_last[0] - d->y0[0];
        ya[1] = L->ref_last[1] - d->y0[1];
        output(L, u_dev, ya, status | RCCI_LAW_ESTIMATE_RESET, 0.0, NULL, out);
        return;
    }
    /* 3. the law's solve */
    if (d->law == 1) {
        memcpy(u_dev, L->v, sizeof u_dev);
        memcpy(y_adm, target, sizeof y_adm);
        from_dsmc = 1;
    } else if (pssc_solve(L)) {
        memcpy(L->plan, L->z, (size_t)d->nU * sizeof(double));
        L->has_plan = 1, L->plan_pos = 0;
        memcpy(u_dev, L->z, sizeof u_dev);
        memcpy(y_adm, L->z + d->nU, sizeof y_adm);
        memcpy(L->y_adm_dev, y_adm, sizeof y_adm);
        L->has_y_adm = 1;
        from_dsmc = 0;
    } else {
        status |= fallback(L, x_law, target, u_dev, y_adm, &from_dsmc);
    }
    solve_time = clock_seconds() - t1;
    /* 4. clip to the box, predict with the command returned, output */
    for (j = 0; j < M; j++) {
        double u = u_dev[j];
        if (u < d->u_lo[j])
            u = d->u_lo[j], sat = 1;
        else if (u > d->u_hi[j])
            u = d->u_hi[j], sat = 1;
        else if (u != u) {
            hold(L, status, solve_time, out);
            return;
        }
        u_dev[j] = u;
    }
    if (sat && from_dsmc) status |= RCCI_LAW_SATURATED;
    memcpy(L->u_last, u_dev, sizeof u_dev);
    filter_predict(L, u_dev);
    L->cycle++;
    if (have_delta && !from_dsmc && Nl > 1)
        for (j = 0; j < M; j++) y_adm[j] += L->delta[M + j];
    if (have_E)
        for (j = 0; j < M; j++) y_adm[j] += E[(!from_dsmc && Nl > 1 ? 1 : Nl) * M + j];
    if (d->offset_free)
        for (j = 0; j < M; j++) y_adm[j] += L->x_post[n + j];
    output(L, u_dev, y_adm, status, solve_time, &L->reach_memo, out);
}

/* ------------------------------------------------------------------ instances */

static int set_option(DAQPSettings *s, const char *name, double v)
{
#define OPT(field, type) if (strcmp(name, #field) == 0) { s->field = (type)v; return 1; }
    OPT(primal_tol, c_float) OPT(dual_tol, c_float) OPT(zero_tol, c_float) OPT(pivot_tol, c_float)
    OPT(progress_tol, c_float) OPT(cycle_tol, int) OPT(iter_limit, int) OPT(fval_bound, c_float)
    OPT(eps_prox, c_float) OPT(eta_prox, c_float) OPT(rho_soft, c_float) OPT(w_soft, c_float)
    OPT(rel_subopt, c_float) OPT(abs_subopt, c_float) OPT(sing_tol, c_float) OPT(refactor_tol, c_float)
    OPT(time_limit, c_float) OPT(eq_reduction, int) OPT(presolve, int)
#undef OPT
    return 0;
}

/* PSSC._setup_solver: a persistent DAQP workspace on H, Ag and the vectors at p = 0, then the options */
static const char *setup_daqp_workspace(RcciLaw *L)
{
    const RcciLawDesign *d = L->d;
    double setup_time = 0.0, rho, w;
    int k;
    memcpy(L->H, d->H, (size_t)d->nz * d->nz * sizeof(double));
    memcpy(L->Ag, d->Ag, (size_t)d->mg * d->nz * sizeof(double));
    memcpy(L->v, d->call, (size_t)d->nv * sizeof(double));
    L->qp.n = d->nz;
    L->qp.m = d->nb;
    L->qp.ms = d->nU;
    L->qp.H = L->H;
    L->qp.f = L->v;
    L->qp.A = L->Ag;
    L->qp.bupper = L->v + d->nf;
    L->qp.blower = L->v + d->nf + d->nb;
    L->qp.sense = L->sense;
    L->qp.break_points = NULL;
    L->qp.nh = 0;
    L->qp.problem_type = 0;
    L->work = (DAQPWorkspace *)calloc(1, sizeof(DAQPWorkspace));
    if (L->work == NULL) return "out of memory";
    allocate_daqp_settings(L->work);
    if (setup_daqp_main(&L->qp, L->work, &setup_time, 0) < 0) return "DAQP setup failed";
    rho = L->work->settings->rho_soft;
    w = L->work->settings->w_soft;
    for (k = 0; k < d->n_solver_options; k++)
        if (!set_option(L->work->settings, d->solver_options[k].name, d->solver_options[k].value))
            return "unknown DAQP setting in the design's solver options";
    if (L->work->settings->rho_soft != rho || L->work->settings->w_soft != w) daqp_refresh_soft_weights(L->work);
    L->res.x = L->z;
    L->res.lam = L->lam;
    return NULL;
}

void rcci_law_free(RcciLaw *L)
{
    if (L == NULL) return;
    if (L->work != NULL) {
        free_daqp_workspace(L->work);
        free_daqp_ldp(L->work);
        free(L->work);
    }
    free(L->x_prior), free(L->x_post), free(L->plan), free(L->pending), free(L->x_prev);
    free(L->p), free(L->v), free(L->x_law), free(L->dx), free(L->traj), free(L->adm), free(L->delta);
    free(L->UU), free(L->corr), free(L->err), free(L->E);
    free(L->H), free(L->Ag), free(L->z), free(L->lam), free(L->sense);
    columns_free(&L->Mall), sparse_free(&L->Md), sparse_free(&L->Mu), edges_free(&L->reach);
    free(L);
}

static const char *check_design(const RcciLawDesign *d)
{
    if (d == NULL) return "no design";
    if (d->m != M) return "the native law needs 2 inputs and 2 outputs";
    if (d->n < 1 || d->na < d->n || d->na + M > 64) return "state dimension out of range (1 .. 62)";
    if (d->law != 0 && d->law != 1) return "law must be 0 (PSSC) or 1 (DSMC)";
    if (d->delay_cycles < 1 || d->delay_cycles > RCCI_LAW_MAX_DELAY_CYCLES) return "delay_cycles out of range";
    if (d->Nl < 1 || d->preview_used < 0 || d->preview_used > d->Nl - 1) return "horizon or preview out of range";
    if (d->law == 0 && (d->nz < 1 || d->nU != d->N * M || d->nf != d->nz || d->nb != d->nU + d->mg
                        || d->nv != d->nf + 2 * d->nb))
        return "inconsistent QP sizes";
    if (d->steady_map && (d->map_n0 < 2 || d->map_n1 < 2)) return "steady-state map grid too small";
    return NULL;
}

/* the QP vectors' maps: Mall over the rows it, Md or Mu write, Md and Mu without their zeros; the reachable
 * outputs' edges; 0 if out of memory */
static int pssc_maps_init(RcciLaw *L)
{
    const RcciLawDesign *d = L->d;
    int *written = (int *)calloc((size_t)d->nv + 1, sizeof(int)), i, ok;
    if (written == NULL) return 0;
    ok = sparse_init(&L->Md, d->Md, d->nf, d->Nl * M)
         && sparse_init(&L->Mu, d->uses_last_input ? d->Mu : NULL, d->nf, M);
    for (i = 0; ok && i < L->Md.rows; i++) written[i] = L->Md.start[i + 1] > L->Md.start[i];
    for (i = 0; ok && i < L->Mu.rows; i++) written[i] = written[i] || L->Mu.start[i + 1] > L->Mu.start[i];
    ok = ok && columns_init(&L->Mall, d->Mall, written, d->nv, d->n + M)
         && edges_init(&L->reach, d->R_V, d->n_R_vertices);
    free(written);
    return ok;
}

#define ALLOC(ptr, count, type) \
    if (((ptr) = (type *)calloc((size_t)((count) > 0 ? (count) : 1), sizeof(type))) == NULL) goto oom

RcciLaw *rcci_law_new(const RcciLawDesign *d, const char **error)
{
    RcciLaw *L;
    const char *why = check_design(d);
    int R;
    if (why != NULL) {
        if (error) *error = why;
        return NULL;
    }
    L = (RcciLaw *)calloc(1, sizeof(RcciLaw));
    if (L == NULL) goto oom;
    L->d = d;
    memo_init(&L->adm_memo), memo_init(&L->reach_memo);
    R = d->Nl + 2;
    ALLOC(L->x_prior, d->na, double);
    ALLOC(L->x_post, d->na, double);
    ALLOC(L->plan, d->nU, double);
    ALLOC(L->pending, (d->delay_cycles - 1) * M, double);
    ALLOC(L->x_prev, d->n, double);
    ALLOC(L->p, d->n + M, double);
    ALLOC(L->v, d->law == 0 ? d->nv : M, double);
    ALLOC(L->x_law, d->n, double);
    ALLOC(L->dx, d->n, double);
    ALLOC(L->traj, (d->Nl + 1) * M, double);
    ALLOC(L->adm, (d->Nl + 1) * M, double);
    ALLOC(L->delta, d->Nl * M, double);
    ALLOC(L->UU, 2 * R * M, double);
    ALLOC(L->corr, R * M, double);
    ALLOC(L->err, 2 * R * M, double);
    ALLOC(L->E, (d->Nl + 1) * M, double);
    if (d->law == 0) {
        ALLOC(L->H, d->nz * d->nz, double);
        ALLOC(L->Ag, d->mg * d->nz, double);
        ALLOC(L->z, d->nz, double);
        ALLOC(L->lam, d->nb, double);
        ALLOC(L->sense, d->nb, int);
        if (!pssc_maps_init(L)) goto oom;
        why = setup_daqp_workspace(L);
        if (why != NULL) {
            if (error) *error = why;
            rcci_law_free(L);
            return NULL;
        }
    }
    rcci_law_reset(L);
    return L;
oom:
    if (error) *error = "out of memory";
    rcci_law_free(L);
    return NULL;
}
