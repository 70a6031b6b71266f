//! Swing and reach: where a swinging foot lands (the foothold heuristic and its search), how high
//! it swings over the ground on its way, its apparent mass for the feed-forward, and where a
//! stance foot that is not down yet reaches for the ground.

use nalgebra::{Matrix3, Vector2, Vector3};

use super::{Controller, Searched};
use crate::error::Result;
use crate::foothold::{nominal_hip_body, plan_foothold, FootholdQuery};
use crate::foothold_search::SearchQuery;
use crate::robot::Leg;
use crate::robot_data::RobotData;
use crate::state::RobotState;
use crate::swing::SwingTrajectory;

/// Joint armature of the simulated motors [kg·m²] (`SimOptions.joint_armature` in the MJCF);
/// the swing feed-forward's leg inertia includes it.
pub(super) const LEG_ARMATURE: f64 = 0.02;
/// Added to the inverse apparent mass of a swinging foot [1/kg]: caps the feed-forward's mass at
/// 10 kg along a stretched leg, where `J M⁻¹ Jᵀ` loses rank (the leg's own mass is 4.4 kg).
pub(super) const FOOT_INERTIA_FLOOR: f64 = 0.1;
/// A stance foot this far above the terrain map [m] is not down yet. Measured on the rough 30°
/// incline (40 seeds, before the foothold freeze of [`SEARCH_UNTIL`]): 0.025 m climbs in 31,
/// 0.015 m in 34, 0.008 m and 0.005 m in 38.
pub(super) const TOUCH_CLEARANCE: f64 = 0.008;
/// On a perceived map, a stance foot is down within this many standard deviations of the map's
/// height under it beyond [`TOUCH_CLEARANCE`] (each vertex's fusion variance, at most
/// [`MAP_SIGMA_CAP`]; an unseen vertex's is infinite). Measured on the perceived per-gait map
/// (20 seeds): with 0 the trot climbed the 0.75 incline in 16 and the bound crossed the 0.5
/// stepping stones in 14; with 2, 20 and 20.
///
/// [`MAP_SIGMA_CAP`]: super::terrain_signals::MAP_SIGMA_CAP
pub(super) const TOUCH_SIGMAS: f64 = 2.0;
/// How far into the ground a stance foot that is not down reaches [m] (0.01 m: 36 of the 40
/// climbs above, against 38 at 0.02 m).
pub(super) const REACH_DEPTH: f64 = 0.02;
/// A stance foot that is not down and is farther than this from its swing's target [m] reaches
/// for the ground at the target instead of under itself.
pub(super) const REACH_TARGET_DISTANCE: f64 = 0.02;
/// Fraction of a swing after which its foothold is no longer searched again. Measured on the
/// rough 30° incline (40 seeds): 0.5 climbs in 35, 0.7 in 40; never freezing also climbs (38)
/// but asks for swing torques of 3.6 times a limit. Moving the frozen choice along with the
/// heuristic's late corrections instead: 22 of 40.
pub(super) const SEARCH_UNTIL: f64 = 0.7;
/// How far the heuristic's foothold may move before the spot chosen for it is searched again
/// [m]: half the default lattice spacing, so the choice follows a drifting foothold lattice
/// point by lattice point, and a swing costs a handful of searches instead of one per step.
pub(super) const RESEARCH_DISTANCE: f64 = 0.01;
/// Clearance of the foot sphere over an obstacle on the swing's path [m].
pub(super) const SWING_OBSTACLE_CLEARANCE: f64 = 0.03;
/// Highest apex a swing raises to clear an obstacle [m].
pub(super) const SWING_OBSTACLE_APEX_MAX: f64 = 0.2;
/// Samples in time along a swing checked for obstacles.
pub(super) const SWING_PATH_SAMPLES: usize = 32;

impl Controller {
    /// Where a stance foot (centre at `p_foot`) clear of the terrain map by more than
    /// [`TOUCH_CLEARANCE`] (on a perceived map, plus [`TOUCH_SIGMAS`] standard deviations of the
    /// map's height there) should reach to: [`REACH_DEPTH`] into the ground along its normal.
    /// None when the foot is down.
    pub(super) fn ground_below(&self, p_foot: Vector3<f64>) -> Option<Vector3<f64>> {
        let (h, n) = self.terrain.height_and_normal(p_foot.x, p_foot.y);
        let clearance =
            (p_foot - Vector3::new(p_foot.x, p_foot.y, h)).dot(&n) - self.geometry.foot_radius;
        // On a perceived map the ground itself is known only to within its estimate's noise: a
        // foot resting on ground the map holds 8 mm low read as not down and pushed with the
        // reach's PD instead of its share of the weight.
        let sigma = self.map_sigma(p_foot.x, p_foot.y);
        (clearance > TOUCH_CLEARANCE + TOUCH_SIGMAS * sigma)
            .then(|| p_foot - (clearance + REACH_DEPTH) * n)
    }

