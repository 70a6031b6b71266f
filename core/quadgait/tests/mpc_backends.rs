//! The condensed MPC backend against the clarabel reference: the same plans on synthetic and
//! recorded closed-loop QPs, plans inside the friction pyramid and force bound, typed errors
//! for bad data, and the fallback to clarabel.

use nalgebra::Vector3;
use quadgait::mpc::record::{decode_file, MpcRecord};
use quadgait::mpc::{ConvexMpc, MpcBackend, MpcConfig, MpcConfigBuilder, MpcSolution};
use quadgait::Error;

const MASS: f64 = 32.5;
const G: f64 = 9.81;
const INERTIA: [[f64; 3]; 3] = [[0.46, 0.01, 0.0], [0.01, 2.57, 0.0], [0.0, 0.0, 2.68]];
const FEET: [[f64; 3]; 4] = [
    [0.3, 0.166, -0.44],
    [0.3, -0.166, -0.44],
    [-0.3, 0.166, -0.44],
    [-0.3, -0.166, -0.44],
];
/// Force agreement with the reference: 0.5 N per component, or 1e-3 of it.
const FORCE_TOL_N: f64 = 0.5;
const FORCE_TOL_REL: f64 = 1e-3;
/// How far outside a friction face or the force bound a plan may lie [N].
const BOUND_TOL_N: f64 = 1e-6;
/// The reference solver's tolerance.
const REFERENCE_TOL: f64 = 1e-8;

fn record(horizon: usize, contact: impl Fn(usize) -> [bool; 4]) -> MpcRecord {
    let mut x0 = [0.0; 13];
    x0[5] = 0.44;
    x0[12] = -G;
    MpcRecord {
        dt: 1.0 / 30.0,
        mu: 0.6,
        friction_faces: 4,
        x0,
        x_ref: vec![x0; horizon],
        contact: (0..horizon).map(contact).collect(),
        r_foot: vec![FEET; horizon],
        normal: [[0.0, 0.0, 1.0]; 4],
        mass: MASS,
        inertia_body: INERTIA,
        yaw: 0.0,
    }
}

fn trot(k: usize) -> [bool; 4] {
    if k % 10 < 5 {
        [true, false, false, true]
    } else {
        [false, true, true, false]
    }
}

/// Synthetic QPs that exercise every part of the formulation: standing, trot, push, walk
/// layouts, slopes with tight friction, 8 faces, an active force bound, the Δu cost, a yawed
/// and moving robot, an airborne step, and N = 16.
fn synthetic() -> Vec<(String, MpcRecord, MpcConfigBuilder)> {
    let mut out = Vec::new();
    let base = |r: &MpcRecord| r.config();
    let stand = record(10, |_| [true; 4]);
    out.push(("stand".into(), stand.clone(), base(&stand)));
    for phase in [0, 3, 7] {
        let r = record(10, |k| trot(k + phase));
        out.push((format!("trot phase {phase}"), r.clone(), base(&r)));
        let mut push = r.clone();
        push.x0[0] = 0.2;
        push.x0[6] = 1.0;
        push.x0[10] = 1.0;
        out.push((format!("push phase {phase}"), push.clone(), base(&push)));
    }
    let walk = record(10, |k| {
        let mut c = [true; 4];
        c[k % 4] = k % 2 == 1;
        c
    });
    out.push(("walk".into(), walk.clone(), base(&walk)));
    let mut slope = record(10, |k| trot(k + 2));
    let n = Vector3::new(-0.5, 0.1, 1.0).normalize();
    slope.normal = [[n.x, n.y, n.z]; 4];
    slope.mu = 0.35;
    slope.x0[9] = 0.6;
    out.push(("slope, μ 0.35".into(), slope.clone(), base(&slope)));
    let mut octagon = slope.clone();
    octagon.friction_faces = 8;
    out.push(("slope, 8 faces".into(), octagon.clone(), base(&octagon)));
    let mut heavy = record(10, |k| trot(k + 4));
    heavy.x0[11] = -1.5; // falling: the plan must brake hard
    out.push((
        "force bound active".into(),
        heavy.clone(),
        base(&heavy).f_max(200.0),
    ));
    let smooth = record(10, |k| trot(k + 1));
    out.push((
        "Δu cost".into(),
        smooth.clone(),
        base(&smooth).du_weight(1e-4),
    ));
    let mut yawed = record(10, |k| trot(k + 5));
    yawed.yaw = 2.5;
    yawed.x0[2] = 2.5;
    yawed.x0[3] = 10.0;
    yawed.x0[4] = -3.0;
    yawed.x0[8] = 0.5;
    for (k, x) in yawed.x_ref.iter_mut().enumerate() {
        x[2] = 2.5 + 0.5 * (k + 1) as f64 / 30.0;
        x[3] = 10.0;
        x[4] = -3.0;
    }
    out.push(("yawed, turning".into(), yawed.clone(), base(&yawed)));
    let flight = record(10, |k| if k < 2 { [false; 4] } else { [true; 4] });
    out.push(("landing after flight".into(), flight.clone(), base(&flight)));
    let long = record(16, |k| trot(k + 3));
    let mut long_push = long.clone();
    long_push.x0[0] = -0.15;
    long_push.x0[10] = -0.8;
    out.push(("N = 16 push".into(), long_push.clone(), base(&long_push)));
    out
}

