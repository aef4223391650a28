/* The "osim" dynamics' env step (OsimSimulator.step) in one call: n_substeps x (mj_step2, advance the muscles,
 * the knee couplings' spline pieces, mj_step1, the forces of the new state).
 *
 * The NumPy classes are the reference: osim_sim.py (OsimSimulator, PathCorrection), osim_dynamics.py
 * (ThelenMuscles), osim_contact.py (HuntCrossleyContact, CoordinateLimits). The functions below carry their names
 * and evaluate the same expressions in the same order (each product, sum and clamp as NumPy groups it), so the
 * results agree to the last bit except where NumPy's SIMD exp/expm1 round differently from the C library's.
 *
 * No MuJoCo header: mj_step1 / mj_step2 come as function pointers, mjModel / mjData as opaque pointers, and the
 * fields the forces read and write as pointers into the Python bindings' arrays (osim_kernel.py packs them), so one
 * build serves every MuJoCo version the package supports. Built by setup.py; loaded with ctypes (no Python.h).
 */
#if !defined(_WIN32)
#define _POSIX_C_SOURCE 199309L /* clock_gettime */
#endif
#include <math.h>
#include <stdint.h>
#include <time.h>

#define MAX_MUSCLES 64
#define N_SPHERES 6 /* foot_r (heel, toe1, toe2), foot_l (heel, toe1, toe2) */
#define N_VAL 3     /* path table quantities: length, d/d hip, d/d knee */

typedef void (*mj_step_fn)(const void *m, void *d);

/* rows of the muscle parameter table: ThelenMuscles attributes (osim_kernel.MUSCLE_PARAMS) */
enum { FMAX, LOPT, LTS, HEIGHT, VMAX_L, TAU_A, TAU_D, KSHAPE, ETOE, KLIN, KPE_E0, FPE_DEN, AF, FLEN, MIN_LCE, DELTA,
       N_MUSCLE_PARAMS };
/* scalar constants (the order of OsimKernel.__init__'s scalars in osim_kernel.py) */
enum { TOE_SCALE, KTOE, FTOE, MIN_ACTIVATION, COS_PENNATION_MIN, FV_EXTRAPOLATION, MU, V_T, CONTACT_DAMPING,
       HIP_Q0, HIP_DQ, HIP_N, KNEE_Q0, KNEE_DQ, KNEE_N, N_SCALARS };

/* Mirrored by osim_kernel._Kernel (same field order). */
typedef struct {
    mj_step_fn step1, step2;
    const void *model;
    void *data;
    /* mjData / mjModel arrays */
    const double *qpos, *qvel, *geom_xpos, *cvel, *subtree_com, *xipos, *actuator_length, *actuator_velocity;
    double *ctrl, *qfrc_applied, *xfrc_applied, *dof_damping;
    int64_t nu, n_rows, n_limits;
    const double *muscle; /* (N_MUSCLE_PARAMS, nu) */
    const double *scalar; /* (N_SCALARS,) */
    /* PathCorrection: offset (nu); active_lo/hi, rows... (n_rows); table = _flat; strides (4); corner (4 x N_VAL) */
    const double *offset, *active_lo, *active_hi, *table;
    const int64_t *rows, *active_axis, *hip_q, *knee_q, *hip_dof, *knee_dof, *base, *strides, *corner;
    /* HuntCrossleyContact (N_SPHERES) */
    const double *radius, *stiffness;
    const int64_t *geoms, *bodies, *roots, *sphere_foot, *feet;
    /* CoordinateLimits (n_limits) */
    const double *upper, *lower, *k_up, *k_low, *damp, *width;
    const int64_t *qadr, *dof;
    /* KneeCoupling (n_couplings): model.eq_data (rows of eq_stride), knots (n_knots each, padded with +inf), pieces
     * (n_knots + 1 cubics of 4 power-basis coefficients each) */
    double *eq_data;
    int64_t n_couplings, n_knots, eq_stride;
    const int64_t *eqs, *coupling_knee_q;
    const double *knots, *pieces;
} Kernel;

