use nalgebra::Matrix3;

use super::swing::{REACH_DEPTH, SWING_OBSTACLE_APEX_MAX, SWING_OBSTACLE_CLEARANCE};
use super::torques::{project_torque, within_limits};
use super::*;
use crate::foothold_search::FootholdSearch;
use crate::gait::GaitParams;
use crate::height_map::PerceivedMapConfig;
use crate::inertia::LinkInertial;
use crate::kinematics::{foot_jacobian, foot_position};
use crate::robot::leg_torque_limits;

fn link(mass: f64) -> LinkInertial {
    LinkInertial {
        mass,
        com: [0.0; 3],
        inertia: [[1e-3, 0.0, 0.0], [0.0, 1e-3, 0.0], [0.0, 0.0, 1e-3]],
    }
}

/// Spot's link masses (torso, hip, upper leg, lower leg), point-like.
fn spot_like() -> MassProperties {
    MassProperties {
        torso: link(21.2),
        legs: [[link(1.08), link(1.51), link(0.23)]; 4],
    }
}

/// A stance pose's Jacobian and limits: foot 0.42 m under the hip, 0.15 m behind it.
fn stance_leg() -> (Matrix3<f64>, [f64; 3]) {
    let g = SpotGeometry::default();
    let q = [0.0, 1.1, -1.8];
    (foot_jacobian(&g, Leg::HL, q), leg_torque_limits(q[2]))
}

