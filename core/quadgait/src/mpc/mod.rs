//! Convex model-predictive control of the ground reaction forces (single rigid body, clarabel).
//!
//! Each control cycle plans the four feet's ground reaction forces over a horizon of `N` steps of
//! `dt` so that the predicted body state follows a reference, subject to friction and force
//! limits. This is the MPC of Saraf et al. 2021, §III–IV, which follows Di Carlo et al. 2018
//! ("Dynamic Locomotion in the MIT Cheetah 3 Through Convex Model-Predictive Control"), with the
//! paper's typos fixed (see [`srb`]) and a sparse instead of a condensed QP.
//!
//! # Formulation
//!
//! Model: the 13-state single-rigid-body model of [`srb`], discretised exactly (zero-order hold)
//! about the linearisation yaw, with a per-step input matrix `B_d,k = Γ B_k` (feet and contacts
//! change along the horizon). The one matrix exponential is taken when the MPC is made (at yaw
//! 0) and rotated to each cycle's yaw ([`srb::ZeroOrderHold::rotated`], exact): the 26 × 26
//! exponential costs tens of µs per call on the 2-core machine, the rotation a few.
//!
//! QP (sparse: states and inputs are both decision variables, the dynamics are equalities):
//!
//! ```text
//! min  Σ_{k=1..N} (x_k − x_ref,k)ᵀ Q (x_k − x_ref,k)
//!      + Σ_{k=0..N−1} r ‖f_k − f̄_k‖² + d Σ_{legs in stance at k−1 and k} ‖f_i,k − f_i,k−1‖²
//! s.t. x_{k+1} = A_d x_k + B_d,k f_k                                   (k = 0..N−1, x_0 given)
//!      |f_i·t1| ≤ μ f_i·n_i,  |f_i·t2| ≤ μ f_i·n_i,  f_i·n_i ≤ f_max    (stance legs)
//!      f_i = 0                                                         (swing legs)
//! ```
//!
//! (`f·n ≥ 0` needs no row of its own: the pyramid faces imply it for μ > 0.)
//!
//! - `Q` is diagonal over the 12 physical states; the gravity state has no weight. The yaw error
//!   is taken modulo 2π.
//! - The force regularisation is about `f̄_k`, the static weight distribution over the stance legs
//!   ([`static_force_distribution`]), not about zero: a plain `r ‖f‖²` biases every plan towards
//!   under-supporting the weight (the robot sags until the height error pays for the missing
//!   force), by an amount that grows with `r / Q_z`. About `f̄` the standing solution carries
//!   exactly `m g` for any `r`.
//! - The Δu term (`d`, default 0) smooths each stance leg's force in time; touchdown and lift-off
//!   jumps are not penalised (that would only make the plan unload a leg early).
//!
//! ## Swing legs
//!
//! A swing leg's force is zero, so it is not a decision variable at all: each step has one
//! force *slot* per stance leg, and the QP's layout is the list of slot counts per step (a trot
//! is two slots at every step: 180 variables and 220 rows at N = 10 instead of 240 and 320).
//! The KKT system shrinks with it, and the KKT factorisation is most of a solve. The module
//! `qp` lays a QP out for any slot counts; a layout hosts every schedule with at most that many
//! stance legs per step, a spare slot being *empty*: zero dynamics coefficients and rows
//! `0·f ≤ 1`, so its optimum is `f = 0` exactly with the rows strictly feasible. (Forcing
//! `f = 0` by bounds instead, `f·n ≤ 0` with the pyramid, leaves the interior-point method a
//! feasible set with no interior: one more iteration per solve, measured.)
//!
//! Each layout has its own clarabel solver (a new sparsity pattern needs a new symbolic
//! factorisation), kept and updated in place: a solve uses its schedule's own layout if kept,
//! builds it if one of eight places for packed layouts is free or holds a layout unused for 100
//! solves, and otherwise uses the kept layout with the fewest slots that hosts the schedule (in
//! the end the all-legs layout, four slots at every step). The gaits' short four-foot windows
//! make a steady trot meet a handful of layouts (their position in the horizon depends on the
//! phase at the solve); measured over 10 s at 0.5 m/s from rest, every gait of the table met
//! 5–10, including the stand it starts from, and then reused them.
//!
//! ## Friction pyramid
//!
//! [`MpcConfigBuilder::friction_faces`] picks the pyramid:
//!
//! - **4 faces** (default): `|f·t1| ≤ μ f·n`, `|f·t2| ≤ μ f·n`, the square of Di Carlo et al.
//!   Its corners lie at `√2 μ`, outside the cone `‖f_t‖ ≤ μ f·n`, so a plan may ask for more
//!   friction than the ground gives (the simulation's cone is elliptic). With forces close to the
//!   normal that never happens; on a 30° slope it does: the feet then slide 10–22 cm in every
//!   trot stance.
//! - **8 faces**: the octagon inscribed in the cone, faces every 45° at `μ cos 22.5°`. Every plan
//!   lies inside the cone, and at least 92 % of it is reachable in every direction. It costs 8
//!   face rows per stance leg instead of 4, so a larger KKT system.
//!
//! The tangents `t1`, `t2` are the heading projected onto the terrain plane and normal × that.
//!
//! ## Force limit
//!
//! The bound `f·n ≤ f_max` (600 N by default, nearly four times a trotting leg's static share,
//! m g / 2) is rarely active, and its row costs a fifth of the inequality rows. So each cycle
//! first solves without it, and solves again in a layout with the bound rows only when that plan
//! pushes some leg harder than `f_max`; the second plan is the answer, and the iterations of
//! both are reported.
//! Measured on the N = 10 push benchmark: 6.0 instead of 6.3 iterations and about 10 % less time
//! per cycle, with no second solve there (the bound is met).
//!
//! ## Force-free kinematic rows
//!
//! Stated as `x_{k+1} − A_d x_k − B_d,k f_k = 0`, every orientation and position row would hold
//! all twelve forces (through `Γ`'s `dt²/2` terms), which adds fill to the KKT factorisation
//! (together with dropping the redundant `f·n ≥ 0` row: L went from 4089 to 3228 nonzeros and
//! a factorisation from about 80 to 70 µs at N = 10). The QP instead uses the equivalent rows `T (x_{k+1} − A_d x_k − B_d,k f_k) = 0`
//! with the invertible `T = [[I, −Γ_KF Γ_FF⁻¹], [0, I]]` (K: Θ and p rows, F: ω and ṗ rows).
//! Because the only nonzero rows of `B` are F rows, `T B_d` has zero K rows, and the K rows read
//! `Θ_{k+1} − Θ_k = (dt/2) R_zᵀ (ω_k + ω_{k+1})` and `p_{k+1} − p_k = (dt/2)(ṗ_k + ṗ_{k+1})`: the
//! trapezoidal rule, exact here because ω and ṗ are linear in time within a step. Same
//! feasible set, same solution; `T` is built from the same `Γ` as `B_d`.
//!
//! ## Conditioning
//!
//! Forces enter as multiples of [`MpcConfig::force_scale`] (400 N), and the state variables are
//! offsets from the current pose (orientation and position: nothing in the dynamics depends on
//! them), so every variable is O(1) wherever the robot is in the world. The gravity state is
//! constant, so it is data (it moves to the right-hand side) rather than a decision variable.
//! The pyramid's tangents are the robot's heading projected onto the terrain plane and its
//! normal-cross-heading, so the constraint set turns with the robot.
//!
//! The QP is always feasible (`f = 0` satisfies every inequality and the states are free), so a
//! failed solve means numerical trouble or too few iterations, never an infeasible plan.
//!
//! ## Solver
//!
//! Solvers are built on the solves that first need them (above), with every slot of the layout
//! filled by a stance leg, so that clarabel equilibrates on representative values of every
//! force column and row (an empty slot's are all zero, which Ruiz scaling can only clamp; the
//! all-legs layout is built with every leg in stance and then given the real schedule).
//! clarabel keeps explicit zeros because `input_sparse_dropzeros` is off; later solves only
//! write new numbers with `update_P/q/A/b` (presolve is off too, else clarabel refuses
//! updates). clarabel equilibrates a QP once, on the first problem's numbers, and reapplies
//! that scaling to every update: the plan then agrees with a freshly built solver's to the
//! solver tolerance (about 1e-3 of the weight at the default 1e-5), and exactly with
//! equilibration off, which costs one iteration.
//!
//! # Backends
//!
//! [`MpcBackend`] picks the QP solver ([`MpcConfigBuilder::backend`]); both solve the same QP
//! (same cost, same friction and force rows) and return the same plan to their tolerances.
//!
//! - [`MpcBackend::Clarabel`] (the reference): the sparse QP above, clarabel.
//! - [`MpcBackend::Condensed`] (module `condensed`, the default): the states eliminated, a Mehrotra
//!   predictor-corrector interior point on the stance forces alone, whose Newton systems are
//!   solved by a Riccati recursion over the horizon (dense Cholesky when the Δu cost couples
//!   the steps). It starts strictly inside the friction pyramids (each leg along its normal,
//!   or last cycle's plan shifted by one step), so every iterate and every plan it returns
//!   satisfies the friction and force rows exactly. A solve that does not converge (iteration
//!   limit, loss of positive definiteness) is answered by clarabel and counted
//!   ([`ConvexMpc::backend_fallbacks`], [`MpcSolution::backend`]); bad data is an error before
//!   either runs. On 11 464 QPs recorded in closed loop (trot, bound, pace, pushes, ±30°
//!   incline, drops; `app/record_mpc_qps.py`) its forces are within 0.21 N of clarabel's
//!   at tolerance 1e-8, with no fallback; the benchmark numbers are in the README.
//!
//! # Example
//!
//! ```
//! use quadgait::mpc::{ConvexMpc, MpcConfig, MpcProblem};
//!
//! let config = MpcConfig::builder().horizon(10).build()?;
//! let mut mpc = ConvexMpc::new(config)?;
//! let mut x0 = [0.0; 13];
//! x0[5] = 0.5; // CoM height [m]
//! x0[12] = -9.81; // gravity state
//! let x_ref = vec![x0; 10];
//! let contact = vec![[true; 4]; 10];
//! let feet = [[0.3, 0.166, -0.5], [0.3, -0.166, -0.5], [-0.3, 0.166, -0.5], [-0.3, -0.166, -0.5]];
//! let r_foot = vec![feet; 10];
//! let problem = MpcProblem {
//!     x0,
//!     x_ref: &x_ref,
//!     contact: &contact,
//!     r_foot: &r_foot,
//!     normal: [[0.0, 0.0, 1.0]; 4],
//!     mass: 32.5,
//!     inertia_body: [[0.46, 0.0, 0.0], [0.0, 2.57, 0.0], [0.0, 0.0, 2.68]],
//!     yaw: 0.0,
//! };
//! let solution = mpc.solve(&problem)?;
//! let total_fz: f64 = solution.forces[0].iter().map(|f| f[2]).sum();
//! assert!((total_fz - 32.5 * 9.81).abs() < 0.01 * 32.5 * 9.81);
//! # Ok::<(), quadgait::Error>(())
//! ```

