//! A small sparse QP builder over clarabel: minimise ½xᵀPx + qᵀx subject to
//! Ax <= b. Both IK and trajectory optimisation assemble their problems here
//! as triplets, so that neither builds dense matrices.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};

use crate::MotionError;

pub(crate) struct Qp {
    n: usize,
    p_rows: Vec<usize>,
    p_cols: Vec<usize>,
    p_vals: Vec<f64>,
    q: Vec<f64>,
    a_rows: Vec<usize>,
    a_cols: Vec<usize>,
    a_vals: Vec<f64>,
    b: Vec<f64>,
}

impl Qp {
    pub(crate) fn new(n: usize) -> Qp {
        Qp {
            n,
            p_rows: Vec::new(),
            p_cols: Vec::new(),
            p_vals: Vec::new(),
            q: vec![0.0; n],
            a_rows: Vec::new(),
            a_cols: Vec::new(),
            a_vals: Vec::new(),
            b: Vec::new(),
        }
    }

    /// Adds `value` to P[i, j]. Only the upper triangle is kept (clarabel
    /// reads P as symmetric), so callers add each off-diagonal pair once.
    pub(crate) fn add_p(&mut self, i: usize, j: usize, value: f64) {
        let (r, c) = if i <= j { (i, j) } else { (j, i) };
        self.p_rows.push(r);
        self.p_cols.push(c);
        self.p_vals.push(value);
    }

    pub(crate) fn add_q(&mut self, i: usize, value: f64) {
        self.q[i] += value;
    }

    /// Adds the constraint Σ coeffs[k].1 · x[coeffs[k].0] <= bound.
    pub(crate) fn add_le(&mut self, coeffs: &[(usize, f64)], bound: f64) {
        let row = self.b.len();
        for &(col, value) in coeffs {
            if value != 0.0 {
                self.a_rows.push(row);
                self.a_cols.push(col);
                self.a_vals.push(value);
            }
        }
        self.b.push(bound);
    }

    /// lower <= x[i] <= upper.
    pub(crate) fn add_bounds(&mut self, i: usize, lower: f64, upper: f64) {
        self.add_le(&[(i, 1.0)], upper);
        self.add_le(&[(i, -1.0)], -lower);
    }

    /// Solves the QP; `Ok(None)` when clarabel finds no (nearly) optimal point.
    pub(crate) fn solve(self) -> Result<Option<Vec<f64>>, MotionError> {
        let p = CscMatrix::new_from_triplets(self.n, self.n, self.p_rows, self.p_cols, self.p_vals);
        let m = self.b.len();
        let a = CscMatrix::new_from_triplets(m, self.n, self.a_rows, self.a_cols, self.a_vals);
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .max_iter(100)
            .build()
            .map_err(|e| MotionError::Solver(e.to_string()))?;
        let cones = [NonnegativeConeT(m)];
        let mut solver = DefaultSolver::new(&p, &self.q, &a, &self.b, &cones, settings)
            .map_err(|e| MotionError::Solver(format!("{e:?}")))?;
        solver.solve();
        Ok(match solver.solution.status {
            SolverStatus::Solved | SolverStatus::AlmostSolved => Some(solver.solution.x),
            _ => None,
        })
    }
}
