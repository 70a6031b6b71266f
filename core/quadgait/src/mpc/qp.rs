//! The sparse QP of the convex MPC: its sparsity pattern (fixed per slot layout) and in-place
//! value updates.
//!
//! Each step `k` has `c_k ≤ 4` force *slots*; a stance leg's force occupies one slot, a swing
//! leg's occupies none (its force is zero and not a decision variable). A layout with fewer slots
//! is a smaller KKT system: a trot with two slots per step drops a third of the rows and columns
//! of the all-legs layout. A layout hosts any schedule with at most `c_k` stance legs at every
//! step; a slot no stance leg fills is *empty*: zero dynamics coefficients and rows `0·u ≤ 1`,
//! so its optimum is exactly zero and its rows stay strictly feasible.
//!
//! Decision variables (clarabel's `x`), in this order:
//!
//! - `z_1 … z_N`: the 12 physical states of steps 1..=N as offsets from the current pose
//!   (module `mpc` docs), 12 each;
//! - `u_0 … u_{N−1}`: the slots' forces of steps 0..N as multiples of the force scale, `3 c_k`
//!   each.
//!
//! Constraints (clarabel's `A x + s = b`):
//!
//! - rows `12k .. 12k+12` (zero cone): the step-`k` dynamics `T z_{k+1} − T Ā z_k − s T B̄_k u_k
//!   = rhs_k`, premultiplied by the invertible `T` of the `mpc` module docs so that the
//!   orientation and position rows hold no force terms (the ω and velocity rows are unchanged);
//! - then, for each step `k` and slot, the rows (nonnegative cone, `a·u ≤ b`) of the friction
//!   pyramid's faces `(t − μ' n)·u ≤ 0` (which with μ' > 0 imply `n·u ≥ 0`; see the `mpc` module
//!   docs) and, in a layout with the force bound, `n·u ≤ f_max/s`; an empty slot's rows read
//!   `0·u ≤ 1`.
//!
//! Every entry that can ever be nonzero is stored, zeros included, so the pattern never changes
//! for a layout and clarabel's `update_P/update_A` accept new values.

use clarabel::algebra::CscMatrix;
use clarabel::solver::SupportedConeT;

use super::srb::{discrete_input_structure, discrete_state_structure, IDX_OMEGA, NUM_INPUTS};

/// Physical states per step (the gravity state is data, not a decision variable).
pub(super) const NX: usize = 12;
/// Inputs per step.
pub(super) const NU: usize = NUM_INPUTS;
/// Most inequality rows per slot: an 8-face pyramid and the normal-force bound.
pub(super) const MAX_ROWS_PER_SLOT: usize = 9;
/// The first dynamics row that holds forces (ω, then ṗ); the rows above (Θ, p) hold none after
/// the transformation by `T`.
pub(super) const FIRST_FORCE_ROW: usize = IDX_OMEGA;
/// Collects `(row, col)` entries and turns them into a CSC pattern.
struct PatternBuilder {
    nrows: usize,
    ncols: usize,
    entries: Vec<(usize, usize)>,
}

impl PatternBuilder {
    fn new(nrows: usize, ncols: usize) -> Self {
        Self {
            nrows,
            ncols,
            entries: Vec::new(),
        }
    }

    /// Registers an entry; returns its slot (the index `finish` maps to a position in `nzval`).
    fn push(&mut self, row: usize, col: usize) -> usize {
        debug_assert!(row < self.nrows && col < self.ncols);
        self.entries.push((row, col));
        self.entries.len() - 1
    }

    /// The CSC matrix (all values zero) and, per slot, the entry's index in `nzval`.
    fn finish(self) -> (CscMatrix<f64>, Vec<usize>) {
        let mut order: Vec<usize> = (0..self.entries.len()).collect();
        order.sort_unstable_by_key(|&slot| (self.entries[slot].1, self.entries[slot].0));
        debug_assert!(
            order
                .windows(2)
                .all(|w| self.entries[w[0]] != self.entries[w[1]]),
            "duplicate sparsity entry"
        );
        let mut colptr = vec![0; self.ncols + 1];
        let mut rowval = Vec::with_capacity(order.len());
        let mut slot_to_nz = vec![0; order.len()];
        for (nz, &slot) in order.iter().enumerate() {
            let (row, col) = self.entries[slot];
            rowval.push(row);
            colptr[col + 1] += 1;
            slot_to_nz[slot] = nz;
        }
        for col in 0..self.ncols {
            colptr[col + 1] += colptr[col];
        }
        let nnz = rowval.len();
        let matrix = CscMatrix::new(self.nrows, self.ncols, colptr, rowval, vec![0.0; nnz]);
        (matrix, slot_to_nz)
    }
}

