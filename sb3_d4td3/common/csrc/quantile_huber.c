/* Quantile Huber sums over sorted targets, compiled: the kernel behind sb3_d4td3.common.quantile_huber.rho_sums.
 *
 * For each row, the targets y_j (M) are centred on their mean and sorted; for each current value theta_i (P, with
 * quantile fraction tau_i) the counts a = #{y < theta - kappa}, b = #{y < theta}, c = #{y < theta + kappa} come from
 * three pointers that walk from the previous theta's counts (quantile vectors are nearly sorted, so the walks are
 * short). With prefix sums P1[x] = sum_{j < x} y_(j), P2[x] = sum_{j < x} y_(j)^2 and
 *
 *     F(x) = x theta - P1[x],   H(x) = P2[x] - 2 theta P1[x] + x theta^2,
 *
 *     S  = (1 - tau) G1 + tau G2,  G1 = kappa F(a) - kappa^2 a / 2 + (H(b) - H(a)) / 2,
 *                                  G2 = (H(c) - H(b)) / 2 + kappa (F(c) - F(M)) - kappa^2 (M - c) / 2,
 *     dS = (1 - tau) D1 + tau D2,  D1 = kappa a + F(b) - F(a),  D2 = F(c) - F(b) - kappa (M - c),
 *
 * S_i = sum_j rho_i(y_j - theta_i) and dS_i / dtheta_i exactly (the Python module's docstring derives them).
 * Sums are in double; inputs and outputs float32, C-contiguous. Called through ctypes (no Python API).
 */
#include <stdlib.h>

/* Insertion sort: the targets are one critic's quantiles (nearly sorted) or sorted already. */
static void sort_doubles(double *v, long n) {
    for (long i = 1; i < n; ++i) {
        double x = v[i];
        long j = i - 1;
        while (j >= 0 && v[j] > x) {
            v[j + 1] = v[j];
            --j;
        }
        v[j + 1] = x;
    }
}

/* #{y < bound} in the sorted y, walking from the previous count. */
static long walk(const double *y, long m, long count, double bound) {
    while (count < m && y[count] < bound) ++count;
    while (count > 0 && y[count - 1] >= bound) --count;
    return count;
}

/* The version of qh_rho_sums's argument list: the Python side checks it before any call, so that a build left from
 * another checkout is never called with the wrong arguments. Raise it with every change. */
int quantile_huber_abi(void) { return 1; }

/* loss[r] = scale * sum_i S_ri; grad[r, i] = scale * dS_ri (grad may be NULL). Returns 0, or -1 without memory. */
int qh_rho_sums(const float *theta, const float *target, const float *tau, long rows, long n_theta, long n_targets,
                double kappa, double scale, float *loss, float *grad) {
    double *y = malloc(sizeof(double) * (size_t)(3 * n_targets + 2));
    if (y == NULL) return -1;
    double *p1 = y + n_targets, *p2 = p1 + n_targets + 1;
    const double m = (double)n_targets, kk = kappa * kappa;
    for (long r = 0; r < rows; ++r) {
        const float *yr = target + r * n_targets, *th = theta + r * n_theta;
        double mean = 0.0;
        for (long j = 0; j < n_targets; ++j) mean += yr[j];
        mean /= m;  /* u = y - theta is translation invariant: centring keeps the prefix sums small */
        for (long j = 0; j < n_targets; ++j) y[j] = yr[j] - mean;
        sort_doubles(y, n_targets);
        p1[0] = p2[0] = 0.0;
        for (long j = 0; j < n_targets; ++j) {
            p1[j + 1] = p1[j] + y[j];
            p2[j + 1] = p2[j] + y[j] * y[j];
        }
        long a = 0, b = 0, c = 0;
        double total = 0.0;
        for (long i = 0; i < n_theta; ++i) {
            const double t = th[i] - mean, w = tau[i];
            a = walk(y, n_targets, a, t - kappa);
            b = walk(y, n_targets, b, t);
            c = walk(y, n_targets, c, t + kappa);
            /* F(x) = x theta - P1[x];  H(x) = P2[x] - 2 theta P1[x] + x theta^2 */
            const double fa = a * t - p1[a], fb = b * t - p1[b], fc = c * t - p1[c], fm = m * t - p1[n_targets];
            const double ha = p2[a] - 2.0 * t * p1[a] + a * t * t, hb = p2[b] - 2.0 * t * p1[b] + b * t * t;
            const double hc = p2[c] - 2.0 * t * p1[c] + c * t * t;
            const double g1 = kappa * fa - 0.5 * kk * a + 0.5 * (hb - ha);
            const double g2 = 0.5 * (hc - hb) + kappa * (fc - fm) - 0.5 * kk * (m - c);
            total += g1 + w * (g2 - g1); /* S = (1 - tau) G1 + tau G2 */
            if (grad != NULL) {
                const double d1 = kappa * a + fb - fa, d2 = fc - fb - kappa * (m - c);
                grad[r * n_theta + i] = (float)(scale * (d1 + w * (d2 - d1))); /* dS = (1 - tau) D1 + tau D2 */
            }
        }
        loss[r] = (float)(scale * total);
    }
    free(y);
    return 0;
}
