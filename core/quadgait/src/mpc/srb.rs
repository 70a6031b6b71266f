//! Single-rigid-body (SRB) model of the robot and its exact zero-order-hold discretisation.
//!
//! # Model (Saraf et al. 2021, §III; Di Carlo et al. 2018, §IV)
//!
//! The robot is one rigid body of mass `m` with the composite inertia `I_body` about its centre of
//! mass (CoM); the legs are massless and only transmit the ground reaction forces `f_i` (world
//! frame, force exerted by the ground **on** the robot) at the feet, whose positions relative to
//! the CoM are `r_i` (world frame). The state has 13 entries,
//!
//! ```text
//! x = [Θ (roll φ, pitch θ, yaw ψ), p (CoM position, world), ω (angular velocity, world),
//!      ṗ (CoM velocity, world), g (gravity state, constant −9.81 m/s²)]
//! ```
//!
//! and the input is `u = [f_FL, f_FR, f_HL, f_HR]` (12 entries, N).
//!
//! Derivation, linearised about the yaw `ψ` for small roll and pitch:
//!
//! - **Orientation.** With Z-Y-X Euler angles, `R = R_z(ψ) R_y(θ) R_x(φ)` and the world angular
//!   velocity is `ω = ψ̇ e_z + R_z(ψ) θ̇ e_y + R_z(ψ) R_y(θ) φ̇ e_x`. At `φ = θ = 0` this is
//!   `ω = R_z(ψ) [φ̇, θ̇, ψ̇]ᵀ` (because `R_z e_z = e_z`), so `Θ̇ = R_z(ψ)ᵀ ω`. The paper prints
//!   `R_z(ψ)` in its state matrix, which is the inverse map; its eq. (5) is a garbled form of the
//!   exact Euler-rate matrix.
//! - **Angular momentum.** `d/dt (I_world ω) = Σ r_i × f_i`. Dropping the gyroscopic term
//!   `ω × I_world ω` (second order in ω) gives `ω̇ = I_world⁻¹ Σ [r_i]× f_i`, with
//!   `I_world = R_z(ψ) I_body R_z(ψ)ᵀ` (again small roll and pitch).
//! - **Translation.** `ṗ = ṗ` and `p̈ = Σ f_i / m + g e_z`, where the gravity *state* `g` enters
//!   through the last column of `A`. The paper puts a 1 on the gravity row's diagonal, which would
//!   make `g` grow as `e^t`; its derivative must be zero, so that row of `A` is zero.
//!
//! Hence `ẋ = A(ψ) x + B(r, ψ) u` with
//!
//! ```text
//!        Θ   p   ω        ṗ   g                 f_i
//! A = [  0   0   R_zᵀ(ψ)  0   0   ]   B = [     0            ]  Θ
//!     [  0   0   0        I   0   ]       [     0            ]  p
//!     [  0   0   0        0   0   ]       [ I_world⁻¹ [r_i]× ]  ω
//!     [  0   0   0        0   e_z ]       [     I / m        ]  ṗ
//!     [  0   0   0        0   0   ]       [     0            ]  g
//! ```
//!
//! # Discretisation
//!
//! With `u` held constant over a step `dt` (zero-order hold), `x_{k+1} = A_d x_k + B_d u_k` with
//! `A_d = exp(A dt)` and `B_d = Γ B`, `Γ = ∫₀^dt exp(A τ) dτ`. Both come from one matrix
//! exponential, because
//!
//! ```text
//! exp( [A  I] dt ) = [exp(A dt)  Γ]
//!      [0  0]        [0          I]
//! ```
//!
//! (differentiate the right-hand side in `dt`). A change of linearisation yaw is a similarity
//! transform of `A`, so one exponential serves every yaw ([`ZeroOrderHold::rotated`]). `A` is
//! nilpotent (`A³ = 0`: ω → Θ̇ and g → ṗ̇ → ṗ
//! are the longest chains), so the exponential is exactly `I + A dt + A² dt²/2`; the tests check
//! the Padé-based `exp` against that series and against a fine RK4 integration.

use nalgebra::{Matrix3, SMatrix, Vector3};