/// The QP data in clarabel's form, with index maps for writing values in place.
pub(super) struct SparseQp {
    layout: Layout,
    /// Upper triangle of the cost Hessian.
    pub(super) p: CscMatrix<f64>,
    /// Linear cost.
    pub(super) q: Vec<f64>,
    /// Constraint matrix.
    pub(super) a: CscMatrix<f64>,
    /// Constraint right-hand side.
    pub(super) b: Vec<f64>,
    /// Zero cone for the dynamics, nonnegative cone for the force bounds.
    pub(super) cones: Vec<SupportedConeT<f64>>,
    /// Entries `(i, j)` of the 12 × 12 physical blocks of `A_d`, `T` and `T A_d` that can be
    /// nonzero (one pattern covers all three).
    state_pattern: Vec<(usize, usize)>,
    /// Entries `(i, j)` of one slot's force rows (ω, ṗ) of `B_d` that can be nonzero, `j < 3`
    /// (every leg's columns have the same structure).
    input_pattern: Vec<(usize, usize)>,
    p_state_diag: Vec<usize>,
    p_input_diag: Vec<usize>,
    /// `(u_k, u_{k+1})` couplings of the Δu cost, empty when it is off.
    p_input_offdiag: Vec<usize>,
    /// `T` entries (coefficients of `z_{k+1}`), `N × state_pattern.len()`.
    a_next: Vec<usize>,
    /// `−T Ā` entries (coefficients of `z_k`), `(N − 1) × state_pattern.len()` (step 0's
    /// `T Ā z_0` is data).
    a_state: Vec<usize>,
    /// `−s B̄_k` entries, `input_pattern.len()` per slot, slots in order.
    a_input: Vec<usize>,
    /// Friction rows, `rows_per_slot × 3` per slot, slots in order.
    a_friction: Vec<usize>,
}

