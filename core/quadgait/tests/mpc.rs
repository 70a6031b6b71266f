//! Behaviour of the convex MPC on Spot-sized problems: standing, trotting, pushes, invariances,
//! typed errors, and in-place solver reuse, with the clarabel backend (the reference: its
//! solver builds, tolerance and iteration limit are what several of these check). The condensed
//! backend, the default, is checked against it in `mpc_backends.rs`.

use nalgebra::{Matrix3, SMatrix, Vector3};
use quadgait::mpc::srb::{input_matrix, rotation_z, state_matrix, world_inertia, ZeroOrderHold};
use quadgait::mpc::{
    static_force_distribution, ConvexMpc, MpcBackend, MpcConfig, MpcConfigBuilder, MpcProblem,
    MpcSolution, MpcStatus,
};
use quadgait::Error;

/// The configuration builder of these tests: the defaults with the clarabel backend.
fn clarabel() -> MpcConfigBuilder {
    MpcConfig::builder().backend(MpcBackend::Clarabel)
}

const MASS: f64 = 32.5;
const G: f64 = 9.81;
const INERTIA: [[f64; 3]; 3] = [[0.46, 0.0, 0.0], [0.0, 2.57, 0.0], [0.0, 0.0, 2.68]];
/// Spot's feet at the home pose about the CoM [m].
const FEET: [[f64; 3]; 4] = [
    [0.3, 0.166, -0.44],
    [0.3, -0.166, -0.44],
    [-0.3, 0.166, -0.44],
    [-0.3, -0.166, -0.44],
];
const FLAT: [[f64; 3]; 4] = [[0.0, 0.0, 1.0]; 4];

/// Owns the slices an [`MpcProblem`] borrows.
#[derive(Clone)]
struct Scenario {
    x0: [f64; 13],
    x_ref: Vec<[f64; 13]>,
    contact: Vec<[bool; 4]>,
    r_foot: Vec<[[f64; 3]; 4]>,
    normal: [[f64; 3]; 4],
    yaw: f64,
}

impl Scenario {
    /// Standing still at 0.44 m with every foot down, reference = current state.
    fn standing(horizon: usize) -> Self {
        let mut x0 = [0.0; 13];
        x0[5] = 0.44;
        x0[12] = -G;
        Self {
            x0,
            x_ref: vec![x0; horizon],
            contact: vec![[true; 4]; horizon],
            r_foot: vec![FEET; horizon],
            normal: FLAT,
            yaw: 0.0,
        }
    }

    /// A trot: FL + HR in stance for the first half of the horizon, FR + HL for the second.
    fn trot(horizon: usize) -> Self {
        let mut s = Self::standing(horizon);
        for (k, c) in s.contact.iter_mut().enumerate() {
            *c = if k < horizon / 2 {
                [true, false, false, true]
            } else {
                [false, true, true, false]
            };
        }
        s
    }

    /// A sideways push while trotting: 1 m/s along +y and 0.2 rad of roll.
    fn push(horizon: usize) -> Self {
        let mut s = Self::trot(horizon);
        s.x0[0] = 0.2;
        s.x0[10] = 1.0;
        s
    }

    fn problem(&self) -> MpcProblem<'_> {
        MpcProblem {
            x0: self.x0,
            x_ref: &self.x_ref,
            contact: &self.contact,
            r_foot: &self.r_foot,
            normal: self.normal,
            mass: MASS,
            inertia_body: INERTIA,
            yaw: self.yaw,
        }
    }
}

fn solve(config: MpcConfig, scenario: &Scenario) -> MpcSolution {
    let mut mpc = ConvexMpc::new(config).expect("valid config");
    mpc.solve(&scenario.problem()).expect("solves").clone()
}

fn total(forces: &[[f64; 3]; 4]) -> Vector3<f64> {
    forces.iter().map(|f| Vector3::from(*f)).sum()
}

