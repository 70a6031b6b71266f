//! The condensed QP of the convex MPC and a dense primal-dual interior-point method for it (the
//! [`super::MpcBackend::Condensed`] backend).
//!
//! # Condensing
//!
//! In the QP's scaled units (module `mpc` docs, "Conditioning") the states are an affine
//! function of the forces: with `Ā` the physical 12 × 12 block of `A_d`, `B̂_k = s (Γ B_k)`
//! restricted to the stance legs' columns (a swing leg's force is zero and not a variable) and
//! `c = A_d[:, g] g` the gravity drift,
//!
//! ```text
//! z_k = z_k^free + Σ_{j<k} Ā^{k−1−j} B̂_j u_j,        z_{k+1}^free = Ā z_k^free + c,  z_0 given.
//! ```
//!
//! Substituting into half the MPC cost leaves `min ½ uᵀ H u + gᵀ u` over the stance forces
//! only, with `e_k = z_k^free − d_k` the free response's error against the reference:
//!
//! ```text
//! H_ij = B̂_iᵀ (Āᵀ)^{j−i} P_j B̂_j  (i ≤ j),   P_{N−1} = W,  P_j = W + Āᵀ P_{j+1} Ā,
//! g_i  = B̂_iᵀ λ_i − ρ ū_i,                  λ_{N−1} = W e_N,  λ_i = W e_{i+1} + Āᵀ λ_{i+1},
//! ```
//!
//! plus `ρ I` (`ρ = r s²`) and the Δu Laplacian on `H`. The two backward recursions are the
//! standard way to condense an LQ problem without forming the prediction matrix (e.g.
//! Jerez, Kerrigan & Constantinides 2011, "A condensed and sparse QP formulation for predictive
//! control", §II); `Ā = I + A dt` has 8 off-diagonal entries, so every product with `Āᵀ` is a
//! handful of multiply-adds per column. The constraints stay per leg and step: each stance
//! leg's pyramid faces `a·u ≤ 0` and its normal-force bound `n·u ≤ f_max/s` (always included:
//! a row costs almost nothing here, and the optimum is the one the two-stage clarabel solve
//! finds). So `G` is block diagonal with 3-column blocks, and `Gᵀ D G` only adds 3 × 3 blocks to
//! the diagonal of `H`.
//!
//! # Interior point
//!
//! Mehrotra's predictor-corrector (Mehrotra 1992, "On the implementation of a primal-dual
//! interior point method", SIAM J. Optim. 2(4); in the QP form of Wright 1997, *Primal-Dual
//! Interior-Point Methods*, ch. 10 and 16) on `min ½uᵀHu + gᵀu  s.t.  Gu + s = h, s ≥ 0` with
//! duals `z ≥ 0`. Each iteration eliminates `Δs` and `Δz` from the Newton system,
//!
//! ```text
//! (H + Gᵀ S⁻¹Z G) Δu = −r_d + Gᵀ S⁻¹ (r_c − Z r_p),  Δs = −r_p − G Δu,  Δz = −S⁻¹ (r_c + Z Δs),
//! ```
//!
//! (`r_d = Hu + g + Gᵀz`, `r_p = Gu + s − h`, `r_c` the complementarity target) and factors
//! the dense matrix once (Cholesky) for both the affine predictor (`r_c = s∘z`) and the
//! centred corrector (`r_c = s∘z + Δs_aff∘Δz_aff − σμ`, `σ = (μ_aff/μ)³`).
//!
//! The MPC's QP has a strictly feasible point that needs no phase I: each stance leg pushing
//! along its terrain normal lies strictly inside every pyramid face. Started there, `r_p`
//! stays zero (to rounding) at every iteration, so every iterate, and the returned plan,
//! satisfies the friction and force bounds exactly, not only to a tolerance. A general QP
//! (the tests') starts infeasible from `s = z = 1` and is declared infeasible on a Farkas
//! certificate `z ≥ 0, Gᵀz ≈ 0, hᵀz < 0`.
//!
//! # Newton systems
//!
//! `H + Gᵀ D G` is the Hessian of an LQ problem over the horizon (the MPC's dynamics, state
//! weight `W`, force weight `ρ I + Gᵀ D G` per step), so without the Δu cost [`RiccatiNewton`]
//! factors it by the backward Riccati recursion and solves it by a backward and a forward pass,
//! `O(N)` operations on 12 × 12 and `3c × 3c` blocks (`c` stance legs), never forming `H`.
//! With the Δu cost (which couples consecutive steps' forces) `H` is formed densely from the two
//! recursions above and [`DenseNewton`] factors `H + Gᵀ D G` with nalgebra's Cholesky. Measured
//! on the N = 16 push benchmark, the Riccati recursion took about a third of the dense
//! factorisation's time (the 96 × 96 Cholesky dominated the dense cycle), and a little less at
//! N = 10; an explicit `Q_uu⁻¹` instead of triangular solves was no faster and lost accuracy late
//! in a solve (six fallbacks on the recorded QPs), and a hand-written dense Cholesky with
//! 2 × 2 register blocking was slower than nalgebra's. Gondzio's centrality correctors
//! (Gondzio 1996) saved no iteration on the benchmarks and were not kept.
//!
//! # Speed
//!
//! The Riccati kernels work on fixed 12-row columns (`axpy` and 12-long dot products) rather
//! than nalgebra's generic small-matrix products, which took about 1.4 times as long per cycle
//! on the push benchmark. Where the CPU has AVX2 the whole interior point runs from a copy
//! compiled for it ([`Isa`], chosen once at run time; about 10 % less time): every function on
//! its path is `#[inline(always)]` so that copy gets the wide vectors too. Rust neither fuses
//! `a * b + c` nor reorders sums, so both copies return the same bits (a test checks it). This
//! is the crate's one `unsafe` call: the target-feature function may only run on a CPU that
//! has the feature, which the run-time check establishes.

use nalgebra::{Cholesky, DMatrix, DVectorViewMut, Dyn, Matrix3, SMatrix, SVector, Vector3};

use super::srb::{discrete_state_structure, ZeroOrderHold, IDX_GRAVITY, IDX_OMEGA};
use super::{pose_offset, pyramid_faces, reference_offset, static_distribution, Derived};
use super::{MpcConfig, MpcProblem};
use crate::error::{check_finite, Error, Result};

/// Physical states per step.
const NX: usize = 12;
/// One column of a 12-row matrix.
type Col = [f64; NX];

/// A convex QP `min ½ uᵀ H u + gᵀ u  s.t.  G u ≤ h` whose constraint matrix is block diagonal
/// with 3-column blocks, each with the same number of rows: block `b` constrains
/// `u[3b..3b+3]` by `rows[r]·u_b ≤ rhs[r]` for `r` in `b R .. (b + 1) R`.
#[derive(Debug, Clone, Default)]
pub(crate) struct BlockQp {
    /// Number of variables (a multiple of 3).
    pub(crate) n: usize,
    /// Rows per block.
    pub(crate) rows_per_block: usize,
    /// `H`, `n × n`, row-major, both triangles.
    pub(crate) hessian: Vec<f64>,
    /// `g`, `n`.
    pub(crate) gradient: Vec<f64>,
    /// The constraint rows, `n / 3 · rows_per_block`.
    pub(crate) rows: Vec<[f64; 3]>,
    /// The right-hand sides, one per row.
    pub(crate) rhs: Vec<f64>,
}