mod condensed;
mod qp;
pub mod record;
pub mod srb;

use std::fmt;
use std::str::FromStr;
use std::time::Instant;

use clarabel::solver::{DefaultSettings, DefaultSolver, IPSolver, SolverStatus};
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::error::{check_finite, Error, Result};
use condensed::CondensedMpc;
use qp::{SparseQp, MAX_ROWS_PER_SLOT, NX};
use srb::{
    input_matrix, state_matrix, world_inertia, ZeroOrderHold, IDX_GRAVITY, IDX_OMEGA, IDX_THETA,
    NUM_STATES,
};

/// Standard gravity [m/s²], used by [`static_force_distribution`].
pub const STANDARD_GRAVITY: f64 = 9.81;

/// Settings of the convex MPC. Build with [`MpcConfig::builder`]; every value is validated.
///
/// The horizon, step, friction, force limit, iteration limit, tolerance, force scale and
/// equilibration are fixed once a [`ConvexMpc`] is made; the weights can be changed with
/// [`ConvexMpc::set_weights`].
#[derive(Debug, Clone, PartialEq)]
pub struct MpcConfig {
    horizon: usize,
    dt: f64,
    mu: f64,
    f_max: f64,
    q_weights: [f64; 12],
    r_weight: f64,
    du_weight: f64,
    max_iter: u32,
    tolerance: f64,
    force_scale: f64,
    equilibrate: bool,
    friction_faces: usize,
    backend: MpcBackend,
    condensed_max_iter: u32,
    condensed_tolerance: f64,
    condensed_warm_start: bool,
}

/// The QP solver of [`ConvexMpc`] (module docs, "Backends").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum MpcBackend {
    /// clarabel on the sparse QP: the reference, and the fallback of the others.
    Clarabel,
    /// The default: a Mehrotra interior point on the condensed QP (forces only), falling
    /// back to clarabel when it does not converge.
    #[default]
    Condensed,
}

impl MpcBackend {
    /// Every backend, the reference first.
    pub const ALL: [MpcBackend; 2] = [MpcBackend::Clarabel, MpcBackend::Condensed];

    /// The name [`MpcBackend::from_str`] parses: `"clarabel"` or `"condensed"`.
    #[must_use]
    pub fn name(self) -> &'static str {
        match self {
            MpcBackend::Clarabel => "clarabel",
            MpcBackend::Condensed => "condensed",
        }
    }
}

impl fmt::Display for MpcBackend {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for MpcBackend {
    type Err = Error;

    /// Parses a backend name (case-insensitive).
    ///
    /// ```
    /// use quadgait::mpc::MpcBackend;
    /// assert_eq!("condensed".parse::<MpcBackend>()?, MpcBackend::Condensed);
    /// assert!("osqp".parse::<MpcBackend>().is_err());
    /// # Ok::<(), quadgait::Error>(())
    /// ```
    fn from_str(name: &str) -> Result<Self> {
        MpcBackend::ALL
            .into_iter()
            .find(|b| b.name().eq_ignore_ascii_case(name.trim()))
            .ok_or_else(|| Error::InvalidConfig {
                field: "mpc_backend",
                reason: format!("must be \"clarabel\" or \"condensed\", got {name:?}"),
            })
    }
}

impl Default for MpcConfig {
    /// The defaults listed on each [`MpcConfigBuilder`] method.
    fn default() -> Self {
        Self {
            horizon: 10,
            dt: 1.0 / 30.0,
            mu: 0.6,
            f_max: 600.0,
            // Di Carlo et al. 2018's weights (MIT Cheetah-Software `convexMPC`), with small
            // roll/pitch-rate weights added for damping.
            q_weights: [
                0.5, 0.5, 10.0, 2.0, 2.0, 50.0, 0.01, 0.01, 0.3, 0.2, 0.2, 0.1,
            ],
            r_weight: 1e-6,
            du_weight: 0.0,
            max_iter: 50,
            tolerance: 1e-5,
            force_scale: 400.0,
            equilibrate: true,
            friction_faces: 4,
            backend: MpcBackend::Condensed,
            condensed_max_iter: 30,
            condensed_tolerance: 1e-7,
            condensed_warm_start: true,
        }
    }
}

impl MpcConfig {
    /// A builder starting from the defaults.
    #[must_use]
    pub fn builder() -> MpcConfigBuilder {
        MpcConfigBuilder {
            config: Self::default(),
        }
    }

    /// Number of steps `N` in the horizon.
    #[must_use]
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// MPC step \[s\].
    #[must_use]
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Friction coefficient of the pyramid.
    #[must_use]
    pub fn mu(&self) -> f64 {
        self.mu
    }

    /// Faces of the friction pyramid: 4 (square) or 8 (octagon inscribed in the cone).
    #[must_use]
    pub fn friction_faces(&self) -> usize {
        self.friction_faces
    }

    /// Largest normal force per leg \[N\].
    #[must_use]
    pub fn f_max(&self) -> f64 {
        self.f_max
    }

    /// State weights (roll, pitch, yaw, px, py, pz, ωx, ωy, ωz, vx, vy, vz) in units of
    /// 1/(state unit)².
    #[must_use]
    pub fn q_weights(&self) -> [f64; 12] {
        self.q_weights
    }

    /// Force weight [1/N²].
    #[must_use]
    pub fn r_weight(&self) -> f64 {
        self.r_weight
    }

    /// Force-rate weight on `f_k − f_{k−1}` [1/N²].
    #[must_use]
    pub fn du_weight(&self) -> f64 {
        self.du_weight
    }

    /// Interior-point iteration limit.
    #[must_use]
    pub fn max_iter(&self) -> u32 {
        self.max_iter
    }

    /// Solver tolerance (gap and feasibility) in the scaled QP.
    #[must_use]
    pub fn tolerance(&self) -> f64 {
        self.tolerance
    }

    /// The force unit of the QP's variables \[N\].
    #[must_use]
    pub fn force_scale(&self) -> f64 {
        self.force_scale
    }

    /// Whether clarabel equilibrates (Ruiz-scales) the QP.
    #[must_use]
    pub fn equilibrate(&self) -> bool {
        self.equilibrate
    }

    /// The QP solver.
    #[must_use]
    pub fn backend(&self) -> MpcBackend {
        self.backend
    }

    /// Iteration limit of the condensed backend's interior point.
    #[must_use]
    pub fn condensed_max_iter(&self) -> u32 {
        self.condensed_max_iter
    }

    /// Duality-gap and residual tolerance of the condensed backend (scaled QP).
    #[must_use]
    pub fn condensed_tolerance(&self) -> f64 {
        self.condensed_tolerance
    }

    /// Whether the condensed backend starts from the previous plan.
    #[must_use]
    pub fn condensed_warm_start(&self) -> bool {
        self.condensed_warm_start
    }