    /// The swinging foot's apparent mass [kg], body axes: `Λ = (J M⁻¹ Jᵀ)⁻¹` for the leg's
    /// joint-space mass matrix `M` (with the model's joint armature), with `Λ⁻¹` shifted by
    /// [`FOOT_INERTIA_FLOOR`] so that a stretched leg's singular direction stays bounded.
    pub(super) fn foot_inertia(
        &self,
        leg: Leg,
        data: &RobotData,
        jac: &Matrix3<f64>,
    ) -> Matrix3<f64> {
        let m = data.leg_mass_matrix(leg, LEG_ARMATURE);
        let Some(m_inv) = m.try_inverse() else {
            return Matrix3::zeros();
        };
        let lam_inv =
            jac * m_inv * jac.transpose() + Matrix3::from_diagonal_element(FOOT_INERTIA_FLOOR);
        lam_inv.try_inverse().unwrap_or_else(Matrix3::zeros)
    }

    /// Time since `leg` lifted off [s]: its swing progress times its trajectory's duration (a
    /// gait switch may change the gait's swing duration mid-swing; the trajectory keeps its own).
    pub(super) fn swing_elapsed(&self, leg: Leg) -> f64 {
        let progress = self.scheduler.leg_phase(leg).progress();
        match &self.swing[leg.index()] {
            Some(traj) => progress * traj.duration(),
            None => progress * self.scheduler.swing_duration(),
        }
    }

    /// The touchdown point (foot-sphere centre) of `leg`'s current swing, world frame;
    /// `lift_off` is the foot centre where that swing started.
    pub(super) fn foothold(
        &mut self,
        leg: Leg,
        state: &RobotState,
        r_world_body: &Matrix3<f64>,
        lift_off: Vector3<f64>,
    ) -> Result<Vector3<f64>> {
        let p_base = Vector3::from(state.p_base_world);
        let inset = Vector3::new(0.0, -leg.side_sign() * self.tuning.foothold_inset, 0.0);
        let hip_world = p_base + r_world_body * (nominal_hip_body(&self.geometry, leg) + inset);
        let yaw = state.euler()[2];
        let (s, c) = yaw.sin_cos();
        let cmd = self.effective_command();
        let v_cmd_world = Vector3::new(c * cmd.vx - s * cmd.vy, s * cmd.vx + c * cmd.vy, 0.0);
        let terrain = |x: f64, y: f64| {
            let (h, n) = self.terrain.height_and_normal(x, y);
            (h, [n.x, n.y, n.z])
        };
        let query = FootholdQuery {
            p_hip_world: hip_world,
            p_base_world: p_base,
            v_base_world: Vector3::from(state.v_base_world),
            v_cmd_world,
            yaw_rate_cmd: cmd.yaw_rate,
            time_to_touchdown: self.scheduler.time_to_touchdown(leg).unwrap_or(0.0),
            stance_duration: self.scheduler.stance_duration(),
            height: self.command.height,
        };
        let foothold = plan_foothold(&self.config.foothold, &query, &terrain)?;
        let search = self.config.foothold_search;
        let (position, normal) = if search.is_on() {
            let nominal = foothold.position.xy();
            let map = |x: f64, y: f64| self.terrain.height_and_normal(x, y);
            let progress = self.swing_elapsed(leg) / self.scheduler.swing_duration();
            let choice = match self.searched[leg.index()] {
                // Late in the swing the choice stands: a jump to another spot then needs violent
                // accelerations (swing torques asked for 3.6 times a hip's limit at 20°).
                Some(done) if progress > SEARCH_UNTIL => done.choice,
                // The chosen spot stands until the heuristic's foothold has moved on.
                Some(done) if (nominal - done.nominal).norm() < RESEARCH_DISTANCE => done.choice,
                previous => {
                    let query = SearchQuery {
                        nominal: foothold.position,
                        hip: (hip_world + v_cmd_world * query.time_to_touchdown).xy(),
                        previous: previous.map(|p| p.choice),
                        mu: self.mpc.config().mu(),
                        map_sigma: self.map_sigma(nominal.x, nominal.y),
                        centre: (p_base + v_cmd_world * query.time_to_touchdown).xy(),
                        left: Vector2::new(-s, c),
                        side: leg.side_sign(),
                        lift_off: Some(lift_off.xy()),
                    };
                    let chosen = search.select(&query, &self.terrain);
                    self.searched[leg.index()] = Some(Searched {
                        nominal,
                        choice: chosen.position.xy(),
                        safe: chosen.safe,
                    });
                    chosen.position.xy()
                }
            };
            let (h, n) = map(choice.x, choice.y);
            (Vector3::new(choice.x, choice.y, h), n)
        } else {
            (foothold.position, foothold.normal)
        };
        // The planner returns the ground point; the foot centre sits one radius along the normal.
        Ok(position + self.geometry.foot_radius * normal)
    }