impl BlockQp {
    /// Resizes for `n` variables and `rows_per_block` rows per block, zeroing `g` and, if
    /// `dense`, `H` (else `H` is left empty).
    fn reset(&mut self, n: usize, rows_per_block: usize, dense: bool) {
        self.n = n;
        self.rows_per_block = rows_per_block;
        self.hessian.clear();
        if dense {
            self.hessian.resize(n * n, 0.0);
        }
        self.gradient.clear();
        self.gradient.resize(n, 0.0);
        let m = n / 3 * rows_per_block;
        self.rows.clear();
        self.rows.resize(m, [0.0; 3]);
        self.rhs.clear();
        self.rhs.resize(m, 0.0);
    }

    /// Number of inequality rows.
    fn m(&self) -> usize {
        self.rhs.len()
    }

    /// `out = G u`.
    #[inline(always)]
    fn g_times(&self, u: &[f64], out: &mut [f64]) {
        let r = self.rows_per_block;
        for (b, ub) in u.chunks_exact(3).enumerate() {
            for (row, o) in self.rows[b * r..(b + 1) * r]
                .iter()
                .zip(&mut out[b * r..(b + 1) * r])
            {
                *o = row[0] * ub[0] + row[1] * ub[1] + row[2] * ub[2];
            }
        }
    }

    /// `out += Gᵀ v`.
    #[inline(always)]
    fn add_gt_times(&self, v: &[f64], out: &mut [f64]) {
        let r = self.rows_per_block;
        for (b, ob) in out.chunks_exact_mut(3).enumerate() {
            for (row, &vi) in self.rows[b * r..(b + 1) * r]
                .iter()
                .zip(&v[b * r..(b + 1) * r])
            {
                ob[0] += row[0] * vi;
                ob[1] += row[1] * vi;
                ob[2] += row[2] * vi;
            }
        }
    }
}

/// Settings of [`InteriorPoint::solve`].
#[derive(Debug, Clone, Copy)]
pub(crate) struct IpmSettings {
    /// Iteration limit.
    pub(crate) max_iter: u32,
    /// Absolute tolerance on the duality gap `sᵀz` and, relative to `1 + ‖g‖∞` and
    /// `1 + ‖h‖∞`, on the dual and primal residuals.
    pub(crate) tolerance: f64,
}

/// How a converged solve ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct IpmInfo {
    /// Iterations (each one factorisation).
    pub(crate) iterations: u32,
    /// `sᵀz` at the returned point.
    pub(crate) gap: f64,
}

/// The Newton matrix `H + Gᵀ D G` of an interior-point iteration: how to multiply by `H`,
/// factor the matrix for the iteration's 3 × 3 blocks of `Gᵀ D G`, and solve with the factor.
pub(crate) trait NewtonSystem {
    /// `out = H u`.
    fn hessian_times(&mut self, qp: &BlockQp, u: &[f64], out: &mut [f64]);
    /// Factors `H + blockdiag(blocks)`; false if it is not positive definite.
    fn factor(&mut self, qp: &BlockQp, blocks: &[[[f64; 3]; 3]]) -> bool;
    /// Overwrites `rhs` with the solution of the factored system.
    fn solve(&mut self, rhs: &mut [f64]);
}

/// The Newton system with `H` stored densely in the QP (`BlockQp::hessian`), factored by a
/// dense Cholesky (nalgebra's; its storage moved in and out of the factor so that an
/// iteration allocates nothing).
#[derive(Debug, Clone, Default)]
pub(crate) struct DenseNewton {
    /// The Newton matrix's storage between iterations.
    kkt: DMatrix<f64>,
    /// The Newton matrix's Cholesky factor of the current iteration.
    factor: Option<Cholesky<f64, Dyn>>,
}

impl NewtonSystem for DenseNewton {
    fn hessian_times(&mut self, qp: &BlockQp, u: &[f64], out: &mut [f64]) {
        sym_matvec(&qp.hessian, qp.n, u, out);
    }

    fn factor(&mut self, qp: &BlockQp, blocks: &[[[f64; 3]; 3]]) -> bool {
        let n = qp.n;
        let mut kkt = match self.factor.take() {
            Some(factor) => factor.unpack_dirty(),
            None => std::mem::replace(&mut self.kkt, DMatrix::zeros(0, 0)),
        };
        if kkt.nrows() != n {
            kkt = DMatrix::zeros(n, n);
        }
        // H is symmetric, so its row-major storage is also its column-major one.
        kkt.copy_from_slice(&qp.hessian);
        for (b, block) in blocks.iter().enumerate() {
            for (p, row) in block.iter().enumerate() {
                for (q, v) in row.iter().enumerate() {
                    kkt[(3 * b + p, 3 * b + q)] += v;
                }
            }
        }
        self.factor = Cholesky::new(kkt);
        self.factor.is_some()
    }

    fn solve(&mut self, rhs: &mut [f64]) {
        if let Some(factor) = &self.factor {
            let n = rhs.len();
            factor.solve_mut(&mut DVectorViewMut::from_slice(rhs, n));
        }
    }
}

/// Workspace of the interior-point method: sized on first use, reused afterwards.
#[derive(Debug, Clone, Default)]
pub(crate) struct InteriorPoint {
    /// The primal solution of the last successful solve.
    pub(crate) u: Vec<f64>,
    /// Its slacks `h − G u`.
    pub(crate) s: Vec<f64>,
    /// Its duals.
    pub(crate) z: Vec<f64>,
    /// `Gᵀ diag(z/s) G`'s 3 × 3 diagonal blocks of the current iteration.
    blocks: Vec<[[f64; 3]; 3]>,
    du: Vec<f64>,
    ds: Vec<f64>,
    dz: Vec<f64>,
    rd: Vec<f64>,
    rp: Vec<f64>,
    rc: Vec<f64>,
    rhs: Vec<f64>,
    work: Vec<f64>,
}

/// The error for a solve that ended without a plan.
fn not_solved(status: &str, iterations: u32) -> Error {
    Error::MpcNotSolved {
        status: status.to_owned(),
        iterations,
    }
}