    /// Checks every field against its allowed range.
    fn validate(&self) -> Result<()> {
        if !matches!(self.friction_faces, 4 | 8) {
            return Err(Error::InvalidConfig {
                field: "friction_faces",
                reason: format!("must be 4 or 8, got {}", self.friction_faces),
            });
        }
        let invalid =
            |field: &'static str, reason: String| Err(Error::InvalidConfig { field, reason });
        if !(1..=MAX_HORIZON).contains(&self.horizon) {
            return invalid(
                "horizon",
                format!("must be in [1, {MAX_HORIZON}] steps, got {}", self.horizon),
            );
        }
        in_range("dt", self.dt, None, 1.0, "s")?;
        in_range("mu", self.mu, None, 5.0, "")?;
        in_range("f_max", self.f_max, None, 1e5, "N")?;
        for &w in &self.q_weights {
            in_range("q_weights", w, Some(0.0), 1e6, "")?;
        }
        in_range("r_weight", self.r_weight, None, 1e3, "1/N²")?;
        in_range("du_weight", self.du_weight, Some(0.0), 1e3, "1/N²")?;
        if !(1..=10_000).contains(&self.max_iter) {
            return invalid(
                "max_iter",
                format!("must be in [1, 10000], got {}", self.max_iter),
            );
        }
        in_range("tolerance", self.tolerance, Some(1e-12), 1e-2, "")?;
        in_range("force_scale", self.force_scale, Some(1e-3), 1e5, "N")?;
        if !(1..=1000).contains(&self.condensed_max_iter) {
            return invalid(
                "condensed_max_iter",
                format!("must be in [1, 1000], got {}", self.condensed_max_iter),
            );
        }
        in_range(
            "condensed_tolerance",
            self.condensed_tolerance,
            Some(1e-14),
            1e-3,
            "",
        )?;
        Ok(())
    }
}

/// Longest accepted horizon: beyond it the QP's size (and time) has long left the control budget.
const MAX_HORIZON: usize = 200;

/// `Ok` if `value` lies in `[lo, hi]` (or `(0, hi]` when `lo` is `None`); NaN fails. Else
/// [`Error::InvalidConfig`] naming the allowed range and the value given.
fn in_range(field: &'static str, value: f64, lo: Option<f64>, hi: f64, unit: &str) -> Result<()> {
    let ok = match lo {
        Some(lo) => (lo..=hi).contains(&value),
        None => value > 0.0 && value <= hi,
    };
    if ok {
        return Ok(());
    }
    let range = match lo {
        Some(lo) => format!("[{lo}, {hi}]"),
        None => format!("(0, {hi}]"),
    };
    let unit = if unit.is_empty() {
        String::new()
    } else {
        format!(" {unit}")
    };
    Err(Error::InvalidConfig {
        field,
        reason: format!("must be in {range}{unit}, got {value}"),
    })
}

/// Builds a validated [`MpcConfig`].
#[derive(Debug, Clone)]
pub struct MpcConfigBuilder {
    config: MpcConfig,
}

impl MpcConfigBuilder {
    /// Number of steps `N` in the horizon, in `[1, 200]`; default 10.
    #[must_use]
    pub fn horizon(mut self, horizon: usize) -> Self {
        self.config.horizon = horizon;
        self
    }

    /// MPC step \[s\], in `(0, 1]`; default 1/30 s.
    #[must_use]
    pub fn dt(mut self, dt: f64) -> Self {
        self.config.dt = dt;
        self
    }

    /// Friction coefficient, in `(0, 5]`; default 0.6. (Zero is refused: the pyramid rows then
    /// no longer imply `f·n ≥ 0`, which the QP relies on.)
    #[must_use]
    pub fn mu(mut self, mu: f64) -> Self {
        self.config.mu = mu;
        self
    }

    /// Largest normal force per leg \[N\], in `(0, 1e5]`; default 600 N (about twice Spot's
    /// weight on one leg).
    #[must_use]
    pub fn f_max(mut self, f_max: f64) -> Self {
        self.config.f_max = f_max;
        self
    }

    /// State weights, each in `[0, 1e6]`, ordered roll, pitch, yaw [1/rad²], px, py, pz [1/m²],
    /// ωx, ωy, ωz [s²/rad²], vx, vy, vz [s²/m²]; default
    /// `[0.5, 0.5, 10, 2, 2, 50, 0.01, 0.01, 0.3, 0.2, 0.2, 0.1]`.
    #[must_use]
    pub fn q_weights(mut self, q_weights: [f64; 12]) -> Self {
        self.config.q_weights = q_weights;
        self
    }

    /// Weight on the force's deviation from the static distribution [1/N²], in `(0, 1e3]`;
    /// default 1e-6.
    #[must_use]
    pub fn r_weight(mut self, r_weight: f64) -> Self {
        self.config.r_weight = r_weight;
        self
    }

    /// Weight on the force change between consecutive steps [1/N²], in `[0, 1e3]`; default 0
    /// (off). Nonzero adds couplings to the QP's pattern, so it is fixed once the MPC is made.
    #[must_use]
    pub fn du_weight(mut self, du_weight: f64) -> Self {
        self.config.du_weight = du_weight;
        self
    }

    /// Interior-point iteration limit, in `[1, 10000]`; default 50 (the benchmarks need 5–9; the
    /// limit bounds the time a bad cycle can take).
    #[must_use]
    pub fn max_iter(mut self, max_iter: u32) -> Self {
        self.config.max_iter = max_iter;
        self
    }

    /// Faces of the friction pyramid, 4 or 8; default 4 (module docs, "Friction pyramid").
    #[must_use]
    pub fn friction_faces(mut self, faces: usize) -> Self {
        self.config.friction_faces = faces;
        self
    }

    /// Absolute and relative duality-gap and feasibility tolerance of the scaled QP, in
    /// `[1e-12, 1e-2]`; default 1e-5. On the N = 10 push-recovery benchmark a 1e-5 plan stays
    /// within 0.5 N (0.15 % of the weight) of a 1e-10 solve at every step and needs 6.3
    /// iterations instead of 7.1 at 1e-6 (measured with the force-bound rows always in) (the duality gap is what ends the solve; the
    /// feasibility tolerance alone changes nothing); 1e-4 drifts up to 1.4 N.
    #[must_use]
    pub fn tolerance(mut self, tolerance: f64) -> Self {
        self.config.tolerance = tolerance;
        self
    }

    /// The force unit of the QP's variables \[N\], in `[1e-3, 1e5]`; default 400 N, which makes
    /// the forces O(1) like the states. On the N = 10 benchmarks 400 N needs fewer interior-point
    /// iterations than 100 N (push 7.9 → 7.1; 250 N and below, or 1600 N, need more). The
    /// tolerance applies in these units (see [`MpcConfigBuilder::tolerance`]).
    #[must_use]
    pub fn force_scale(mut self, force_scale: f64) -> Self {
        self.config.force_scale = force_scale;
        self
    }

    /// Whether clarabel equilibrates (Ruiz-scales) the QP; default true, which saves one
    /// interior-point iteration per solve on the benchmarks. The scaling is computed once, on
    /// the first problem; with it off, a solver updated in place returns bit-for-bit the plan a
    /// freshly built one would.
    #[must_use]
    pub fn equilibrate(mut self, equilibrate: bool) -> Self {
        self.config.equilibrate = equilibrate;
        self
    }

    /// The QP solver (module docs, "Backends"); default [`MpcBackend::Condensed`].
    #[must_use]
    pub fn backend(mut self, backend: MpcBackend) -> Self {
        self.config.backend = backend;
        self
    }

    /// Iteration limit of the condensed backend's interior point, in `[1, 1000]`; default 30
    /// (the recorded closed-loop QPs need 4.4 on average, at most 15, cold-started). A solve
    /// that reaches it falls back to clarabel.
    #[must_use]
    pub fn condensed_max_iter(mut self, max_iter: u32) -> Self {
        self.config.condensed_max_iter = max_iter;
        self
    }

    /// Tolerance of the condensed backend, in `[1e-14, 1e-3]`; default 1e-7: the duality gap
    /// `sᵀz` (absolute) and the dual residual (relative to `1 + ‖g‖∞`) in the scaled QP. Its
    /// plans are primal feasible at every iterate, so this sets only how close to optimal: on
    /// the recorded closed-loop QPs 1e-7 stays within 0.21 N of clarabel at 1e-8 (the force
    /// regularisation is so light that a 0.4 N change moves the cost by about 1e-7, so the two
    /// solvers' tolerances, not this one alone, set the agreement); 1e-6 saves 0.4 iterations
    /// on average there but puts 6 of the 11 464 plans 0.5–0.58 N from clarabel's; 1e-10
    /// reaches the limits of double precision on a few of them and falls back.
    #[must_use]
    pub fn condensed_tolerance(mut self, tolerance: f64) -> Self {
        self.config.condensed_tolerance = tolerance;
        self
    }

