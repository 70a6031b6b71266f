//! What the terrain map tells the controller beyond the ground under a foot: the slope ahead,
//! a gap ahead too wide for the gait (the controller stops and stands before it), and the
//! perceived map's noise at a point.

use nalgebra::Vector2;

use super::Controller;
use crate::error::Result;
use crate::foothold::nominal_hip_body;
use crate::gait::Gait;
use crate::holes::hole_ahead;
use crate::reference::fit_plane;
use crate::robot::Leg;
use crate::state::{Command, RobotState};

/// Largest map standard deviation counted in the touchdown test, the swing's obstacles and the
/// foothold search's noise [m] (an unseen vertex's is infinite).
pub(super) const MAP_SIGMA_CAP: f64 = 0.01;
/// How far ahead of the front hips the controller looks for a gap it cannot step over [m]: the
/// stop from 1 m/s at [`GAP_DECELERATION`] (0.63 m) plus [`GAP_STANDOFF`], plus room to see the
/// far rim of a gap the gait can cross.
pub(super) const GAP_LOOKAHEAD: f64 = 1.5;
/// Deceleration planned for a stop before a gap [m/s²]: below the command ramp's 1 m/s², so the
/// ramped command follows the speed cap.
pub(super) const GAP_DECELERATION: f64 = 0.8;
/// Where the front hips stop before a gap's rim [m]: a front foot at rest lands about under its
/// hip, and the foothold search keeps it a further 7.5 cm from the rim.
pub(super) const GAP_STANDOFF: f64 = 0.2;
/// Physics steps between two looks for a gap ahead (20 ms at 2 ms: the body moves 2 cm).
pub(super) const GAP_CHECK_STEPS: usize = 10;
/// Looks in a row without a gap ahead before a robot standing at one walks on (0.5 s).
pub(super) const GAP_CLEAR_CHECKS: usize = 25;
/// Below this speed [m/s], stopped before a gap, the robot stands (the trot steps in place
/// otherwise).
pub(super) const STAND_SPEED: f64 = 0.1;

impl Controller {
    /// Slope of the terrain map ahead of the robot along its heading \[rad\] (positive uphill):
    /// the least-squares slope of the ground heights sampled every 5 cm from the torso's centre
    /// to `distance` \[m\] ahead (clamped to [0.1, 5] m), at the pose of the last step; `None`
    /// before the first step.
    #[must_use]
    pub fn slope_ahead(&self, distance: f64) -> Option<f64> {
        let ([x, y, _], yaw) = self.last_pose?;
        let distance = if distance.is_finite() {
            distance.clamp(0.1, 5.0)
        } else {
            0.6
        };
        let (s, c) = yaw.sin_cos();
        let n = (distance / 0.05).round() as usize + 1;
        let samples: Vec<([f64; 2], f64)> = (0..n)
            .map(|k| {
                let d = distance * k as f64 / (n - 1) as f64;
                ([d, 0.0], self.terrain.height(x + c * d, y + s * d))
            })
            .collect();
        Some(fit_plane(&samples)[1].atan())
    }

    /// Standard deviation of the perceived map's height at the vertex nearest (x, y) [m], at
    /// most [`MAP_SIGMA_CAP`] (which an unseen vertex gets); 0 on an exact map.
    pub(super) fn map_sigma(&self, x: f64, y: f64) -> f64 {
        self.perceived
            .as_ref()
            .and_then(|m| {
                self.terrain
                    .nearest_vertex(x, y)
                    .and_then(|j| m.variance(j))
            })
            .map_or(0.0, |v| v.sqrt().min(MAP_SIGMA_CAP))
    }

    /// Caps the forward command before a gap too wide to step over (checked every
    /// [`GAP_CHECK_STEPS`]), and stands once stopped there; walks on in the gait it stood from
    /// once no such gap is ahead or the command turns back. Only with the foothold search on,
    /// and the stand only when the controller runs no decider of its own (the decider owns the
    /// gait then).
    pub(super) fn stop_before_gap(
        &mut self,
        state: &RobotState,
        command: &Command,
    ) -> Result<Command> {
        if !self.config.foothold_search.is_on() {
            return Ok(*command);
        }
        if self.gap_check_in == 0 {
            self.gap_cap = self.gap_speed_cap(state);
            self.gap_check_in = GAP_CHECK_STEPS;
            self.gap_clear_checks = match self.gap_cap {
                Some(_) => 0,
                None => self.gap_clear_checks.saturating_add(1),
            };
        }
        self.gap_check_in -= 1;
        let cap = match self.gap_cap {
            Some(cap) if command.vx > 0.0 => cap,
            _ => {
                // Walk on only once the way has been clear for a while: a map still filling in
                // (a perceived one) may show the gap and hide it again from one look to the
                // next, and each stand and start costs a gait switch.
                let clear = self.gap_clear_checks >= GAP_CLEAR_CHECKS || command.vx <= 0.0;
                if let Some(gait) = self.stood_from.filter(|_| clear) {
                    if self.can_switch_to(gait) {
                        self.request_gait(gait)?;
                        self.stood_from = None;
                    }
                }
                return Ok(*command);
            }
        };
        let speed = state.v_base_world[0].hypot(state.v_base_world[1]);
        let gait = self.scheduler.current();
        if cap == 0.0
            && speed < STAND_SPEED
            && self.decider.is_none()
            && self.stood_from.is_none()
            && gait != Gait::Stand
            && self.can_switch_to(Gait::Stand)
        {
            self.request_gait(Gait::Stand)?;
            self.stood_from = Some(gait);
        }
        Ok(Command {
            vx: command.vx.min(cap),
            ..*command
        })
    }

    /// The forward speed [m/s] from which the body stops [`GAP_STANDOFF`] before the nearest
    /// gap ahead that the gait cannot step over (wider than `max_gap`, or running on past the
    /// look-ahead), at [`GAP_DECELERATION`]; None when there is none. A gap counts only when it
    /// cuts every line ahead, through both front hips and the centre: between stepping stones a
    /// line may run along a lane of the deep floor that a foot never needs to cross.
    pub(super) fn gap_speed_cap(&self, state: &RobotState) -> Option<f64> {
        let search = self.config.foothold_search;
        let (s, c) = state.euler()[2].sin_cos();
        let dir = Vector2::new(c, s);
        let p = state.p_base_world;
        let left = nominal_hip_body(&self.geometry, Leg::FL);
        let right = nominal_hip_body(&self.geometry, Leg::FR);
        let mut nearest = f64::NEG_INFINITY;
        for h in [left, (left + right) / 2.0, right] {
            let start = Vector2::new(p[0] + c * h.x - s * h.y, p[1] + s * h.x + c * h.y);
            let hole = hole_ahead(&self.terrain, start, dir, GAP_LOOKAHEAD, search.hole_depth)?;
            if hole.closed && hole.width <= search.max_gap {
                return None;
            }
            nearest = nearest.max(hole.distance);
        }
        Some((2.0 * GAP_DECELERATION * (nearest - GAP_STANDOFF).max(0.0)).sqrt())
    }
}