impl InteriorPoint {
    /// Solves `qp` (Mehrotra predictor-corrector, module docs). With `start` (a point strictly
    /// inside every row, `G u < h`) every iterate stays primal feasible; without it the method
    /// starts from `u = 0, s = z = 1`.
    ///
    /// # Errors
    /// - [`Error::NonFinite`] if `qp` holds a NaN or infinite number;
    /// - [`Error::MpcNotSolved`] with status `PrimalInfeasible` (a Farkas certificate was
    ///   found), `NumericalError` (the Newton matrix lost positive definiteness, or an iterate
    ///   became non-finite), `InvalidStart` (a `start` not strictly feasible) or
    ///   `MaxIterations`, and the iterations run.
    #[inline(always)]
    pub(crate) fn solve(
        &mut self,
        qp: &BlockQp,
        start: Option<&[f64]>,
        settings: IpmSettings,
        newton: &mut impl NewtonSystem,
    ) -> Result<IpmInfo> {
        check_finite("qp.hessian", &qp.hessian)?;
        check_finite("qp.gradient", &qp.gradient)?;
        check_finite("qp.rows", qp.rows.as_flattened())?;
        check_finite("qp.rhs", &qp.rhs)?;
        let (n, m) = (qp.n, qp.m());
        for v in [&mut self.u, &mut self.du, &mut self.rd, &mut self.rhs] {
            v.clear();
            v.resize(n, 0.0);
        }
        for v in [
            &mut self.s,
            &mut self.z,
            &mut self.ds,
            &mut self.dz,
            &mut self.rp,
            &mut self.rc,
            &mut self.work,
        ] {
            v.clear();
            v.resize(m, 0.0);
        }

        match start {
            Some(u0) => {
                self.u.copy_from_slice(u0);
                qp.g_times(&self.u, &mut self.s);
                for (s, &h) in self.s.iter_mut().zip(&qp.rhs) {
                    *s = h - *s;
                }
                if self.s.iter().any(|&s| s <= 0.0) {
                    return Err(not_solved("InvalidStart", 0));
                }
                // Centred, at a small μ: s∘z = START_MU at every row.
                for (z, &s) in self.z.iter_mut().zip(&self.s) {
                    *z = START_MU / s;
                }
            }
            None => {
                self.s.fill(1.0);
                self.z.fill(1.0);
            }
        }

        let g_norm = inf_norm(&qp.gradient);
        let h_norm = inf_norm(&qp.rhs);
        let tol = settings.tolerance;
        let mf = m.max(1) as f64;
        for iteration in 0..=settings.max_iter {
            // Residuals: r_d = H u + g + Gᵀ z, r_p = G u + s − h.
            newton.hessian_times(qp, &self.u, &mut self.rd);
            for (r, &g) in self.rd.iter_mut().zip(&qp.gradient) {
                *r += g;
            }
            qp.add_gt_times(&self.z, &mut self.rd);
            qp.g_times(&self.u, &mut self.rp);
            for ((r, &s), &h) in self.rp.iter_mut().zip(&self.s).zip(&qp.rhs) {
                *r += s - h;
            }
            let gap = dot(&self.s, &self.z);
            if !(gap.is_finite() && self.u.iter().all(|v| v.is_finite())) {
                return Err(not_solved("NumericalError", iteration));
            }
            let primal_ok = inf_norm(&self.rp) <= tol * (1.0 + h_norm);
            if gap <= tol && primal_ok && inf_norm(&self.rd) <= tol * (1.0 + g_norm) {
                return Ok(IpmInfo {
                    iterations: iteration,
                    gap,
                });
            }
            // Farkas: z ≥ 0 with Gᵀ z ≈ 0 and hᵀ z < 0 proves G u ≤ h empty.
            let hz = dot(&qp.rhs, &self.z);
            if hz < 0.0 && !primal_ok {
                self.work_gtz(qp);
                if inf_norm(&self.rhs) <= 1e-8 * -hz {
                    return Err(not_solved("PrimalInfeasible", iteration));
                }
            }
            if iteration == settings.max_iter {
                return Err(not_solved("MaxIterations", iteration));
            }

            // Newton matrix H + Gᵀ diag(z/s) G: H plus one 3 × 3 block per constraint block.
            let r = qp.rows_per_block;
            self.blocks.clear();
            for b in 0..n / 3 {
                let mut block = [[0.0; 3]; 3];
                for i in b * r..(b + 1) * r {
                    let d = self.z[i] / self.s[i];
                    let a = qp.rows[i];
                    for (p, row) in block.iter_mut().enumerate() {
                        for (q, e) in row.iter_mut().enumerate() {
                            *e += d * a[p] * a[q];
                        }
                    }
                }
                self.blocks.push(block);
            }
            if !newton.factor(qp, &self.blocks) {
                return Err(not_solved("NumericalError", iteration));
            }

            // Predictor (affine scaling): r_c = s∘z.
            for ((rc, &s), &z) in self.rc.iter_mut().zip(&self.s).zip(&self.z) {
                *rc = s * z;
            }
            self.direction(qp, newton);
            let alpha_aff = self.max_step();
            let mu = gap / mf;
            let mut mu_aff = 0.0;
            for i in 0..m {
                mu_aff +=
                    (self.s[i] + alpha_aff * self.ds[i]) * (self.z[i] + alpha_aff * self.dz[i]);
            }
            mu_aff /= mf;
            let sigma = (mu_aff / mu).clamp(0.0, 1.0).powi(3);

            // Corrector: r_c = s∘z + Δs_aff∘Δz_aff − σμ.
            for i in 0..m {
                self.rc[i] = self.s[i] * self.z[i] + self.ds[i] * self.dz[i] - sigma * mu;
            }
            self.direction(qp, newton);
            let alpha = (STEP_FRACTION * self.max_step()).min(1.0);
            for (u, &d) in self.u.iter_mut().zip(&self.du) {
                *u += alpha * d;
            }
            for (s, &d) in self.s.iter_mut().zip(&self.ds) {
                *s += alpha * d;
            }
            for (z, &d) in self.z.iter_mut().zip(&self.dz) {
                *z += alpha * d;
            }
        }
        Err(not_solved("MaxIterations", settings.max_iter))
    }

    /// `self.rhs = Gᵀ z` (for the infeasibility test).
    #[inline(always)]
    fn work_gtz(&mut self, qp: &BlockQp) {
        self.rhs.fill(0.0);
        qp.add_gt_times(&self.z, &mut self.rhs);
    }

    /// The Newton direction for the current `r_d`, `r_p` and `r_c` with the factorised matrix.
    #[inline(always)]
    fn direction(&mut self, qp: &BlockQp, newton: &mut impl NewtonSystem) {
        // rhs = −r_d + Gᵀ ((r_c − z∘r_p) / s)
        for i in 0..self.work.len() {
            self.work[i] = (self.rc[i] - self.z[i] * self.rp[i]) / self.s[i];
        }
        for (r, &d) in self.rhs.iter_mut().zip(&self.rd) {
            *r = -d;
        }
        qp.add_gt_times(&self.work, &mut self.rhs);
        self.du.copy_from_slice(&self.rhs);
        newton.solve(&mut self.du);
        // Δs = −r_p − G Δu, Δz = −(r_c + z∘Δs) / s.
        qp.g_times(&self.du, &mut self.ds);
        for i in 0..self.ds.len() {
            self.ds[i] = -self.rp[i] - self.ds[i];
            self.dz[i] = -(self.rc[i] + self.z[i] * self.ds[i]) / self.s[i];
        }
    }

    /// The largest step `α` keeping `s + α Δs ≥ 0` and `z + α Δz ≥ 0` (∞ if none binds).
    #[inline(always)]
    fn max_step(&self) -> f64 {
        let mut alpha = f64::INFINITY;
        for (v, d) in [(&self.s, &self.ds), (&self.z, &self.dz)] {
            for (&x, &dx) in v.iter().zip(d.iter()) {
                if dx < 0.0 {
                    alpha = alpha.min(-x / dx);
                }
            }
        }
        alpha
    }
}

/// The complementarity `s∘z` of the start. Small, because the start is close to the solution
/// for most legs (each pushing along its normal, or last cycle's plan): on the 11 464 recorded
/// closed-loop QPs, cold-started, 1e-3 took 4.4 iterations on average (at most 15), 1e-2 took
/// 5.0 and 1 took 6.8, with the same answers and no failure.
const START_MU: f64 = 1e-3;

/// The warm start's pull towards the centre start (each leg along its normal).
const WARM_START_PULL: f64 = 0.1;
/// The least slack of a warm start's rows (scaled units); else the leg starts at the centre.
const WARM_START_MARGIN: f64 = 1e-6;

/// Fraction of the step to the boundary taken (Wright 1997, ch. 11: close to one near the
/// solution keeps the superlinear convergence).
const STEP_FRACTION: f64 = 0.999;

