//! Property tests (proptest): random states, commands, observation inputs and policy bytes end
//! in a typed error or a valid result, never a panic or a NaN torque. `PROPTEST_CASES` sets the
//! cases (64 by default; `make fuzz` runs thousands).

use proptest::prelude::*;

use quadgait::control::{Controller, ControllerConfig};
use quadgait::gait::Gait;
use quadgait::inertia::{LinkInertial, MassProperties};
use quadgait::observation::{ObservationBuilder, ObservationInputs, ObservationLayout};
use quadgait::policy::MlpPolicy;
use quadgait::state::{Command, RobotState};
use quadgait::terrain::TerrainMap;

fn link(mass: f64) -> LinkInertial {
    LinkInertial {
        mass,
        com: [0.0; 3],
        inertia: [[1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0], [0.0, 0.0, 1e-3]],
    }
}

fn controller(gait: Gait) -> Controller {
    let mass = MassProperties {
        torso: link(21.2),
        legs: [[link(1.08), link(1.51), link(0.23)]; 4],
    };
    Controller::new(ControllerConfig::default(), mass, TerrainMap::flat(), gait)
        .unwrap_or_else(|e| panic!("{e}"))
}

/// A float that is usually ordinary and sometimes NaN, infinite or huge.
fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -3.0..3.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => prop_oneof![Just(1e7), Just(-1e7), Just(1e300)],
    ]
}

/// A state near the home pose, perturbed (joint angles up to ±3 rad, velocities up to ±30),
/// and in a third of the cases one entry replaced by a special value.
fn state() -> impl Strategy<Value = (Vec<f64>, Vec<f64>)> {
    (
        prop::collection::vec(-3.0..3.0f64, 19),
        prop::collection::vec(-30.0..30.0f64, 18),
        (0u8..3, 0usize..37, value()),
    )
        .prop_map(|(mut qpos, mut qvel, (dice, i, v))| {
            let home = [0.0, 0.0, 0.55, 1.0, 0.0, 0.0, 0.0];
            for (q, h) in qpos.iter_mut().zip(home) {
                *q = h + 0.1 * *q;
            }
            if dice == 0 {
                if i < 19 {
                    qpos[i] = v;
                } else {
                    qvel[i - 19] = v;
                }
            }
            (qpos, qvel)
        })
}

/// Cases per property: `PROPTEST_CASES`, or 64 (the default run builds the tests in debug mode,
/// where a control step with its MPC solve is ten times slower).
fn cases() -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

/// The default run draws the same cases on every machine and every run (a test that passes
/// passes again); `make fuzz` (`PROPTEST_CASES`) or `PROPTEST_RNG_SEED` draws others.
fn config() -> ProptestConfig {
    let mut config = ProptestConfig::with_cases(cases());
    if std::env::var_os("PROPTEST_RNG_SEED").is_none()
        && std::env::var_os("PROPTEST_CASES").is_none()
    {
        config.rng_seed = proptest::test_runner::RngSeed::Fixed(0);
    }
    config
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn a_control_step_gives_finite_torques_or_an_error(
        (qpos, qvel) in state(),
        command in prop::collection::vec(-1.0..1.0f64, 4),
        (dice, bad_index, bad_value) in (0u8..10, 0usize..4, value()),
        steps in 1usize..40,
        bound in any::<bool>(),
    ) {
        let mut c = controller(if bound { Gait::Bound } else { Gait::Trot });
        let mut command = Command {
            vx: command[0],
            vy: 0.3 * command[1],
            yaw_rate: command[2],
            height: 0.46 + 0.05 * command[3],
        };
        if dice == 0 {
            let fields = [&mut command.vx, &mut command.vy, &mut command.yaw_rate, &mut command.height];
            *fields.into_iter().nth(bad_index).unwrap_or_else(|| unreachable!()) = bad_value;
        }
        let mut stepped = 0;
        for _ in 0..steps {
            let Ok(state) = RobotState::from_mujoco(&qpos, &qvel) else {
                break; // a typed error for a bad state: what must happen
            };
            match c.step(&state, &command) {
                Ok(tau) => {
                    prop_assert!(tau.iter().all(|t| t.is_finite()), "{tau:?}");
                    stepped += 1;
                }
                Err(_) => break, // a typed error (a bad command, say)
            }
        }
        prop_assert!(stepped <= steps);
    }

    #[test]
    fn an_observation_is_finite_whatever_the_inputs(
        base in prop::collection::vec(value(), 13),
        ground in prop::collection::vec(value(), 3),
        time in value(),
        com_x in value(),
        phase in value(),
        cost in value(),
        counters in (0u64..1000, 0u64..1000),
    ) {
        let layout = ObservationLayout::new(vec![Gait::Trot, Gait::Bound], vec![0.5, 1.0])
            .unwrap_or_else(|e| panic!("{e}"));
        let mut b = ObservationBuilder::new(layout);
        let inputs = ObservationInputs {
            base_qpos: std::array::from_fn(|k| base[k]),
            base_qvel: std::array::from_fn(|k| base[7 + k % 6]),
            com_x,
            time_s: time,
            command: [base[0], base[1], base[2]],
            gait: Gait::Trot,
            phase,
            mpc_fallbacks: counters.0,
            mpc_cost: cost,
            gait_switches: counters.1,
            ground: &ground,
        };
        let mut out = vec![0.0f32; 24];
        for _ in 0..3 {
            prop_assert!(b.observe(&inputs, &mut out).is_ok());
            prop_assert!(out.iter().all(|v| v.is_finite()), "{out:?}");
        }
    }

    #[test]
    fn random_bytes_are_never_a_policy_and_never_a_panic(
        bytes in prop::collection::vec(any::<u8>(), 0..512),
        header in 0u64..4096,
    ) {
        // Also a plausible header length followed by garbage, the likeliest corruption.
        let mut framed = header.to_le_bytes().to_vec();
        framed.extend(&bytes);
        prop_assert!(MlpPolicy::from_bytes(&bytes, "fuzz").is_err());
        prop_assert!(MlpPolicy::from_bytes(&framed, "fuzz").is_err());
    }
}