    /// Whether the condensed backend starts each solve from the previous plan shifted by one
    /// step (where it lies strictly inside the new rows; else each leg pushing along its
    /// normal); default true. A plan then depends on the solves before it, within the
    /// tolerance.
    #[must_use]
    pub fn condensed_warm_start(mut self, warm_start: bool) -> Self {
        self.config.condensed_warm_start = warm_start;
        self
    }

    /// Validates and returns the configuration.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first field out of range and its allowed range.
    pub fn build(self) -> Result<MpcConfig> {
        self.config.validate()?;
        Ok(self.config)
    }
}

/// One MPC cycle's inputs. Vectors are in the world frame, legs ordered FL, FR, HL, HR.
#[derive(Debug, Clone, Copy)]
pub struct MpcProblem<'a> {
    /// Current state: roll, pitch, yaw \[rad\]; CoM position \[m\]; angular velocity [rad/s];
    /// CoM velocity [m/s]; gravity state (−9.81 m/s²).
    pub x0: [f64; 13],
    /// Reference states for steps `k = 1..=N` (length `N`), laid out like `x0`. The gravity
    /// entry is ignored; the yaw is compared with `x0`'s modulo 2π.
    pub x_ref: &'a [[f64; 13]],
    /// Which feet are on the ground during steps `k = 0..N−1` (length `N`).
    pub contact: &'a [[bool; 4]],
    /// Foot position minus CoM position [m, world] during steps `k = 0..N−1` (length `N`).
    pub r_foot: &'a [[[f64; 3]; 4]],
    /// Terrain normal under each foot (world; normalised here, must be nonzero).
    pub normal: [[f64; 3]; 4],
    /// Total mass \[kg\], > 0.
    pub mass: f64,
    /// Composite inertia about the CoM [kg·m², body frame], symmetric positive definite.
    pub inertia_body: [[f64; 3]; 3],
    /// Yaw the dynamics are linearised about \[rad\] (e.g. the mean reference yaw).
    pub yaw: f64,
}

/// How a successful solve ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MpcStatus {
    /// Converged to the configured tolerance.
    Solved,
    /// Converged to clarabel's reduced tolerances only (gap 5e-5, feasibility 1e-4 in the
    /// scaled QP, i.e. about 0.01 N): still far below what the legs can track, so it is
    /// returned as a plan; callers that want only full-accuracy plans can check this.
    AlmostSolved,
}

impl fmt::Display for MpcStatus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            MpcStatus::Solved => "Solved",
            MpcStatus::AlmostSolved => "AlmostSolved",
        })
    }
}

/// The plan of one MPC cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct MpcSolution {
    /// Ground reaction forces for steps `k = 0..N−1` [N, world, force on the robot], legs FL,
    /// FR, HL, HR; exactly zero for swing legs.
    pub forces: Vec<[[f64; 3]; 4]>,
    /// Predicted states for steps `k = 1..=N`, laid out like [`MpcProblem::x0`].
    pub states: Vec<[f64; 13]>,
    /// How the solve ended.
    pub status: MpcStatus,
    /// Interior-point iterations of the cycle: both solves' when the plan first exceeded
    /// `f_max` and was solved again with the bound rows (module docs, "Force limit").
    pub iterations: u32,
    /// Wall time of the whole cycle (checks, discretisation, assembly, update and solve) \[s\].
    pub solve_time_s: f64,
    /// The QP's objective at the returned plan (the cost in the module docs, without the
    /// clarabel scaling).
    pub cost: f64,
    /// Number of stance-leg inequality rows (pyramid faces and normal-force bounds) that are
    /// active at the solution (dual larger than slack).
    pub active_constraints: u32,
    /// The backend whose plan this is: [`MpcBackend::Clarabel`] after a fallback.
    pub backend: MpcBackend,
}

impl MpcSolution {
    fn empty() -> Self {
        Self {
            forces: Vec::new(),
            states: Vec::new(),
            status: MpcStatus::Solved,
            iterations: 0,
            solve_time_s: 0.0,
            cost: 0.0,
            active_constraints: 0,
            backend: MpcBackend::Clarabel,
        }
    }
}

/// The static weight distribution: `mass · g` (g = [`STANDARD_GRAVITY`]) shared equally, along
/// world +z, among the stance legs whose terrain normal has a positive z component (a foot on an
/// overhang cannot push up without pulling) [N, world, force on the robot]. All zero when no leg
/// can carry weight.
///
/// A fallback plan for a failed MPC solve, and the reference the MPC's force cost is about.
///
/// ```
/// let f = quadgait::mpc::static_force_distribution(32.5, [true, false, false, true], [[0.0, 0.0, 1.0]; 4]);
/// assert!((f[0][2] - 32.5 * 9.81 / 2.0).abs() < 1e-12);
/// assert_eq!(f[1], [0.0; 3]);
/// ```
#[must_use]
pub fn static_force_distribution(
    mass: f64,
    contact: [bool; 4],
    normal: [[f64; 3]; 4],
) -> [[f64; 3]; 4] {
    static_distribution(mass * STANDARD_GRAVITY, contact, &normal)
}

/// `weight` [N] shared along +z among the legs that can carry it (see
/// [`static_force_distribution`]).
fn static_distribution(weight: f64, contact: [bool; 4], normal: &[[f64; 3]; 4]) -> [[f64; 3]; 4] {
    let carries = |leg: usize| contact[leg] && normal[leg][2] > 0.0;
    let count = (0..4).filter(|&leg| carries(leg)).count();
    let mut forces = [[0.0; 3]; 4];
    if count > 0 {
        let share = weight / count as f64;
        for (leg, force) in forces.iter_mut().enumerate() {
            if carries(leg) {
                force[2] = share;
            }
        }
    }
    forces
}

/// Quantities derived (and checked) from an [`MpcProblem`].
struct Derived {
    /// Unit normals.
    normal: [Vector3<f64>; 4],
    /// Pyramid tangents per leg.
    tangents: [[Vector3<f64>; 2]; 4],
    /// `I_world⁻¹` at the linearisation yaw.
    inertia_world_inv: Matrix3<f64>,
    /// The gravity state.
    gravity: f64,
}

/// Packed layouts (fewer than four slots at some step) kept at once, besides the one-slot-per-leg
/// layout: enough for any gait of the table in steady state (module docs); schedules that find
/// no room are served by a layout with more slots.
const PACKED_LAYOUTS: usize = 8;

/// A packed layout unused for this many solves (about 3 s at 30 Hz) may be replaced by a new one;
/// a used one never is, so schedules that cycle through many layouts cannot rebuild every solve.
const EVICT_AFTER_SOLVES: u64 = 100;

/// One QP layout and its clarabel solver, built on the first problem it served and updated in
/// place afterwards.
struct LayoutSolver {
    qp: SparseQp,
    solver: DefaultSolver<f64>,
    /// `P` changed since the solver last saw it.
    hessian_dirty: bool,
    /// The contact schedule `P`'s Δu couplings were last written for (`P` depends on it only
    /// when the Δu weight is on).
    hessian_contact: Vec<[bool; 4]>,
    /// The solve count at its last use.
    last_used: u64,
}

impl LayoutSolver {
    /// Inequality rows per slot: the pyramid's faces, plus one with the normal-force bound.
    fn rows(&self) -> usize {
        self.qp.layout().rows_per_slot()
    }

    fn is_packed(&self) -> bool {
        self.qp.layout().slots().iter().any(|&c| c < 4)
    }

    /// Whether every step has at least `counts[k]` slots.
    fn hosts(&self, counts: &[usize]) -> bool {
        self.qp
            .layout()
            .slots()
            .iter()
            .zip(counts)
            .all(|(&have, &need)| have >= need)
    }
}

/// The convex MPC: owns its QPs and their clarabel solvers. A solve uses the QP laid out for its
/// schedule's stance-leg count at each step (swing legs have no variables), built on first use
/// and updated in place afterwards; see [`ConvexMpc::solver_builds`]. One value per robot;
/// nothing is shared between values.
pub struct ConvexMpc {
    config: MpcConfig,
    /// The discretisation at yaw 0; each solve rotates it to its linearisation yaw.
    zoh_yaw_zero: ZeroOrderHold,
    solvers: Vec<LayoutSolver>,
    builds: u32,
    updates: u64,
    solves: u64,
    solution: MpcSolution,
    /// The condensed backend's QP and workspace.
    condensed: CondensedMpc,
    /// Solves the configured backend did not converge on, served by clarabel instead.
    backend_fallbacks: u64,
    /// Scratch for the condensed backend's predicted states.
    states: Vec<[f64; NX]>,
}

impl fmt::Debug for ConvexMpc {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ConvexMpc")
            .field("config", &self.config)
            .field("solver_builds", &self.builds)
            .field("solver_updates", &self.updates)
            .finish_non_exhaustive()
    }
}

