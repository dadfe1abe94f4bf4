//! The eq. 1 QP for one axis, in the interior-acceleration form, solved by Clarabel.
//!
//! # Formulation
//! Eq. 1 per axis: state x = [p, v, a], input ū = jerk held over dt (zero-order hold),
//! x\[k+1\] = A x\[k\] + B ū\[k\] with A = [[1, dt, dt²/2], [0, 1, dt], [0, 0, 1]] and
//! B = [dt³/6, dt²/2, dt]; |a\[k\]| <= a_max, |ū\[k\]| <= j_max, x\[0\] = x0, x\[N\] = xf; cost Σ ū\[k\]².
//!
//! Because the jerk is constant over a step, ū\[k\] = (a\[k+1\] − a\[k\]) / dt: the accelerations at
//! the knots determine everything. The decision variables are the N − 1 *interior* accelerations
//! y = (a\[1\], …, a\[N−1\]); a\[0\] = a0 and a\[N\] = af are data. Then
//! - cost: Σ ū² = (1/dt²) Σ_k (a\[k+1\] − a\[k\])², a tridiagonal P (entries 4, −2) and a linear term
//!   from the fixed ends (q\[1\] = −2 a0, q\[N−1\] = −2 af), plus the constant a0² + af²;
//! - terminal velocity: v\[N\] = v0 + dt (a0/2 + Σ y + af/2) (trapezoid; exact for linear a);
//! - terminal position: p\[N\] = p0 + N dt v0 + Σ_j c_j a\[j\] with c_j from the exact recursion
//!   p\[k+1\] = p\[k\] + dt v\[k\] + dt²/6 (2 a\[k\] + a\[k+1\]);
//! - bounds: |y| <= a_max (diagonal rows) and |a\[k+1\] − a\[k\]| <= j_max dt (bidiagonal rows).
//!
//! That is n = N − 1 variables, 2 equality rows (zero cone) and 4N − 2 inequality rows
//! (nonnegative cone). The KKT matrix is tridiagonal plus two dense rows, so each interior-point
//! iteration is O(N). The matrices depend only on N and dt: one solver is built per N (on first
//! use) and reused; each solve only updates `q` (a0, af) and `b` (x0, xf).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSettingsBuilder, DefaultSolver, IPSolver, SolverStatus, SupportedConeT,
};

/// What one axis solve returned, as plain data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum AxisOutcome {
    /// Solved; the interior accelerations are in the solver's `x`.
    Solved {
        /// Interior-point iterations.
        iterations: u32,
    },
    /// The solver proved (or nearly proved) primal infeasibility.
    Infeasible {
        /// Interior-point iterations.
        iterations: u32,
    },
    /// Anything else (iteration limit, numerical error, ...).
    Other {
        /// Clarabel's status.
        status: SolverStatus,
        /// Interior-point iterations.
        iterations: u32,
    },
}

/// Boundary data of one axis: start (p0, v0, a0) and end (pf, vf, af).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct AxisBoundary {
    pub p0: f64,
    pub v0: f64,
    pub a0: f64,
    pub pf: f64,
    pub vf: f64,
    pub af: f64,
}

/// Limits of the QP (eq. 1's a_max, j_max) and the step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Limits {
    pub dt_s: f64,
    pub a_max_mps2: f64,
    pub j_max_mps3: f64,
}

/// The data of one single-axis QP in Clarabel's form: min ½ yᵀ P y + qᵀ y s.t. A y + s = b,
/// s in {0}^n_eq × R₊^(m − n_eq); the jerk cost is Σ ū² = (½ yᵀ P y + qᵀ y + cost_offset) / dt².
/// Exposed so that reference solvers (OSQP in the benchmark and tests) solve the same QP.
#[derive(Debug, Clone)]
pub struct AxisQpData {
    /// Hessian, upper triangle, CSC.
    pub p: CscMatrix<f64>,
    /// Linear cost.
    pub q: Vec<f64>,
    /// Constraint matrix, CSC.
    pub a: CscMatrix<f64>,
    /// Constraint right-hand side.
    pub b: Vec<f64>,
    /// Number of leading equality rows.
    pub n_eq: usize,
    /// Constant a0² + af² of the cost (times 1/dt² gives Σ ū²).
    pub cost_offset: f64,
}

impl AxisQpData {
    /// Lower bounds of the rows for a two-sided solver (OSQP's l <= A x <= u with u = `b`): `b`
    /// on the equality rows, -inf on the others.
    pub fn lower_bounds(&self) -> Vec<f64> {
        (0..self.b.len())
            .map(|r| {
                if r < self.n_eq {
                    self.b[r]
                } else {
                    f64::NEG_INFINITY
                }
            })
            .collect()
    }
}