/// Checks every force against the pyramid and bounds (tolerance `tol` N) and swing legs = 0.
fn assert_feasible(config: &MpcConfig, scenario: &Scenario, solution: &MpcSolution, tol: f64) {
    for (k, (forces, contact)) in solution.forces.iter().zip(&scenario.contact).enumerate() {
        for leg in 0..4 {
            let f = Vector3::from(forces[leg]);
            if !contact[leg] {
                assert_eq!(forces[leg], [0.0; 3], "swing leg {leg} at step {k}");
                continue;
            }
            let n = Vector3::from(scenario.normal[leg]).normalize();
            let heading = Vector3::new(scenario.yaw.cos(), scenario.yaw.sin(), 0.0);
            let t1 = (heading - n * n.dot(&heading)).normalize();
            let t2 = n.cross(&t1);
            let fn_ = f.dot(&n);
            assert!(fn_ >= -tol, "step {k} leg {leg}: f·n = {fn_}");
            assert!(
                fn_ <= config.f_max() + tol,
                "step {k} leg {leg}: f·n = {fn_}"
            );
            for t in [t1, t2] {
                let ft = f.dot(&t).abs();
                assert!(
                    ft <= config.mu() * fn_ + tol,
                    "step {k} leg {leg}: |f·t| = {ft} > μ f·n = {}",
                    config.mu() * fn_
                );
            }
        }
    }
}

#[test]
fn standing_carries_the_weight_symmetrically() {
    let scenario = Scenario::standing(10);
    let solution = solve(clarabel().build().expect("valid"), &scenario);
    assert_eq!(solution.status, MpcStatus::Solved);
    assert_eq!(solution.forces.len(), 10);
    assert_eq!(solution.states.len(), 10);
    let weight = MASS * G;
    for (k, forces) in solution.forces.iter().enumerate() {
        let sum = total(forces);
        assert!(
            (sum.z - weight).abs() < 0.01 * weight,
            "step {k}: Σfz = {}",
            sum.z
        );
        for f in forces {
            assert!((f[2] - weight / 4.0).abs() < 1e-3 * weight, "{forces:?}");
            assert!(f[0].abs() < 1e-3 * weight && f[1].abs() < 1e-3 * weight);
        }
        // Left–right mirror symmetry.
        for (l, r) in [(0, 1), (2, 3)] {
            assert!((forces[l][2] - forces[r][2]).abs() < 1e-6 * weight);
            assert!((forces[l][1] + forces[r][1]).abs() < 1e-6 * weight);
        }
    }
    // Standing still stays still.
    for state in &solution.states {
        assert!((state[5] - 0.44).abs() < 1e-6, "{state:?}");
    }
}

#[test]
fn trot_gives_zero_swing_forces_inside_the_pyramid() {
    let config = clarabel().build().expect("valid");
    let scenario = Scenario::trot(10);
    let solution = solve(config.clone(), &scenario);
    assert_feasible(&config, &scenario, &solution, 1e-4);
    let fz0 = total(&solution.forces[0]).z;
    assert!((fz0 - MASS * G).abs() < 0.05 * MASS * G, "Σfz = {fz0}");
}

#[test]
fn sloped_terrain_and_tight_friction_respect_the_rotated_pyramid() {
    // 15° slope about the x axis, μ = 0.3 and f_max = 200 N: the pyramid is about the tilted
    // normal, and the weight along +z must be split into normal and tangential parts.
    let config = clarabel().mu(0.3).f_max(200.0).build().expect("valid");
    let mut scenario = Scenario::push(10);
    let (s, c) = 15f64.to_radians().sin_cos();
    scenario.normal = [[0.0, -s, c]; 4];
    scenario.yaw = 0.4;
    scenario.x0[2] = 0.4;
    for x in &mut scenario.x_ref {
        x[2] = 0.4;
    }
    let solution = solve(config.clone(), &scenario);
    assert_feasible(&config, &scenario, &solution, 1e-4);
    assert!(solution.active_constraints > 0);
}

