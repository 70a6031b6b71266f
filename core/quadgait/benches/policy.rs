//! One gait decision in the Rust runtime: the selector observation built from a controller and
//! a measured state (`ObservationBuilder::observe_controller`: trigonometry, the progress
//! history, 11 terrain-map lookups) and the shipped policy's actor on it
//! (`MlpPolicy::decide_index`: normalisation, 32 → 64 → 64 → 2 with tanh), at batch 1.
//!
//! Run: `cargo bench -p quadgait --bench policy -- --warm-up-time 1 --measurement-time 3`.
//! Needs `policies/mixed-ppo/mixed-ppo.safetensors` (committed; `python -m training.export`
//! writes it).

use std::hint::black_box;
use std::path::PathBuf;

use criterion::{criterion_group, criterion_main, Criterion};
use quadgait::control::{Controller, ControllerConfig};
use quadgait::gait::Gait;
use quadgait::inertia::{LinkInertial, MassProperties};
use quadgait::observation::{
    default_strip_m, BaseMeasurement, ObservationBuilder, ObservationLayout,
};
use quadgait::policy::MlpPolicy;
use quadgait::terrain::TerrainMap;

fn link(mass: f64) -> LinkInertial {
    LinkInertial {
        mass,
        com: [0.0; 3],
        inertia: [[1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0], [0.0, 0.0, 1e-3]],
    }
}

fn bench(c: &mut Criterion) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../policies/mixed-ppo/mixed-ppo.safetensors");
    let policy = MlpPolicy::load(&path).unwrap_or_else(|e| panic!("{e}"));
    let layout = ObservationLayout::for_version(
        policy.metadata().layout_version,
        vec![Gait::Trot, Gait::Bound],
        default_strip_m(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    policy
        .check_layout(&layout)
        .unwrap_or_else(|e| panic!("{e}"));
    let mass = MassProperties {
        torso: link(21.2),
        legs: [[link(1.08), link(1.51), link(0.23)]; 4],
    };
    let controller = Controller::new(
        ControllerConfig::default(),
        mass,
        TerrainMap::flat(),
        Gait::Trot,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let mut builder = ObservationBuilder::new(layout.clone());
    let mut obs32 = vec![0.0f32; layout.len()];
    let mut obs = vec![0.0f64; layout.len()];
    let mut t = 0.0;
    let mut base = BaseMeasurement {
        qpos: [0.0, 0.0, 0.52, 0.999, 0.01, 0.02, 0.03],
        qvel: [0.9, 0.05, 0.0, 0.1, -0.2, 0.05],
        com_x: 0.0,
        time_s: 0.0,
    };
    c.bench_function("decision: observation + policy (batch 1)", |b| {
        b.iter(|| {
            t += 0.25;
            base.time_s = t;
            base.com_x = 0.9 * t;
            builder
                .observe_controller(&controller, &base, [1.0, 0.0, 0.0], &mut obs32)
                .unwrap_or_else(|e| panic!("{e}"));
            for (o, v) in obs.iter_mut().zip(&obs32) {
                *o = f64::from(*v);
            }
            black_box(policy.decide_index(black_box(&obs), &[true, true]))
        });
    });
    c.bench_function("observation only", |b| {
        b.iter(|| {
            t += 0.25;
            base.time_s = t;
            builder
                .observe_controller(&controller, black_box(&base), [1.0, 0.0, 0.0], &mut obs32)
                .unwrap_or_else(|e| panic!("{e}"));
            black_box(obs32[0])
        });
    });
    c.bench_function("policy only", |b| {
        b.iter(|| black_box(policy.decide_index(black_box(&obs), &[])));
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