impl ConvexMpc {
    /// Makes an MPC for `config`. Solvers are built on the solves that first need them, when
    /// the problem's numbers are known (clarabel equilibrates on them).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] if `config` is out of range (only possible for a config not made
    /// by [`MpcConfigBuilder::build`], which already checks).
    pub fn new(config: MpcConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            zoh_yaw_zero: ZeroOrderHold::new(&state_matrix(0.0), config.dt),
            config,
            solvers: Vec::new(),
            builds: 0,
            updates: 0,
            solves: 0,
            solution: MpcSolution::empty(),
            condensed: CondensedMpc::default(),
            backend_fallbacks: 0,
            states: Vec::new(),
        })
    }

    /// The configuration.
    #[must_use]
    pub fn config(&self) -> &MpcConfig {
        &self.config
    }

    /// Plans from the next solve on with friction coefficient `mu` (an online estimate of the
    /// ground's, [`crate::friction`]). The pyramid's rows are rebuilt on every solve from the
    /// feet's normals, so nothing cached depends on it.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a `mu` outside (0, 5]; the MPC is left as it was.
    pub fn set_mu(&mut self, mu: f64) -> Result<()> {
        let config = MpcConfig {
            mu,
            ..self.config.clone()
        };
        config.validate()?;
        self.config = config;
        Ok(())
    }

    /// How many clarabel solvers have been built: one per QP layout the schedules needed (5–10
    /// for any gait of the table over 10 s from rest, then none; at most eight
    /// packed ones and the all-legs one kept at a time, each with or without the force-bound
    /// rows).
    #[must_use]
    pub fn solver_builds(&self) -> u32 {
        self.builds
    }

    /// How many in-place data updates (`update_q/A/b`, and `update_P` after a weight change)
    /// clarabel has accepted.
    #[must_use]
    pub fn solver_updates(&self) -> u64 {
        self.updates
    }

    /// Replaces the state and force weights (see [`MpcConfigBuilder::q_weights`] and
    /// [`MpcConfigBuilder::r_weight`]); the next solve passes the new `P` to clarabel.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming `q_weights` or `r_weight` if out of range; the old
    /// weights are kept.
    pub fn set_weights(&mut self, q_weights: [f64; 12], r_weight: f64) -> Result<()> {
        let mut candidate = self.config.clone();
        candidate.q_weights = q_weights;
        candidate.r_weight = r_weight;
        candidate.validate()?;
        self.config = candidate;
        for entry in &mut self.solvers {
            set_hessian(&mut entry.qp, &self.config, &entry.hessian_contact);
            entry.hessian_dirty = true;
        }
        Ok(())
    }

    /// Plans the ground reaction forces for `problem`.
    ///
    /// [`MpcStatus::AlmostSolved`] counts as solved (see its docs); every other clarabel outcome
    /// is an error, and the caller falls back (previous plan shifted, else
    /// [`static_force_distribution`]).
    ///
    /// # Errors
    /// - [`Error::Shape`] if `x_ref`, `contact` or `r_foot` is not `horizon` long;
    /// - [`Error::NonFinite`] naming the first NaN or infinite input;
    /// - [`Error::InvalidConfig`] naming `mass` (≤ 0), `inertia_body` (not symmetric positive
    ///   definite) or `normal` (zero length);
    /// - [`Error::MpcNotSolved`] with clarabel's status and iteration count if the solve did not
    ///   converge (or, with 0 iterations, if clarabel refused the setup or an update).
    pub fn solve(&mut self, problem: &MpcProblem<'_>) -> Result<&MpcSolution> {
        let start = Instant::now();
        let derived = self.check(problem)?;
        let zoh = self.zoh_yaw_zero.rotated(problem.yaw);

        self.solves += 1;
        match self.config.backend {
            MpcBackend::Clarabel => self.solve_clarabel(problem, &zoh, &derived)?,
            MpcBackend::Condensed => match self.solve_condensed(problem, &zoh, &derived) {
                Ok(()) => {}
                Err(Error::MpcNotSolved { .. }) => {
                    self.backend_fallbacks += 1;
                    self.condensed.forget_plan();
                    self.solve_clarabel(problem, &zoh, &derived)?;
                }
                Err(other) => return Err(other),
            },
        }
        self.solution.solve_time_s = start.elapsed().as_secs_f64();
        Ok(&self.solution)
    }

    /// How many solves the configured backend did not converge on and clarabel served instead
    /// (always 0 with [`MpcBackend::Clarabel`]).
    #[must_use]
    pub fn backend_fallbacks(&self) -> u64 {
        self.backend_fallbacks
    }

    /// The condensed backend's cycle (module `condensed`): condense, solve, read the plan out.
    fn solve_condensed(
        &mut self,
        problem: &MpcProblem<'_>,
        zoh: &ZeroOrderHold,
        derived: &Derived,
    ) -> Result<()> {
        self.condensed.fill(&self.config, zoh, problem, derived);
        let info = self.condensed.solve(&self.config)?;
        let config = &self.config;
        let s = config.force_scale;
        let solution = &mut self.solution;
        solution.forces.clear();
        solution.forces.resize(config.horizon, [[0.0; 3]; 4]);
        for (b, &(k, leg)) in self.condensed.blocks.iter().enumerate() {
            solution.forces[k][leg] = self.condensed.block_force(b).map(|u| s * u);
        }
        let ipm = &self.condensed.ipm;
        solution.active_constraints =
            ipm.z.iter().zip(&ipm.s).filter(|(z, s)| z > s).count() as u32;
        self.condensed
            .rollout(zoh, derived.gravity, &mut self.states);
        let offset = pose_offset(&problem.x0);
        solution.states.clear();
        for z in &self.states {
            let mut state = [0.0; NUM_STATES];
            for j in 0..NX {
                state[j] = z[j] + offset[j];
            }
            state[IDX_GRAVITY] = derived.gravity;
            solution.states.push(state);
        }
        solution.cost = plan_cost(config, problem, derived, &self.states, &solution.forces);
        solution.status = MpcStatus::Solved;
        solution.iterations = info.iterations;
        solution.backend = MpcBackend::Condensed;
        self.condensed.keep_plan();
        Ok(())
    }

    /// The clarabel cycle: one solve without the force-bound rows, and one with them if that
    /// plan exceeds the bound (module docs, "Force limit"); writes `self.solution` but its time.
    fn solve_clarabel(
        &mut self,
        problem: &MpcProblem<'_>,
        zoh: &ZeroOrderHold,
        derived: &Derived,
    ) -> Result<()> {
        // First without the normal-force bound rows (module docs, "Force limit"); again with
        // them only if the plan exceeds the bound.
        let mut index = self.layout_for(problem, zoh, derived, false)?;
        let (mut status, mut iterations) = self.run_solver(index, problem, zoh, derived)?;
        if self.exceeds_force_limit(index, problem, derived) {
            index = self.layout_for(problem, zoh, derived, true)?;
            let (bounded, more) = self.run_solver(index, problem, zoh, derived)?;
            status = bounded;
            iterations += more;
        }
        let entry = &self.solvers[index];
        let result = &entry.solver.solution;
        extract(
            &mut self.solution,
            &entry.qp,
            &self.config,
            problem,
            derived,
            &result.x,
            &result.z,
            &result.s,
        );
        self.solution.status = status;
        self.solution.iterations = iterations;
        self.solution.backend = MpcBackend::Clarabel;
        Ok(())
    }

    /// Writes `problem` into solver `index`'s QP, updates clarabel in place and solves; returns
    /// the status and the iterations.
    fn run_solver(
        &mut self,
        index: usize,
        problem: &MpcProblem<'_>,
        zoh: &ZeroOrderHold,
        derived: &Derived,
    ) -> Result<(MpcStatus, u32)> {
        let config = &self.config;
        let entry = &mut self.solvers[index];
        entry.last_used = self.solves;
        fill(
            &mut entry.qp,
            config,
            zoh,
            problem,
            derived,
            problem.contact,
        );
        if config.du_weight > 0.0 && entry.hessian_contact != problem.contact {
            set_hessian(&mut entry.qp, config, problem.contact);
            entry.hessian_contact.copy_from_slice(problem.contact);
            entry.hessian_dirty = true;
        }
        let rejected =
            |e: clarabel::solver::DataUpdateError| not_solved(format!("update rejected: {e}"));
        let solver = &mut entry.solver;
        if entry.hessian_dirty {
            solver.update_P(&entry.qp.p.nzval).map_err(rejected)?;
            entry.hessian_dirty = false;
        }
        solver.update_q(&entry.qp.q).map_err(rejected)?;
        solver.update_A(&entry.qp.a.nzval).map_err(rejected)?;
        solver.update_b(&entry.qp.b).map_err(rejected)?;
        self.updates += 1;

        solver.solve();
        let result = &solver.solution;
        let status = match result.status {
            SolverStatus::Solved => MpcStatus::Solved,
            SolverStatus::AlmostSolved => MpcStatus::AlmostSolved,
            other => {
                return Err(Error::MpcNotSolved {
                    status: other.to_string(),
                    iterations: result.iterations,
                })
            }
        };
        if let Err(Error::NonFinite { index, .. }) = check_finite("solution", &result.x) {
            return Err(Error::MpcNotSolved {
                status: format!("non-finite solution entry {index}"),
                iterations: result.iterations,
            });
        }
        Ok((status, result.iterations))
    }

    /// Whether solver `index`'s plan for `problem` pushes any stance leg harder than `f_max`
    /// along its normal.
    fn exceeds_force_limit(
        &self,
        index: usize,
        problem: &MpcProblem<'_>,
        derived: &Derived,
    ) -> bool {
        let entry = &self.solvers[index];
        let layout = entry.qp.layout();
        let x = &entry.solver.solution.x;
        let bound = self.config.f_max / self.config.force_scale;
        problem.contact.iter().enumerate().any(|(k, stance)| {
            slot_legs(*stance, layout.slots()[k])
                .into_iter()
                .enumerate()
                .any(|(slot, leg)| {
                    leg.is_some_and(|leg| {
                        let col = layout.input_col(k, slot);
                        let u = Vector3::new(x[col], x[col + 1], x[col + 2]);
                        derived.normal[leg].dot(&u) > bound
                    })
                })
        })
    }

    /// The index in `self.solvers` of the solver for `problem`'s schedule, building one if
    /// needed: the layout with exactly the schedule's stance-leg count at each step if it is kept
    /// or there is room for it (a free place, or a packed layout unused for
    /// [`EVICT_AFTER_SOLVES`]), else the kept layout with the fewest slots that hosts the
    /// schedule, else the one-slot-per-leg layout (the only one with the Δu cost on).
    fn layout_for(
        &mut self,
        problem: &MpcProblem<'_>,
        zoh: &ZeroOrderHold,
        derived: &Derived,
        force_bound: bool,
    ) -> Result<usize> {
        let n = self.config.horizon;
        let rows = self.config.friction_faces + usize::from(force_bound);
        let full = vec![4; n];
        let counts: Vec<usize> = if self.config.du_weight > 0.0 {
            full.clone()
        } else {
            problem
                .contact
                .iter()
                .map(|stance| stance.iter().filter(|&&down| down).count())
                .collect()
        };
        if let Some(i) = self
            .solvers
            .iter()
            .position(|e| e.rows() == rows && e.qp.layout().slots() == counts.as_slice())
        {
            return Ok(i);
        }
        let packed = self.solvers.iter().filter(|e| e.is_packed()).count();
        let stale = self
            .solvers
            .iter()
            .position(|e| e.is_packed() && self.solves - e.last_used >= EVICT_AFTER_SOLVES);
        if counts != full && (packed < PACKED_LAYOUTS || stale.is_some()) {
            // Built on this problem, whose stance legs fill every slot.
            let entry = self.build(&counts, rows, problem, problem.contact, zoh, derived)?;
            return Ok(match stale.filter(|_| packed >= PACKED_LAYOUTS) {
                Some(i) => {
                    self.solvers[i] = entry;
                    i
                }
                None => {
                    self.solvers.push(entry);
                    self.solvers.len() - 1
                }
            });
        }
        let host = self
            .solvers
            .iter()
            .enumerate()
            .filter(|(_, e)| e.rows() == rows && e.hosts(&counts))
            .min_by_key(|(_, e)| e.qp.layout().slots().iter().sum::<usize>())
            .map(|(i, _)| i);
        if let Some(i) = host {
            return Ok(i);
        }
        // Built with every leg in stance, so that clarabel equilibrates on representative values
        // of every force column and row (an empty slot's are all zero, which Ruiz scaling can
        // only clamp); the real schedule is written afterwards.
        let all_stance = vec![[true; 4]; n];
        let entry = self.build(&full, rows, problem, &all_stance, zoh, derived)?;
        self.solvers.push(entry);
        Ok(self.solvers.len() - 1)
    }

    /// A solver for the layout with `slots` slots per step and `rows` rows per slot,
    /// equilibrated on `problem`'s numbers with schedule `contact` (which must fit the layout).
    fn build(
        &mut self,
        slots: &[usize],
        rows: usize,
        problem: &MpcProblem<'_>,
        contact: &[[bool; 4]],
        zoh: &ZeroOrderHold,
        derived: &Derived,
    ) -> Result<LayoutSolver> {
        let config = &self.config;
        let mut qp = SparseQp::new(slots, config.du_weight > 0.0, rows);
        fill(&mut qp, config, zoh, problem, derived, contact);
        set_hessian(&mut qp, config, contact);
        let solver = DefaultSolver::new(
            &qp.p,
            &qp.q,
            &qp.a,
            &qp.b,
            &qp.cones,
            solver_settings(config),
        )
        .map_err(|e| not_solved(format!("setup failed: {e}")))?;
        self.builds += 1;
        Ok(LayoutSolver {
            qp,
            solver,
            hessian_dirty: false,
            hessian_contact: contact.to_vec(),
            last_used: self.solves,
        })
    }

    /// Validates `problem` and derives the unit normals, tangents and world inverse inertia.
    fn check(&self, problem: &MpcProblem<'_>) -> Result<Derived> {
        let n = self.config.horizon;
        for (name, got) in [
            ("x_ref", problem.x_ref.len()),
            ("contact", problem.contact.len()),
            ("r_foot", problem.r_foot.len()),
        ] {
            if got != n {
                return Err(Error::Shape {
                    name,
                    expected: n,
                    got,
                });
            }
        }
        check_finite("x0", &problem.x0)?;
        check_finite("x_ref", problem.x_ref.as_flattened())?;
        check_finite("r_foot", problem.r_foot.as_flattened().as_flattened())?;
        check_finite("normal", problem.normal.as_flattened())?;
        check_finite("mass", &[problem.mass])?;
        check_finite("inertia_body", problem.inertia_body.as_flattened())?;
        check_finite("yaw", &[problem.yaw])?;

        if problem.mass <= 0.0 {
            return Err(Error::InvalidConfig {
                field: "mass",
                reason: format!("must be > 0 kg, got {}", problem.mass),
            });
        }
        let inertia = Matrix3::from_fn(|i, j| problem.inertia_body[i][j]);
        let asymmetry = (inertia - inertia.transpose()).amax();
        if asymmetry > 1e-9 * inertia.amax() {
            return Err(Error::InvalidConfig {
                field: "inertia_body",
                reason: format!("must be symmetric, got {:?}", problem.inertia_body),
            });
        }
        let inertia_world = world_inertia(&inertia, problem.yaw);
        let inertia_world_inv = inertia_world
            .cholesky()
            .map(|c| c.inverse())
            .ok_or_else(|| Error::InvalidConfig {
                field: "inertia_body",
                reason: format!("must be positive definite, got {:?}", problem.inertia_body),
            })?;

        let heading = Vector3::new(problem.yaw.cos(), problem.yaw.sin(), 0.0);
        let side = Vector3::new(-problem.yaw.sin(), problem.yaw.cos(), 0.0);
        let mut normal = [Vector3::z(); 4];
        let mut tangents = [[Vector3::x(), Vector3::y()]; 4];
        for leg in 0..4 {
            let n = Vector3::from(problem.normal[leg]);
            let length = n.norm();
            if length < 1e-6 {
                return Err(Error::InvalidConfig {
                    field: "normal",
                    reason: format!(
                        "leg {leg}: must have nonzero length, got {:?}",
                        problem.normal[leg]
                    ),
                });
            }
            let n = n / length;
            // The heading projected on the terrain plane; the side direction if the normal is
            // (nearly) the heading itself, a wall ahead.
            let along = heading - n * n.dot(&heading);
            let t1 = if along.norm() > 1e-3 {
                along.normalize()
            } else {
                (side - n * n.dot(&side)).normalize()
            };
            normal[leg] = n;
            tangents[leg] = [t1, n.cross(&t1)];
        }
        Ok(Derived {
            normal,
            tangents,
            inertia_world_inv,
            gravity: problem.x0[IDX_GRAVITY],
        })
    }
}