#[test]
fn a_lowered_mu_holds_from_the_next_solve_on_for_both_backends() {
    // The friction estimate lowers μ on a running MPC: its next plan must lie inside the
    // narrower pyramid, with nothing cached from the wider one; a bad μ changes nothing.
    for backend in [MpcBackend::Clarabel, MpcBackend::Condensed] {
        let config = clarabel()
            .backend(backend)
            .f_max(200.0)
            .build()
            .expect("valid");
        let mut scenario = Scenario::push(10);
        let (s, c) = 15f64.to_radians().sin_cos();
        scenario.normal = [[0.0, -s, c]; 4];
        let mut mpc = ConvexMpc::new(config.clone()).expect("valid config");
        mpc.solve(&scenario.problem()).expect("solves");
        assert!(mpc.set_mu(f64::NAN).is_err() && mpc.set_mu(0.0).is_err());
        assert_eq!(mpc.config().mu(), config.mu());
        mpc.set_mu(0.3).expect("a valid mu");
        let solution = mpc.solve(&scenario.problem()).expect("solves").clone();
        let tight = clarabel()
            .backend(backend)
            .mu(0.3)
            .f_max(200.0)
            .build()
            .expect("valid");
        assert_feasible(&tight, &scenario, &solution, 1e-3);
        // The same plan as an MPC built with μ 0.3 from the start.
        let fresh = solve(tight, &scenario);
        for (a, b) in solution.forces.iter().zip(&fresh.forces) {
            for (fa, fb) in a.iter().zip(b) {
                let d = (Vector3::from(*fa) - Vector3::from(*fb)).norm();
                assert!(d < 1.0, "{backend:?}: {fa:?} against {fb:?}");
            }
        }
    }
}

#[test]
fn higher_reference_pushes_harder() {
    let mut scenario = Scenario::standing(10);
    for x in &mut scenario.x_ref {
        x[5] += 0.05;
    }
    let solution = solve(clarabel().build().expect("valid"), &scenario);
    let fz0 = total(&solution.forces[0]).z;
    assert!(fz0 > MASS * G * 1.01, "Σfz = {fz0}");
    // The predicted height rises towards the reference.
    assert!(
        solution.states[9][5] > 0.44 + 0.01,
        "{:?}",
        solution.states[9]
    );
}

/// Largest `‖f_t‖ − μ f·n` over the plan's stance forces [N] (positive: outside the cone).
fn cone_excess(mu: f64, scenario: &Scenario, solution: &MpcSolution) -> f64 {
    let mut worst = f64::NEG_INFINITY;
    for (forces, contact) in solution.forces.iter().zip(&scenario.contact) {
        for leg in (0..4).filter(|&leg| contact[leg]) {
            let f = Vector3::from(forces[leg]);
            let n = Vector3::from(scenario.normal[leg]).normalize();
            let f_n = f.dot(&n);
            worst = worst.max((f - n * f_n).norm() - mu * f_n);
        }
    }
    worst
}

#[test]
fn the_octagonal_pyramid_keeps_plans_inside_the_friction_cone() {
    // A hard sideways-and-forward demand on a slippery floor: the square pyramid's corners
    // (√2 μ) let the plan leave the cone; the inscribed octagon never does.
    let mut scenario = Scenario::push(10);
    scenario.x0[9] = -0.8;
    let mu = 0.3;
    let square = clarabel().mu(mu).build().expect("valid");
    let octagon = clarabel().mu(mu).friction_faces(8).build().expect("valid");
    assert_eq!(octagon.friction_faces(), 8);
    let plan_square = solve(square, &scenario);
    let plan_octagon = solve(octagon.clone(), &scenario);
    assert!(cone_excess(mu, &scenario, &plan_square) > 1.0);
    assert!(cone_excess(mu, &scenario, &plan_octagon) < 1e-3);
    assert_feasible(&octagon, &scenario, &plan_octagon, 1e-3);
    assert!(matches!(
        clarabel().friction_faces(6).build(),
        Err(Error::InvalidConfig {
            field: "friction_faces",
            ..
        })
    ));
}