/// `max |v_i|` (0 for an empty slice).
#[inline(always)]
fn inf_norm(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |acc, x| acc.max(x.abs()))
}

/// `a · b` over the shorter length, with eight partial sums (so the loop vectorises without
/// reassociation flags).
#[inline(always)]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let len = a.len().min(b.len());
    let (a, b) = (&a[..len], &b[..len]);
    let mut acc = [0.0; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for t in 0..8 {
            acc[t] += x[t] * y[t];
        }
    }
    let mut sum = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
    for (x, y) in ra.iter().zip(rb) {
        sum += x * y;
    }
    sum
}

/// `out = A x` for the `n × n` row-major `a`.
fn sym_matvec(a: &[f64], n: usize, x: &[f64], out: &mut [f64]) {
    for (o, row) in out.iter_mut().zip(a.chunks_exact(n)) {
        *o = dot(row, x);
    }
}

/// `Āᵀ v` for `Ā` given by its nonzero entries `(i, j, value)`.
fn a_transpose_times(entries: &[(usize, usize, f64)], v: &Col) -> Col {
    let mut out = [0.0; NX];
    for &(i, j, a) in entries {
        out[j] += a * v[i];
    }
    out
}

/// `Ā`, by its nonzero entries `(i, j, value)`.
type Sparse12 = [(usize, usize, f64)];

/// A 12 × 12 matrix by its columns.
type Mat12 = [Col; NX];

// The Riccati kernels below work on columns of 12 contiguous `f64` (`Col`) and express every
// product as whole-column multiply-adds (`axpy`) or 12-long dot products, so the compiler keeps
// each column in vector registers. nalgebra's generic small-matrix products and triangular
// solves took about three times as long on these sizes (measured on the push benchmark).

/// `y += a x` over one column.
#[inline(always)]
fn axpy(a: f64, x: &Col, y: &mut Col) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += a * xi;
    }
}

/// `x · y` over one column, with four partial sums (the order is fixed, so it vectorises
/// without reassociation flags and gives the same result on every run).
#[inline(always)]
fn dot12(x: &Col, y: &Col) -> f64 {
    let mut acc = [0.0; 4];
    for t in 0..NX / 4 {
        for l in 0..4 {
            acc[l] += x[4 * t + l] * y[4 * t + l];
        }
    }
    (acc[0] + acc[2]) + (acc[1] + acc[3])
}

/// `Ā x`.
#[inline(always)]
fn a_times(a: &Sparse12, x: &Col) -> Col {
    let mut out = [0.0; NX];
    for &(i, j, v) in a {
        out[i] += v * x[j];
    }
    out
}

/// `Āᵀ x`.
#[inline(always)]
fn a_transpose_vec(a: &Sparse12, x: &Col) -> Col {
    let mut out = [0.0; NX];
    for &(i, j, v) in a {
        out[j] += v * x[i];
    }
    out
}

/// `P ← W + Āᵀ P Ā − Σ_c y_c y_cᵀ` for the symmetric `P` (one step of the Riccati recursion;
/// the `y_c` are the rows of `L⁻¹ Q_uz`, so the sum is `Q_uzᵀ Q_uu⁻¹ Q_uz`).
#[inline(always)]
fn riccati_update(a: &Sparse12, weights: &Col, y: &[Col], p: &mut Mat12) {
    // P Ā by columns: (P Ā)[:, j] = Σ_i Ā_ij P[:, i].
    let mut pa = [[0.0; NX]; NX];
    for &(i, j, v) in a {
        axpy(v, &p[i], &mut pa[j]);
    }
    // Āᵀ P = (P Ā)ᵀ (P symmetric); then Āᵀ P Ā by columns the same way.
    let mut atp = [[0.0; NX]; NX];
    for (j, col) in pa.iter().enumerate() {
        for (i, &v) in col.iter().enumerate() {
            atp[i][j] = v;
        }
    }
    let mut next = [[0.0; NX]; NX];
    for &(i, j, v) in a {
        axpy(v, &atp[i], &mut next[j]);
    }
    for yc in y {
        for (j, col) in next.iter_mut().enumerate() {
            axpy(-yc[j], yc, col);
        }
    }
    for (j, col) in next.iter_mut().enumerate() {
        col[j] += weights[j];
    }
    *p = next;
}

/// One step of the Riccati recursion with `NU` force variables (3 per stance leg).
#[derive(Debug, Clone)]
struct Stage<const NU: usize> {
    /// `B̂_k` by columns.
    b: [Col; NU],
    /// Cholesky factor `L` of `Q_uu = Φ_k + B̂ᵀ P_{k+1} B̂`, row-major, lower triangle (the
    /// diagonal holds `1 / L_ii`).
    l: [[f64; NU]; NU],
    /// The feedback gain `K = Q_uu⁻¹ Q_uz` (`Q_uz = B̂ᵀ P_{k+1} Ā`) by rows.
    gain: [Col; NU],
    /// `Q_uu⁻¹ q_u` of the current solve.
    w: [f64; NU],
}

// reason: the triangular factor and substitutions index rows and columns of `L` together.
#[allow(clippy::needless_range_loop)]
impl<const NU: usize> Stage<NU> {
    fn new(cols: &[Col]) -> Self {
        let mut b = [[0.0; NX]; NU];
        b.copy_from_slice(cols);
        Self {
            b,
            l: [[0.0; NU]; NU],
            gain: [[0.0; NX]; NU],
            w: [0.0; NU],
        }
    }

    /// Replaces `B̂_k` (the rest is rewritten by the next factorisation).
    fn set_b(&mut self, cols: &[Col]) {
        self.b.copy_from_slice(cols);
    }

    /// Factors this step given `Ā` (entries), `P = P_{k+1}`, `ρ` and the step's `Gᵀ D G`
    /// blocks; with `update`, overwrites `P` with `P_k`. False if `Q_uu` is not positive
    /// definite (or not finite).
    #[inline(always)]
    fn factor(
        &mut self,
        a: &Sparse12,
        weights: &Col,
        p: &mut Mat12,
        rho: f64,
        blocks: &[[[f64; 3]; 3]],
        update: bool,
    ) -> bool {
        // M = P B̂ by columns.
        let mut m = [[0.0; NX]; NU];
        for (mc, bc) in m.iter_mut().zip(&self.b) {
            for (pj, &bjc) in p.iter().zip(bc) {
                axpy(bjc, pj, mc);
            }
        }
        // Q_uu = B̂ᵀ M + ρ I + the blocks (lower triangle).
        let l = &mut self.l;
        for r in 0..NU {
            for c in 0..=r {
                l[r][c] = dot12(&self.b[r], &m[c]);
            }
            l[r][r] += rho;
        }
        for (leg, block) in blocks.iter().enumerate() {
            for (p_, row) in block.iter().enumerate() {
                for (q_, v) in row.iter().enumerate().take(p_ + 1) {
                    l[3 * leg + p_][3 * leg + q_] += v;
                }
            }
        }
        // Cholesky, Q_uu = L Lᵀ (the diagonal kept inverted for the substitutions).
        for j in 0..NU {
            let mut d = l[j][j];
            for k in 0..j {
                d -= l[j][k] * l[j][k];
            }
            if d.is_nan() || d <= 0.0 {
                return false;
            }
            let inv = 1.0 / d.sqrt();
            l[j][j] = inv;
            for i in j + 1..NU {
                let mut s = l[i][j];
                for k in 0..j {
                    s -= l[i][k] * l[j][k];
                }
                l[i][j] = s * inv;
            }
        }
        // Y = L⁻¹ Q_uz by rows (Q_uz's row c is M[:, c]ᵀ Ā), then K = L⁻ᵀ Y: triangular
        // solves rather than an explicit inverse (that lost accuracy on the recorded QPs late
        // in a solve, where z/s spans many decades).
        let mut y = [[0.0; NX]; NU];
        for (yc, mc) in y.iter_mut().zip(&m) {
            *yc = a_transpose_vec(a, mc);
        }
        for r in 0..NU {
            let (done, rest) = y.split_at_mut(r);
            let yr = &mut rest[0];
            for (k, yk) in done.iter().enumerate() {
                axpy(-l[r][k], yk, yr);
            }
            for v in yr.iter_mut() {
                *v *= l[r][r];
            }
        }
        self.gain = y;
        for r in (0..NU).rev() {
            let (head, later) = self.gain.split_at_mut(r + 1);
            let kr = &mut head[r];
            for (k, kk) in later.iter().enumerate() {
                axpy(-l[r + 1 + k][r], kk, kr);
            }
            for v in kr.iter_mut() {
                *v *= l[r][r];
            }
        }
        if update {
            riccati_update(a, weights, &y, p);
        }
        true
    }