/* The state osim_step reads and writes, views of one (6 nu + 2 n_rows) array: */
typedef struct {
    double *a, *lce, *fse, *cos_phi, *lmt, *vmt; /* ThelenMuscles a, lce, fse, cos_phi; OsimSimulator _lmt, _vmt */
    double *moments;                             /* PathCorrection.moments (2, n_rows) */
} State;

/* np.maximum / np.minimum: NaN propagates */
static double np_max(double a, double b) { return (a >= b || a != a) ? a : b; }
static double np_min(double a, double b) { return (a <= b || a != a) ? a : b; }
#define P(name, i) (k->muscle[(name) * k->nu + (i)])
#define S(name) (k->scalar[name])

/* ---- ThelenMuscles (osim_dynamics.py) --------------------------------------------------------------------------- */
static double cos_phi_of(const Kernel *k, int64_t i, double lce) /* _cos_phi */
{
    double s = P(HEIGHT, i) / lce;
    return np_max(sqrt(np_max(1.0 - s * s, 0.0)), S(COS_PENNATION_MIN));
}

static double tendon(const Kernel *k, int64_t i, double eps) /* _tendon: toe region, then linear */
{
    double etoe = P(ETOE, i);
    if (eps > etoe) return P(KLIN, i) * (eps - etoe) + S(FTOE);
    return S(TOE_SCALE) * expm1(S(KTOE) / etoe * np_min(np_max(eps, 0.0), etoe)); /* toe (np.where's other branch) */
}

static double normalized_velocity(const Kernel *k, int64_t i, double fm, double a, double fal)
{
    double afl = a * fal, kk = 0.25 + 0.75 * a, af = P(AF, i), flen = P(FLEN, i);
    double f0 = np_min(np_max(fm, 0.0), S(FV_EXTRAPOLATION) * flen * afl); /* the curve's range, then linear */
    int conc = f0 <= afl;
    double c_ecc = (2.0 + 2.0 / af) / (flen - 1.0);
    double b = conc ? afl + f0 / af : c_ecc * (afl * flen - f0);
    double db = conc ? 1.0 / af : -c_ecc;
    double v0 = kk * (f0 - afl) / b;
    return v0 + (kk / b - v0 / b * db) * (fm - f0);
}

static double fibre_velocity(const Kernel *k, int64_t i, double lce, double a, double lmt) /* with _forces */
{
    double cos_phi = cos_phi_of(k, i, lce);
    double fse = tendon(k, i, (lmt - lce * cos_phi) / P(LTS, i) - 1.0);
    double x = lce / P(LOPT, i) - 1.0;
    double fal = exp(-(x * x) / P(KSHAPE, i));
    double xp = np_max(x, 0.0); /* x is never -0 (lce / lopt - 1.0): skipping expm1(0) / den = 0 is exact */
    double fpe = xp != 0.0 ? expm1(P(KPE_E0, i) * xp) / P(FPE_DEN, i) : 0.0;
    return normalized_velocity(k, i, fse / cos_phi - fpe, a, fal) * P(VMAX_L, i);
}

static double activation_rate(const Kernel *k, int64_t i, double u, double a)
{
    a = np_min(np_max(a, S(MIN_ACTIVATION)), 1.0);
    double s = 0.5 + 1.5 * a;
    return u > a ? (u - a) / (P(TAU_A, i) * s) : (u - a) * s / P(TAU_D, i);
}

/* update: tendon force and pennation at path lengths lmt; ctrl = -(fmax fse) (a tendon pulls) */
static void update(const Kernel *k, State *st, const double *lmt, double *ctrl)
{
    for (int64_t i = 0; i < k->nu; i++) {
        double lce = st->lce[i];
        st->cos_phi[i] = cos_phi_of(k, i, lce);
        st->fse[i] = tendon(k, i, (lmt[i] - lce * st->cos_phi[i]) / P(LTS, i) - 1.0);
        if (ctrl) ctrl[i] = -(P(FMAX, i) * st->fse[i]);
    }
}