/// Number of states of the SRB model (12 physical states and the gravity state).
pub const NUM_STATES: usize = 13;
/// Number of inputs: three force components for each of the four legs.
pub const NUM_INPUTS: usize = 12;

/// Index of roll in the state; pitch and yaw follow \[rad\].
pub const IDX_THETA: usize = 0;
/// Index of the CoM position's x in the state; y and z follow [m, world].
pub const IDX_POS: usize = 3;
/// Index of the angular velocity's x in the state; y and z follow [rad/s, world].
pub const IDX_OMEGA: usize = 6;
/// Index of the CoM velocity's x in the state; y and z follow [m/s, world].
pub const IDX_VEL: usize = 9;
/// Index of the gravity state [m/s², −9.81 on Earth].
pub const IDX_GRAVITY: usize = 12;

/// Continuous or discrete state matrix (13 × 13).
pub type StateMatrix = SMatrix<f64, NUM_STATES, NUM_STATES>;
/// Continuous or discrete input matrix (13 × 12), columns ordered FL, FR, HL, HR × (x, y, z).
pub type InputMatrix = SMatrix<f64, NUM_STATES, NUM_INPUTS>;

/// The rotation `R_z(yaw)` about the world z axis.
#[must_use]
pub fn rotation_z(yaw: f64) -> Matrix3<f64> {
    let (s, c) = yaw.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

/// The composite inertia in the world frame, `R_z(yaw) I_body R_z(yaw)ᵀ` [kg·m²], valid for small
/// roll and pitch.
#[must_use]
pub fn world_inertia(inertia_body: &Matrix3<f64>, yaw: f64) -> Matrix3<f64> {
    let r = rotation_z(yaw);
    r * inertia_body * r.transpose()
}

/// The continuous state matrix `A(ψ)` linearised about the yaw `yaw` \[rad\] (module docs).
#[must_use]
pub fn state_matrix(yaw: f64) -> StateMatrix {
    let mut a = StateMatrix::zeros();
    a.fixed_view_mut::<3, 3>(IDX_THETA, IDX_OMEGA)
        .copy_from(&rotation_z(yaw).transpose());
    a.fixed_view_mut::<3, 3>(IDX_POS, IDX_VEL)
        .copy_from(&Matrix3::identity());
    a[(IDX_VEL + 2, IDX_GRAVITY)] = 1.0;
    a
}

/// The cross-product matrix `[r]×`, so that `[r]× f = r × f`.
#[must_use]
pub fn skew(r: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -r.z, r.y, r.z, 0.0, -r.x, -r.y, r.x, 0.0)
}

/// The continuous input matrix `B` (module docs) for mass `mass` \[kg\], the inverse world-frame
/// inertia `inertia_world_inv` [1/(kg·m²)] and the feet relative to the CoM `r_foot` [m, world,
/// legs FL, FR, HL, HR]. Legs with `contact[i] == false` get zero columns: a foot in the air
/// exerts no force.
#[must_use]
pub fn input_matrix(
    mass: f64,
    inertia_world_inv: &Matrix3<f64>,
    r_foot: &[[f64; 3]; 4],
    contact: [bool; 4],
) -> InputMatrix {
    let mut b = InputMatrix::zeros();
    let inv_mass = Matrix3::identity() / mass;
    for (leg, (r, &in_contact)) in r_foot.iter().zip(&contact).enumerate() {
        if !in_contact {
            continue;
        }
        let col = 3 * leg;
        b.fixed_view_mut::<3, 3>(IDX_OMEGA, col)
            .copy_from(&(inertia_world_inv * skew(&Vector3::from(*r))));
        b.fixed_view_mut::<3, 3>(IDX_VEL, col).copy_from(&inv_mass);
    }
    b
}

/// The exact zero-order-hold discretisation of `ẋ = A x + B u` over one step.
#[derive(Debug, Clone, PartialEq)]
pub struct ZeroOrderHold {
    /// `A_d = exp(A dt)`.
    pub a_d: StateMatrix,
    /// `Γ = ∫₀^dt exp(A τ) dτ` \[s\]; the discrete input matrix is `Γ B`.
    pub gamma: StateMatrix,
}

