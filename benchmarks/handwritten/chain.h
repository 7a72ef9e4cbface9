/*
 * chain.h -- a hand-written C99 implementation of the reduced ODE y' = f(y) of
 * the chain of N dissipative pistons of benchmarks/chain.py (the baseline the
 * generated chain_N code is timed against, benchmarks/runtime.py; checked
 * against the generated C by tests/test_benchmark_handwritten.py).
 *
 * Same state layout and parameter vector as the generated chain_N_rhs (cells
 * i = 0 .. n-1, the spec's cell i+1):
 *   y[2i] = x_i,  y[2i+1] = x_i',  y[2n+2i] = U_i,  y[2n+2i+1] = U_c_i
 *   p = { g, m, kappa, mu, nu, N0, R, alpha, A, a_h, T0, V0, S0, T_c0, S_c0, kappa_n }
 *   (kappa_n only for n > 1: chain_np(1) = 15, chain_np(n) = 16)
 *
 * The ODE (derived by hand from the spec, paper Sec. 2.3): per cell, with
 * T = U/(alpha N0 R), T_c = U_c/nu, P A = U/(alpha x) and the heat
 * q_i = kappa_n (T_c_{i-1} - T_c_i) + kappa_n (T_c_{i+1} - T_c_i) from the
 * neighbouring containers (missing neighbours omitted),
 *   x'   = v
 *   v'   = -g + P A/m - mu v/m                       (Newton, eq. (enm))
 *   U'   = kappa a_h x (T_c - T)                     (energy minus Fourier, eq. (Ec:ECF2))
 *   U_c' = kappa a_h x (T - T_c) + q_i - (P A - mu v) v   (Fourier, eq. (Fl), with m x'' + m g = P A - mu v)
 * A, T0, V0, S0, T_c0, S_c0 only enter the entropies, not f.
 *
 * The Jacobian df/dy in compressed sparse column form with the pattern of the
 * generated chain_N_JAC_CSC_COLPTR / _ROWIND (as emitted when this file was
 * written): rows ascending in each column,
 *   column x_i:   rows x_i', U_i, U_c_i
 *   column x_i':  rows x_i, x_i', U_c_i
 *   column U_i:   rows x_i', U_i, U_c_i
 *   column U_c_i: rows U_i, U_c_i, and U_c_j for the neighbours j = i-1, i+1 that exist
 * (13n - 2 entries for n > 1, 11 for n = 1): the exact nonzeros, as the generated
 * code has them since its closed forms are differentiated (dU_i'/dx_i' and
 * dU_j'/dU_c_i for j != i cancel).
 *
 * No function checks domains or finiteness (unlike the generated code, which
 * checks x > 0, P > 0, T > 0, T_c > 0, the parameter domains and that every
 * result is finite); every function returns 0.
 */
#ifndef SOCS_HANDWRITTEN_CHAIN_H
#define SOCS_HANDWRITTEN_CHAIN_H

#ifdef __cplusplus
extern "C" {
#endif

int chain_ny(int n);        /* 4n */
int chain_np(int n);        /* 15 for n == 1, else 16 */
int chain_jac_nnz(int n);   /* 11 for n == 1, else 13n - 2 */
/* colptr[4n + 1], rowind[chain_jac_nnz(n)] */
void chain_jac_pattern(int n, int *colptr, int *rowind);
int chain_rhs(int n, double t, const double *y, const double *p, double *dydt);
/* values[chain_jac_nnz(n)] in the order of chain_jac_pattern */
int chain_jac_sparse(int n, double t, const double *y, const double *p, double *values);
/* J[4n * 4n], dense row-major: J[r*4n + c] = df_r/dy_c */
int chain_jac(int n, double t, const double *y, const double *p, double *J);

#ifdef __cplusplus
}
#endif

#endif /* SOCS_HANDWRITTEN_CHAIN_H */