/* advance: activation by a midpoint step, fibre length by exponential Euler on its linearisation in lce */
static void advance(const Kernel *k, State *st, const double *u, const double *lmt, const double *vmt, double h)
{
    for (int64_t i = 0; i < k->nu; i++) {
        double a0 = st->a[i], lce = st->lce[i];
        double a_mid = a0 + 0.5 * h * activation_rate(k, i, u[i], a0);
        double a = np_min(np_max(a0 + h * activation_rate(k, i, u[i], a_mid), S(MIN_ACTIVATION)), 1.0);
        double a_m = 0.5 * (a0 + a), lmt_m = lmt[i] + 0.5 * h * vmt[i]; /* mid-step activation, path length */
        double g0 = fibre_velocity(k, i, lce, a_m, lmt_m);
        double g1 = fibre_velocity(k, i, lce + P(DELTA, i), a_m, lmt_m);
        double z = (g1 - g0) * (h / P(DELTA, i));
        int small = fabs(z) < 1e-9;
        double phi1 = small ? 1.0 : expm1(z) / z;
        st->a[i] = a;
        st->lce[i] = np_max(lce + h * phi1 * g0, P(MIN_LCE, i));
    }
}

/* OsimSimulator._advance_muscles: muscle_substeps fibre steps over one physics step h */
static void advance_muscles(const Kernel *k, State *st, const double *u, int64_t n, double h_physics)
{
    double h = h_physics / (double)n, lmt_k[MAX_MUSCLES];
    advance(k, st, u, st->lmt, st->vmt, h);
    for (int64_t j = 1; j < n; j++) {
        for (int64_t i = 0; i < k->nu; i++) lmt_k[i] = st->lmt[i] + ((double)j * h) * st->vmt[i];
        update(k, st, lmt_k, 0);
        advance(k, st, u, lmt_k, st->vmt, h);
    }
}

/* ---- PathCorrection (osim_sim.py) ------------------------------------------------------------------------------- */
static int cell(double q, double q0, double dq, double n, int64_t *idx, double *frac) /* _cell */
{
    double x = np_min(np_max((q - q0) / dq, 0.0), n - 1.000001);
    if (!(x >= 0.0 && x < n)) return -1; /* NaN: NumPy's take() raises IndexError */
    *idx = (int64_t)x;
    *frac = x - (double)*idx;
    return 0;
}

/* paths: the original's path lengths and speeds into st->lmt / st->vmt, the table's derivatives into moments */
static int paths(const Kernel *k, State *st)
{
    const int64_t *sd = k->strides;
    double *m0 = st->moments, *m1 = st->moments + k->n_rows;
    for (int64_t i = 0; i < k->nu; i++) {
        st->lmt[i] = k->actuator_length[i] + k->offset[i];
        st->vmt[i] = k->actuator_velocity[i];
    }
    for (int64_t r = 0; r < k->n_rows; r++) {
        double hip = k->qpos[k->hip_q[r]], knee = k->qpos[k->knee_q[r]], fi, fj;
        int64_t i, j;
        if (cell(hip, S(HIP_Q0), S(HIP_DQ), S(HIP_N), &i, &fi) || cell(knee, S(KNEE_Q0), S(KNEE_DQ), S(KNEE_N), &j, &fj))
            return -1;
        double q = k->active_axis[r] == 0 ? hip : knee;
        int64_t on = (q >= k->active_lo[r]) && (q <= k->active_hi[r]);
        const double *c = k->table + (k->base[r] + on * sd[1] + i * sd[2] + j * sd[3]);
        double gi = 1.0 - fi, gj = 1.0 - fj;
        double w[4] = {gi * gj, gi * fj, fi * gj, fi * fj}; /* corners (i, j), (i, j+1), (i+1, j), (i+1, j+1) */
        double vals[N_VAL];
        for (int v = 0; v < N_VAL; v++) {
            vals[v] = c[k->corner[v]] * w[0];
            for (int n = 1; n < 4; n++) vals[v] += c[k->corner[n * N_VAL + v]] * w[n];
        }
        m0[r] = vals[1];
        m1[r] = vals[2];
        int64_t row = k->rows[r];
        st->lmt[row] += vals[0];
        st->vmt[row] += m0[r] * k->qvel[k->hip_dof[r]] + m1[r] * k->qvel[k->knee_dof[r]];
    }
    return 0;
}