#[test]
fn default_tolerance_plans_stay_close_to_tight_solves() {
    // Over a trot cycle of push-recovery problems (the benchmark's), the default tolerance's
    // plan is within 1 N of a tolerance-1e-10 solve at every step of the horizon.
    let tight = clarabel().tolerance(1e-10).build().expect("valid");
    for shift in 0..10 {
        let mut scenario = Scenario::push(10);
        scenario.contact.rotate_left(shift);
        let plan = solve(clarabel().build().expect("valid"), &scenario);
        let reference = solve(tight.clone(), &scenario);
        let diff = max_force_difference(&plan, &reference);
        assert!(diff < 1.0, "shift {shift}: max |Δf| = {diff} N");
    }
}

#[test]
fn push_recovery_solves_with_active_friction_and_moves_towards_the_reference() {
    let config = clarabel().build().expect("valid");
    let scenario = Scenario::push(10);
    let solution = solve(config.clone(), &scenario);
    assert_feasible(&config, &scenario, &solution, 1e-4);
    assert!(
        solution.active_constraints >= 2,
        "{} active",
        solution.active_constraints
    );
    // Those are friction faces: some stance force sits on the pyramid's edge (to 0.1 N).
    let on_pyramid = solution
        .forces
        .iter()
        .zip(&scenario.contact)
        .flat_map(|(forces, contact)| forces.iter().zip(contact))
        .filter(|(f, &stance)| {
            stance && (f[0].abs().max(f[1].abs()) - config.mu() * f[2]).abs() < 0.1
        })
        .count();
    assert!(on_pyramid >= 2, "{on_pyramid} forces on the pyramid");
    // Lateral braking (−y) at the first step, and the plan ends slower and less rolled.
    assert!(total(&solution.forces[0]).y < -10.0);
    let last = solution.states[9];
    assert!(last[10].abs() < 0.6 * scenario.x0[10], "vy {}", last[10]);
    assert!(last[0].abs() < scenario.x0[0], "roll {}", last[0]);
}

#[test]
fn predicted_states_follow_the_discrete_model() {
    // Re-simulate x_{k+1} = A_d x_k + Γ B_k f_k with the returned forces.
    let config = clarabel().build().expect("valid");
    let scenario = Scenario::push(10);
    let solution = solve(config.clone(), &scenario);
    let zoh = ZeroOrderHold::new(&state_matrix(scenario.yaw), config.dt());
    let inertia = Matrix3::from_fn(|i, j| INERTIA[i][j]);
    let inv = world_inertia(&inertia, scenario.yaw)
        .try_inverse()
        .expect("SPD inertia");
    let mut x = SMatrix::<f64, 13, 1>::from_column_slice(&scenario.x0);
    for k in 0..10 {
        let b = input_matrix(MASS, &inv, &scenario.r_foot[k], scenario.contact[k]);
        let u = SMatrix::<f64, 12, 1>::from_column_slice(solution.forces[k].as_flattened());
        x = zoh.a_d * x + zoh.input(&b) * u;
        let predicted = SMatrix::<f64, 13, 1>::from_column_slice(&solution.states[k]);
        let err = (x - predicted).amax();
        assert!(err < 1e-6, "step {k}: {err}");
    }
}

/// Largest force difference between two plans [N].
fn max_force_difference(a: &MpcSolution, b: &MpcSolution) -> f64 {
    a.forces
        .iter()
        .zip(&b.forces)
        .flat_map(|(a, b)| a.as_flattened().iter().zip(b.as_flattened()))
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
}