    /// The swing's apex height above the higher of `p0` and `p1` (foot centres, world frame)
    /// [m]: the configured one, raised where the foot sphere would pass less than
    /// [`SWING_OBSTACLE_CLEARANCE`] above ground that stands higher than both ends (a stone's
    /// edge, a rock).
    ///
    /// The path is sampled in time as [`SwingTrajectory`] moves: horizontally along the straight
    /// line by the minimum-jerk fraction of the whole swing, vertically by that of each half.
    /// Raising only where the configured swing would pass too low keeps the legs' usual motion
    /// elsewhere: raising whenever the ground rose above both ends (rocks) folded a hind leg so
    /// far that its knee struck the rock it stepped over.
    pub(super) fn swing_apex(&self, p0: Vector3<f64>, p1: Vector3<f64>) -> f64 {
        let nominal = self.tuning.swing_height_scale * self.config.swing_height;
        if !self.config.foothold_search.is_on() {
            return nominal;
        }
        let min_jerk = |t: f64| t * t * t * (10.0 + t * (-15.0 + 6.0 * t));
        let top = p0.z.max(p1.z);
        // At swing time fraction τ: the ground under the foot, the half's end point's height
        // and the vertical fraction from it towards the apex.
        let at = |tau: f64| {
            let p = p0 + min_jerk(tau) * (p1 - p0);
            let (end, up) = if tau < 0.5 {
                (p0.z, min_jerk(2.0 * tau))
            } else {
                (p1.z, 1.0 - min_jerk(2.0 * tau - 1.0))
            };
            // A perceived map's noise (TOUCH_SIGMAS standard deviations) is no obstacle:
            // otherwise a tread's vertices a few millimetres above the touchdown's ground would
            // raise the apex, as raising over risers did on the exact map (below).
            (
                self.terrain.height(p.x, p.y),
                self.map_sigma(p.x, p.y),
                end,
                up,
            )
        };
        let mut apex = nominal;
        let mut last = at(0.0);
        for k in 1..=SWING_PATH_SAMPLES {
            let next = at(k as f64 / SWING_PATH_SAMPLES as f64);
            // Over each interval: the higher ground against the lower foot.
            let ground = last.0.max(next.0);
            let noise = TOUCH_SIGMAS * last.1.max(next.1);
            let (end, up) = if last.3 < next.3 {
                (last.2, last.3)
            } else {
                (next.2, next.3)
            };
            last = next;
            if up < 0.05 {
                continue; // at lift-off or touchdown, on the end point's own ground
            }
            if ground <= top - self.geometry.foot_radius + SWING_OBSTACLE_CLEARANCE + noise {
                // No higher than the higher end's ground: a stair's riser on the way up, which
                // the configured apex above that end clears (raising there cost the bound the
                // 0.75 stairs, every seed).
                continue;
            }
            let need = ground + self.geometry.foot_radius + SWING_OBSTACLE_CLEARANCE;
            apex = apex.max((need - end) / up - (top - end));
        }
        apex.min(SWING_OBSTACLE_APEX_MAX.max(nominal))
    }

    /// Starts, retargets and ends the swing trajectories for this step's contacts
    /// (`[was, now]`): a leg lifting off starts a swing from its foot, a swinging leg's target
    /// follows its foothold, a leg touching down keeps its swing's target for the reach. Adds
    /// the time spent on the terrain to `terrain_s` [s].
    pub(super) fn update_swings(
        &mut self,
        state: &RobotState,
        r_world_body: &Matrix3<f64>,
        p_foot_world: &[Vector3<f64>; 4],
        [was_contact, contact]: [[bool; 4]; 2],
        terrain_s: &mut f64,
    ) -> Result<()> {
        for leg in Leg::ALL {
            let i = leg.index();
            if self.landing.is_some() {
                continue;
            }
            if contact[i] {
                if let Some(traj) = self.swing[i].take() {
                    self.touchdown_target[i] = Some(traj.target());
                }
                self.searched[i] = None;
                continue;
            }
            self.touchdown_target[i] = None;
            let leg_start = std::time::Instant::now();
            let start = match &self.swing[i] {
                Some(traj) if !was_contact[i] => traj.start(),
                _ => p_foot_world[i],
            };
            let target = self.foothold(leg, state, r_world_body, start)?;
            let elapsed = self.swing_elapsed(leg);
            let apex = self.swing_apex(start, target);
            *terrain_s += leg_start.elapsed().as_secs_f64();
            match &mut self.swing[i] {
                Some(traj) if !was_contact[i] => {
                    traj.set_apex_height(apex)?;
                    traj.set_target(elapsed, target)?;
                }
                slot => {
                    let duration = self.scheduler.swing_duration();
                    *slot = Some(SwingTrajectory::new(
                        p_foot_world[i],
                        target,
                        apex,
                        duration,
                    )?);
                }
            }
        }
        Ok(())
    }
}