    /// `v ← Q_uu⁻¹ v` with the factor.
    #[inline(always)]
    fn solve_quu(&self, v: &mut [f64; NU]) {
        let l = &self.l;
        for r in 0..NU {
            let mut s = v[r];
            for k in 0..r {
                s -= l[r][k] * v[k];
            }
            v[r] = s * l[r][r];
        }
        for r in (0..NU).rev() {
            let mut s = v[r];
            for k in r + 1..NU {
                s -= l[k][r] * v[k];
            }
            v[r] = s * l[r][r];
        }
    }

    /// Backward pass of a solve: with `p = p_{k+1}` and the step's right-hand side `r_k`,
    /// keeps `w = Q_uu⁻¹ q_u` (`q_u = B̂ᵀ p − r_k`) and returns `Q_uzᵀ w = Kᵀ q_u`.
    #[inline(always)]
    fn backward(&mut self, p: &Col, r: &[f64]) -> Col {
        let mut q_u = [0.0; NU];
        let mut correction = [0.0; NX];
        for ((q, bc), (&rk, kc)) in q_u.iter_mut().zip(&self.b).zip(r.iter().zip(&self.gain)) {
            *q = dot12(bc, p) - rk;
            axpy(*q, kc, &mut correction);
        }
        self.solve_quu(&mut q_u);
        self.w = q_u;
        correction
    }

    /// Forward pass: the step's `u = −(K z + w)` into `out`; returns `B̂ u`.
    #[inline(always)]
    fn forward(&self, z: &Col, out: &mut [f64]) -> Col {
        let mut bu = [0.0; NX];
        for ((o, (kc, &wc)), bc) in out
            .iter_mut()
            .zip(self.gain.iter().zip(&self.w))
            .zip(&self.b)
        {
            *o = -(dot12(kc, z) + wc);
            axpy(*o, bc, &mut bu);
        }
        bu
    }

    /// `B̂ u` for this step's slice `u`.
    #[inline(always)]
    fn b_times(&self, u: &[f64]) -> Col {
        let mut out = [0.0; NX];
        for (bc, &uc) in self.b.iter().zip(u) {
            axpy(uc, bc, &mut out);
        }
        out
    }

    /// `B̂ᵀ μ`.
    #[inline(always)]
    fn bt_times(&self, mu: &Col, out: &mut [f64]) {
        for (o, bc) in out.iter_mut().zip(&self.b) {
            *o = dot12(bc, mu);
        }
    }
}

/// A step's stage, by its number of stance legs.
#[derive(Debug, Clone)]
#[allow(clippy::large_enum_variant)] // reason: kept in a Vec reused across solves; boxing would allocate every solve
enum AnyStage {
    Empty,
    One(Stage<3>),
    Two(Stage<6>),
    Three(Stage<9>),
    Four(Stage<12>),
}

/// Runs `$body` with `$stage` bound to the concrete stage, `$empty` for a step without forces.
macro_rules! with_stage {
    ($value:expr, $stage:ident => $body:expr, $empty:expr) => {
        match $value {
            AnyStage::Empty => $empty,
            AnyStage::One($stage) => $body,
            AnyStage::Two($stage) => $body,
            AnyStage::Three($stage) => $body,
            AnyStage::Four($stage) => $body,
        }
    };
}

/// The Newton system of the condensed MPC QP solved by a Riccati recursion over the horizon
/// instead of a dense factorisation of `H + Gᵀ D G`: that system is the optimality condition of
/// an LQ problem (the MPC's dynamics, state weight `W`, input weight `ρ I + Gᵀ D G` per step),
/// so the backward recursion `P_k = W + ĀᵀP_{k+1}Ā − Q_uzᵀ Q_uu⁻¹ Q_uz` factors it in
/// `O(N)` small dense operations rather than `O(N³)` (Rao, Wright & Rawlings 1998,
/// "Application of interior-point methods to model predictive control", JOTA 99; the scheme
/// of HPIPM, Frison & Diehl 2020). `H` itself is never formed: `H u` is a rollout of the
/// dynamics and its adjoint.
#[derive(Debug, Clone, Default)]
pub(crate) struct RiccatiNewton {
    a: Vec<(usize, usize, f64)>,
    weights: Col,
    rho: f64,
    stages: Vec<AnyStage>,
    /// First variable of each step (`N + 1` entries).
    offsets: Vec<usize>,
    /// Scratch: predicted states of `H u`.
    states: Vec<Col>,
}

impl RiccatiNewton {
    /// Sets the dynamics: `Ā` entries, `B̂` columns per variable, variables per step
    /// (`offsets`, `N + 1` entries, multiples of 3), state weights and `ρ`.
    fn set(
        &mut self,
        a: &[(usize, usize, f64)],
        cols: &[Col],
        offsets: &[usize],
        weights: [f64; NX],
        rho: f64,
    ) {
        self.a.clear();
        self.a.extend_from_slice(a);
        self.weights = weights;
        self.rho = rho;
        self.offsets.clear();
        self.offsets.extend_from_slice(offsets);
        // A step keeps its stage from the last cycle when its leg count is the same (most
        // steps: the schedule only shifts by one), so only `B̂` is copied, not a whole stage.
        let horizon = offsets.len() - 1;
        self.stages.truncate(horizon);
        self.stages.resize_with(horizon, || AnyStage::Empty);
        for (k, stage) in self.stages.iter_mut().enumerate() {
            let c = &cols[offsets[k]..offsets[k + 1]];
            match (stage, c.len()) {
                (AnyStage::Empty, 0) => {}
                (AnyStage::One(st), 3) => st.set_b(c),
                (AnyStage::Two(st), 6) => st.set_b(c),
                (AnyStage::Three(st), 9) => st.set_b(c),
                (AnyStage::Four(st), 12) => st.set_b(c),
                (stage, len) => {
                    *stage = match len {
                        0 => AnyStage::Empty,
                        3 => AnyStage::One(Stage::new(c)),
                        6 => AnyStage::Two(Stage::new(c)),
                        9 => AnyStage::Three(Stage::new(c)),
                        _ => AnyStage::Four(Stage::new(c)),
                    }
                }
            }
        }
    }
}