#[test]
fn solver_is_built_once_per_layout_and_matches_fresh_solves() {
    let mut scenarios = vec![
        Scenario::standing(10),
        Scenario::trot(10),
        Scenario::push(10),
    ];
    let mut shifted = Scenario::trot(10);
    shifted.contact.rotate_left(3);
    shifted.yaw = 0.3;
    shifted.x0[2] = 0.25;
    shifted.r_foot = vec![FEET.map(|f| [f[0] + 0.05, f[1], f[2]]); 10];
    scenarios.push(shifted);
    scenarios.push(Scenario::standing(10));

    let weight = MASS * G;
    // (config, allowed |Δf| [N]). The reused solver keeps the equilibration of the first
    // problem it saw, a fresh one equilibrates on its own, so they agree to the solver
    // tolerance; without equilibration the numbers clarabel sees are identical, and so are the
    // plans.
    let cases = [
        (clarabel().build().expect("valid"), 5e-4 * weight),
        (
            clarabel().tolerance(1e-9).build().expect("valid"),
            1e-6 * weight,
        ),
        (clarabel().equilibrate(false).build().expect("valid"), 0.0),
    ];
    for (config, allowed) in cases {
        let mut mpc = ConvexMpc::new(config.clone()).expect("valid");
        for (i, scenario) in scenarios.iter().enumerate() {
            let reused = mpc.solve(&scenario.problem()).expect("solves").clone();
            let fresh = solve(config.clone(), scenario);
            let diff = max_force_difference(&reused, &fresh);
            assert!(
                diff <= allowed,
                "tolerance {}, equilibrate {}, scenario {i}: max |Δf| = {diff} N",
                config.tolerance(),
                config.equilibrate()
            );
            assert_feasible(&config, scenario, &reused, 1e-4);
        }
        // One layout with four slots at every step (standing), one with two (the trots).
        assert_eq!(mpc.solver_builds(), 2);
        assert_eq!(mpc.solver_updates(), scenarios.len() as u64);
    }
}

/// A walk-like schedule, `phase` steps into a 14-step cycle in which each leg swings for two
/// steps (starting at steps 0, 3, 8 and 11): the stance-leg counts per step (3 or 4) repeat only
/// after 14 steps, so every phase needs a different layout.
fn walk(phase: usize) -> Scenario {
    let mut s = Scenario::standing(10);
    for (k, c) in s.contact.iter_mut().enumerate() {
        let t = (phase + k) % 14;
        for (leg, start) in [0, 3, 8, 11].into_iter().enumerate() {
            if (start..start + 2).contains(&t) {
                c[leg] = false;
            }
        }
    }
    s.x_ref.iter_mut().for_each(|x| x[9] = 0.3);
    s
}

#[test]
fn many_layouts_build_few_solvers_and_hosted_schedules_solve_exactly() {
    // Without equilibration, a schedule solved in a layout with spare (empty) slots sees the same
    // problem as in its own layout, so the plans agree to the solver tolerance.
    let config = clarabel()
        .equilibrate(false)
        .tolerance(1e-9)
        .build()
        .expect("valid");
    let mut mpc = ConvexMpc::new(config.clone()).expect("valid");
    let weight = MASS * G;
    for cycle in 0..5 {
        for phase in 0..14 {
            let scenario = walk(phase);
            let reused = mpc.solve(&scenario.problem()).expect("solves").clone();
            assert_feasible(&config, &scenario, &reused, 1e-6);
            if cycle == 4 {
                let fresh = solve(config.clone(), &scenario);
                let diff = max_force_difference(&reused, &fresh);
                assert!(diff < 1e-5 * weight, "phase {phase}: max |Δf| = {diff} N");
            }
        }
    }
    // 14 distinct layouts, but only eight packed ones are kept (each in use, so none is
    // replaced) and the all-legs layout hosts the rest.
    assert_eq!(mpc.solver_builds(), 9);

    // A trot is first hosted by a walk layout (it has spare slots); once the oldest has gone
    // unused for 100 solves, it is replaced by the trot's own layout, and only it.
    let trot = Scenario::trot(10);
    for i in 0..120 {
        let plan = mpc.solve(&trot.problem()).expect("solves").clone();
        assert_feasible(&config, &trot, &plan, 1e-6);
        if i < 80 {
            assert_eq!(mpc.solver_builds(), 9, "solve {i}");
        }
    }
    assert_eq!(mpc.solver_builds(), 10);
}