/* apply: the corrections' hip and knee torques, -F d correction / dq (tension = -ctrl) */
static void paths_apply(const Kernel *k, const State *st)
{
    const double *m0 = st->moments, *m1 = st->moments + k->n_rows;
    for (int64_t r = 0; r < k->n_rows; r++) k->qfrc_applied[k->hip_dof[r]] += -(-k->ctrl[k->rows[r]]) * m0[r];
    for (int64_t r = 0; r < k->n_rows; r++) k->qfrc_applied[k->knee_dof[r]] += -(-k->ctrl[k->rows[r]]) * m1[r];
}

/* ---- HuntCrossleyContact, CoordinateLimits (osim_contact.py) ---------------------------------------------------- */
static void cross(const double *a, const double *b, double *out) /* np.cross's grouping */
{
    out[0] = a[1] * b[2] - a[2] * b[1];
    out[1] = a[2] * b[0] - a[0] * b[2];
    out[2] = a[0] * b[1] - a[1] * b[0];
}

static void contact_apply(const Kernel *k, double *foot_force)
{
    double x[N_SPHERES], force[N_SPHERES][3], torque[N_SPHERES][3];
    int any = 0;
    for (int s = 0; s < N_SPHERES; s++) {
        x[s] = k->radius[s] - k->geom_xpos[3 * k->geoms[s] + 2]; /* penetration */
        any |= x[s] > 0.0;
    }
    if (!any) {
        for (int f = 0; f < 2; f++)
            for (int c = 0; c < 6; c++) k->xfrc_applied[6 * k->feet[f] + c] = 0.0;
        for (int c = 0; c < 6; c++) foot_force[c] = 0.0;
        return;
    }
    int pulled[2] = {0, 0}; /* simbody's quirk: a pulled sphere ends the foot's loop */
    for (int s = 0; s < N_SPHERES; s++) {
        const double *centre = k->geom_xpos + 3 * k->geoms[s], *cvel = k->cvel + 6 * k->bodies[s];
        const double *com = k->subtree_com + 3 * k->roots[s], *xipos = k->xipos + 3 * k->sphere_foot[s];
        double xs = np_max(x[s], 0.0);
        double point[3] = {centre[0], centre[1], -0.5 * xs}, r[3], wr[3], v[3], arm[3];
        for (int c = 0; c < 3; c++) r[c] = point[c] - com[c];
        cross(cvel, r, wr); /* com-based velocity: (angular, linear at the tree's centre of mass) */
        for (int c = 0; c < 3; c++) v[c] = cvel[3 + c] + wr[c];
        double fn = k->stiffness[s] * xs * sqrt(xs) * (1.0 - S(CONTACT_DAMPING) * v[2]);
        pulled[s / 3] |= (xs > 0.0) && (fn <= 0.0);
        if (pulled[s / 3]) fn = 0.0;
        double slip = hypot(v[0], v[1]);
        double ft = -S(MU) * fn * np_min(slip / S(V_T), 1.0) / np_max(slip, 1e-12);
        for (int c = 0; c < 2; c++) force[s][c] = v[c] * ft;
        force[s][2] = fn;
        for (int c = 0; c < 3; c++) arm[c] = point[c] - xipos[c];
        cross(arm, force[s], torque[s]);
    }
    for (int f = 0; f < 2; f++) {
        double *xfrc = k->xfrc_applied + 6 * k->feet[f];
        for (int c = 0; c < 3; c++) {
            foot_force[3 * f + c] = xfrc[c] = (force[3 * f][c] + force[3 * f + 1][c]) + force[3 * f + 2][c];
            xfrc[3 + c] = (torque[3 * f][c] + torque[3 * f + 1][c]) + torque[3 * f + 2][c];
        }
    }
}