/// The largest force error [N] of `fast` against `reference` beyond the tolerance's relative
/// part, and whether every component is within tolerance.
fn force_error(reference: &MpcSolution, fast: &MpcSolution) -> (f64, bool) {
    let mut worst = 0.0f64;
    let mut ok = true;
    for (a, b) in reference.forces.iter().zip(&fast.forces) {
        for (fa, fb) in a.as_flattened().iter().zip(b.as_flattened()) {
            let e = (fa - fb).abs();
            worst = worst.max(e);
            ok &= e <= FORCE_TOL_N.max(FORCE_TOL_REL * fa.abs());
        }
    }
    (worst, ok)
}

/// The largest violation [N] of a friction face or the force bound by `solution`, and the
/// largest swing-leg force (both must be ~0).
fn bound_violation(record: &MpcRecord, config: &MpcConfig, solution: &MpcSolution) -> f64 {
    let heading = Vector3::new(record.yaw.cos(), record.yaw.sin(), 0.0);
    let side = Vector3::new(-record.yaw.sin(), record.yaw.cos(), 0.0);
    let faces = config.friction_faces();
    let mut worst = 0.0f64;
    for (k, forces) in solution.forces.iter().enumerate() {
        for (leg, force) in forces.iter().enumerate() {
            let f = Vector3::from(*force);
            if !record.contact[k][leg] {
                worst = worst.max(f.amax());
                continue;
            }
            let n = Vector3::from(record.normal[leg]).normalize();
            let along = heading - n * n.dot(&heading);
            let t1 = if along.norm() > 1e-3 {
                along.normalize()
            } else {
                (side - n * n.dot(&side)).normalize()
            };
            let t2 = n.cross(&t1);
            let step = std::f64::consts::TAU / faces as f64;
            let mu = if faces == 4 {
                config.mu()
            } else {
                config.mu() * (0.5 * step).cos()
            };
            let fn_ = f.dot(&n);
            for j in 0..faces {
                let (s, c) = (step * j as f64).sin_cos();
                let ft = f.dot(&(t1 * c + t2 * s));
                worst = worst.max(ft - mu * fn_);
            }
            worst = worst.max(fn_ - config.f_max()).max(-fn_);
        }
    }
    worst
}

/// Replays `records` through both backends; returns (max force error [N], max bound violation
/// [N], fallbacks, failures: descriptions of QPs outside tolerance).
fn replay<'a>(
    records: impl IntoIterator<Item = (String, &'a MpcRecord, MpcConfigBuilder)>,
) -> (f64, f64, u64, Vec<String>, usize) {
    let (mut max_err, mut max_violation, mut fallbacks) = (0.0f64, 0.0f64, 0u64);
    let mut failures = Vec::new();
    let mut count = 0;
    for (name, record, builder) in records {
        count += 1;
        let reference_config = builder
            .clone()
            .tolerance(REFERENCE_TOL)
            .build()
            .expect("valid");
        let fast_config = builder
            .backend(MpcBackend::Condensed)
            .build()
            .expect("valid");
        let problem = record.problem();
        let reference = ConvexMpc::new(reference_config)
            .expect("valid")
            .solve(&problem)
            .cloned();
        let mut fast_mpc = ConvexMpc::new(fast_config.clone()).expect("valid");
        let fast = fast_mpc.solve(&problem).cloned();
        let (reference, fast) = match (reference, fast) {
            (Ok(r), Ok(f)) => (r, f),
            (r, f) => {
                failures.push(format!(
                    "{name}: reference {:?}, fast {:?}",
                    r.err(),
                    f.err()
                ));
                continue;
            }
        };
        fallbacks += fast_mpc.backend_fallbacks();
        ITERATIONS.with(|c| {
            let (sum, max) = c.get();
            c.set((sum + u64::from(fast.iterations), max.max(fast.iterations)));
        });
        let (err, ok) = force_error(&reference, &fast);
        max_err = max_err.max(err);
        let violation = bound_violation(record, &fast_config, &fast);
        max_violation = max_violation.max(violation);
        if !ok || violation > BOUND_TOL_N {
            failures.push(format!(
                "{name}: force error {err:.3e} N, bound violation {violation:.3e} N"
            ));
        }
    }
    (max_err, max_violation, fallbacks, failures, count)
}