/// Builds the single-axis QP of eq. 1 (see the module doc) for `steps` >= 2 steps, start
/// (p0, v0, a0) and end (pf, vf, af) given as `[p0, v0, a0, pf, vf, af]`.
pub fn axis_qp_data(
    steps: usize,
    dt_s: f64,
    a_max_mps2: f64,
    j_max_mps3: f64,
    boundary: [f64; 6],
) -> Result<AxisQpData, String> {
    let limits = Limits {
        dt_s,
        a_max_mps2,
        j_max_mps3,
    };
    let (p, a, c_p, mut q, mut b) = structure(steps, limits)?;
    let [p0, v0, a0, pf, vf, af] = boundary;
    let bd = AxisBoundary {
        p0,
        v0,
        a0,
        pf,
        vf,
        af,
    };
    fill_qb(&c_p, steps, limits, &bd, &mut q, &mut b);
    Ok(AxisQpData {
        p,
        q,
        a,
        b,
        n_eq: 2,
        cost_offset: a0 * a0 + af * af,
    })
}

type Structure = (CscMatrix<f64>, CscMatrix<f64>, Vec<f64>, Vec<f64>, Vec<f64>);

/// The N-dependent part: P, A, the position coefficients c_j and default q, b.
fn structure(steps: usize, limits: Limits) -> Result<Structure, String> {
    if steps < 2 {
        return Err(format!("horizon of {steps} steps: at least 2 needed"));
    }
    let n = steps - 1;
    let dt = limits.dt_s;

    // Position coefficients c_j of a[j] in p[N], by running the exact recursion on unit
    // vectors of the acceleration sequence (setup only, O(N²)).
    let mut c_p = vec![0.0; steps + 1];
    for (j, c) in c_p.iter_mut().enumerate() {
        let (mut p, mut v) = (0.0, 0.0);
        for k in 0..steps {
            let ak = if k == j { 1.0 } else { 0.0 };
            let ak1 = if k + 1 == j { 1.0 } else { 0.0 };
            p += dt * v + dt * dt / 6.0 * (2.0 * ak + ak1);
            v += dt * (ak + ak1) / 2.0;
        }
        *c = p;
    }

    // P (upper triangle), column by column: (j-1, j) = -2, (j, j) = 4.
    let mut colptr = Vec::with_capacity(n + 1);
    let mut rowval = Vec::with_capacity(2 * n);
    let mut nzval = Vec::with_capacity(2 * n);
    colptr.push(0);
    for j in 0..n {
        if j > 0 {
            rowval.push(j - 1);
            nzval.push(-2.0);
        }
        rowval.push(j);
        nzval.push(4.0);
        colptr.push(rowval.len());
    }
    let p_mat = CscMatrix::new(n, n, colptr, rowval, nzval);

    // Constraint rows. Zero cone: 0 = p row, 1 = v row. Nonnegative cone:
    // 2 .. 2+n: y_j <= a_max; 2+n .. 2+2n: -y_j <= a_max;
    // then N rows  (a[k+1] - a[k]) <= j_max dt, k = 0..N-1, and N rows of the negation.
    let m = 2 + 2 * n + 2 * steps;
    let (mut ri, mut ci, mut vi) = (Vec::new(), Vec::new(), Vec::new());
    let du0 = 2 + 2 * n;
    let dl0 = du0 + steps;
    for j in 0..n {
        // y_j is a[j + 1].
        let aj = j + 1;
        ri.extend_from_slice(&[0, 1, 2 + j, 2 + n + j]);
        ci.extend_from_slice(&[j; 4]);
        vi.extend_from_slice(&[c_p[aj], dt, 1.0, -1.0]);
        // a[aj] appears in jerk rows k = aj - 1 (as a[k+1], +1) and k = aj (as a[k], -1).
        ri.extend_from_slice(&[du0 + aj - 1, du0 + aj, dl0 + aj - 1, dl0 + aj]);
        ci.extend_from_slice(&[j; 4]);
        vi.extend_from_slice(&[1.0, -1.0, -1.0, 1.0]);
    }
    let a_mat = CscMatrix::new_from_triplets(m, n, ri, ci, vi);
    let q = vec![0.0; n];
    let mut b = vec![0.0; m];
    for bj in b.iter_mut().skip(2).take(2 * n) {
        *bj = limits.a_max_mps2;
    }
    for bj in b.iter_mut().skip(du0) {
        *bj = limits.j_max_mps3 * dt;
    }
    Ok((p_mat, a_mat, c_p, q, b))
}