#[test]
fn the_force_bound_rows_are_added_only_when_a_plan_exceeds_it() {
    let scenario = Scenario::push(10);
    // 600 N is never reached here: one solve, one layout, no bound rows.
    let config = clarabel().build().expect("valid");
    let mut mpc = ConvexMpc::new(config.clone()).expect("valid");
    let free = mpc.solve(&scenario.problem()).expect("solves").clone();
    assert_eq!(mpc.solver_builds(), 1);
    assert!(free.forces.iter().flatten().all(|f| f[2] < config.f_max()));
    // At 200 N two stance legs cannot carry the weight (319 N), so the first plan exceeds the
    // bound and the bounded layout is solved: the plan respects it exactly.
    let tight = clarabel().f_max(200.0).build().expect("valid");
    let mut mpc = ConvexMpc::new(tight.clone()).expect("valid");
    let bounded = mpc.solve(&scenario.problem()).expect("solves").clone();
    assert_eq!(mpc.solver_builds(), 2);
    assert_feasible(&tight, &scenario, &bounded, 1e-3);
    let peak = bounded
        .forces
        .iter()
        .flatten()
        .map(|f| f[2])
        .fold(0.0, f64::max);
    assert!(peak > 199.0 && peak <= 200.0 + 1e-3, "peak f_z {peak} N");
    // The next solve of the same problem reuses both layouts.
    mpc.solve(&scenario.problem()).expect("solves");
    assert_eq!(mpc.solver_builds(), 2);
}

#[test]
fn set_weights_updates_the_hessian_in_place() {
    // Without equilibration a solver updated in place sees exactly the numbers a fresh one does.
    let base = clarabel().equilibrate(false);
    let scenario = Scenario::push(10);
    let mut mpc = ConvexMpc::new(base.clone().build().expect("valid")).expect("valid");
    let before = mpc.solve(&scenario.problem()).expect("solves").clone();
    let mut q = clarabel().build().expect("valid").q_weights();
    q[10] *= 20.0; // care much more about lateral velocity
    mpc.set_weights(q, 1e-6).expect("valid weights");
    let after = mpc.solve(&scenario.problem()).expect("solves").clone();
    // No rebuild for the new weights; the heavier lateral weight makes the plan hit f_max, so
    // the layout with the force-bound rows is built once as well.
    assert_eq!(mpc.solver_builds(), 2);
    assert!(after.forces.iter().flatten().all(|f| f[2] <= 600.0 + 1e-3));
    assert_eq!(mpc.config().q_weights(), q);
    let fresh = solve(base.q_weights(q).build().expect("valid"), &scenario);
    assert!(total(&after.forces[0]).y < total(&before.forces[0]).y - 1.0);
    assert_eq!(max_force_difference(&after, &fresh), 0.0);
    // A bad weight is refused and the old ones are kept.
    let mut bad = q;
    bad[0] = -1.0;
    assert!(matches!(
        mpc.set_weights(bad, 1e-6),
        Err(Error::InvalidConfig {
            field: "q_weights",
            ..
        })
    ));
    assert!(matches!(
        mpc.set_weights(q, 0.0),
        Err(Error::InvalidConfig {
            field: "r_weight",
            ..
        })
    ));
    assert_eq!(mpc.config().q_weights(), q);
}

