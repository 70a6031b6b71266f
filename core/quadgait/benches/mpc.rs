//! One convex-MPC cycle (checks, discretisation, QP assembly, in-place update and solve) on
//! Spot-sized problems: a nominal trot and a push recovery, at N = 10 and N = 16, with each
//! backend (clarabel, the reference, and the condensed interior point) on the same QPs in the
//! same run.
//!
//! Run: `cargo bench -p quadgait --bench mpc -- --warm-up-time 1 --measurement-time 3`.
//! Besides criterion's estimates, each case prints (to stderr) the per-cycle wall-time
//! percentiles over 2000 cycles, the iterations and the active constraints (and, for the
//! condensed backend, its fallbacks to clarabel), and a settings sweep compares the choices the
//! MPC's defaults were picked from.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use quadgait::mpc::{ConvexMpc, MpcBackend, MpcConfig, MpcProblem};

const MASS: f64 = 32.5;
const INERTIA: [[f64; 3]; 3] = [[0.46, 0.0, 0.0], [0.0, 2.57, 0.0], [0.0, 0.0, 2.68]];
const FEET: [[f64; 3]; 4] = [
    [0.3, 0.166, -0.44],
    [0.3, -0.166, -0.44],
    [-0.3, 0.166, -0.44],
    [-0.3, -0.166, -0.44],
];
/// Trot period in MPC steps (0.33 s at dt = 1/30 s); each diagonal pair stands for half.
const PERIOD: usize = 10;

/// One cycle's data, owned.
struct Case {
    x0: [f64; 13],
    x_ref: Vec<[f64; 13]>,
    contact: Vec<[bool; 4]>,
    r_foot: Vec<[[f64; 3]; 4]>,
}

impl Case {
    fn problem(&self) -> MpcProblem<'_> {
        MpcProblem {
            x0: self.x0,
            x_ref: &self.x_ref,
            contact: &self.contact,
            r_foot: &self.r_foot,
            normal: [[0.0, 0.0, 1.0]; 4],
            mass: MASS,
            inertia_body: INERTIA,
            yaw: self.x0[2],
        }
    }
}

/// A trot at 0.5 m/s forward starting at gait phase `phase` (in steps); `push` adds a 1 m/s
/// sideways velocity, 0.2 rad roll and 1 rad/s roll rate to the current state.
fn trot_case(horizon: usize, phase: usize, push: bool) -> Case {
    let dt = 1.0 / 30.0;
    let speed = 0.5;
    let mut x0 = [0.0; 13];
    x0[5] = 0.44;
    x0[9] = speed;
    x0[12] = -9.81;
    let x_ref = (1..=horizon)
        .map(|k| {
            let mut x = x0;
            x[3] = speed * dt * k as f64;
            x
        })
        .collect();
    if push {
        x0[0] = 0.2;
        x0[6] = 1.0;
        x0[10] = 1.0;
    }
    let contact = (0..horizon)
        .map(|k| {
            if (phase + k) % PERIOD < PERIOD / 2 {
                [true, false, false, true]
            } else {
                [false, true, true, false]
            }
        })
        .collect();
    // Stance feet stay where they are in the world, so they move backwards relative to the CoM.
    let r_foot = (0..horizon)
        .map(|k| FEET.map(|f| [f[0] - speed * dt * k as f64, f[1], f[2]]))
        .collect();
    Case {
        x0,
        x_ref,
        contact,
        r_foot,
    }
}

/// The gait phases a controller cycles through.
fn cases(horizon: usize, push: bool) -> Vec<Case> {
    (0..PERIOD)
        .map(|phase| trot_case(horizon, phase, push))
        .collect()
}