impl NewtonSystem for RiccatiNewton {
    #[inline(always)]
    fn hessian_times(&mut self, _qp: &BlockQp, u: &[f64], out: &mut [f64]) {
        let horizon = self.stages.len();
        let states = &mut self.states;
        states.clear();
        let mut z = [0.0; NX];
        for (k, stage) in self.stages.iter().enumerate() {
            let uk = &u[self.offsets[k]..self.offsets[k + 1]];
            z = a_times(&self.a, &z);
            with_stage!(stage, st => axpy(1.0, &st.b_times(uk), &mut z), ());
            states.push(z);
        }
        let mut mu = [0.0; NX];
        for k in (0..horizon).rev() {
            let mut next = if k + 1 < horizon {
                a_transpose_vec(&self.a, &mu)
            } else {
                [0.0; NX]
            };
            for ((n, &w), &x) in next.iter_mut().zip(&self.weights).zip(&states[k]) {
                *n += w * x;
            }
            mu = next;
            let range = self.offsets[k]..self.offsets[k + 1];
            with_stage!(&self.stages[k], st => st.bt_times(&mu, &mut out[range.clone()]), ());
            for (o, &v) in out[range.clone()].iter_mut().zip(&u[range]) {
                *o += self.rho * v;
            }
        }
    }

    #[inline(always)]
    fn factor(&mut self, _qp: &BlockQp, blocks: &[[[f64; 3]; 3]]) -> bool {
        let mut p = [[0.0; NX]; NX];
        for (j, col) in p.iter_mut().enumerate() {
            col[j] = self.weights[j];
        }
        for k in (0..self.stages.len()).rev() {
            let step_blocks = &blocks[self.offsets[k] / 3..self.offsets[k + 1] / 3];
            let (a, rho, weights) = (&self.a, self.rho, &self.weights);
            let ok = with_stage!(
                &mut self.stages[k],
                st => st.factor(a, weights, &mut p, rho, step_blocks, k > 0),
                {
                    if k > 0 {
                        riccati_update(a, weights, &[], &mut p);
                    }
                    true
                }
            );
            if !ok {
                return false;
            }
        }
        true
    }

    #[inline(always)]
    fn solve(&mut self, rhs: &mut [f64]) {
        // Backward: p_k = Āᵀ p_{k+1} − Q_uzᵀ Q_uu⁻¹ q_u, q_u = B̂ᵀ p_{k+1} − r_k (p_N = 0);
        // forward: u_k = −Q_uu⁻¹ (Q_uz z_k + q_u), z_{k+1} = Ā z_k + B̂ u_k (z_0 = 0).
        let stages = &mut self.stages;
        let mut p = [0.0; NX];
        for k in (0..stages.len()).rev() {
            let r = &rhs[self.offsets[k]..self.offsets[k + 1]];
            let correction = with_stage!(&mut stages[k], st => st.backward(&p, r), [0.0; NX]);
            p = a_transpose_vec(&self.a, &p);
            axpy(-1.0, &correction, &mut p);
        }
        let mut z = [0.0; NX];
        for (k, stage) in stages.iter().enumerate() {
            let out = &mut rhs[self.offsets[k]..self.offsets[k + 1]];
            let bu = with_stage!(stage, st => st.forward(&z, out), [0.0; NX]);
            z = a_times(&self.a, &z);
            axpy(1.0, &bu, &mut z);
        }
    }
}

/// The instruction set the condensed solve runs on (module docs, "Speed").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Isa {
    /// Whatever the build targets (SSE2 on a default x86-64 build).
    Portable,
    /// AVX2, chosen at run time where the CPU has it.
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl Isa {
    /// The fastest one this CPU runs (the check is cached by the standard library; this runs
    /// on every solve, so it allocates nothing).
    pub(super) fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            return Isa::Avx2;
        }
        Isa::Portable
    }

    /// Every instruction set this CPU runs, the portable one first (for the tests).
    #[cfg(test)]
    pub(super) fn available() -> Vec<Self> {
        let mut all = vec![Isa::Portable];
        if Self::detect() != Isa::Portable {
            all.push(Self::detect());
        }
        all
    }
}

/// The condensed form of one MPC cycle's QP and its solver workspace.
#[derive(Debug, Clone, Default)]
pub(super) struct CondensedMpc {
    /// The QP over the stance forces (scaled units).
    pub(super) qp: BlockQp,
    /// The interior point's workspace and last solution.
    pub(super) ipm: InteriorPoint,
    /// Whether `qp.hessian` holds `H` (solved densely) or the Riccati recursion solves.
    dense: bool,
    /// The dense Newton system (with the Δu cost).
    dense_newton: DenseNewton,
    /// The Riccati Newton system (without it).
    riccati: RiccatiNewton,
    /// `(step, leg)` of each 3-variable block, steps in order, legs in order within a step.
    pub(super) blocks: Vec<(usize, usize)>,
    /// First block of each step (`N + 1` entries).
    step_start: Vec<usize>,
    /// `B̂` columns, one per variable.
    b_cols: Vec<Col>,
    /// The strictly feasible start (every stance leg along its normal).
    start: Vec<f64>,
    /// `P_j B̂_j (Āᵀ)^…` columns of the step being condensed.
    m_cols: Vec<Col>,
    /// Where `Ā` can be nonzero.
    a_pattern: Vec<(usize, usize)>,
    /// `Ā`'s nonzero entries at the current yaw.
    a_entries: Vec<(usize, usize, f64)>,
    /// The free response `z_k^free`, `k = 0..=N`.
    free: Vec<Col>,
    /// The last solved plan's stance forces per step and leg (scaled), for the warm start.
    previous: Vec<[Option<[f64; 3]>; 4]>,
}