/// The error for a solve that clarabel refused before iterating.
fn not_solved(status: String) -> Error {
    Error::MpcNotSolved {
        status,
        iterations: 0,
    }
}

/// clarabel settings: tolerances from the config, quiet, and everything that would change the
/// problem's structure off (presolve, zero-dropping), so in-place updates are accepted.
/// Iterative refinement is off: at these tolerances it changed no iteration count on the
/// benchmarks and made each cycle about 1.7 times slower.
fn solver_settings(config: &MpcConfig) -> DefaultSettings<f64> {
    DefaultSettings {
        max_iter: config.max_iter,
        verbose: false,
        tol_gap_abs: config.tolerance,
        tol_gap_rel: config.tolerance,
        tol_feas: config.tolerance,
        iterative_refinement_enable: false,
        presolve_enable: false,
        input_sparse_dropzeros: false,
        equilibrate_enable: config.equilibrate,
        // 0.999 rather than clarabel's 0.99 saves the nominal trot's last iteration (5 → 4).
        max_step_fraction: 0.999,
        ..DefaultSettings::default()
    }
}

/// Writes the Hessian for `config`'s weights and the schedule `contact`, in the QP's scaled
/// units.
fn set_hessian(qp: &mut SparseQp, config: &MpcConfig, contact: &[[bool; 4]]) {
    let s2 = config.force_scale * config.force_scale;
    qp.set_hessian(
        &config.q_weights,
        config.r_weight * s2,
        config.du_weight * s2,
        contact,
    );
}