impl ZeroOrderHold {
    /// Discretises the state matrix `a` over `dt` \[s\] with one matrix exponential of the block
    /// matrix `[[A, I], [0, 0]] dt` (module docs).
    #[must_use]
    pub fn new(a: &StateMatrix, dt: f64) -> Self {
        let mut block = SMatrix::<f64, { 2 * NUM_STATES }, { 2 * NUM_STATES }>::zeros();
        block
            .fixed_view_mut::<NUM_STATES, NUM_STATES>(0, 0)
            .copy_from(&(a * dt));
        block
            .fixed_view_mut::<NUM_STATES, NUM_STATES>(0, NUM_STATES)
            .copy_from(&(StateMatrix::identity() * dt));
        let e = block.exp();
        Self {
            a_d: e.fixed_view::<NUM_STATES, NUM_STATES>(0, 0).into_owned(),
            gamma: e
                .fixed_view::<NUM_STATES, NUM_STATES>(0, NUM_STATES)
                .into_owned(),
        }
    }

    /// The discretisation at the linearisation yaw `yaw`, from this one made at yaw 0 (same
    /// `dt`), without a new matrix exponential.
    ///
    /// The yaw enters `A` only through the `R_z(ψ)ᵀ` block, and `A(ψ) = S A(0) Sᵀ` with the
    /// orthogonal `S = diag(I, I, R_z(ψ), I, 1)` (acting on Θ, p, ω, ṗ, g), so
    /// `exp(A(ψ) dt) = S exp(A(0) dt) Sᵀ` and likewise for `Γ`.
    #[must_use]
    pub fn rotated(&self, yaw: f64) -> Self {
        let mut s = StateMatrix::identity();
        s.fixed_view_mut::<3, 3>(IDX_OMEGA, IDX_OMEGA)
            .copy_from(&rotation_z(yaw));
        Self {
            a_d: s * self.a_d * s.transpose(),
            gamma: s * self.gamma * s.transpose(),
        }
    }

    /// The discrete input matrix `B_d = Γ B` for a continuous input matrix `b`.
    #[must_use]
    pub fn input(&self, b: &InputMatrix) -> InputMatrix {
        self.gamma * b
    }
}

/// Structural sparsity of a matrix: `true` where an entry can be nonzero for some input.
pub(crate) type Structure<const R: usize, const C: usize> = [[bool; C]; R];

/// Boolean matrix product: where `x · y` can be nonzero given where `x` and `y` can.
fn structural_product<const R: usize, const K: usize, const C: usize>(
    x: &Structure<R, K>,
    y: &Structure<K, C>,
) -> Structure<R, C> {
    let mut out = [[false; C]; R];
    for (i, row) in out.iter_mut().enumerate() {
        for (j, entry) in row.iter_mut().enumerate() {
            *entry = (0..K).any(|k| x[i][k] && y[k][j]);
        }
    }
    out
}

/// Where `A(ψ)` can be nonzero for any yaw: `R_z(ψ)ᵀ` has zeros in its third row and column.
fn state_matrix_structure() -> Structure<NUM_STATES, NUM_STATES> {
    let mut s = [[false; NUM_STATES]; NUM_STATES];
    for (i, j) in [(0, 0), (0, 1), (1, 0), (1, 1), (2, 2)] {
        s[IDX_THETA + i][IDX_OMEGA + j] = true;
    }
    for i in 0..3 {
        s[IDX_POS + i][IDX_VEL + i] = true;
    }
    s[IDX_VEL + 2][IDX_GRAVITY] = true;
    s
}

/// Where `B` can be nonzero for any inertia and foot positions (a full inverse inertia makes the
/// ω rows dense; the velocity rows are `I/m` per leg).
fn input_matrix_structure() -> Structure<NUM_STATES, NUM_INPUTS> {
    let mut s = [[false; NUM_INPUTS]; NUM_STATES];
    for row in &mut s[IDX_OMEGA..IDX_OMEGA + 3] {
        *row = [true; NUM_INPUTS];
    }
    for leg in 0..4 {
        for i in 0..3 {
            s[IDX_VEL + i][3 * leg + i] = true;
        }
    }
    s
}

