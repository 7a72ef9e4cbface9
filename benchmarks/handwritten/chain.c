/*
 * chain.c -- hand-written C99 right-hand side and Jacobian of the chain of n
 * dissipative pistons (benchmarks/chain.py); see chain.h for the equations,
 * the state layout and the sparsity pattern.  One loop over the cells; the
 * only coupling between cells is the heat q_i between neighbouring containers.
 */
#include "chain.h"

int chain_ny(int n) { return 4 * n; }

int chain_np(int n) { return n > 1 ? 16 : 15; }

int chain_jac_nnz(int n) { return n > 1 ? 13 * n - 2 : 11; }

/* the constants of f, from the parameter vector */
struct chain_consts {
    double g, mu, inv_m, inv_alpha, c_T, c_Tc, c, kn;
};

static struct chain_consts chain_consts_of(int n, const double *p)
{
    struct chain_consts k;
    k.g = p[0];
    k.mu = p[3];
    k.inv_m = 1.0 / p[1];
    k.inv_alpha = 1.0 / p[7];
    k.c_T = 1.0 / (p[7] * p[5] * p[6]);     /* T = U/(alpha N0 R) */
    k.c_Tc = 1.0 / p[4];                    /* T_c = U_c/nu */
    k.c = p[2] * p[9];                      /* kappa A_h = kappa a_h x */
    k.kn = n > 1 ? p[15] : 0.0;
    return k;
}

int chain_rhs(int n, double t, const double *y, const double *p, double *dydt)
{
    const struct chain_consts k = chain_consts_of(n, p);
    const double *e = y + 2 * n;            /* U_0, U_c_0, U_1, U_c_1, ... */
    double *de = dydt + 2 * n;
    double tc_prev = 0.0, tc = e[1] * k.c_Tc;
    int i;
    (void)t;
    for (i = 0; i < n; ++i) {
        const double x = y[2 * i], v = y[2 * i + 1], u = e[2 * i];
        double q = 0.0, tc_next = 0.0;
        if (i > 0)
            q += k.kn * (tc_prev - tc);
        if (i + 1 < n) {
            tc_next = e[2 * i + 3] * k.c_Tc;
            q += k.kn * (tc_next - tc);
        }
        const double pa = u * k.inv_alpha / x;      /* P A */
        const double force = pa - k.mu * v;         /* m x'' + m g */
        const double heat = k.c * x * (u * k.c_T - tc);   /* kappa A_h (T - T_c) */
        dydt[2 * i] = v;
        dydt[2 * i + 1] = force * k.inv_m - k.g;
        de[2 * i] = -heat;
        de[2 * i + 1] = heat + q - force * v;
        tc_prev = tc;
        tc = tc_next;
    }
    return 0;
}

void chain_jac_pattern(int n, int *colptr, int *rowind)
{
    int i, j, nz = 0;
    colptr[0] = 0;
    for (i = 0; i < n; ++i) {               /* columns x_i, x_i' */
        rowind[nz++] = 2 * i + 1;
        rowind[nz++] = 2 * n + 2 * i;
        rowind[nz++] = 2 * n + 2 * i + 1;
        colptr[2 * i + 1] = nz;
        rowind[nz++] = 2 * i;
        rowind[nz++] = 2 * i + 1;
        rowind[nz++] = 2 * n + 2 * i + 1;
        colptr[2 * i + 2] = nz;
    }
    for (i = 0; i < n; ++i) {               /* columns U_i, U_c_i */
        rowind[nz++] = 2 * i + 1;
        rowind[nz++] = 2 * n + 2 * i;
        rowind[nz++] = 2 * n + 2 * i + 1;
        colptr[2 * n + 2 * i + 1] = nz;
        for (j = i - 1; j <= i + 1; ++j) {
            if (j < 0 || j >= n)
                continue;
            if (j == i)
                rowind[nz++] = 2 * n + 2 * j;
            rowind[nz++] = 2 * n + 2 * j + 1;
        }
        colptr[2 * n + 2 * i + 2] = nz;
    }
}