impl SparseQp {
    /// Lays out the QP for `slots[k]` force slots at step `k` (each at most 4), each with
    /// `rows_per_slot` inequality rows (at most [`MAX_ROWS_PER_SLOT`]); `with_input_rate` adds
    /// the Δu couplings to `P`, which pair slot `j` of step `k` with slot `j` of step `k + 1`
    /// and so need four slots at every step (slot = leg).
    pub(super) fn new(slots: &[usize], with_input_rate: bool, rows_per_slot: usize) -> Self {
        assert!(
            (1..=MAX_ROWS_PER_SLOT).contains(&rows_per_slot),
            "rows per slot in 1..={MAX_ROWS_PER_SLOT}"
        );
        assert!(
            slots.iter().all(|&c| c <= 4),
            "at most four force slots per step"
        );
        assert!(
            !with_input_rate || slots.iter().all(|&c| c == 4),
            "the Δu cost needs one slot per leg"
        );
        let layout = Layout::new(slots, rows_per_slot);
        let horizon = slots.len();
        let n_inputs = 3 * slots.iter().sum::<usize>();
        let n_var = horizon * NX + n_inputs;
        let n_eq = horizon * NX;
        let n_ineq = rows_per_slot * slots.iter().sum::<usize>();

        // P: diagonal, plus −w on (u_k[j], u_{k+1}[j]) for the Δu cost (upper triangle only).
        let mut p = PatternBuilder::new(n_var, n_var);
        let p_state_diag = (0..horizon * NX).map(|i| p.push(i, i)).collect();
        let p_input_diag = (0..n_inputs).map(|i| p.push(n_eq + i, n_eq + i)).collect();
        let p_input_offdiag = if with_input_rate {
            (0..horizon.saturating_sub(1) * NU)
                .map(|i| p.push(n_eq + i, n_eq + i + NU))
                .collect()
        } else {
            Vec::new()
        };
        let (p, p_map) = p.finish();
        let remap =
            |slots: Vec<usize>| -> Vec<usize> { slots.into_iter().map(|s| p_map[s]).collect() };
        let (p_state_diag, p_input_diag, p_input_offdiag) = (
            remap(p_state_diag),
            remap(p_input_diag),
            remap(p_input_offdiag),
        );

        let s_a = discrete_state_structure();
        let s_b = discrete_input_structure();
        let state_pattern: Vec<(usize, usize)> = (0..NX)
            .flat_map(|i| (0..NX).map(move |j| (i, j)))
            .filter(|&(i, j)| s_a[i][j])
            .collect();
        let input_pattern: Vec<(usize, usize)> = (FIRST_FORCE_ROW..NX)
            .flat_map(|i| (0..3).map(move |j| (i, j)))
            .filter(|&(i, j)| s_b[i][j])
            .collect();

        let mut a = PatternBuilder::new(n_eq + n_ineq, n_var);
        let mut a_next = Vec::new();
        let mut a_state = Vec::new();
        let mut a_input = Vec::new();
        let mut a_friction = Vec::new();
        for (k, &count) in slots.iter().enumerate() {
            let row = layout.dynamics_row(k);
            let next = layout.state_col(k + 1);
            a_next.extend(
                state_pattern
                    .iter()
                    .map(|&(i, j)| a.push(row + i, next + j)),
            );
            if k > 0 {
                let col = layout.state_col(k);
                a_state.extend(state_pattern.iter().map(|&(i, j)| a.push(row + i, col + j)));
            }
            for slot in 0..count {
                let col = layout.input_col(k, slot);
                a_input.extend(input_pattern.iter().map(|&(i, j)| a.push(row + i, col + j)));
                let friction = layout.friction_row(k, slot);
                for r in 0..rows_per_slot {
                    for c in 0..3 {
                        a_friction.push(a.push(friction + r, col + c));
                    }
                }
            }
        }
        let (a, a_map) = a.finish();
        let remap =
            |slots: Vec<usize>| -> Vec<usize> { slots.into_iter().map(|s| a_map[s]).collect() };

        Self {
            layout,
            p,
            q: vec![0.0; n_var],
            a,
            b: vec![0.0; n_eq + n_ineq],
            cones: vec![
                SupportedConeT::ZeroConeT(n_eq),
                SupportedConeT::NonnegativeConeT(n_ineq),
            ],
            state_pattern,
            input_pattern,
            p_state_diag,
            p_input_diag,
            p_input_offdiag,
            a_next: remap(a_next),
            a_state: remap(a_state),
            a_input: remap(a_input),
            a_friction: remap(a_friction),
        }
    }

    /// Index arithmetic of this QP.
    pub(super) fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Writes the cost Hessian: `2 w_j` on the state diagonal, `2 r` on the input diagonal and,
    /// for each leg in stance at both `k` and `k + 1`, the Δu Laplacian `2 d [1 −1; −1 1]`
    /// (weights in scaled units; the Δu couplings exist only in the one-slot-per-leg layout).
    /// Touchdown and lift-off are not penalised: the force of a leg that lands or lifts must
    /// jump, and penalising the jump would only make the plan unload the leg early.
    pub(super) fn set_hessian(
        &mut self,
        state_weights: &[f64; NX],
        input_weight: f64,
        rate_weight: f64,
        contact: &[[bool; 4]],
    ) {
        for chunk in self.p_state_diag.chunks_exact(NX) {
            for (&nz, &w) in chunk.iter().zip(state_weights) {
                self.p.nzval[nz] = 2.0 * w;
            }
        }
        for &nz in &self.p_input_diag {
            self.p.nzval[nz] = 2.0 * input_weight;
        }
        for (i, &nz) in self.p_input_offdiag.iter().enumerate() {
            let (k, leg) = (i / NU, (i % NU) / 3);
            let coupled = contact[k][leg] && contact[k + 1][leg];
            let w = if coupled { 2.0 * rate_weight } else { 0.0 };
            self.p.nzval[nz] = -w;
            self.p.nzval[self.p_input_diag[i]] += w;
            self.p.nzval[self.p_input_diag[i + NU]] += w;
        }
    }