/// Where `A_d = exp(A dt)` and `Γ` can be nonzero: the structure of `Σ_k A^k` (which is also
/// that of `Γ = Σ_k A^k dt^{k+1}/(k+1)!`).
pub(crate) fn discrete_state_structure() -> Structure<NUM_STATES, NUM_STATES> {
    let a = state_matrix_structure();
    let mut sum = [[false; NUM_STATES]; NUM_STATES];
    let mut power = [[false; NUM_STATES]; NUM_STATES];
    for (i, row) in power.iter_mut().enumerate() {
        row[i] = true;
    }
    // A is nilpotent of index ≤ 13, so 13 powers close the series.
    for _ in 0..NUM_STATES {
        for (sum_row, power_row) in sum.iter_mut().zip(&power) {
            for (s, &p) in sum_row.iter_mut().zip(power_row) {
                *s |= p;
            }
        }
        power = structural_product(&power, &a);
    }
    sum
}

/// Where `B_d = Γ B` can be nonzero.
pub(crate) fn discrete_input_structure() -> Structure<NUM_STATES, NUM_INPUTS> {
    structural_product(&discrete_state_structure(), &input_matrix_structure())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spot_inertia() -> Matrix3<f64> {
        Matrix3::new(0.46, 0.01, -0.02, 0.01, 2.57, 0.03, -0.02, 0.03, 2.68)
    }

    fn feet() -> [[f64; 3]; 4] {
        [
            [0.31, 0.17, -0.44],
            [0.29, -0.16, -0.45],
            [-0.3, 0.165, -0.43],
            [-0.31, -0.17, -0.44],
        ]
    }

    /// RK4 integration of `ẋ = A x + B u` with `u` held, `steps` sub-steps over `dt`.
    fn rk4(
        a: &StateMatrix,
        b: &InputMatrix,
        x0: &SMatrix<f64, 13, 1>,
        u: &SMatrix<f64, 12, 1>,
        dt: f64,
        steps: usize,
    ) -> SMatrix<f64, 13, 1> {
        let h = dt / steps as f64;
        let f = |x: &SMatrix<f64, 13, 1>| a * x + b * u;
        let mut x = *x0;
        for _ in 0..steps {
            let k1 = f(&x);
            let k2 = f(&(x + k1 * (h / 2.0)));
            let k3 = f(&(x + k2 * (h / 2.0)));
            let k4 = f(&(x + k3 * h));
            x += (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        }
        x
    }

    #[test]
    fn zoh_matches_rk4_integration() {
        let (yaw, dt, mass) = (0.7, 1.0 / 30.0, 32.5);
        let a = state_matrix(yaw);
        let inv = world_inertia(&spot_inertia(), yaw)
            .try_inverse()
            .expect("SPD inertia");
        let b = input_matrix(mass, &inv, &feet(), [true; 4]);
        let zoh = ZeroOrderHold::new(&a, dt);
        let b_d = zoh.input(&b);
        let zero_u = SMatrix::<f64, 12, 1>::zeros();
        for j in 0..13 {
            let mut x0 = SMatrix::<f64, 13, 1>::zeros();
            x0[j] = 1.0;
            let x1 = rk4(&a, &b, &x0, &zero_u, dt, 200);
            let err = (x1 - zoh.a_d.column(j)).amax();
            assert!(err < 1e-12, "A_d column {j}: {err}");
        }
        for j in 0..12 {
            let mut u = SMatrix::<f64, 12, 1>::zeros();
            u[j] = 100.0;
            let x1 = rk4(&a, &b, &SMatrix::zeros(), &u, dt, 200);
            let err = (x1 - b_d.column(j) * 100.0).amax();
            assert!(err < 1e-10, "B_d column {j}: {err}");
        }
    }

    #[test]
    fn zoh_matches_series_and_nilpotent_closed_form() {
        let dt = 0.01;
        let a = state_matrix(-1.3);
        let zoh = ZeroOrderHold::new(&a, dt);
        // Taylor series of exp(A dt) and of Γ = Σ A^k dt^{k+1} / (k+1)!, 20 terms.
        let mut exp_series = StateMatrix::zeros();
        let mut gamma_series = StateMatrix::zeros();
        let mut term = StateMatrix::identity(); // A^k dt^k / k!
        for k in 0..20 {
            exp_series += term;
            gamma_series += term * (dt / (k as f64 + 1.0));
            term = term * a * (dt / (k as f64 + 1.0));
        }
        assert!((zoh.a_d - exp_series).amax() < 1e-14);
        assert!((zoh.gamma - gamma_series).amax() < 1e-14);
        // A³ = 0, so the series is exact after three terms.
        let a2 = a * a;
        assert_eq!((a2 * a).amax(), 0.0);
        let closed = StateMatrix::identity() + a * dt + a2 * (dt * dt / 2.0);
        assert!((zoh.a_d - closed).amax() < 1e-15);
        // Gravity integrates exactly: Δp_z = g dt²/2, Δv_z = g dt.
        assert!((zoh.a_d[(IDX_POS + 2, IDX_GRAVITY)] - dt * dt / 2.0).abs() < 1e-16);
        assert!((zoh.a_d[(IDX_VEL + 2, IDX_GRAVITY)] - dt).abs() < 1e-16);
    }

    #[test]
    fn rotating_the_yaw_zero_discretisation_matches_a_fresh_one() {
        let dt = 1.0 / 30.0;
        let zero = ZeroOrderHold::new(&state_matrix(0.0), dt);
        for yaw in [0.4, -2.2, 3.1, 10.0] {
            let direct = ZeroOrderHold::new(&state_matrix(yaw), dt);
            let rotated = zero.rotated(yaw);
            assert!((direct.a_d - rotated.a_d).amax() < 1e-15, "{yaw}");
            assert!((direct.gamma - rotated.gamma).amax() < 1e-15, "{yaw}");
        }
    }

    #[test]
    fn euler_rates_are_inverse_yaw_rotation() {
        // Yawed by 90° the body's y axis points along world −x, so a world-x angular velocity
        // is a pitch rate of −1 and no roll rate: Θ̇ = R_zᵀ ω, not R_z ω as the paper prints.
        let a = state_matrix(std::f64::consts::FRAC_PI_2);
        let mut x = SMatrix::<f64, 13, 1>::zeros();
        x[IDX_OMEGA] = 1.0;
        let xdot = a * x;
        assert!(xdot[IDX_THETA].abs() < 1e-15);
        assert!((xdot[IDX_THETA + 1] + 1.0).abs() < 1e-15);
    }

    #[test]
    fn structure_covers_every_nonzero() {
        let s_a = discrete_state_structure();
        let s_b = discrete_input_structure();
        for (yaw, mass) in [(0.3, 32.5), (2.9, 50.0), (-1.1, 12.0)] {
            let a = state_matrix(yaw);
            let inv = world_inertia(&spot_inertia(), yaw)
                .try_inverse()
                .expect("SPD inertia");
            let zoh = ZeroOrderHold::new(&a, 0.04);
            let b_d = zoh.input(&input_matrix(mass, &inv, &feet(), [true; 4]));
            for (i, (row_a, row_b)) in s_a.iter().zip(&s_b).enumerate() {
                for (j, _) in row_a.iter().enumerate().filter(|(_, &nz)| !nz) {
                    assert!(zoh.a_d[(i, j)].abs() < 1e-15, "A_d ({i},{j})");
                    assert!(zoh.gamma[(i, j)].abs() < 1e-15, "Γ ({i},{j})");
                }
                for (j, _) in row_b.iter().enumerate().filter(|(_, &nz)| !nz) {
                    assert!(b_d[(i, j)].abs() < 1e-15, "B_d ({i},{j})");
                }
            }
        }
        // The gravity row never depends on anything but itself.
        assert_eq!(s_a[IDX_GRAVITY].iter().filter(|&&v| v).count(), 1);
        assert!(s_b[IDX_GRAVITY].iter().all(|&v| !v));
    }
}