/// The pose offset the QP's states are measured from: `x0`'s orientation and position.
fn pose_offset(x0: &[f64; 13]) -> [f64; NX] {
    let mut c = [0.0; NX];
    c[..IDX_OMEGA].copy_from_slice(&x0[..IDX_OMEGA]);
    c
}

/// `x_ref − offset` in the QP's coordinates, with the yaw difference wrapped to (−π, π].
fn reference_offset(x_ref: &[f64; 13], offset: &[f64; NX]) -> [f64; NX] {
    let mut d = [0.0; NX];
    for (j, dj) in d.iter_mut().enumerate() {
        *dj = x_ref[j] - offset[j];
    }
    d[IDX_THETA + 2] = wrap_angle(d[IDX_THETA + 2]);
    d
}

/// `angle` wrapped to (−π, π].
fn wrap_angle(angle: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let wrapped = angle - TAU * (angle / TAU).round();
    if wrapped <= -PI {
        wrapped + TAU
    } else {
        wrapped
    }
}

/// The row transformation `T = [[I, −Γ_KF Γ_FF⁻¹], [0, I]]` (K: orientation and position rows,
/// F: angular and linear velocity rows) that removes the forces from the K rows of the dynamics
/// (module docs). `Γ_FF = dt I` exactly, because A's F rows are zero apart from the gravity
/// column, so its inverse is `I / dt`.
fn force_free_transform(zoh: &ZeroOrderHold, dt: f64) -> SMatrix<f64, NX, NX> {
    let mut t = SMatrix::<f64, NX, NX>::identity();
    for i in 0..IDX_OMEGA {
        for j in IDX_OMEGA..NX {
            t[(i, j)] = -zoh.gamma[(i, j)] / dt;
        }
    }
    t
}

/// Writes every problem-dependent number of the QP (`q`, `A`, `b`) for contact schedule
/// `contact`, with `zoh` the discretisation at the problem's linearisation yaw.
fn fill(
    qp: &mut SparseQp,
    config: &MpcConfig,
    zoh: &ZeroOrderHold,
    problem: &MpcProblem<'_>,
    derived: &Derived,
    contact: &[[bool; 4]],
) {
    let layout = qp.layout().clone();
    let s = config.force_scale;
    let a_d = zoh.a_d.fixed_view::<NX, NX>(0, 0);
    let t = force_free_transform(zoh, config.dt);
    let t_a = t * a_d;
    let gamma_ff = zoh
        .gamma
        .fixed_view::<{ NX - IDX_OMEGA }, { NX - IDX_OMEGA }>(IDX_OMEGA, IDX_OMEGA);
    qp.set_state_coefficients(|i, j| t[(i, j)], |i, j| -t_a[(i, j)]);

    // Right-hand sides `T (a g)`, and for k = 0 also `T Ā z_0`, where z_0 is x_0 less the pose
    // offset (so only its velocities remain).
    let gravity = t * zoh.a_d.fixed_view::<NX, 1>(0, IDX_GRAVITY) * derived.gravity;
    let mut z0 = SVector::<f64, NX>::zeros();
    z0.rows_mut(IDX_OMEGA, NX - IDX_OMEGA)
        .copy_from_slice(&problem.x0[IDX_OMEGA..NX]);
    let first = gravity + t_a * z0;
    for k in 0..config.horizon {
        let row = layout.dynamics_row(k);
        let rhs = if k == 0 { &first } else { &gravity };
        qp.b[row..row + NX].copy_from_slice(rhs.as_slice());
    }
    let offset = pose_offset(&problem.x0);
    let g = derived.gravity;

    // Friction pyramid rows (coefficients of the scaled force), the same at every step, then
    // the normal-force bound's.
    let n_rows = layout.rows_per_slot();
    let mut rows = [[[0.0; 3]; MAX_ROWS_PER_SLOT]; 4];
    for (leg, leg_rows) in rows.iter_mut().enumerate() {
        let n = derived.normal[leg];
        let [t1, t2] = derived.tangents[leg];
        for (row, face) in leg_rows.iter_mut().zip(pyramid_faces(
            config.friction_faces,
            config.mu,
            &n,
            &t1,
            &t2,
        )) {
            *row = face.into();
        }
        if n_rows > config.friction_faces {
            leg_rows[config.friction_faces] = n.into();
        }
    }

    let weights = &config.q_weights;
    let input_weight = config.r_weight * s * s;
    for (k, (feet, stance)) in problem.r_foot.iter().zip(contact).enumerate() {
        let b = input_matrix(problem.mass, &derived.inertia_world_inv, feet, *stance);
        // Only the force rows are stored, where `T B_d = B_d = Γ_FF B_F` (B's K rows are zero).
        let b_f = gamma_ff * b.fixed_rows::<{ NX - IDX_OMEGA }>(IDX_OMEGA);
        let f_bar = static_distribution(-g * problem.mass, *stance, &problem.normal);
        let count = layout.slots()[k];
        for (slot, leg) in slot_legs(*stance, count).into_iter().enumerate() {
            let Some(leg) = leg else {
                if slot < count {
                    // An empty slot: no dynamics, rows `0 ≤ 1` (always strictly satisfied), no
                    // linear cost, so its optimum is exactly zero (module docs).
                    qp.set_input_matrix(k, slot, |_, _| 0.0);
                    qp.set_friction_rows(k, slot, &[[0.0; 3]; MAX_ROWS_PER_SLOT][..n_rows]);
                    let row = layout.friction_row(k, slot);
                    qp.b[row..row + n_rows].fill(1.0);
                    let col = layout.input_col(k, slot);
                    qp.q[col..col + 3].fill(0.0);
                }
                continue;
            };
            qp.set_input_matrix(k, slot, |i, j| -s * b_f[(i - IDX_OMEGA, 3 * leg + j)]);
            qp.set_friction_rows(k, slot, &rows[leg][..n_rows]);
            let row = layout.friction_row(k, slot);
            qp.b[row..row + config.friction_faces].fill(0.0);
            if n_rows > config.friction_faces {
                qp.b[row + config.friction_faces] = config.f_max / s;
            }
            // Cost: −2 r s² ū for the input.
            let col = layout.input_col(k, slot);
            for (c, &f) in f_bar[leg].iter().enumerate() {
                qp.q[col + c] = -2.0 * input_weight * f / s;
            }
        }

        // Cost: −2 Q (x_ref − offset) for the state.
        let d = reference_offset(&problem.x_ref[k], &offset);
        let col = layout.state_col(k + 1);
        for j in 0..NX {
            qp.q[col + j] = -2.0 * weights[j] * d[j];
        }
    }
}

/// The `faces` face normals `a` (rows `a·f ≤ 0`) of the friction pyramid with coefficient `mu`
/// about the unit normal `n`, tangents `t1`, `t2` (module docs, "Friction pyramid").
fn pyramid_faces(
    faces: usize,
    mu: f64,
    n: &Vector3<f64>,
    t1: &Vector3<f64>,
    t2: &Vector3<f64>,
) -> Vec<Vector3<f64>> {
    if faces == 4 {
        return vec![t1 - n * mu, -t1 - n * mu, t2 - n * mu, -t2 - n * mu];
    }
    // Faces every 2π / faces, each at the inscribed distance μ cos(π / faces).
    let step = std::f64::consts::TAU / faces as f64;
    let mu_face = mu * (0.5 * step).cos();
    (0..faces)
        .map(|j| {
            let angle = step * j as f64;
            t1 * angle.cos() + t2 * angle.sin() - n * mu_face
        })
        .collect()
}

/// The leg whose force fills each of a step's `slots` slots (`None`: an empty slot, or beyond
/// `slots`), for the stance flags `stance`. With four slots, slot `i` is leg `i` (the Δu cost
/// pairs slot `i` across steps); with fewer, the stance legs fill the first slots in leg order.
fn slot_legs(stance: [bool; 4], slots: usize) -> [Option<usize>; 4] {
    let mut legs = [None; 4];
    if slots == 4 {
        for (leg, &down) in stance.iter().enumerate() {
            legs[leg] = down.then_some(leg);
        }
    } else {
        debug_assert!(
            stance.iter().filter(|&&d| d).count() <= slots,
            "layout too small"
        );
        let down = (0..4).filter(|&leg| stance[leg]);
        for (slot, leg) in down.take(slots).enumerate() {
            legs[slot] = Some(leg);
        }
    }
    legs
}