impl CondensedMpc {
    /// Condenses `problem` (already checked) into `self.qp`.
    pub(super) fn fill(
        &mut self,
        config: &MpcConfig,
        zoh: &ZeroOrderHold,
        problem: &MpcProblem<'_>,
        derived: &Derived,
    ) {
        let horizon = config.horizon();
        let s = config.force_scale();
        let faces = config.friction_faces();
        let rows_per_block = faces + 1;
        let contact = problem.contact;

        self.blocks.clear();
        self.step_start.clear();
        for (k, stance) in contact.iter().enumerate() {
            self.step_start.push(self.blocks.len());
            self.blocks
                .extend((0..4).filter(|&leg| stance[leg]).map(|leg| (k, leg)));
        }
        self.step_start.push(self.blocks.len());
        let n = 3 * self.blocks.len();
        self.qp.reset(n, rows_per_block, config.du_weight() > 0.0);

        // Ā and its nonzero entries (the structure of A_d, found once; the values follow the
        // yaw).
        if self.a_pattern.is_empty() {
            let structure = discrete_state_structure();
            self.a_pattern = (0..NX)
                .flat_map(|i| (0..NX).map(move |j| (i, j)))
                .filter(|&(i, j)| structure[i][j])
                .collect();
        }
        self.a_entries.clear();
        self.a_entries.extend(
            self.a_pattern
                .iter()
                .map(|&(i, j)| (i, j, zoh.a_d[(i, j)]))
                .filter(|&(_, _, v)| v != 0.0),
        );
        let a_bar = zoh.a_d.fixed_view::<NX, NX>(0, 0).into_owned();

        // B̂ columns: s Γ[:, ω and ṗ rows] (B's only nonzero rows) times B's leg columns.
        let gamma_f = zoh
            .gamma
            .fixed_view::<NX, { NX - IDX_OMEGA }>(0, IDX_OMEGA)
            .into_owned();
        let inv_mass = 1.0 / problem.mass;
        self.b_cols.clear();
        for &(k, leg) in &self.blocks {
            let r = Vector3::from(problem.r_foot[k][leg]);
            let b_omega: Matrix3<f64> = derived.inertia_world_inv * super::srb::skew(&r);
            for c in 0..3 {
                let mut v = SVector::<f64, { NX - IDX_OMEGA }>::zeros();
                v.fixed_rows_mut::<3>(0).copy_from(&b_omega.column(c));
                v[3 + c] = inv_mass;
                let col = gamma_f * v * s;
                self.b_cols.push(col.into());
            }
        }

        // Free response and its error against the reference.
        let weights = config.q_weights();
        let drift: SVector<f64, NX> = zoh.a_d.fixed_view::<NX, 1>(0, IDX_GRAVITY) * derived.gravity;
        let mut z = SVector::<f64, NX>::zeros();
        z.rows_mut(IDX_OMEGA, NX - IDX_OMEGA)
            .copy_from_slice(&problem.x0[IDX_OMEGA..NX]);
        self.free.clear();
        self.free.push(z.into());
        for _ in 0..horizon {
            z = a_bar * z + drift;
            self.free.push(z.into());
        }
        let offset = pose_offset(&problem.x0);

        // g: λ_{N−1} = W e_N, λ_i = W e_{i+1} + Āᵀ λ_{i+1}; g_i = B̂_iᵀ λ_i − ρ ū_i.
        let rho = config.r_weight() * s * s;
        let mut lambda = [0.0; NX];
        for k in (0..horizon).rev() {
            let d = reference_offset(&problem.x_ref[k], &offset);
            let next = a_transpose_times(&self.a_entries, &lambda);
            for j in 0..NX {
                let e = self.free[k + 1][j] - d[j];
                lambda[j] = weights[j] * e + if k + 1 < horizon { next[j] } else { 0.0 };
            }
            let f_bar =
                static_distribution(-derived.gravity * problem.mass, contact[k], &problem.normal);
            for b in self.step_start[k]..self.step_start[k + 1] {
                let leg = self.blocks[b].1;
                for (c, &f) in f_bar[leg].iter().enumerate() {
                    let v = 3 * b + c;
                    self.qp.gradient[v] = dot(&self.b_cols[v], &lambda) - rho * f / s;
                }
            }
        }

        // Without the Δu cost the Newton systems are solved by a Riccati recursion, which needs
        // only the dynamics; with it, H couples the steps' forces directly and is formed densely.
        self.dense = config.du_weight() > 0.0;
        if !self.dense {
            let offsets: Vec<usize> = self.step_start.iter().map(|&b| 3 * b).collect();
            self.riccati
                .set(&self.a_entries, &self.b_cols, &offsets, weights, rho);
        } else {
            // H: P_{N−1} = W, P_j = W + Āᵀ P_{j+1} Ā; H_ij = B̂_iᵀ (Āᵀ)^{j−i} P_j B̂_j.
            let w = SMatrix::<f64, NX, NX>::from_diagonal(&SVector::from(weights));
            let mut p = w;
            for j in (0..horizon).rev() {
                if j + 1 < horizon {
                    p = w + a_bar.transpose() * p * a_bar;
                }
                let cols_j = 3 * self.step_start[j]..3 * self.step_start[j + 1];
                self.m_cols.clear();
                for v in cols_j.clone() {
                    let col = p * SVector::from(self.b_cols[v]);
                    self.m_cols.push(col.into());
                }
                for i in (0..=j).rev() {
                    for a in 3 * self.step_start[i]..3 * self.step_start[i + 1] {
                        let b_a = &self.b_cols[a];
                        for (c, m) in cols_j.clone().zip(&self.m_cols) {
                            let value = dot(b_a, m);
                            self.qp.hessian[a * n + c] = value;
                            self.qp.hessian[c * n + a] = value;
                        }
                    }
                    if i > 0 {
                        for m in &mut self.m_cols {
                            *m = a_transpose_times(&self.a_entries, m);
                        }
                    }
                }
            }
            for v in 0..n {
                self.qp.hessian[v * n + v] += rho;
            }
            let rate = config.du_weight() * s * s;
            if rate > 0.0 {
                for k in 0..horizon.saturating_sub(1) {
                    for a_block in self.step_start[k]..self.step_start[k + 1] {
                        let leg = self.blocks[a_block].1;
                        let next = (self.step_start[k + 1]..self.step_start[k + 2])
                            .find(|&b| self.blocks[b].1 == leg);
                        let Some(b_block) = next else { continue };
                        for c in 0..3 {
                            let (a, b) = (3 * a_block + c, 3 * b_block + c);
                            self.qp.hessian[a * n + a] += rate;
                            self.qp.hessian[b * n + b] += rate;
                            self.qp.hessian[a * n + b] -= rate;
                            self.qp.hessian[b * n + a] -= rate;
                        }
                    }
                }
            }
        }

        // Rows: the pyramid's faces (`a·u ≤ 0`) and the normal-force bound, per stance leg; the
        // start pushes each leg along its normal with its share of the weight (capped well
        // inside the bound), strictly inside every row.
        let bound = config.f_max() / s;
        self.start.clear();
        for (b, &(k, leg)) in self.blocks.iter().enumerate() {
            let nrm = derived.normal[leg];
            let [t1, t2] = derived.tangents[leg];
            let base = b * rows_per_block;
            for (r, face) in pyramid_faces(faces, config.mu(), &nrm, &t1, &t2)
                .into_iter()
                .enumerate()
            {
                self.qp.rows[base + r] = face.into();
                self.qp.rhs[base + r] = 0.0;
            }
            self.qp.rows[base + faces] = nrm.into();
            self.qp.rhs[base + faces] = bound;
            let legs = (self.step_start[k + 1] - self.step_start[k]) as f64;
            let share =
                (problem.mass * derived.gravity.abs() / legs / s).clamp(0.05 * bound, 0.5 * bound);
            let centre = nrm * share;
            // Warm start: the previous plan one step on (the MPC runs once per step), pulled a
            // little towards the centre so that it lies strictly inside the new rows.
            let previous = self
                .previous
                .get(k + 1)
                .or(self.previous.last())
                .and_then(|p| p[leg]);
            let mut start = centre;
            if let (true, Some(u)) = (config.condensed_warm_start(), previous) {
                let candidate =
                    Vector3::from(u) * (1.0 - WARM_START_PULL) + centre * WARM_START_PULL;
                let rows = &self.qp.rows[base..base + rows_per_block];
                let inside = rows
                    .iter()
                    .zip(&self.qp.rhs[base..base + rows_per_block])
                    .all(|(row, &h)| h - Vector3::from(*row).dot(&candidate) > WARM_START_MARGIN);
                if inside {
                    start = candidate;
                }
            }
            self.start.extend(start.iter());
        }
    }

    /// Solves the condensed QP from the strictly feasible start, with the AVX2 build of the
    /// interior point where the CPU has it ([`Self::solve_with`]).
    ///
    /// # Errors
    /// [`Error::MpcNotSolved`] if the interior point did not converge (see
    /// [`InteriorPoint::solve`]).
    pub(super) fn solve(&mut self, config: &MpcConfig) -> Result<IpmInfo> {
        self.solve_with(config, Isa::detect())
    }