#[test]
fn condensed_matches_clarabel_on_synthetic_qps() {
    let cases = synthetic();
    let (max_err, max_violation, fallbacks, failures, count) = replay(
        cases
            .iter()
            .map(|(name, record, builder)| (name.clone(), record, builder.clone())),
    );
    assert_eq!(count, cases.len());
    assert!(failures.is_empty(), "{failures:#?}");
    assert_eq!(fallbacks, 0, "the condensed backend converged on every QP");
    assert!(max_err <= FORCE_TOL_N && max_violation <= BOUND_TOL_N);
}

#[test]
fn condensed_plan_reports_its_backend_and_matches_the_predicted_states() {
    let mut r = record(10, |k| trot(k + 3));
    r.x0[10] = 0.7;
    let config = r
        .config()
        .backend(MpcBackend::Condensed)
        .build()
        .expect("valid");
    assert_eq!(MpcConfig::default().backend(), MpcBackend::Condensed);
    let mut fast = ConvexMpc::new(config).expect("valid");
    let fast_plan = fast.solve(&r.problem()).expect("solves").clone();
    assert_eq!(fast_plan.backend, MpcBackend::Condensed);
    assert!(fast_plan.iterations > 0);
    let reference_config = r
        .config()
        .backend(MpcBackend::Clarabel)
        .tolerance(REFERENCE_TOL)
        .build()
        .expect("valid");
    let reference = ConvexMpc::new(reference_config)
        .expect("valid")
        .solve(&r.problem())
        .expect("solves")
        .clone();
    assert_eq!(reference.backend, MpcBackend::Clarabel);
    for (a, b) in reference.states.iter().zip(&fast_plan.states) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-3, "{x} vs {y}");
        }
    }
    assert!((reference.cost - fast_plan.cost).abs() <= 1e-4 * reference.cost.abs().max(1.0));
    // Solved again in place: warm-started from the first plan, the same plan to tolerance;
    // cold-started, bit for bit.
    let again = fast.solve(&r.problem()).expect("solves").clone();
    let (err, ok) = force_error(&fast_plan, &again);
    assert!(ok && err < 0.1, "{err}");
    let cold = r
        .config()
        .backend(MpcBackend::Condensed)
        .condensed_warm_start(false)
        .build()
        .expect("valid");
    let mut cold = ConvexMpc::new(cold).expect("valid");
    let first = cold.solve(&r.problem()).expect("solves").clone();
    let second = cold.solve(&r.problem()).expect("solves").clone();
    assert_eq!(first.forces, second.forces);
}

#[test]
fn nan_data_is_a_typed_error_without_a_plan() {
    let r = record(10, trot);
    let config = r
        .config()
        .backend(MpcBackend::Condensed)
        .build()
        .expect("valid");
    let mut mpc = ConvexMpc::new(config).expect("valid");
    let mut bad = r.clone();
    bad.x0[9] = f64::NAN;
    assert!(matches!(
        mpc.solve(&bad.problem()),
        Err(Error::NonFinite {
            name: "x0",
            index: 9,
            ..
        })
    ));
    let mut bad = r.clone();
    bad.r_foot[4][1][2] = f64::INFINITY;
    assert!(matches!(
        mpc.solve(&bad.problem()),
        Err(Error::NonFinite { name: "r_foot", .. })
    ));
    let mut bad = r.clone();
    bad.normal[2] = [0.0, f64::NAN, 1.0];
    assert!(matches!(
        mpc.solve(&bad.problem()),
        Err(Error::NonFinite { name: "normal", .. })
    ));
    // Ill-posed rather than NaN: a zero normal, a non-positive-definite inertia.
    let mut bad = r.clone();
    bad.normal[0] = [0.0; 3];
    assert!(matches!(
        mpc.solve(&bad.problem()),
        Err(Error::InvalidConfig {
            field: "normal",
            ..
        })
    ));
    let mut bad = r.clone();
    bad.inertia_body[1][1] = -1.0;
    assert!(matches!(
        mpc.solve(&bad.problem()),
        Err(Error::InvalidConfig {
            field: "inertia_body",
            ..
        })
    ));
    // None of these fell back, and a good problem still solves afterwards.
    assert_eq!(mpc.backend_fallbacks(), 0);
    assert!(mpc.solve(&r.problem()).is_ok());
}