int chain_jac_sparse(int n, double t, const double *y, const double *p, double *values)
{
    const struct chain_consts k = chain_consts_of(n, p);
    const double *e = y + 2 * n;
    const double kc = k.kn * k.c_Tc;
    double *w = values;
    int i;
    (void)t;
    for (i = 0; i < n; ++i) {               /* columns x_i, x_i' */
        const double x = y[2 * i], v = y[2 * i + 1], u = e[2 * i];
        const double inv_x = 1.0 / x;
        const double pa = u * k.inv_alpha * inv_x;
        const double dtemp = u * k.c_T - e[2 * i + 1] * k.c_Tc;    /* T - T_c */
        *w++ = -pa * inv_x * k.inv_m;                /* d x_i'' / d x_i */
        *w++ = -k.c * dtemp;                         /* d U_i' / d x_i */
        *w++ = k.c * dtemp + pa * v * inv_x;         /* d U_c_i' / d x_i */
        *w++ = 1.0;                                  /* d x_i' / d x_i' */
        *w++ = -k.mu * k.inv_m;                      /* d x_i'' / d x_i' */
        *w++ = 2.0 * k.mu * v - pa;                  /* d U_c_i' / d x_i' */
    }
    for (i = 0; i < n; ++i) {               /* columns U_i, U_c_i */
        const double x = y[2 * i], v = y[2 * i + 1];
        const double inv_ax = k.inv_alpha / x;
        const double cxt = k.c * x * k.c_T, cxtc = k.c * x * k.c_Tc;
        const int neighbours = (i > 0) + (i + 1 < n);
        *w++ = inv_ax * k.inv_m;                     /* d x_i'' / d U_i */
        *w++ = -cxt;                                 /* d U_i' / d U_i */
        *w++ = cxt - v * inv_ax;                     /* d U_c_i' / d U_i */
        if (i > 0) {
            *w++ = kc;                               /* d U_c_{i-1}' / d U_c_i */
        }
        *w++ = cxtc;                                 /* d U_i' / d U_c_i */
        *w++ = -cxtc - neighbours * kc;              /* d U_c_i' / d U_c_i */
        if (i + 1 < n) {
            *w++ = kc;                               /* d U_c_{i+1}' / d U_c_i */
        }
    }
    return 0;
}

int chain_jac(int n, double t, const double *y, const double *p, double *J)
{
    const struct chain_consts k = chain_consts_of(n, p);
    const int ny = 4 * n;
    const double *e = y + 2 * n;
    const double kc = k.kn * k.c_Tc;
    long r;
    int i;
    (void)t;
    for (r = 0; r < (long)ny * ny; ++r)
        J[r] = 0.0;
    for (i = 0; i < n; ++i) {
        const int cx = 2 * i, cv = 2 * i + 1, cu = 2 * n + 2 * i, cuc = 2 * n + 2 * i + 1;
        double *jx = J + (long)cx * ny, *jv = J + (long)cv * ny;
        double *ju = J + (long)cu * ny, *juc = J + (long)cuc * ny;
        const double x = y[cx], v = y[cv], u = e[2 * i];
        const double inv_x = 1.0 / x;
        const double pa = u * k.inv_alpha * inv_x;
        const double dtemp = u * k.c_T - e[2 * i + 1] * k.c_Tc;
        const double cxt = k.c * x * k.c_T, cxtc = k.c * x * k.c_Tc;
        const int neighbours = (i > 0) + (i + 1 < n);
        jx[cv] = 1.0;
        jv[cx] = -pa * inv_x * k.inv_m;
        jv[cv] = -k.mu * k.inv_m;
        jv[cu] = k.inv_alpha * inv_x * k.inv_m;
        ju[cx] = -k.c * dtemp;
        ju[cu] = -cxt;
        ju[cuc] = cxtc;
        juc[cx] = k.c * dtemp + pa * v * inv_x;
        juc[cv] = 2.0 * k.mu * v - pa;
        juc[cu] = cxt - v * k.inv_alpha * inv_x;
        juc[cuc] = -cxtc - neighbours * kc;
        if (i > 0)
            juc[cuc - 2] = kc;
        if (i + 1 < n)
            juc[cuc + 2] = kc;
    }
    return 0;
}