/// The MPC cost (module docs) of the plan `forces` [N] with predicted states `z` (offsets from
/// `problem.x0`'s pose, steps 1..=N).
fn plan_cost(
    config: &MpcConfig,
    problem: &MpcProblem<'_>,
    derived: &Derived,
    z: &[[f64; NX]],
    forces: &[[[f64; 3]; 4]],
) -> f64 {
    let offset = pose_offset(&problem.x0);
    let mut cost = 0.0;
    for k in 0..config.horizon {
        let d = reference_offset(&problem.x_ref[k], &offset);
        for j in 0..NX {
            let e = z[k][j] - d[j];
            cost += config.q_weights[j] * e * e;
        }
        let stance = problem.contact[k];
        let f_bar = static_distribution(-derived.gravity * problem.mass, stance, &problem.normal);
        for (f, fb) in forces[k].as_flattened().iter().zip(f_bar.as_flattened()) {
            cost += config.r_weight * (f - fb) * (f - fb);
        }
        if k > 0 {
            for leg in 0..4 {
                if stance[leg] && problem.contact[k - 1][leg] {
                    let d = Vector3::from(forces[k][leg]) - Vector3::from(forces[k - 1][leg]);
                    cost += config.du_weight * d.norm_squared();
                }
            }
        }
    }
    cost
}

/// Reads the plan out of clarabel's primal `x`, duals `z` and slacks `slack`.
#[allow(clippy::too_many_arguments)] // one call site; a struct would only rename the arguments
fn extract(
    solution: &mut MpcSolution,
    qp: &SparseQp,
    config: &MpcConfig,
    problem: &MpcProblem<'_>,
    derived: &Derived,
    x: &[f64],
    z: &[f64],
    slack: &[f64],
) {
    let layout = qp.layout();
    let s = config.force_scale;
    let offset = pose_offset(&problem.x0);
    solution.forces.clear();
    solution.states.clear();
    let mut cost = 0.0;
    let mut active = 0u32;
    let mut previous: Option<([[f64; 3]; 4], [bool; 4])> = None;
    for k in 0..config.horizon {
        let stance = problem.contact[k];
        let mut forces = [[0.0; 3]; 4];
        // A swing leg's force is exactly 0 (no variable, or an empty slot's exact optimum).
        for (slot, leg) in slot_legs(stance, layout.slots()[k]).into_iter().enumerate() {
            let Some(leg) = leg else { continue };
            let col = layout.input_col(k, slot);
            for (c, f) in forces[leg].iter_mut().enumerate() {
                *f = s * x[col + c];
            }
            let row = layout.friction_row(k, slot);
            active += (row..row + layout.rows_per_slot())
                .filter(|&i| z[i] > slack[i])
                .count() as u32;
        }

        let col = layout.state_col(k + 1);
        let mut state = [0.0; NUM_STATES];
        for j in 0..NX {
            state[j] = x[col + j] + offset[j];
        }
        state[IDX_GRAVITY] = derived.gravity;

        let d = reference_offset(&problem.x_ref[k], &offset);
        for j in 0..NX {
            let e = x[col + j] - d[j];
            cost += config.q_weights[j] * e * e;
        }
        let f_bar = static_distribution(-derived.gravity * problem.mass, stance, &problem.normal);
        for (f, fb) in forces.as_flattened().iter().zip(f_bar.as_flattened()) {
            cost += config.r_weight * (f - fb) * (f - fb);
        }
        if let Some((prev, prev_stance)) = previous {
            for leg in 0..4 {
                if stance[leg] && prev_stance[leg] {
                    let d = Vector3::from(forces[leg]) - Vector3::from(prev[leg]);
                    cost += config.du_weight * d.norm_squared();
                }
            }
        }
        previous = Some((forces, stance));
        solution.forces.push(forces);
        solution.states.push(state);
    }
    solution.cost = cost;
    solution.active_constraints = active;
}

#[cfg(test)]
mod tests {
    use super::*;
    use srb::{input_matrix, NUM_INPUTS};

    #[test]
    fn transform_removes_forces_from_orientation_and_position_rows() {
        let dt = 1.0 / 30.0;
        let zoh = ZeroOrderHold::new(&state_matrix(0.8), dt);
        let inertia = Matrix3::new(0.46, 0.02, 0.0, 0.02, 2.57, -0.01, 0.0, -0.01, 2.68);
        let inv = world_inertia(&inertia, 0.8)
            .try_inverse()
            .expect("SPD inertia");
        let feet = [
            [0.3, 0.17, -0.44],
            [0.3, -0.16, -0.45],
            [-0.3, 0.16, -0.4],
            [-0.2, -0.1, -0.4],
        ];
        let b_d = zoh.input(&input_matrix(32.5, &inv, &feet, [true; 4]));
        let t = force_free_transform(&zoh, dt);
        let t_b = t * b_d.fixed_view::<NX, NUM_INPUTS>(0, 0);
        assert!(b_d.fixed_view::<IDX_OMEGA, NUM_INPUTS>(0, 0).amax() > 1e-4);
        assert!(t_b.fixed_view::<IDX_OMEGA, NUM_INPUTS>(0, 0).amax() < 1e-18);
        // The gravity column drops out of the position rows too (trapezoidal rule is exact).
        let t_g = t * zoh.a_d.fixed_view::<NX, 1>(0, IDX_GRAVITY);
        assert!(t_g.rows(0, IDX_OMEGA).amax() < 1e-18);
        // T A_d: Θ_{k+1} − (dt/2) R_zᵀ ω_{k+1} = Θ_k + (dt/2) R_zᵀ ω_k.
        let t_a = t * zoh.a_d.fixed_view::<NX, NX>(0, 0);
        let rz_t = srb::rotation_z(0.8).transpose() * (dt / 2.0);
        assert!((t_a.fixed_view::<3, 3>(IDX_THETA, IDX_OMEGA) - rz_t).amax() < 1e-16);
        assert!((t.fixed_view::<3, 3>(IDX_THETA, IDX_OMEGA) + rz_t).amax() < 1e-16);
    }

    /// The condensed solve's run-time AVX2 build and its portable build return the same plan,
    /// bit for bit, on a trot's phases with and without a push (module `condensed`, "Speed").
    #[test]
    fn every_instruction_set_gives_the_same_bits() {
        let config = MpcConfig::builder()
            .horizon(10)
            .backend(MpcBackend::Condensed)
            .build()
            .expect("valid config");
        let mut mpc = ConvexMpc::new(config).expect("builds");
        let feet = [
            [0.3, 0.166, -0.44],
            [0.3, -0.166, -0.44],
            [-0.3, 0.166, -0.44],
            [-0.3, -0.166, -0.44],
        ];
        let isas = condensed::Isa::available();
        for (phase, push) in [(0, false), (3, true), (7, true)] {
            let mut x0 = [0.0; NUM_STATES];
            x0[5] = 0.44;
            x0[9] = 0.5;
            x0[12] = -9.81;
            if push {
                x0[0] = 0.2;
                x0[6] = 1.0;
                x0[10] = 1.0;
            }
            let x_ref: Vec<_> = (1..=10)
                .map(|k| {
                    let mut x = x0;
                    x[3] = 0.5 * k as f64 / 30.0;
                    x[0] = 0.0;
                    x[6] = 0.0;
                    x[10] = 0.0;
                    x
                })
                .collect();
            let contact: Vec<_> = (0..10)
                .map(|k| {
                    let diagonal = (phase + k) % 10 < 5;
                    [diagonal, !diagonal, !diagonal, diagonal]
                })
                .collect();
            let r_foot = vec![feet; 10];
            let problem = MpcProblem {
                x0,
                x_ref: &x_ref,
                contact: &contact,
                r_foot: &r_foot,
                normal: [[0.0, 0.0, 1.0]; 4],
                mass: 32.5,
                inertia_body: [[0.46, 0.0, 0.0], [0.0, 2.57, 0.0], [0.0, 0.0, 2.68]],
                yaw: 0.3,
            };
            let derived = mpc.check(&problem).expect("valid problem");
            let zoh = mpc.zoh_yaw_zero.rotated(problem.yaw);
            let mut plans = Vec::new();
            for &isa in &isas {
                mpc.condensed.forget_plan();
                mpc.condensed.fill(&mpc.config, &zoh, &problem, &derived);
                let info = mpc.condensed.solve_with(&mpc.config, isa).expect("solves");
                let bits: Vec<u64> = mpc.condensed.ipm.u.iter().map(|v| v.to_bits()).collect();
                plans.push((isa, info.iterations, bits));
            }
            for (isa, iterations, bits) in &plans[1..] {
                assert_eq!(*iterations, plans[0].1, "{isa:?} iterations");
                assert!(bits == &plans[0].2, "{isa:?} differs from {:?}", plans[0].0);
            }
        }
    }

    #[test]
    fn wrap_angle_maps_into_half_open_interval() {
        use std::f64::consts::PI;
        assert_eq!(wrap_angle(0.0), 0.0);
        assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(6.2) - (6.2 - 2.0 * PI)).abs() < 1e-12);
    }
}