    /// Writes the state coefficients of every step's dynamics rows: `next(i, j)` of `z_{k+1}`
    /// (that is `T`) and `current(i, j)` of `z_k` (that is `−T Ā`, for `k ≥ 1`).
    pub(super) fn set_state_coefficients(
        &mut self,
        next: impl Fn(usize, usize) -> f64,
        current: impl Fn(usize, usize) -> f64,
    ) {
        let pattern = &self.state_pattern;
        let nzval = &mut self.a.nzval;
        for (slots, value) in [
            (&self.a_next, &next as &dyn Fn(usize, usize) -> f64),
            (&self.a_state, &current),
        ] {
            // The same block at every step: `slots` holds one run of `pattern.len()` per step.
            for (&nz, &(i, j)) in slots.iter().zip(pattern.iter().cycle()) {
                nzval[nz] = value(i, j);
            }
        }
    }

    /// Writes the input coefficients of slot `slot` of step `k` in the force rows: `b_d(i, j)`
    /// (`j < 3`) gives `−s T B̄_k` (which equals `−s B̄_k` in those rows).
    pub(super) fn set_input_matrix(
        &mut self,
        k: usize,
        slot: usize,
        b_d: impl Fn(usize, usize) -> f64,
    ) {
        let len = self.input_pattern.len();
        let start = self.layout.slot_index(k, slot) * len;
        let slots = &self.a_input[start..start + len];
        for (&nz, &(i, j)) in slots.iter().zip(&self.input_pattern) {
            self.a.nzval[nz] = b_d(i, j);
        }
    }

    /// Writes the constraint rows (coefficients of the slot's scaled force) of slot `slot` at
    /// step `k`; `rows` holds [`Layout::rows_per_slot`] rows.
    pub(super) fn set_friction_rows(&mut self, k: usize, slot: usize, rows: &[[f64; 3]]) {
        assert_eq!(
            rows.len(),
            self.layout.rows_per_slot,
            "one row per slot row"
        );
        let len = self.layout.rows_per_slot * 3;
        let start = self.layout.slot_index(k, slot) * len;
        let slots = &self.a_friction[start..start + len];
        for (&nz, &v) in slots.iter().zip(rows.as_flattened()) {
            self.a.nzval[nz] = v;
        }
    }
}

/// Index arithmetic: where each step's variables and rows live.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct Layout {
    /// Force slots per step.
    slots: Vec<usize>,
    /// Inequality rows per slot.
    rows_per_slot: usize,
    /// Slots before step `k` (`N + 1` entries).
    slots_before: Vec<usize>,
}

impl Layout {
    fn new(slots: &[usize], rows_per_slot: usize) -> Self {
        let mut slots_before = Vec::with_capacity(slots.len() + 1);
        let mut total = 0;
        slots_before.push(0);
        for &c in slots {
            total += c;
            slots_before.push(total);
        }
        Self {
            slots: slots.to_vec(),
            rows_per_slot,
            slots_before,
        }
    }

    /// Inequality rows per slot.
    pub(super) fn rows_per_slot(&self) -> usize {
        self.rows_per_slot
    }

    /// Steps in the horizon.
    pub(super) fn horizon(&self) -> usize {
        self.slots.len()
    }

    /// Force slots per step.
    pub(super) fn slots(&self) -> &[usize] {
        &self.slots
    }

    /// Position of slot `slot` of step `k` among all slots.
    fn slot_index(&self, k: usize, slot: usize) -> usize {
        debug_assert!(slot < self.slots[k]);
        self.slots_before[k] + slot
    }

    /// First column of the state `z_k`, `k` in `1..=N`.
    pub(super) fn state_col(&self, k: usize) -> usize {
        (k - 1) * NX
    }

    /// First of the three columns of slot `slot`'s force at step `k`, `k` in `0..N`.
    pub(super) fn input_col(&self, k: usize, slot: usize) -> usize {
        self.horizon() * NX + 3 * self.slot_index(k, slot)
    }

    /// First row of the dynamics `z_{k+1} = …`, `k` in `0..N`.
    pub(super) fn dynamics_row(&self, k: usize) -> usize {
        k * NX
    }