    /// [`Self::solve`] with the instruction set named: both give the same bits (tested), so
    /// this exists for that test and for the benchmark.
    pub(super) fn solve_with(&mut self, config: &MpcConfig, isa: Isa) -> Result<IpmInfo> {
        match isa {
            Isa::Portable => self.solve_portable(config),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `Isa::Avx2` is only made where the CPU reports AVX2 (`Isa::detect`,
            // `Isa::available`), the one requirement of `solve_avx2`'s target feature.
            #[allow(unsafe_code)]
            Isa::Avx2 => unsafe { self.solve_avx2(config) },
        }
    }

    /// [`Self::solve_portable`] compiled for AVX2: every function it calls is inlined into it
    /// (`#[inline(always)]` on the interior point's and the Riccati recursion's functions), so
    /// the 12-row column loops run on 4-wide vectors instead of SSE2's 2-wide ones. Rust does
    /// not contract `a * b + c` into fused multiply-adds or reorder sums, so each vector lane
    /// does the portable build's operations in its order: the same results, bit for bit.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn solve_avx2(&mut self, config: &MpcConfig) -> Result<IpmInfo> {
        self.solve_portable(config)
    }

    /// The solve, for whichever instruction set the caller was compiled for.
    #[inline(always)]
    fn solve_portable(&mut self, config: &MpcConfig) -> Result<IpmInfo> {
        let settings = IpmSettings {
            max_iter: config.condensed_max_iter(),
            tolerance: config.condensed_tolerance(),
        };
        if self.dense {
            self.ipm.solve(
                &self.qp,
                Some(&self.start),
                settings,
                &mut self.dense_newton,
            )
        } else {
            self.ipm
                .solve(&self.qp, Some(&self.start), settings, &mut self.riccati)
        }
    }

    /// Keeps the solved plan as the next solve's warm start.
    pub(super) fn keep_plan(&mut self) {
        let horizon = self.step_start.len() - 1;
        self.previous.clear();
        self.previous.resize(horizon, [None; 4]);
        for (b, &(k, leg)) in self.blocks.iter().enumerate() {
            self.previous[k][leg] = Some(self.block_force(b));
        }
    }

    /// Forgets the warm start (after a solve this backend did not answer).
    pub(super) fn forget_plan(&mut self) {
        self.previous.clear();
    }

    /// The force of block `b` in scaled units.
    pub(super) fn block_force(&self, b: usize) -> [f64; 3] {
        let u = &self.ipm.u[3 * b..3 * b + 3];
        [u[0], u[1], u[2]]
    }

    /// The states `z_1..=z_N` (offsets from the pose) for the solution `u`.
    pub(super) fn rollout(&self, zoh: &ZeroOrderHold, gravity: f64, out: &mut Vec<Col>) {
        let a_bar = zoh.a_d.fixed_view::<NX, NX>(0, 0);
        let drift: SVector<f64, NX> = zoh.a_d.fixed_view::<NX, 1>(0, IDX_GRAVITY) * gravity;
        let mut z = SVector::<f64, NX>::from(self.free[0]);
        out.clear();
        for k in 0..self.step_start.len() - 1 {
            let mut next = a_bar * z + drift;
            for v in 3 * self.step_start[k]..3 * self.step_start[k + 1] {
                next += SVector::from(self.b_cols[v]) * self.ipm.u[v];
            }
            z = next;
            out.push(z.into());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A QP with the given blocks' rows; `H = diag(h_diag) + coupling`, `g`.
    fn qp(h: &[f64], n: usize, g: &[f64], rows: &[[f64; 3]], rhs: &[f64]) -> BlockQp {
        BlockQp {
            n,
            rows_per_block: rows.len() / (n / 3),
            hessian: h.to_vec(),
            gradient: g.to_vec(),
            rows: rows.to_vec(),
            rhs: rhs.to_vec(),
        }
    }

    fn settings() -> IpmSettings {
        IpmSettings {
            max_iter: 50,
            tolerance: 1e-10,
        }
    }

    #[test]
    fn box_constrained_qp_hits_the_bounds() {
        // min ½‖u − (2, −3, 0.5)‖² with −1 ≤ u ≤ 1: u* = (1, −1, 0.5).
        let h = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let g = [-2.0, 3.0, -0.5];
        let rows = [
            [1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, -1.0, 0.0],
            [0.0, 0.0, 1.0],
            [0.0, 0.0, -1.0],
        ];
        let problem = qp(&h, 3, &g, &rows, &[1.0; 6]);
        for start in [None, Some(&[0.0, 0.0, 0.0][..])] {
            let mut ipm = InteriorPoint::default();
            let info = ipm
                .solve(&problem, start, settings(), &mut DenseNewton::default())
                .expect("solves");
            assert!(info.iterations < 20);
            for (got, want) in ipm.u.iter().zip([1.0, -1.0, 0.5]) {
                assert!((got - want).abs() < 1e-8, "{got} vs {want}");
            }
        }
    }

    #[test]
    fn an_infeasible_qp_is_reported_not_solved() {
        // u_0 ≤ −1 and −u_0 ≤ −1 (u_0 ≥ 1): empty.
        let h = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let rows = [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]];
        let problem = qp(&h, 3, &[0.0; 3], &rows, &[-1.0, -1.0]);
        let mut ipm = InteriorPoint::default();
        match ipm.solve(&problem, None, settings(), &mut DenseNewton::default()) {
            Err(Error::MpcNotSolved { status, .. }) => {
                assert!(
                    status == "PrimalInfeasible" || status == "MaxIterations",
                    "{status}"
                );
            }
            other => panic!("expected MpcNotSolved, got {other:?}"),
        }
        // A start outside the rows is refused before iterating.
        match ipm.solve(
            &problem,
            Some(&[0.0; 3]),
            settings(),
            &mut DenseNewton::default(),
        ) {
            Err(Error::MpcNotSolved { status, iterations }) => {
                assert_eq!((status.as_str(), iterations), ("InvalidStart", 0));
            }
            other => panic!("expected MpcNotSolved, got {other:?}"),
        }
    }

    #[test]
    fn nan_data_is_a_typed_error() {
        let h = [1.0, 0.0, 0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, 1.0];
        let problem = qp(&h, 3, &[0.0; 3], &[[0.0, 0.0, 1.0]], &[1.0]);
        let mut ipm = InteriorPoint::default();
        assert!(matches!(
            ipm.solve(&problem, None, settings(), &mut DenseNewton::default()),
            Err(Error::NonFinite {
                name: "qp.hessian",
                index: 4,
                ..
            })
        ));
        let mut bad_rhs = qp(
            &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            3,
            &[0.0; 3],
            &[[0.0, 0.0, 1.0]],
            &[f64::INFINITY],
        );
        assert!(matches!(
            ipm.solve(&bad_rhs, None, settings(), &mut DenseNewton::default()),
            Err(Error::NonFinite { name: "qp.rhs", .. })
        ));
        bad_rhs.rhs[0] = 1.0;
        bad_rhs.gradient[1] = f64::NAN;
        assert!(matches!(
            ipm.solve(&bad_rhs, None, settings(), &mut DenseNewton::default()),
            Err(Error::NonFinite {
                name: "qp.gradient",
                ..
            })
        ));
    }

    #[test]
    fn an_indefinite_hessian_is_a_numerical_error() {
        let h = [-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
        let problem = qp(&h, 3, &[0.0; 3], &[[0.0, 0.0, 1.0]], &[1.0]);
        let mut ipm = InteriorPoint::default();
        assert!(matches!(
            ipm.solve(&problem, None, settings(), &mut DenseNewton::default()),
            Err(Error::MpcNotSolved { .. })
        ));
    }
}