static double smooth_step(double s)
{
    s = np_min(np_max(s, 0.0), 1.0);
    return s * s * s * (10.0 + s * (-15.0 + 6.0 * s));
}

static void limits_apply(const Kernel *k) /* spring into qfrc_applied, damping into dof_damping */
{
    for (int64_t l = 0; l < k->n_limits; l++) {
        double q = k->qpos[k->qadr[l]];
        double s_up = smooth_step((q - k->upper[l]) / k->width[l]);
        double s_low = smooth_step((k->lower[l] - q) / k->width[l]);
        k->qfrc_applied[k->dof[l]] = -k->k_up[l] * s_up * (q - k->upper[l]) + k->k_low[l] * s_low * (k->lower[l] - q);
        k->dof_damping[k->dof[l]] = k->damp[l] * (s_up + s_low);
    }
}

/* ---- OsimSimulator.step ----------------------------------------------------------------------------------------- */
/* KneeCoupling.update: each coupling's polynomial := the spline piece at the current knee angle (index = the number
 * of knots at or below it) */
static void knee_update(const Kernel *k)
{
    for (int64_t c = 0; c < k->n_couplings; c++) {
        double q = k->qpos[k->coupling_knee_q[c]];
        const double *knots = k->knots + c * k->n_knots;
        int64_t piece = 0;
        for (int64_t j = 0; j < k->n_knots; j++) piece += q >= knots[j];
        const double *coef = k->pieces + (c * (k->n_knots + 1) + piece) * 4;
        double *row = k->eq_data + k->eqs[c] * k->eq_stride;
        for (int j = 0; j < 4; j++) row[j] = coef[j];
        row[4] = 0.0;
    }
}

static double now(void)
{
    struct timespec t;
#if defined(_WIN32)
    timespec_get(&t, TIME_UTC);
#else
    clock_gettime(CLOCK_MONOTONIC, &t);
#endif
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* The version of osim_step's argument list and of the Kernel struct: the Python side checks it before any call,
 * so that a build left from another checkout is never called with the wrong layout. Raise it with every change. */
int osim_kernel_abi(void) { return 1; }

/* n_substeps physics steps of h under excitation u (nu). state: a, lce, fse, cos_phi, lmt, vmt (nu each), moments
 * (2 n_rows), read and written; foot_force (2 x 3) written. timers (physics, muscles, contact; seconds) are added to
 * when not NULL, split as OsimSimulator._step_profiled's. Returns 0, or -1 (a path table index out of range: NaN). */
int osim_step(const Kernel *k, double *state, const double *u, int64_t n_substeps, int64_t muscle_substeps,
              double h, double *foot_force, double *timers)
{
    int64_t nu = k->nu;
    State st = {state, state + nu, state + 2 * nu, state + 3 * nu, state + 4 * nu, state + 5 * nu, state + 6 * nu};
    if (nu > MAX_MUSCLES || muscle_substeps < 1) return -2;
    for (int64_t s = 0; s < n_substeps; s++) {
        double t0 = timers ? now() : 0.0;
        k->step2(k->model, k->data);
        double t1 = timers ? now() : 0.0;
        advance_muscles(k, &st, u, muscle_substeps, h); /* from the forces' state: st.lmt, st.vmt */
        knee_update(k);
        double t2 = timers ? now() : 0.0;
        k->step1(k->model, k->data);
        double t3 = timers ? now() : 0.0;
        if (paths(k, &st)) return -1; /* _forces: _muscle_forces, contact, limits, path torques */
        update(k, &st, st.lmt, k->ctrl);
        double t4 = timers ? now() : 0.0;
        contact_apply(k, foot_force);
        limits_apply(k);
        paths_apply(k, &st);
        if (timers) {
            double t5 = now();
            timers[0] += (t1 - t0) + (t3 - t2);
            timers[1] += (t2 - t1) + (t4 - t3);
            timers[2] += t5 - t4;
        }
    }
    return 0;
}