#[test]
fn a_condensed_solve_that_does_not_converge_falls_back_to_clarabel() {
    let mut r = record(10, |k| trot(k + 1));
    r.x0[10] = 1.0;
    let config = r
        .config()
        .backend(MpcBackend::Condensed)
        .condensed_max_iter(1)
        .build()
        .expect("valid");
    let mut mpc = ConvexMpc::new(config).expect("valid");
    let plan = mpc.solve(&r.problem()).expect("clarabel answers").clone();
    assert_eq!(plan.backend, MpcBackend::Clarabel);
    assert_eq!(mpc.backend_fallbacks(), 1);
    let clarabel = ConvexMpc::new(
        r.config()
            .backend(MpcBackend::Clarabel)
            .build()
            .expect("valid"),
    )
    .expect("valid")
    .solve(&r.problem())
    .expect("solves")
    .clone();
    assert_eq!(plan.forces, clarabel.forces);
    mpc.solve(&r.problem()).expect("clarabel answers");
    assert_eq!(mpc.backend_fallbacks(), 2);
}

#[test]
fn backend_names_parse_and_bad_settings_are_refused() {
    for backend in MpcBackend::ALL {
        assert_eq!(backend.name().parse::<MpcBackend>(), Ok(backend));
        assert_eq!(backend.to_string(), backend.name());
    }
    assert_eq!("Condensed".parse::<MpcBackend>(), Ok(MpcBackend::Condensed));
    assert!(matches!(
        "qpoases".parse::<MpcBackend>(),
        Err(Error::InvalidConfig {
            field: "mpc_backend",
            ..
        })
    ));
    let field = |r: quadgait::Result<MpcConfig>| match r {
        Err(Error::InvalidConfig { field, .. }) => field,
        other => panic!("expected InvalidConfig, got {other:?}"),
    };
    assert_eq!(
        field(MpcConfig::builder().condensed_max_iter(0).build()),
        "condensed_max_iter"
    );
    assert_eq!(
        field(MpcConfig::builder().condensed_tolerance(f64::NAN).build()),
        "condensed_tolerance"
    );
    assert_eq!(
        field(MpcConfig::builder().condensed_tolerance(0.1).build()),
        "condensed_tolerance"
    );
}

/// The checked-in sample of recorded closed-loop QPs (`app/record_mpc_qps.py --sample`).
const SAMPLE: &[u8] = include_bytes!("data/recorded_qps_sample.bin");

thread_local! {
    /// Sum and largest count of the condensed backend's iterations in this thread's replays.
    static ITERATIONS: std::cell::Cell<(u64, u32)> = const { std::cell::Cell::new((0, 0)) };
}

fn check_recorded(records: &[MpcRecord], what: &str) {
    ITERATIONS.with(|c| c.set((0, 0)));
    let (max_err, max_violation, fallbacks, failures, count) = replay(
        records
            .iter()
            .enumerate()
            .map(|(i, r)| (format!("{what} #{i}"), r, r.config())),
    );
    let (sum, max) = ITERATIONS.with(std::cell::Cell::get);
    eprintln!(
        "{what}: {count} QPs, max force error {max_err:.3e} N, max bound violation \
         {max_violation:.3e} N, fallbacks {fallbacks}, outside tolerance {}; condensed \
         iterations mean {:.2}, max {max} (cold starts)",
        failures.len(),
        sum as f64 / count.max(1) as f64
    );
    assert!(failures.is_empty(), "{failures:#?}");
}

/// Every `SAMPLE_STRIDE`-th record of the sample runs in the default (unoptimised) test run;
/// the ignored tests replay the whole sample and the whole set.
const SAMPLE_STRIDE: usize = 5;

#[test]
fn recorded_qps_sample_matches_clarabel() {
    let records = decode_file(SAMPLE).expect("the sample decodes");
    assert!(records.len() >= 500, "{} records", records.len());
    let some: Vec<MpcRecord> = records.into_iter().step_by(SAMPLE_STRIDE).collect();
    check_recorded(&some, "recorded sample");
}

#[test]
#[ignore = "slow in a debug build; run with --release -- --ignored"]
fn recorded_qps_whole_sample_matches_clarabel() {
    let records = decode_file(SAMPLE).expect("the sample decodes");
    check_recorded(&records, "whole recorded sample");
}

/// The whole recorded set (≥ 10 000 QPs): `python app/record_mpc_qps.py --out FILE`, then
/// `QUADGAIT_RECORDED_QPS=FILE cargo test --release -p quadgait --test mpc_backends -- --ignored`.
#[test]
#[ignore = "slow: needs the recorded set from app/record_mpc_qps.py"]
fn recorded_qps_full_set_matches_clarabel() {
    let path = std::env::var("QUADGAIT_RECORDED_QPS")
        .expect("QUADGAIT_RECORDED_QPS names the file written by app/record_mpc_qps.py");
    let bytes = std::fs::read(&path).expect("the recorded set is readable");
    let records = decode_file(&bytes).expect("the recorded set decodes");
    assert!(records.len() >= 10_000, "{} records", records.len());
    check_recorded(&records, "recorded set");
}