    /// First of the constraint rows of slot `slot` at step `k`.
    pub(super) fn friction_row(&self, k: usize, slot: usize) -> usize {
        self.horizon() * NX + self.rows_per_slot * self.slot_index(k, slot)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clarabel::algebra::TriangularMatrixChecks;

    #[test]
    fn pattern_is_valid_csc_with_expected_counts() {
        for (n, rate) in [(1, false), (10, false), (16, true)] {
            let qp = SparseQp::new(&vec![4; n], rate, 5);
            assert!(qp.a.check_format().is_ok());
            assert!(qp.p.check_format().is_ok());
            assert!(qp.p.is_triu());
            assert_eq!(qp.a.n, n * 24);
            assert_eq!(qp.a.m, n * 12 + n * 20);
            // Per slot: ω rows dense (3 × 3), ṗ rows one entry each (3).
            assert_eq!(qp.input_pattern.len(), 12);
            // Identity, R_zᵀ(ψ) dt (5 entries), dt on p ← ṗ (3).
            assert_eq!(qp.state_pattern.len(), 20);
            let nnz = n * (20 + 48 + 60) + (n - 1) * 20;
            assert_eq!(qp.a.nnz(), nnz);
            let p_nnz = n * 24 + if rate { (n - 1) * 12 } else { 0 };
            assert_eq!(qp.p.nnz(), p_nnz);
        }
    }

    #[test]
    fn fewer_slots_make_a_smaller_system() {
        let qp = SparseQp::new(&[2, 0, 3], false, 5);
        assert!(qp.a.check_format().is_ok());
        assert!(qp.p.check_format().is_ok());
        // 36 state columns, then 3 per slot; 36 dynamics rows, then 5 per slot.
        assert_eq!(qp.a.n, 36 + 3 * 5);
        assert_eq!(qp.a.m, 36 + 5 * 5);
        assert_eq!(qp.a.nnz(), 3 * 20 + 2 * 20 + 5 * (12 + 15));
        let layout = qp.layout();
        assert_eq!(layout.input_col(0, 1), 36 + 3);
        assert_eq!(layout.input_col(2, 0), 36 + 6);
        assert_eq!(layout.friction_row(2, 2), 36 + 5 * 4);
        assert_eq!(layout.slots(), &[2, 0, 3]);
        // Nine rows per slot (8-face pyramid): 15 more rows, each with 3 entries.
        let octagon = SparseQp::new(&[2, 0, 3], false, 9);
        assert!(octagon.a.check_format().is_ok());
        assert_eq!(octagon.a.m, 36 + 9 * 5);
        assert_eq!(octagon.a.nnz(), qp.a.nnz() + 5 * 4 * 3);
        assert_eq!(octagon.layout().friction_row(2, 2), 36 + 9 * 4);
    }

    #[test]
    fn input_rate_couples_only_legs_in_stance_at_both_steps() {
        let mut qp = SparseQp::new(&[4; 3], true, 5);
        // FL stands throughout; FR lifts off after step 0.
        let contact = [
            [true, true, false, false],
            [true, false, false, false],
            [true; 4],
        ];
        qp.set_hessian(&[1.0; NX], 0.5, 2.0, &contact);
        let entry = |row: usize, col: usize| -> f64 {
            let range = qp.p.colptr[col]..qp.p.colptr[col + 1];
            range
                .clone()
                .find(|&i| qp.p.rowval[i] == row)
                .map_or(0.0, |i| qp.p.nzval[i])
        };
        let layout = qp.layout();
        let (u0, u1, u2) = (
            layout.input_col(0, 0),
            layout.input_col(1, 0),
            layout.input_col(2, 0),
        );
        // FL x: coupled 0–1 and 1–2, so its diagonal at step 1 has two neighbours.
        assert_eq!(entry(u0, u1), -4.0);
        assert_eq!(entry(u1, u2), -4.0);
        assert_eq!(entry(u0, u0), 1.0 + 4.0);
        assert_eq!(entry(u1, u1), 1.0 + 8.0);
        // FR x (column 3): in stance at 0, swing at 1, so no coupling at all.
        assert_eq!(entry(u0 + 3, u1 + 3), 0.0);
        assert_eq!(entry(u0 + 3, u0 + 3), 1.0);
        assert_eq!(entry(u1 + 3, u1 + 3), 1.0);
    }
}