/// Per-cycle wall-time percentiles [µs], mean iterations and active constraints over `cycles`.
fn profile(config: &MpcConfig, cases: &[Case], cycles: usize) -> Option<String> {
    let mut mpc = ConvexMpc::new(config.clone()).ok()?;
    mpc.solve(&cases[0].problem()).ok()?;
    let mut times = Vec::with_capacity(cycles);
    let (mut iterations, mut active, mut max_iter) = (0u64, 0u64, 0u32);
    for i in 0..cycles {
        let solution = mpc.solve(&cases[i % cases.len()].problem()).ok()?;
        times.push(solution.solve_time_s * 1e6);
        iterations += u64::from(solution.iterations);
        active += u64::from(solution.active_constraints);
        max_iter = max_iter.max(solution.iterations);
    }
    times.sort_by(f64::total_cmp);
    let pct = |p: f64| times[((times.len() - 1) as f64 * p).round() as usize];
    Some(format!(
        "p50 {:.0} µs, p95 {:.0} µs, max {:.0} µs; iterations mean {:.1} max {max_iter}; \
         active constraints mean {:.1}; solver builds {}; backend fallbacks {}",
        pct(0.5),
        pct(0.95),
        pct(1.0),
        iterations as f64 / cycles as f64,
        active as f64 / cycles as f64,
        mpc.solver_builds(),
        mpc.backend_fallbacks(),
    ))
}

fn bench_cycle(c: &mut Criterion) {
    let mut group = c.benchmark_group("mpc_cycle");
    for horizon in [10, 16] {
        for (name, push) in [("nominal_trot", false), ("push_recovery", true)] {
            let cases = cases(horizon, push);
            for backend in MpcBackend::ALL {
                let Ok(config) = MpcConfig::builder()
                    .horizon(horizon)
                    .backend(backend)
                    .build()
                else {
                    continue;
                };
                if let Some(summary) = profile(&config, &cases, 2000) {
                    eprintln!("N={horizon} {name} {backend}: {summary}");
                }
                let Ok(mut mpc) = ConvexMpc::new(config) else {
                    continue;
                };
                let mut i = 0;
                group.bench_function(format!("N{horizon}/{name}/{backend}"), |b| {
                    b.iter(|| {
                        i += 1;
                        let problem = cases[i % cases.len()].problem();
                        mpc.solve(black_box(&problem)).map(|s| s.iterations).ok()
                    });
                });
            }
        }
    }
    group.finish();
}

/// The choices behind the defaults, on the push-recovery cycle at N = 10.
fn bench_settings(c: &mut Criterion) {
    let cases = cases(10, true);
    let base = MpcConfig::builder().horizon(10);
    let variants = [
        ("default", base.clone()),
        ("no_equilibration", base.clone().equilibrate(false)),
        ("tolerance_1e-8", base.clone().tolerance(1e-8)),
        ("tolerance_1e-6", base.clone().tolerance(1e-6)),
        ("tolerance_1e-4", base.clone().tolerance(1e-4)),
        ("force_scale_1N", base.clone().force_scale(1.0)),
        ("friction_faces_8", base.clone().friction_faces(8)),
        ("condensed", base.clone().backend(MpcBackend::Condensed)),
        (
            "condensed_cold_start",
            base.clone()
                .backend(MpcBackend::Condensed)
                .condensed_warm_start(false),
        ),
        (
            "condensed_tolerance_1e-9",
            base.clone()
                .backend(MpcBackend::Condensed)
                .condensed_tolerance(1e-9),
        ),
        (
            "condensed_friction_faces_8",
            base.clone()
                .backend(MpcBackend::Condensed)
                .friction_faces(8),
        ),
    ];
    let mut group = c.benchmark_group("mpc_settings");
    for (name, builder) in variants {
        let Ok(config) = builder.build() else {
            continue;
        };
        if let Some(summary) = profile(&config, &cases, 1000) {
            eprintln!("settings {name}: {summary}");
        }
        let Ok(mut mpc) = ConvexMpc::new(config) else {
            continue;
        };
        let mut i = 0;
        group.bench_function(name, |b| {
            b.iter(|| {
                i += 1;
                let problem = cases[i % cases.len()].problem();
                mpc.solve(black_box(&problem)).map(|s| s.iterations).ok()
            });
        });
    }
    // Without in-place updates: a new solver (and QP layout) every cycle.
    let mut i = 0;
    group.bench_function("rebuild_every_cycle", |b| {
        b.iter(|| {
            i += 1;
            let problem = cases[i % cases.len()].problem();
            let mut mpc = ConvexMpc::new(MpcConfig::default()).ok()?;
            mpc.solve(black_box(&problem)).map(|s| s.iterations).ok()
        });
    });
    group.finish();
}

criterion_group!(benches, bench_cycle, bench_settings);
criterion_main!(benches);