#[test]
fn plan_is_invariant_to_yaw_and_world_position() {
    // Tight tolerance: the two solves are equilibrated differently, so they agree only to it.
    let config = clarabel().tolerance(1e-9).build().expect("valid");
    let base = Scenario::push(10);
    let reference = solve(config.clone(), &base);

    // The same situation, turned by 1 rad and moved 1 km away.
    let yaw = 1.0;
    let rz = rotation_z(yaw);
    let rotate = |v: [f64; 3]| -> [f64; 3] { (rz * Vector3::from(v)).into() };
    let mut turned = base.clone();
    let transform = |x: &mut [f64; 13]| {
        x[2] += yaw;
        let p = rotate([x[3], x[4], x[5]]);
        x[3..6].copy_from_slice(&[p[0] + 1000.0, p[1] - 500.0, p[2]]);
        let w = rotate([x[6], x[7], x[8]]);
        x[6..9].copy_from_slice(&w);
        let v = rotate([x[9], x[10], x[11]]);
        x[9..12].copy_from_slice(&v);
    };
    // Roll and pitch are about the body axes, so they are unchanged by a yaw turn.
    transform(&mut turned.x0);
    turned.x_ref.iter_mut().for_each(transform);
    turned.r_foot = vec![FEET.map(rotate); 10];
    turned.yaw = yaw;
    let solution = solve(config, &turned);
    for (a, b) in solution.forces.iter().zip(&reference.forces) {
        for leg in 0..4 {
            let expected = rotate(b[leg]);
            for c in 0..3 {
                assert!(
                    (a[leg][c] - expected[c]).abs() < 1e-3,
                    "{:?} vs {expected:?}",
                    a[leg]
                );
            }
        }
    }
}

#[test]
fn bad_inputs_are_typed_errors() {
    let mut mpc = ConvexMpc::new(clarabel().build().expect("valid")).expect("valid");
    let good = Scenario::standing(10);

    let mut short = good.clone();
    short.x_ref.pop();
    assert_eq!(
        mpc.solve(&short.problem()).err(),
        Some(Error::Shape {
            name: "x_ref",
            expected: 10,
            got: 9
        })
    );
    let mut long = good.clone();
    long.contact.push([true; 4]);
    assert!(matches!(
        mpc.solve(&long.problem()),
        Err(Error::Shape {
            name: "contact",
            got: 11,
            ..
        })
    ));
    let mut feet = good.clone();
    feet.r_foot.clear();
    assert!(matches!(
        mpc.solve(&feet.problem()),
        Err(Error::Shape { name: "r_foot", .. })
    ));

    let mut nan = good.clone();
    nan.x0[7] = f64::NAN;
    assert!(matches!(
        mpc.solve(&nan.problem()),
        Err(Error::NonFinite {
            name: "x0",
            index: 7,
            ..
        })
    ));
    let mut inf = good.clone();
    inf.r_foot[3][2][1] = f64::INFINITY;
    assert!(matches!(
        mpc.solve(&inf.problem()),
        Err(Error::NonFinite {
            name: "r_foot",
            index: 43,
            ..
        })
    ));

    let mut zero_normal = good.clone();
    zero_normal.normal[2] = [0.0; 3];
    assert!(matches!(
        mpc.solve(&zero_normal.problem()),
        Err(Error::InvalidConfig {
            field: "normal",
            ..
        })
    ));
    let base = good.problem();
    let massless = MpcProblem { mass: 0.0, ..base };
    assert!(matches!(
        mpc.solve(&massless),
        Err(Error::InvalidConfig { field: "mass", .. })
    ));
    let singular = MpcProblem {
        inertia_body: [[0.46, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 2.68]],
        ..base
    };
    assert!(matches!(
        mpc.solve(&singular),
        Err(Error::InvalidConfig {
            field: "inertia_body",
            ..
        })
    ));
    // None of the refused problems built a solver; a good one still solves.
    assert_eq!(mpc.solver_builds(), 0);
    assert!(mpc.solve(&good.problem()).is_ok());

    // One iteration cannot converge: a typed error carrying the status, never zero forces.
    let config = clarabel().max_iter(1).build().expect("valid");
    let mut starved = ConvexMpc::new(config).expect("valid");
    match starved.solve(&Scenario::push(10).problem()) {
        Err(Error::MpcNotSolved { status, iterations }) => {
            assert_eq!(status, "MaxIterations");
            assert_eq!(iterations, 1);
        }
        other => panic!("expected MpcNotSolved, got {other:?}"),
    }
}

