//! The MPC's problem at a solve (initial state, reference trajectory over terrain, contact
//! schedule, foot positions, planning inertia), its fallback when it fails, and the solved force
//! trajectory followed between solves.

use nalgebra::Vector3;

use super::{Controller, ForcePlan, GRAVITY};
use crate::error::{Error, Result};
use crate::foothold::nominal_hip_body;
use crate::mpc::record::MpcRecord;
use crate::mpc::{static_force_distribution, MpcProblem};
use crate::reference::fit_plane;
use crate::robot::Leg;
use crate::robot_data::RobotData;
use crate::state::RobotState;

impl Controller {
    pub(super) fn solve_mpc(
        &mut self,
        state: &RobotState,
        data: &RobotData,
        com_world: Vector3<f64>,
        p_foot_world: &[Vector3<f64>; 4],
        contact_now: &[bool; 4],
    ) -> Result<()> {
        if self.landing.is_some() && !contact_now.iter().any(|&c| c) {
            // In the air before the first touchdown: nothing to plan.
            self.plan = None;
            return Ok(());
        }
        let body = &data.body;
        let n = self.config.mpc.horizon();
        let dt = self.config.mpc.dt();
        let [roll, pitch, yaw] = state.euler();
        let w = state.w_base_world();
        let r_world_body = state.rotation();
        // The CoM moves with the torso; its velocity adds ω × (com − base).
        let v_com = Vector3::from(state.v_base_world) + w.cross(&(r_world_body * body.com_body));
        let x0 = [
            roll,
            pitch,
            yaw,
            com_world.x,
            com_world.y,
            com_world.z,
            w.x,
            w.y,
            w.z,
            v_com.x,
            v_com.y,
            v_com.z,
            -GRAVITY,
        ];
        // Reference: integrate the ramped command from the current pose; height above the ground
        // under the torso; level attitude.
        let mut cmd = self.effective_command();
        cmd.vx += self.v_bias[0];
        cmd.vy += self.v_bias[1];
        let com_offset_z = (r_world_body * body.com_body).z;
        let start_ground = *self
            .start_ground
            .get_or_insert_with(|| self.terrain.height(com_world.x, com_world.y));
        // The ramp's plane: through the ground under the feet planned on it now.
        let stance: Vec<([f64; 2], f64)> = Leg::ALL
            .iter()
            .filter(|leg| contact_now[leg.index()])
            .map(|leg| {
                let p = p_foot_world[leg.index()];
                ([p.x, p.y], self.terrain.height(p.x, p.y))
            })
            .collect();
        let stance_plane = if stance.is_empty() {
            [self.terrain.height(com_world.x, com_world.y), 0.0, 0.0]
        } else {
            fit_plane(&stance)
        };
        let hips = Leg::ALL.map(|leg| {
            let h = nominal_hip_body(&self.geometry, leg);
            [h.x, h.y]
        });
        let mut x_ref = Vec::with_capacity(n);
        let (mut px, mut py, mut psi) = (com_world.x, com_world.y, yaw);
        for _ in 0..n {
            let (s, c) = psi.sin_cos();
            let vx = c * cmd.vx - s * cmd.vy;
            let vy = s * cmd.vx + c * cmd.vy;
            px += vx * dt;
            py += vy * dt;
            psi += cmd.yaw_rate * dt;
            let (ground, roll_ref, pitch_ref) = self.config.reference.ground(
                &self.terrain,
                [px, py],
                psi,
                start_ground,
                stance_plane,
                &hips,
            );
            x_ref.push([
                roll_ref,
                pitch_ref,
                psi,
                px,
                py,
                ground + cmd.height + com_offset_z,
                0.0,
                0.0,
                cmd.yaw_rate,
                vx,
                vy,
                0.0,
                -GRAVITY,
            ]);
        }
        let contact = match &self.landing {
            // Landing: the feet down now; the others are expected down from the next step on
            // (a leg held ready lands within a few steps of the first).
            Some(landing) => {
                let mut plan = vec![[true; 4]; n];
                plan[0] = landing.touched;
                plan
            }
            None => self.scheduler.contact_schedule(n, dt)?,
        };

        // Foot positions over the horizon: stance feet stay; a swinging foot lands where its
        // trajectory ends (only matters once the schedule puts it in contact).
        let mut r_foot = Vec::with_capacity(n);
        for (k, reference) in x_ref.iter().enumerate() {
            let com_k = if k == 0 {
                com_world
            } else {
                Vector3::new(reference[3], reference[4], reference[5])
            };
            let mut rk = [[0.0; 3]; 4];
            for leg in Leg::ALL {
                let i = leg.index();
                let foot = match &self.swing[i] {
                    Some(traj) => traj.target(),
                    None => p_foot_world[i],
                };
                let r = foot - com_k;
                rk[i] = [r.x, r.y, r.z];
            }
            r_foot.push(rk);
        }
        let normal = Leg::ALL.map(|leg| {
            let p = p_foot_world[leg.index()];
            let (_, nrm) = self.terrain.height_and_normal(p.x, p.y);
            [nrm.x, nrm.y, nrm.z]
        });
        let inertia = data.planning_inertia(&self.mass, contact_now);
        let inertia_body = [
            [inertia[(0, 0)], inertia[(0, 1)], inertia[(0, 2)]],
            [inertia[(1, 0)], inertia[(1, 1)], inertia[(1, 2)]],
            [inertia[(2, 0)], inertia[(2, 1)], inertia[(2, 2)]],
        ];
        let problem = MpcProblem {
            x0,
            x_ref: &x_ref,
            contact: &contact,
            r_foot: &r_foot,
            normal,
            mass: body.mass,
            inertia_body,
            yaw,
        };
        self.stats.mpc_solves += 1;
        if let Some(records) = &mut self.mpc_records {
            records.push(MpcRecord::new(&problem, &self.config.mpc));
        }
        let t_start = self.time;
        match self.mpc.solve(&problem) {
            Ok(solution) => {
                self.last_mpc_cost = solution.cost;
                if self.stats.solve_times_s.len() < 10_000 {
                    self.stats.solve_times_s.push(solution.solve_time_s);
                    self.stats.solve_iterations.push(solution.iterations);
                }
                self.plan = Some(ForcePlan {
                    t_start,
                    forces: solution.forces.clone(),
                });
            }
            Err(Error::MpcNotSolved { .. }) => {
                // Fallback: keep following the previous plan (shifted in time); with none, or one
                // that has run out, share the weight among the stance legs.
                self.stats.mpc_fallbacks += 1;
                let usable = self
                    .plan
                    .as_ref()
                    .is_some_and(|p| ((t_start - p.t_start) / dt).floor() < p.forces.len() as f64);
                if !usable {
                    let forces = static_force_distribution(body.mass, contact[0], normal);
                    self.plan = Some(ForcePlan {
                        t_start,
                        forces: vec![forces; n],
                    });
                }
            }
            Err(other) => return Err(other),
        }
        Ok(())
    }

    /// The plan's forces at the current time, zero for legs not in contact now.
    pub(super) fn current_forces(&self, contact: &[bool; 4]) -> [[f64; 3]; 4] {
        let Some(plan) = &self.plan else {
            return [[0.0; 3]; 4];
        };
        let k = ((self.time - plan.t_start) / self.config.mpc.dt())
            .floor()
            .max(0.0) as usize;
        let mut forces = plan.forces[k.min(plan.forces.len() - 1)];
        for (f, &c) in forces.iter_mut().zip(contact) {
            if !c {
                *f = [0.0; 3];
            }
        }
        forces
    }
}