/// Writes the boundary-dependent entries of q and b.
fn fill_qb(
    c_p: &[f64],
    steps: usize,
    limits: Limits,
    bd: &AxisBoundary,
    q: &mut [f64],
    b: &mut [f64],
) {
    let n = steps - 1;
    let dt = limits.dt_s;
    let jdt = limits.j_max_mps3 * dt;
    let big_n = steps as f64;
    q.iter_mut().for_each(|x| *x = 0.0);
    q[0] += -2.0 * bd.a0;
    q[n - 1] += -2.0 * bd.af;
    b[0] = bd.pf - bd.p0 - big_n * dt * bd.v0 - c_p[0] * bd.a0 - c_p[steps] * bd.af;
    b[1] = bd.vf - bd.v0 - dt * (bd.a0 + bd.af) / 2.0;
    let du0 = 2 + 2 * n;
    let dl0 = du0 + steps;
    b[du0] = jdt + bd.a0;
    b[du0 + steps - 1] = jdt - bd.af;
    b[dl0] = jdt - bd.a0;
    b[dl0 + steps - 1] = jdt + bd.af;
}

/// The single-axis QP for a fixed N (N >= 2), with its Clarabel solver built once.
pub(crate) struct AxisQp {
    steps: usize,
    limits: Limits,
    /// Coefficient of a\[j\] in p\[N\] for j = 0..=N (p0 = v0 = 0).
    c_p: Vec<f64>,
    q: Vec<f64>,
    b: Vec<f64>,
    solver: DefaultSolver<f64>,
    closed: ClosedForm,
    /// Last closed-form solution (interior accelerations).
    y_closed: Vec<f64>,
}

/// Precomputed pieces of the equality-constrained minimiser (no inequality constraints).
///
/// With P = 2 D, D = tridiag(−1, 2, −1), and the two equality rows G y = b_eq, the KKT system
/// 2 D y + q + Gᵀ λ = 0, G y = b_eq gives λ = −M⁻¹ (2 b_eq + G D⁻¹ q) with M = G D⁻¹ Gᵀ, and
/// y = −½ D⁻¹ (q + Gᵀ λ). q has two non-zeros (−2 a0 first, −2 af last), so every solve is a
/// combination of four precomputed vectors: O(N). If that y satisfies every bound it is the QP
/// optimum (it minimises over a superset of the feasible set and lies in it).
struct ClosedForm {
    /// D⁻¹ e_first, D⁻¹ e_last, D⁻¹ g_p, D⁻¹ g_v.
    w_first: Vec<f64>,
    w_last: Vec<f64>,
    w_p: Vec<f64>,
    w_v: Vec<f64>,
    /// M⁻¹ (2 × 2).
    m_inv: [[f64; 2]; 2],
    g_p: Vec<f64>,
    g_v: Vec<f64>,
}

/// Solves tridiag(−1, 2, −1) x = r (Thomas algorithm; D is SPD and diagonally dominant).
fn solve_d(r: &[f64]) -> Vec<f64> {
    let n = r.len();
    let mut c = vec![0.0; n];
    let mut d = vec![0.0; n];
    let mut denom = 2.0;
    c[0] = -1.0 / denom;
    d[0] = r[0] / denom;
    for i in 1..n {
        denom = 2.0 + c[i - 1];
        c[i] = -1.0 / denom;
        d[i] = (r[i] + d[i - 1]) / denom;
    }
    let mut x = d;
    for i in (0..n.saturating_sub(1)).rev() {
        x[i] -= c[i] * x[i + 1];
    }
    x
}

impl ClosedForm {
    fn new(c_p: &[f64], steps: usize, dt: f64) -> Result<Self, String> {
        let n = steps - 1;
        let g_p: Vec<f64> = c_p[1..steps].to_vec();
        let g_v = vec![dt; n];
        let mut e = vec![0.0; n];
        e[0] = 1.0;
        let w_first = solve_d(&e);
        e[0] = 0.0;
        e[n - 1] = 1.0;
        let w_last = solve_d(&e);
        let w_p = solve_d(&g_p);
        let w_v = solve_d(&g_v);
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let m = [
            [dot(&g_p, &w_p), dot(&g_p, &w_v)],
            [dot(&g_v, &w_p), dot(&g_v, &w_v)],
        ];
        let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
        if det.is_nan() || det.abs() <= 1e-300 {
            return Err(format!(
                "singular terminal-constraint Gram matrix for {steps} steps"
            ));
        }
        let m_inv = [
            [m[1][1] / det, -m[0][1] / det],
            [-m[1][0] / det, m[0][0] / det],
        ];
        Ok(Self {
            w_first,
            w_last,
            w_p,
            w_v,
            m_inv,
            g_p,
            g_v,
        })
    }
}