#[test]
fn config_is_validated_field_by_field() {
    let field = |r: quadgait::Result<MpcConfig>| match r {
        Err(Error::InvalidConfig { field, reason }) => {
            assert!(reason.contains("must be in"), "{reason}");
            field
        }
        other => panic!("expected InvalidConfig, got {other:?}"),
    };
    assert_eq!(field(clarabel().mu(-0.1).build()), "mu");
    assert_eq!(field(clarabel().mu(f64::NAN).build()), "mu");
    assert_eq!(field(clarabel().horizon(0).build()), "horizon");
    assert_eq!(field(clarabel().dt(0.0).build()), "dt");
    assert_eq!(field(clarabel().f_max(-1.0).build()), "f_max");
    assert_eq!(field(clarabel().r_weight(0.0).build()), "r_weight");
    assert_eq!(field(clarabel().du_weight(-1.0).build()), "du_weight");
    assert_eq!(field(clarabel().max_iter(0).build()), "max_iter");
    assert_eq!(field(clarabel().tolerance(1.0).build()), "tolerance");
    assert_eq!(field(clarabel().force_scale(0.0).build()), "force_scale");
    let mut q = [1.0; 12];
    q[4] = f64::INFINITY;
    assert_eq!(field(clarabel().q_weights(q).build()), "q_weights");
    let reason = match clarabel().mu(-0.1).build() {
        Err(e) => e.to_string(),
        Ok(_) => String::new(),
    };
    assert_eq!(
        reason,
        "invalid configuration: mu must be in (0, 5], got -0.1"
    );
    assert_eq!(clarabel().build(), Ok(clarabel().build().expect("valid")));
}

#[test]
fn force_rate_weight_smooths_stance_forces() {
    let scenario = Scenario::push(10);
    let rough = solve(clarabel().build().expect("valid"), &scenario);
    let config = clarabel().du_weight(1e-4).build().expect("valid");
    let smooth = solve(config.clone(), &scenario);
    assert_feasible(&config, &scenario, &smooth, 1e-4);
    // Σ ‖f_i,k − f_i,k−1‖ over legs in stance at both steps.
    let rate = |s: &MpcSolution| -> f64 {
        let mut sum = 0.0;
        for k in 1..10 {
            for leg in 0..4 {
                if scenario.contact[k][leg] && scenario.contact[k - 1][leg] {
                    sum += (Vector3::from(s.forces[k][leg]) - Vector3::from(s.forces[k - 1][leg]))
                        .norm();
                }
            }
        }
        sum
    };
    assert!(
        rate(&smooth) < 0.5 * rate(&rough),
        "{} vs {}",
        rate(&smooth),
        rate(&rough)
    );
}

#[test]
fn static_distribution_shares_weight_among_stance_legs() {
    let f = static_force_distribution(MASS, [true; 4], FLAT);
    assert!(f.iter().all(|f| (f[2] - MASS * G / 4.0).abs() < 1e-12));
    let f = static_force_distribution(MASS, [false, true, true, false], FLAT);
    assert_eq!(f[0], [0.0; 3]);
    assert!((f[1][2] - MASS * G / 2.0).abs() < 1e-12);
    assert_eq!(
        static_force_distribution(MASS, [false; 4], FLAT),
        [[0.0; 3]; 4]
    );
    // A foot under an overhang cannot carry weight.
    let mut normal = FLAT;
    normal[0] = [0.0, 0.0, -1.0];
    let f = static_force_distribution(MASS, [true, true, false, false], normal);
    assert_eq!(f[0], [0.0; 3]);
    assert!((f[1][2] - MASS * G).abs() < 1e-12);
}

#[test]
fn controller_is_send() {
    fn assert_send<T: Send>() {}
    assert_send::<ConvexMpc>();
}