/// The home pose standing on flat ground (MuJoCo qpos and qvel).
fn home_state() -> RobotState {
    let mut qpos = vec![0.0, 0.0, 0.55, 1.0, 0.0, 0.0, 0.0];
    for _ in 0..4 {
        qpos.extend([0.0, 1.04, -1.8]);
    }
    RobotState::from_mujoco(&qpos, &[0.0; 18]).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn an_owned_selector_decides_at_its_period_and_commands_its_gaits_speed() {
    use crate::decider::GaitDecider;
    use crate::observation::ObservationLayout;
    use crate::selector::FixedGait;

    let layout = ObservationLayout::new(vec![Gait::Trot, Gait::Bound], vec![0.5, 1.0])
        .unwrap_or_else(|e| panic!("{e}"));
    let decider = GaitDecider::new(Box::new(FixedGait(Gait::Bound)), layout, 10, vec![0.6, 1.2])
        .unwrap_or_else(|e| panic!("{e}"));
    let mut c = Controller::new(
        ControllerConfig::default(),
        spot_like(),
        TerrainMap::flat(),
        Gait::Trot,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    c.set_decider(Some(decider));
    let state = home_state();
    let command = Command::default();
    for step in 0..25 {
        let tau = c.step(&state, &command).unwrap_or_else(|e| panic!("{e}"));
        assert!(tau.iter().all(|t| t.is_finite()));
        let decisions = c.decider().map_or(0, GaitDecider::decisions);
        assert_eq!(decisions, 1 + step / 10, "step {step}");
    }
    let d = c.decider().unwrap_or_else(|| panic!("the decider is kept"));
    assert_eq!(d.chosen(), Some(Gait::Bound));
    assert_eq!(d.kind(), "fixed");
    assert_eq!(d.last_observation().len(), 24);
    // Bound was requested at the first step (pending or made), and the command ramps
    // towards the bound's speed, not the caller's zero.
    assert!(c.switch_pending() || c.gait() == Gait::Bound);
    assert!(c.command.vx > 0.0);
    let bad = ObservationLayout::new(vec![Gait::Trot, Gait::Bound], vec![0.5])
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(GaitDecider::new(Box::new(FixedGait(Gait::Trot)), bad.clone(), 0, vec![]).is_err());
    assert!(GaitDecider::new(Box::new(FixedGait(Gait::Trot)), bad, 5, vec![1.0]).is_err());
}

#[test]
fn projection_leaves_feasible_torques_alone() {
    let (jac, limits) = stance_leg();
    let tau = Vector3::new(10.0, -30.0, 80.0);
    assert_eq!(project_torque(tau, limits, &jac), tau);
}

#[test]
fn projection_lands_in_the_box_and_beats_the_clamp_in_force() {
    let (jac, limits) = stance_leg();
    let w = (jac.transpose() * jac).try_inverse().unwrap_or_default();
    for tau in [
        Vector3::new(5.0, -90.0, 60.0),
        Vector3::new(-60.0, 50.0, 150.0),
        Vector3::new(0.0, 44.0, -200.0),
        Vector3::new(80.0, -80.0, 80.0),
    ] {
        let projected = project_torque(tau, limits, &jac);
        for j in 0..3 {
            assert!(
                projected[j].abs() <= limits[j] * (1.0 + 1e-9),
                "{projected}"
            );
        }
        let clamped = Vector3::from_fn(|j, _| tau[j].clamp(-limits[j], limits[j]));
        let cost = |t: Vector3<f64>| (t - tau).dot(&(w * (t - tau)));
        assert!(cost(projected) <= cost(clamped) + 1e-9, "{tau}");
    }
}

#[test]
fn the_feed_forward_is_cut_to_the_room_under_each_limit() {
    let limits = [10.0, 20.0, 30.0];
    // Room for all of it on the first joint, part on the second, none on the third (already
    // past its limit: only a push back in is kept).
    let base = Vector3::new(2.0, 15.0, 31.0);
    let cut = within_limits(base, Vector3::new(-5.0, 8.0, 4.0), limits);
    assert!((cut - Vector3::new(-5.0, 5.0, 0.0)).norm() < 1e-9, "{cut}");
    let back = within_limits(base, Vector3::new(0.0, 0.0, -70.0), limits);
    assert!((back[2] + 61.0).abs() < 1e-9, "{back}");
    for (b, c, l) in [(base, cut, limits), (base, back, limits)] {
        for j in 0..3 {
            assert!((b[j] + c[j]).abs() <= l[j] || (b[j] + c[j]).abs() <= b[j].abs());
        }
    }
}

#[test]
fn a_stance_foot_above_the_ground_reaches_for_it() -> Result<()> {
    let c = Controller::new(
        ControllerConfig::default(),
        spot_like(),
        TerrainMap::flat(),
        Gait::Stand,
    )?;
    let r = c.geometry.foot_radius;
    // Resting (or pressed in): down.
    assert_eq!(c.ground_below(Vector3::new(0.3, 0.1, r + 0.005)), None);
    assert_eq!(c.ground_below(Vector3::new(0.3, 0.1, r - 0.01)), None);
    // 5 cm up: the target is REACH_DEPTH into the ground, straight below.
    let target = c.ground_below(Vector3::new(0.3, 0.1, r + 0.05));
    let expected = Vector3::new(0.3, 0.1, r - REACH_DEPTH);
    assert!(
        target.is_some_and(|t| (t - expected).norm() < 1e-12),
        "{target:?}"
    );

    // Standing 8 cm too high, every foot in the air: the stance legs pull their feet down
    // with the PD instead of applying the plan's forces to the air.
    let mut q = [0.0; 12];
    for leg in Leg::ALL {
        q[3 * leg.index()..3 * leg.index() + 3].copy_from_slice(&[0.0, 0.8, -1.6]);
    }
    let feet_z = Leg::ALL.map(|leg| foot_position(&c.geometry, leg, [0.0, 0.8, -1.6]).z);
    let state = RobotState {
        p_base_world: [0.0, 0.0, r - feet_z[0] + 0.08],
        quat_world_body: [1.0, 0.0, 0.0, 0.0],
        v_base_world: [0.0; 3],
        w_base_body: [0.0; 3],
        q,
        qd: [0.0; 12],
    };
    let command = Command::default();
    let mut reaching = c;
    let tau = reaching.step(&state, &command)?;
    let mut pushing = Controller::new(
        ControllerConfig {
            reach_for_ground: false,
            ..ControllerConfig::default()
        },
        spot_like(),
        TerrainMap::flat(),
        Gait::Stand,
    )?;
    let tau_push = pushing.step(&state, &command)?;
    for leg in Leg::ALL {
        let i = 3 * leg.index();
        let jac = foot_jacobian(&reaching.geometry, leg, [0.0, 0.8, -1.6]);
        let gravity = reaching.mass.leg_gravity_torques(
            &reaching.geometry,
            leg,
            [0.0, 0.8, -1.6],
            Vector3::new(0.0, 0.0, -GRAVITY),
        );
        // Foot force (body frame) of the torques beyond the leg's own weight: the PD's
        // 1500 N/m × 10 cm down with reach (8 cm up plus REACH_DEPTH); without it, the
        // plan's force (here next to none: the MPC lets the body fall to its height).
        let force = |t: &[f64; 12]| {
            let leg_tau = Vector3::new(t[i], t[i + 1], t[i + 2]) - gravity;
            jac.transpose().try_inverse().map(|m| m * leg_tau)
        };
        let (Some(reach), Some(push)) = (force(&tau), force(&tau_push)) else {
            panic!("singular leg");
        };
        assert!(
            (reach - Vector3::new(0.0, 0.0, -150.0)).norm() < 1e-6,
            "{reach}"
        );
        let planned = Vector3::from(pushing.last_output().forces[leg.index()]);
        assert!((push + planned).norm() < 1e-6, "{push} vs {planned}");
    }

    // A foot short of its swing's target (4 cm behind it, as a hind foot lagging up a stair)
    // reaches for the ground at the target: 4 cm forward as well as down.
    let mut late = Controller::new(
        ControllerConfig::default(),
        spot_like(),
        TerrainMap::flat(),
        Gait::Stand,
    )?;
    let foot = Vector3::from(state.p_base_world)
        + foot_position(&late.geometry, Leg::FL, [0.0, 0.8, -1.6]);
    late.touchdown_target[Leg::FL.index()] = Some(Vector3::new(foot.x + 0.04, foot.y, r));
    let tau_late = late.step(&state, &command)?;
    let jac = foot_jacobian(&late.geometry, Leg::FL, [0.0, 0.8, -1.6]);
    let gravity = late.mass.leg_gravity_torques(
        &late.geometry,
        Leg::FL,
        [0.0, 0.8, -1.6],
        Vector3::new(0.0, 0.0, -GRAVITY),
    );
    let leg_tau = Vector3::new(tau_late[0], tau_late[1], tau_late[2]) - gravity;
    let force = jac.transpose().try_inverse().map(|m| m * leg_tau);
    assert!(
        force.is_some_and(|f| (f - Vector3::new(60.0, 0.0, -150.0)).norm() < 1e-6),
        "{force:?}"
    );
    Ok(())
}

#[test]
fn on_a_perceived_map_a_foot_within_the_maps_noise_of_the_ground_is_down() -> Result<()> {
    // A level 4 m × 4 m course, perceived: one hit at (1, 0) leaves its vertex 2 cm
    // uncertain (the sensor's σ), a hundred leave it a few millimetres.
    let course = TerrainMap::new(vec![0.0; 4], 2, 2, [-2.0, -2.0], [4.0, 4.0], vec![])?;
    let config = ControllerConfig {
        perceived_map: Some(PerceivedMapConfig::default()),
        ..ControllerConfig::default()
    };
    let r = SpotGeometry::default().foot_radius;
    let foot = Vector3::new(1.0, 0.0, r + 0.015);
    let mut once = Controller::new(config.clone(), spot_like(), course.clone(), Gait::Stand)?;
    once.perceive(&[[1.0, 0.0, 0.0]], None)?;
    assert_eq!(
        once.ground_below(foot),
        None,
        "1.5 cm up, within 2σ of a 2 cm map: down"
    );
    let mut often = Controller::new(config, spot_like(), course, Gait::Stand)?;
    for _ in 0..100 {
        often.perceive(&[[1.0, 0.0, 0.0]], None)?;
    }
    assert!(
        often.ground_below(foot).is_some(),
        "1.5 cm up on a well-seen map: not down"
    );
    // The exact map has no noise: 1.5 cm up is not down.
    let exact = Controller::new(
        ControllerConfig::default(),
        spot_like(),
        TerrainMap::flat(),
        Gait::Stand,
    )?;
    assert!(exact.ground_below(foot).is_some());
    Ok(())
}

#[test]
fn a_swing_is_not_raised_over_a_perceived_maps_noise() -> Result<()> {
    // Level ground perceived with a 4.5 cm bump just before the touchdown, where the foot
    // is already low: 1.5 cm more than the obstacle clearance, within two of its standard
    // deviations when seen once (capped at 1 cm), beyond them when seen a hundred times.
    let course = TerrainMap::new(vec![0.0; 4], 2, 2, [-2.0, -2.0], [4.0, 4.0], vec![])?;
    let config = ControllerConfig {
        foothold_search: FootholdSearch::default(),
        perceived_map: Some(PerceivedMapConfig::default()),
        ..ControllerConfig::default()
    };
    let r = SpotGeometry::default().foot_radius;
    let (p0, p1) = (Vector3::new(0.0, 0.0, r), Vector3::new(0.3, 0.0, r));
    let bump: Vec<[f64; 3]> = (0..5)
        .flat_map(|i| {
            (0..5).map(move |j| {
                [
                    0.22 + 0.02 * f64::from(i),
                    -0.04 + 0.02 * f64::from(j),
                    0.045,
                ]
            })
        })
        .collect();
    let mut once = Controller::new(config.clone(), spot_like(), course.clone(), Gait::Trot)?;
    once.perceive(&bump, None)?;
    let nominal = once.tuning.swing_height_scale * once.config.swing_height;
    assert_eq!(
        once.swing_apex(p0, p1),
        nominal,
        "within the noise: not raised"
    );
    let mut often = Controller::new(config, spot_like(), course, Gait::Trot)?;
    for _ in 0..100 {
        often.perceive(&bump, None)?;
    }
    assert!(often.swing_apex(p0, p1) > nominal, "well seen: raised");
    Ok(())
}

#[test]
fn a_swing_over_a_stone_is_raised_to_clear_it_and_nowhere_else() -> Result<()> {
    // A 12 cm stone between two level spots 30 cm apart, and the same course without it.
    let stone = vec![([0.15, 0.0, 0.06], [0.05, 0.2, 0.06])];
    let course = |boxes| TerrainMap::new(vec![0.0; 4], 2, 2, [-5.0, -5.0], [10.0, 10.0], boxes);
    let config = ControllerConfig {
        foothold_search: FootholdSearch::default(),
        ..ControllerConfig::default()
    };
    let r = SpotGeometry::default().foot_radius;
    let (p0, p1) = (Vector3::new(0.0, 0.0, r), Vector3::new(0.3, 0.0, r));
    let plain = Controller::new(config.clone(), spot_like(), course(vec![])?, Gait::Trot)?;
    let nominal = plain.tuning.swing_height_scale * plain.config.swing_height;
    assert_eq!(plain.swing_apex(p0, p1), nominal);
    let over = Controller::new(config, spot_like(), course(stone)?, Gait::Trot)?;
    let apex = over.swing_apex(p0, p1);
    assert!(apex > nominal && apex <= SWING_OBSTACLE_APEX_MAX, "{apex}");
    // The swing planned with it passes over the stone with the clearance.
    let swing = SwingTrajectory::new(p0, p1, apex, 0.25)?;
    for k in 0..=250 {
        let (p, _, _) = swing.sample(0.001 * f64::from(k));
        let ground = over.terrain.height(p.x, p.y);
        let gap = p.z - r - ground;
        assert!(
            ground == 0.0 || gap >= SWING_OBSTACLE_CLEARANCE - 2e-3,
            "{k} ms: {gap}"
        );
    }
    Ok(())
}

#[test]
fn a_pronk_from_rest_starts_on_the_ground() {
    let config = ControllerConfig::default();
    let pronk = Controller::new(config.clone(), spot_like(), TerrainMap::flat(), Gait::Pronk);
    let Ok(pronk) = pronk else {
        panic!("{pronk:?}");
    };
    assert_eq!(pronk.scheduler.contacts(), [true; 4]);
    let stance = pronk.scheduler.stance_duration();
    let lift_off = pronk.scheduler.time_to_liftoff(Leg::FL).unwrap_or(0.0);
    assert!((lift_off - stance).abs() < 1e-3, "{lift_off} vs {stance}");
    // Gaits that start with some feet down start as the scheduler says.
    let trot = Controller::new(config, spot_like(), TerrainMap::flat(), Gait::Trot);
    let Ok(trot) = trot else {
        panic!("{trot:?}");
    };
    let reference = GaitScheduler::new(Gait::Trot, GaitParams::for_gait(Gait::Trot));
    assert_eq!(
        trot.scheduler.leg_cycle_phase(Leg::FL),
        reference
            .map(|s| s.leg_cycle_phase(Leg::FL))
            .unwrap_or(f64::NAN)
    );
}

#[test]
fn a_controller_can_move_between_threads() {
    // The batched binding steps controllers on rayon's threads.
    fn is_send<T: Send>() {}
    is_send::<Controller>();
}

#[test]
fn the_latency_prediction_moves_the_state_on_by_the_delay() -> Result<()> {
    let mut state = home_state();
    state.v_base_world = [0.5, 0.0, 0.0];
    state.w_base_body = [0.0, 0.0, 0.2];
    state.qd[1] = 1.0;
    let config = ControllerConfig {
        latency_compensation_s: 0.01,
        ..ControllerConfig::default()
    };
    let mut controller = Controller::new(config, spot_like(), TerrainMap::flat(), Gait::Stand)?;
    // Before any command was sent, the missing ones hold the weight: the base coasts.
    let predicted = controller.predict_latency(&state);
    assert!((predicted.p_base_world[0] - 0.005).abs() < 1e-9);
    assert!((predicted.euler()[2] - 0.002).abs() < 1e-9);
    assert!((predicted.q[1] - (1.04 + 0.01)).abs() < 1e-9);
    // Standing on its feet at the nominal height, after some steps, the commanded forces
    // hold the weight: the predicted velocity stays near zero, where coasting under
    // gravity alone would fall at 0.1 m/s.
    let mut still = home_state();
    let g = SpotGeometry::default();
    still.p_base_world[2] = g.foot_radius - foot_position(&g, Leg::FL, [0.0, 1.04, -1.8]).z;
    for _ in 0..20 {
        controller.step(&still, &Command::default())?;
    }
    let predicted = controller.predict_latency(&still);
    let dv = Vector3::from(predicted.v_base_world) - Vector3::from(still.v_base_world);
    assert!(dv.norm() < 0.05, "{dv:?}");
    assert!(predicted.p_base_world.iter().all(|v| v.is_finite()));
    // Off, the state is the measurement.
    let off = Controller::new(
        ControllerConfig::default(),
        spot_like(),
        TerrainMap::flat(),
        Gait::Stand,
    )?;
    assert_eq!(off.predict_latency(&state), state);
    Ok(())
}

#[test]
fn new_settings_are_validated() {
    let latency = ControllerConfig {
        latency_compensation_s: 0.06,
        ..ControllerConfig::default()
    };
    assert!(matches!(
        latency.validate(),
        Err(Error::InvalidConfig {
            field: "latency_compensation_s",
            ..
        })
    ));
    let mut config = ControllerConfig {
        velocity_integral_gain: -1.0,
        ..ControllerConfig::default()
    };
    assert!(config.validate().is_err());
    config.velocity_integral_gain = 1.0;
    config.velocity_integral_limit = [0.05, 2.0];
    assert!(config.validate().is_err());
    config.velocity_integral_limit = [0.05, 0.25];
    assert!(config.validate().is_ok());
    config.trot_duty = 0.45;
    assert!(config.validate().is_err());
    config.trot_duty = f64::NAN;
    assert!(config.validate().is_err());
}

#[test]
fn the_trot_duty_sets_the_trots_stance_fraction_only() -> Result<()> {
    let config = ControllerConfig {
        trot_duty: 0.7,
        ..ControllerConfig::default()
    };
    assert_eq!(config.gait_params(Gait::Trot).duty, 0.7);
    assert_eq!(
        config.gait_params(Gait::Bound),
        GaitParams::for_gait(Gait::Bound)
    );
    // Over whole cycles, each leg is scheduled in stance for the duty fraction.
    let mut scheduler = GaitScheduler::new(Gait::Trot, config.gait_params(Gait::Trot))?;
    let (dt, steps) = (0.002, 1000); // 2 s: four cycles
    let mut stance = [0usize; 4];
    for _ in 0..steps {
        scheduler.advance(dt)?;
        for (count, down) in stance.iter_mut().zip(scheduler.contacts()) {
            *count += usize::from(down);
        }
    }
    for count in stance {
        let fraction = count as f64 / steps as f64;
        assert!((fraction - 0.7).abs() < 0.01, "{fraction}");
    }
    Ok(())
}