/// Solver settings used for every axis QP.
///
/// Tolerances stay at Clarabel's defaults (1e-8 feasibility and gap); presolve is off so the
/// data-update calls are accepted; the iteration cap bounds the worst-case time. Iterative
/// refinement of the KKT solves is off: it took about half the solve time (profiled), the KKT
/// system here is small and well conditioned, and every solution is re-checked against the
/// constraints anyway (see `solver::check_axis`).
pub(crate) fn settings() -> Result<DefaultSettings<f64>, String> {
    DefaultSettingsBuilder::default()
        .verbose(false)
        .presolve_enable(false)
        .max_iter(60)
        .iterative_refinement_enable(false)
        .build()
        .map_err(|e| e.to_string())
}

impl AxisQp {
    /// Builds the QP structure and its solver for `steps` steps (>= 2).
    pub(crate) fn new(steps: usize, limits: Limits) -> Result<Self, String> {
        let (p_mat, a_mat, c_p, q, b) = structure(steps, limits)?;
        let m = b.len();
        let cones = [
            SupportedConeT::ZeroConeT(2),
            SupportedConeT::NonnegativeConeT(m - 2),
        ];
        let solver = DefaultSolver::new(&p_mat, &q, &a_mat, &b, &cones, settings()?)
            .map_err(|e| e.to_string())?;
        let closed = ClosedForm::new(&c_p, steps, limits.dt_s)?;
        Ok(Self {
            steps,
            limits,
            c_p,
            q,
            b,
            solver,
            closed,
            y_closed: vec![0.0; steps - 1],
        })
    }

    /// Solves for one axis' boundary data; the interior accelerations are then in [`Self::x`].
    pub(crate) fn solve(&mut self, bd: &AxisBoundary) -> Result<AxisOutcome, String> {
        fill_qb(
            &self.c_p,
            self.steps,
            self.limits,
            bd,
            &mut self.q,
            &mut self.b,
        );
        self.solver.update_q(&self.q).map_err(|e| e.to_string())?;
        self.solver.update_b(&self.b).map_err(|e| e.to_string())?;
        self.solver.solve();
        let sol = &self.solver.solution;
        let iterations = sol.iterations;
        Ok(match sol.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => AxisOutcome::Solved { iterations },
            SolverStatus::PrimalInfeasible | SolverStatus::AlmostPrimalInfeasible => {
                AxisOutcome::Infeasible { iterations }
            }
            status => AxisOutcome::Other { status, iterations },
        })
    }

    /// The minimiser under the equality constraints only (x\[N\] = xf), O(N), without Clarabel;
    /// the caller checks the bounds (if they hold, it is the QP optimum). Returns the interior
    /// accelerations a\[1\] .. a\[N−1\], m/s².
    pub(crate) fn solve_equality_only(&mut self, bd: &AxisBoundary) -> &[f64] {
        fill_qb(
            &self.c_p,
            self.steps,
            self.limits,
            bd,
            &mut self.q,
            &mut self.b,
        );
        let cf = &self.closed;
        let n = self.steps - 1;
        let (q0, ql) = if n == 1 {
            (self.q[0], 0.0)
        } else {
            (self.q[0], self.q[n - 1])
        };
        // D⁻¹ q = q0 w_first + ql w_last (for n = 1 both ends are the same entry: q0 holds both).
        let gdq_p: f64 = (0..n)
            .map(|i| cf.g_p[i] * (q0 * cf.w_first[i] + ql * cf.w_last[i]))
            .sum();
        let gdq_v: f64 = (0..n)
            .map(|i| cf.g_v[i] * (q0 * cf.w_first[i] + ql * cf.w_last[i]))
            .sum();
        let r = [2.0 * self.b[0] + gdq_p, 2.0 * self.b[1] + gdq_v];
        let lp = -(cf.m_inv[0][0] * r[0] + cf.m_inv[0][1] * r[1]);
        let lv = -(cf.m_inv[1][0] * r[0] + cf.m_inv[1][1] * r[1]);
        for (i, y) in self.y_closed.iter_mut().enumerate() {
            let dq = q0 * cf.w_first[i] + ql * cf.w_last[i];
            *y = -0.5 * (dq + lp * cf.w_p[i] + lv * cf.w_v[i]);
        }
        &self.y_closed
    }

    /// The last solution's interior accelerations a\[1\] .. a\[N−1\], m/s².
    pub(crate) fn x(&self) -> &[f64] {
        &self.solver.solution.x
    }

    /// The last solution's Clarabel status.
    pub(crate) fn status(&self) -> SolverStatus {
        self.solver.solution.status
    }
}
