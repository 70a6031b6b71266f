//! The gait selector's observation: one builder for training and for the runtime.
//!
//! The Python environment (`envs.gait_env.GaitVecEnv`) gets its observations from this module
//! through the binding (`BatchController.observe`), and a policy run in Rust ([`crate::policy`])
//! decides from the same numbers: training and deployment cannot drift apart.
//!
//! The layout ([`ObservationLayout`]) is versioned ([`OBSERVATION_LAYOUT_VERSION`]); a policy
//! file names the version and the entries it was trained on, and is refused by a controller
//! whose layout differs. With K gaits and S strip distances the observation has 20 + K + S
//! float32 entries ([`OBSERVATION_GROUPS`] lists them with units and frames).
//!
//! Version 1 is the layout the shipped policies were trained on, with one quirk kept so that
//! they stay valid: `time_since_switch` restarts at the decision *after* the one that saw the
//! switch counter rise (the Python environment updated its switch time after building the
//! observation), so right after a switch it still shows the time since the previous one.
//!
//! Version 2 ([`ObservationLayout::v2`], [`OBSERVATION_GROUPS_V2`]) is what a selector needs to
//! choose well: the command the controller tracks (not the last request), whether a switch is
//! pending and to which gait, the time since the decision that asked for the last switch, the
//! slope rule's own signal, and instead of ten raw heights a perceptive summary of the ground
//! 3 m ahead on three lines ([`crate::terrain_features`]). Both versions are built; a policy
//! gets the layout of the version it names.

use std::collections::VecDeque;

use crate::error::{Error, Result};
use crate::gait::Gait;
use crate::terrain::TerrainMap;
use crate::terrain_features;

/// Version of the newest observation layout; bumped whenever an entry's meaning, order or unit
/// changes.
pub const OBSERVATION_LAYOUT_VERSION: u32 = 2;

/// The layout versions this crate builds (a policy of another version is refused).
pub const SUPPORTED_LAYOUT_VERSIONS: [u32; 2] = [1, 2];

/// How far ahead version 2's slope entry reads the map \[m\] (the slope rule's distance).
pub const SLOPE_AHEAD_M: f64 = 1.0;

/// Entries of version 2 between the two one-hots and the terrain summary.
const V2_MIDDLE: usize = 10;

/// Windows of the progress signals \[s\] (the stall timer's signal, over three spans).
pub const HISTORY_WINDOWS_S: [f64; 3] = [0.5, 1.0, 2.0];

/// Names of the progress entries, one per [`HISTORY_WINDOWS_S`].
const HISTORY_NAMES: [&str; 3] = ["progress_0.5s", "progress_1s", "progress_2s"];

/// Clip of `time_since_switch` \[s\].
pub const MAX_TIME_SINCE_SWITCH_S: f64 = 5.0;

/// Progress samples kept (at a 0.25 s decision period, 16 s: far more than the 2 s window).
const HISTORY_CAPACITY: usize = 64;

/// The environment's default strip (`GaitEnvConfig.strip`): every 0.2 m from 0.2 to 2.0 m
/// ahead, computed as the environment computes it (`0.2 * k`), so the values are the same
/// floats.
#[must_use]
pub fn default_strip_m() -> Vec<f64> {
    (1..=10).map(|k| 0.2 * f64::from(k)).collect()
}

/// Largest strip distance ahead of the torso [m].
const MAX_STRIP_M: f64 = 5.0;

/// Number of entries before the gait one-hot.
const HEAD: usize = 12;

/// One group of consecutive observation entries, for documentation.
#[derive(Debug, Clone, PartialEq)]
pub struct ObservationGroup {
    /// Index range as written in the docs (`0–2`, `12 … 12+K−1`).
    pub index: &'static str,
    /// What the entries mean.
    pub meaning: &'static str,
    /// Their unit (`–` for none).
    pub unit: &'static str,
    /// Their frame (`–` for none).
    pub frame: &'static str,
}

/// The groups of every layout of this version, in index order (K gaits, S strip distances).
pub const OBSERVATION_GROUPS: [ObservationGroup; 12] = [
    group(
        "0–2",
        "base linear velocity",
        "m/s",
        "heading (yaw-only) frame",
    ),
    group("3–5", "base angular velocity", "rad/s", "body"),
    group("6–7", "roll, pitch", "rad", "ZYX Euler"),
    group(
        "8",
        "torso height above the ground under it",
        "m",
        "world z",
    ),
    group(
        "9–11",
        "command: vx, vy, yaw rate",
        "m/s, m/s, rad/s",
        "heading",
    ),
    group("12 … 12+K−1", "current gait, one-hot", "–", "–"),
    group("12+K, 13+K", "gait phase as (sin, cos) of 2π ψ", "–", "–"),
    group(
        "14+K",
        "time since the last gait switch (clipped at 5 s)",
        "s",
        "–",
    ),
    group(
        "15+K … 17+K",
        "CoM progress along the course over the last 0.5, 1, 2 s",
        "m",
        "world x",
    ),
    group(
        "18+K",
        "MPC fallbacks in the last decision period",
        "count",
        "–",
    ),
    group("19+K", "log(1 + last MPC objective)", "–", "–"),
    group(
        "20+K …",
        "terrain height ahead minus ground under the torso, per `strip` distance",
        "m",
        "z",
    ),
];

const fn group(
    index: &'static str,
    meaning: &'static str,
    unit: &'static str,
    frame: &'static str,
) -> ObservationGroup {
    ObservationGroup {
        index,
        meaning,
        unit,
        frame,
    }
}

/// The groups of version 2's layout, in index order (K gaits).
pub const OBSERVATION_GROUPS_V2: [ObservationGroup; 17] = [
    group(
        "0–2",
        "base linear velocity",
        "m/s",
        "heading (yaw-only) frame",
    ),
    group("3–5", "base angular velocity", "rad/s", "body"),
    group("6–7", "roll, pitch", "rad", "ZYX Euler"),
    group(
        "8",
        "torso height above the ground under it",
        "m",
        "world z",
    ),
    group(
        "9–11",
        "tracked command (ramped): vx, vy, yaw rate",
        "m/s, m/s, rad/s",
        "heading",
    ),
    group("12 … 11+K", "current gait, one-hot", "–", "–"),
    group(
        "12+K … 11+2K",
        "pending switch's target, one-hot (0: none)",
        "–",
        "–",
    ),
    group("12+2K", "a switch is pending (1) or not (0)", "–", "–"),
    group("13+2K, 14+2K", "gait phase as (sin, cos) of 2π ψ", "–", "–"),
    group(
        "15+2K",
        "time since the decision that asked for a switch (≤ 5 s)",
        "s",
        "–",
    ),
    group(
        "16+2K … 18+2K",
        "CoM progress along the course over the last 0.5, 1, 2 s",
        "m",
        "world x",
    ),
    group(
        "19+2K",
        "MPC fallbacks in the last decision period",
        "count",
        "–",
    ),
    group("20+2K", "log(1 + last MPC objective)", "–", "–"),
    group(
        "21+2K",
        "slope over 1 m ahead (the slope rule's signal)",
        "rad",
        "heading",
    ),
    group(
        "22+2K+11b … +3",
        "bin b, centre line: height, slope, riser, roughness",
        "m, rad, m, m",
        "heading",
    ),
    group(
        "+4 … +9",
        "bin b, left then right line (±0.2 m): slope, riser, roughness",
        "rad, m, m",
        "heading",
    ),
    group("+10", "bin b: fraction of it the map has seen", "–", "–"),
];

/// What an observation holds: its version, the gaits of the one-hot (the policy's action set,
/// in order) and, in version 1, the distances ahead of the torso at which the terrain is
/// sampled.
#[derive(Debug, Clone, PartialEq)]
pub struct ObservationLayout {
    version: u32,
    gaits: Vec<Gait>,
    strip_m: Vec<f64>,
}

impl ObservationLayout {
    /// A layout over `gaits` (at least two, distinct) and `strip_m` (at least one distance, each
    /// in (0, 5] m).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the bad field.
    pub fn new(gaits: Vec<Gait>, strip_m: Vec<f64>) -> Result<Self> {
        let distinct = gaits
            .iter()
            .enumerate()
            .all(|(i, g)| !gaits[..i].contains(g));
        if gaits.len() < 2 || !distinct {
            return Err(Error::InvalidConfig {
                field: "gaits",
                reason: format!("must be at least two distinct gaits, got {gaits:?}"),
            });
        }
        if strip_m.is_empty()
            || strip_m
                .iter()
                .any(|d| !(d.is_finite() && *d > 0.0 && *d <= MAX_STRIP_M))
        {
            return Err(Error::InvalidConfig {
                field: "strip",
                reason: format!("distances must be in (0, {MAX_STRIP_M}] m, got {strip_m:?}"),
            });
        }
        Ok(Self {
            version: 1,
            gaits,
            strip_m,
        })
    }

    /// A version-2 layout over `gaits` (at least two, distinct): see the module docs.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for bad gaits.
    pub fn v2(gaits: Vec<Gait>) -> Result<Self> {
        let layout = Self::new(gaits, vec![1.0])?;
        Ok(Self {
            version: 2,
            strip_m: Vec::new(),
            ..layout
        })
    }

    /// The layout of `version` (1 with the terrain `strip_m`, 2 without one).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for an unsupported version, bad gaits or a bad strip.
    pub fn for_version(version: u32, gaits: Vec<Gait>, strip_m: Vec<f64>) -> Result<Self> {
        match version {
            1 => Self::new(gaits, strip_m),
            2 => Self::v2(gaits),
            _ => Err(Error::InvalidConfig {
                field: "observation_version",
                reason: format!(
                    "layout version {version} is not one this build knows \
                     ({SUPPORTED_LAYOUT_VERSIONS:?})"
                ),
            }),
        }
    }

    /// The layout's version.
    #[must_use]
    pub fn version(&self) -> u32 {
        self.version
    }

    /// The gaits of the one-hot, in order.
    #[must_use]
    pub fn gaits(&self) -> &[Gait] {
        &self.gaits
    }

    /// The strip distances ahead of the torso \[m\].
    #[must_use]
    pub fn strip_m(&self) -> &[f64] {
        &self.strip_m
    }

    /// Number of entries: 20 + K + S (version 1), 22 + 2K + 66 (version 2).
    #[must_use]
    pub fn len(&self) -> usize {
        match self.version {
            1 => HEAD + self.gaits.len() + 8 + self.strip_m.len(),
            _ => HEAD + 2 * self.gaits.len() + V2_MIDDLE + terrain_features::LEN,
        }
    }

    /// Always false: a layout has at least 23 entries.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        false
    }

    /// The name of every entry, in index order.
    #[must_use]
    pub fn names(&self) -> Vec<String> {
        if self.version == 2 {
            return self.names_v2();
        }
        let mut names: Vec<String> = [
            "v_x",
            "v_y",
            "v_z",
            "w_x",
            "w_y",
            "w_z",
            "roll",
            "pitch",
            "height",
            "cmd_vx",
            "cmd_vy",
            "cmd_yaw_rate",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        names.extend(self.gaits.iter().map(|g| format!("gait_{}", g.name())));
        names.extend(
            ["phase_sin", "phase_cos", "time_since_switch"]
                .iter()
                .map(|s| (*s).to_owned()),
        );
        names.extend(HISTORY_NAMES.iter().map(|s| (*s).to_owned()));
        names.push("mpc_fallbacks".to_owned());
        names.push("log1p_mpc_cost".to_owned());
        names.extend(
            self.strip_m
                .iter()
                .map(|d| format!("terrain_ahead_{d:.2}m")),
        );
        names
    }
}

impl ObservationLayout {
    fn names_v2(&self) -> Vec<String> {
        let mut names: Vec<String> = [
            "v_x",
            "v_y",
            "v_z",
            "w_x",
            "w_y",
            "w_z",
            "roll",
            "pitch",
            "height",
            "tracked_vx",
            "tracked_vy",
            "tracked_yaw_rate",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        names.extend(self.gaits.iter().map(|g| format!("gait_{}", g.name())));
        names.extend(self.gaits.iter().map(|g| format!("pending_{}", g.name())));
        names.extend(
            [
                "switch_pending",
                "phase_sin",
                "phase_cos",
                "time_since_switch_decision",
            ]
            .iter()
            .map(|s| (*s).to_owned()),
        );
        names.extend(HISTORY_NAMES.iter().map(|s| (*s).to_owned()));
        names.push("mpc_fallbacks".to_owned());
        names.push("log1p_mpc_cost".to_owned());
        names.push("slope_ahead_1m".to_owned());
        names.extend(terrain_features::names());
        names
    }
}

/// One robot's measurements at a decision, the inputs of [`ObservationBuilder::observe`].
#[derive(Debug, Clone, Copy)]
pub struct ObservationInputs<'a> {
    /// The floating base's MuJoCo `qpos` head: position (3) and quaternion w, x, y, z (4); a
    /// quaternion need not be normalised (the angles are read as MuJoCo's formulas give them).
    pub base_qpos: [f64; 7],
    /// The floating base's `qvel` head: linear velocity, world frame (3), and angular velocity,
    /// body frame (3).
    pub base_qvel: [f64; 6],
    /// The whole robot's centre of mass along the course (world x) \[m\].
    pub com_x: f64,
    /// Time \[s\] (any origin; it only has to increase).
    pub time_s: f64,
    /// The command: vx, vy [m/s] (heading frame) and yaw rate [rad/s].
    pub command: [f64; 3],
    /// The gait running.
    pub gait: Gait,
    /// Its cycle phase in [0, 1).
    pub phase: f64,
    /// MPC solves that fell back (no solution) since the controller started.
    pub mpc_fallbacks: u64,
    /// The last MPC objective.
    pub mpc_cost: f64,
    /// Gait switches made since the controller started.
    pub gait_switches: u64,
    /// Ground heights \[m\]: under the torso, then at every strip distance ahead along the
    /// heading (see [`strip_points`]).
    pub ground: &'a [f64],
}

/// Roll, pitch, yaw \[rad\] (ZYX) of the quaternion (w, x, y, z), with MuJoCo's and the
/// environment's formulas (pitch clamped at ±90°).
#[must_use]
pub fn euler_zyx(q: [f64; 4]) -> [f64; 3] {
    let [w, x, y, z] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

/// The world xy points at which the ground is read for an observation: under the torso at
/// `(x, y)`, then `strip_m` ahead along the heading `yaw`.
#[must_use]
pub fn strip_points(x: f64, y: f64, yaw: f64, strip_m: &[f64]) -> Vec<[f64; 2]> {
    let (s, c) = yaw.sin_cos();
    std::iter::once(0.0)
        .chain(strip_m.iter().copied())
        .map(|d| [x + c * d, y + s * d])
        .collect()
}

/// One robot's observation builder: the layout, and what the observation remembers between
/// decisions (the progress history, the last switch, the counters seen). Reset per episode.
#[derive(Debug, Clone)]
pub struct ObservationBuilder {
    layout: ObservationLayout,
    history: VecDeque<(f64, f64)>,
    /// When the switch counter was last seen to rise (None: no observation yet this episode).
    last_switch_s: Option<f64>,
    switches_seen: u64,
    fallbacks_seen: u64,
    /// Version 2: the pending switch's target at the last observation.
    pending_seen: Option<Gait>,
    /// Version 2: the time of the last observation (a decision).
    last_observation_s: Option<f64>,
    /// Version 2: the time of the decision that asked for the last switch.
    switch_decision_s: Option<f64>,
}

impl ObservationBuilder {
    /// A builder for `layout`, at the start of an episode.
    #[must_use]
    pub fn new(layout: ObservationLayout) -> Self {
        Self {
            layout,
            history: VecDeque::with_capacity(HISTORY_CAPACITY),
            last_switch_s: None,
            switches_seen: 0,
            fallbacks_seen: 0,
            pending_seen: None,
            last_observation_s: None,
            switch_decision_s: None,
        }
    }

    /// The layout.
    #[must_use]
    pub fn layout(&self) -> &ObservationLayout {
        &self.layout
    }

    /// Back to the start of an episode (with a fresh controller: its counters at zero).
    pub fn reset(&mut self) {
        self.history.clear();
        self.last_switch_s = None;
        self.switches_seen = 0;
        self.fallbacks_seen = 0;
        self.pending_seen = None;
        self.last_observation_s = None;
        self.switch_decision_s = None;
    }

    /// Records the CoM at `now` in `history` and returns its progress over each
    /// [`HISTORY_WINDOWS_S`].
    fn record_progress(history: &mut VecDeque<(f64, f64)>, now: f64, com_x: f64) -> [f64; 3] {
        if history
            .back()
            .is_none_or(|&(t_last, _)| now > t_last + 1e-9)
        {
            if history.len() == HISTORY_CAPACITY {
                history.pop_front();
            }
            history.push_back((now, com_x));
        }
        HISTORY_WINDOWS_S.map(|window| {
            history
                .iter()
                .rev()
                .find(|&&(t, _)| t <= now - window + 1e-9)
                .map_or(0.0, |&(_, x)| com_x - x)
        })
    }

    /// Writes the observation of `inputs` into `out` (length [`ObservationLayout::len`]) and
    /// records what the next one needs. The first call of an episode starts its clock: the
    /// time since the last switch counts from it. A NaN/inf entry (a diverged simulation) is
    /// written as 0, so that the last observation of a failed episode is still a number.
    ///
    /// # Errors
    /// [`Error::Shape`] for a wrong `out` or `inputs.ground` length (nothing is recorded).
    pub fn observe(&mut self, inputs: &ObservationInputs<'_>, out: &mut [f32]) -> Result<()> {
        let layout = &self.layout;
        if out.len() != layout.len() {
            return Err(Error::Shape {
                name: "observation",
                expected: layout.len(),
                got: out.len(),
            });
        }
        let strip = layout.strip_m.len();
        if inputs.ground.len() != strip + 1 {
            return Err(Error::Shape {
                name: "ground",
                expected: strip + 1,
                got: inputs.ground.len(),
            });
        }
        let q = &inputs.base_qpos;
        let qd = &inputs.base_qvel;
        let [roll, pitch, yaw] = euler_zyx([q[3], q[4], q[5], q[6]]);
        let (s, c) = yaw.sin_cos();
        let now = inputs.time_s;
        let last_switch = *self.last_switch_s.get_or_insert(now);
        let progress = Self::record_progress(&mut self.history, now, inputs.com_x);
        let fallbacks = inputs.mpc_fallbacks.saturating_sub(self.fallbacks_seen) as f64;
        self.fallbacks_seen = inputs.mpc_fallbacks;
        let phase = if inputs.phase.is_finite() {
            inputs.phase
        } else {
            0.0
        };
        let cost = if inputs.mpc_cost.is_finite() {
            inputs.mpc_cost.max(0.0).ln_1p()
        } else {
            0.0
        };
        let ground = inputs.ground;
        let k = layout.gaits.len();
        let mut values = [0.0f64; HEAD + 8];
        values[..HEAD].copy_from_slice(&[
            c * qd[0] + s * qd[1],
            -s * qd[0] + c * qd[1],
            qd[2],
            qd[3],
            qd[4],
            qd[5],
            roll,
            pitch,
            q[2] - ground[0],
            inputs.command[0],
            inputs.command[1],
            inputs.command[2],
        ]);
        let angle = 2.0 * std::f64::consts::PI * phase;
        values[HEAD..].copy_from_slice(&[
            angle.sin(),
            angle.cos(),
            (now - last_switch).min(MAX_TIME_SINCE_SWITCH_S),
            progress[0],
            progress[1],
            progress[2],
            fallbacks,
            cost,
        ]);
        let finite = |v: f64| {
            let v = v as f32;
            if v.is_finite() {
                v
            } else {
                0.0
            }
        };
        for (o, v) in out[..HEAD].iter_mut().zip(&values[..HEAD]) {
            *o = finite(*v);
        }
        for (o, g) in out[HEAD..HEAD + k].iter_mut().zip(&layout.gaits) {
            *o = if *g == inputs.gait { 1.0 } else { 0.0 };
        }
        for (o, v) in out[HEAD + k..HEAD + k + 8].iter_mut().zip(&values[HEAD..]) {
            *o = finite(*v);
        }
        for (o, h) in out[HEAD + k + 8..].iter_mut().zip(&ground[1..]) {
            *o = finite(h - ground[0]);
        }
        // After the observation (version 1's order, see the module docs).
        if inputs.gait_switches > self.switches_seen {
            self.last_switch_s = Some(now);
        }
        self.switches_seen = inputs.gait_switches;
        Ok(())
    }

    /// [`observe`](Self::observe) with the controller's own gait, phase, counters and terrain
    /// map (the ground under the torso and along the strip).
    ///
    /// # Errors
    /// As [`observe`](Self::observe).
    pub fn observe_controller<C: ObservedController + ?Sized>(
        &mut self,
        controller: &C,
        base: &BaseMeasurement,
        command: [f64; 3],
        out: &mut [f32],
    ) -> Result<()> {
        if self.layout.version == 2 {
            return self.observe_v2(controller, base, out);
        }
        let q = &base.qpos;
        let [_, _, yaw] = euler_zyx([q[3], q[4], q[5], q[6]]);
        let terrain = controller.terrain();
        let ground: Vec<f64> = strip_points(q[0], q[1], yaw, &self.layout.strip_m)
            .iter()
            .map(|[x, y]| terrain.height(*x, *y))
            .collect();
        let inputs = ObservationInputs {
            base_qpos: base.qpos,
            base_qvel: base.qvel,
            com_x: base.com_x,
            time_s: base.time_s,
            command,
            gait: controller.gait(),
            phase: controller.gait_phase(),
            mpc_fallbacks: controller.mpc_fallbacks(),
            mpc_cost: controller.last_mpc_cost(),
            gait_switches: controller.gait_switches(),
            ground: &ground,
        };
        self.observe(&inputs, out)
    }
}

impl ObservationBuilder {
    /// Version 2's observation of `controller` at `base` (the module docs; the command entry is
    /// the controller's own tracked command).
    fn observe_v2<C: ObservedController + ?Sized>(
        &mut self,
        controller: &C,
        base: &BaseMeasurement,
        out: &mut [f32],
    ) -> Result<()> {
        let layout = &self.layout;
        if out.len() != layout.len() {
            return Err(Error::Shape {
                name: "observation",
                expected: layout.len(),
                got: out.len(),
            });
        }
        let k = layout.gaits.len();
        let q = &base.qpos;
        let qd = &base.qvel;
        let [roll, pitch, yaw] = euler_zyx([q[3], q[4], q[5], q[6]]);
        let (s, c) = yaw.sin_cos();
        let now = base.time_s;
        let terrain = controller.terrain();
        let ground = terrain.height(q[0], q[1]);
        // The decision that asked for a switch is the last one before the observation that
        // first sees its target pending (or, for a switch made within one period, its count).
        let pending = controller.pending_gait();
        let switches = controller.gait_switches();
        let asked = (pending.is_some() && pending != self.pending_seen)
            || (switches > self.switches_seen && self.pending_seen.is_none());
        let previous = self.last_observation_s.unwrap_or(now);
        if asked || self.switch_decision_s.is_none() {
            self.switch_decision_s = Some(previous);
        }
        let since = now - self.switch_decision_s.unwrap_or(now);
        self.pending_seen = pending;
        self.switches_seen = switches;
        self.last_observation_s = Some(now);
        let progress = Self::record_progress(&mut self.history, now, base.com_x);
        let fallbacks = controller
            .mpc_fallbacks()
            .saturating_sub(self.fallbacks_seen) as f64;
        self.fallbacks_seen = controller.mpc_fallbacks();
        let phase = controller.gait_phase();
        let phase = if phase.is_finite() { phase } else { 0.0 };
        let cost = controller.last_mpc_cost();
        let cost = if cost.is_finite() {
            cost.max(0.0).ln_1p()
        } else {
            0.0
        };
        let tracked = controller.tracked_command();
        let angle = 2.0 * std::f64::consts::PI * phase;
        let slope = controller
            .slope_ahead(SLOPE_AHEAD_M)
            .filter(|v| v.is_finite())
            .unwrap_or(0.0);
        let mut features = [0.0f64; terrain_features::LEN];
        terrain_features::summarize(terrain, q[0], q[1], yaw, ground, &mut features);
        let gait = controller.gait();
        let mut values: Vec<f64> = Vec::with_capacity(layout.len());
        values.extend_from_slice(&[
            c * qd[0] + s * qd[1],
            -s * qd[0] + c * qd[1],
            qd[2],
            qd[3],
            qd[4],
            qd[5],
            roll,
            pitch,
            q[2] - ground,
            tracked[0],
            tracked[1],
            tracked[2],
        ]);
        values.extend(layout.gaits.iter().map(|g| f64::from(u8::from(*g == gait))));
        values.extend(
            layout
                .gaits
                .iter()
                .map(|g| f64::from(u8::from(Some(*g) == pending))),
        );
        values.extend_from_slice(&[
            f64::from(u8::from(pending.is_some())),
            angle.sin(),
            angle.cos(),
            since.min(MAX_TIME_SINCE_SWITCH_S),
            progress[0],
            progress[1],
            progress[2],
            fallbacks,
            cost,
            slope,
        ]);
        values.extend_from_slice(&features);
        debug_assert_eq!(values.len(), out.len());
        debug_assert_eq!(
            values.len(),
            HEAD + 2 * k + V2_MIDDLE + terrain_features::LEN
        );
        for (o, v) in out.iter_mut().zip(&values) {
            let v = *v as f32;
            *o = if v.is_finite() { v } else { 0.0 };
        }
        Ok(())
    }
}

/// What [`ObservationBuilder::observe_controller`] reads of a running controller: the
/// observation's entries that the controller, not the measurement, knows.
///
/// [`crate::control::Controller`] implements it; the observation depends on this view, not on
/// the controller, so that the controller can own a decider that builds observations.
pub trait ObservedController {
    /// The gait running.
    fn gait(&self) -> Gait;
    /// The gait clock's cycle phase in [0, 1).
    fn gait_phase(&self) -> f64;
    /// MPC solves that fell back (no solution) since the controller started.
    fn mpc_fallbacks(&self) -> u64;
    /// Gait switches made since the controller started.
    fn gait_switches(&self) -> u64;
    /// The objective of the last successful MPC solve (0 before any).
    fn last_mpc_cost(&self) -> f64;
    /// The terrain map the controller plans on.
    fn terrain(&self) -> &TerrainMap;
    /// The target of the pending gait switch (None: none pending).
    fn pending_gait(&self) -> Option<Gait>;
    /// The command the controller tracks now: vx, vy [m/s] (heading frame), yaw rate [rad/s]
    /// (ramped towards the request, with the position correction).
    fn tracked_command(&self) -> [f64; 3];
    /// Slope of the terrain ahead along the heading over `distance` \[m\] \[rad\] (positive
    /// uphill); `None` before the first step.
    fn slope_ahead(&self, distance: f64) -> Option<f64>;
}

/// The floating base as measured at a decision (what [`ObservationInputs`] takes from outside
/// the controller).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BaseMeasurement {
    /// MuJoCo `qpos[0..7]`: position, quaternion (w, x, y, z).
    pub qpos: [f64; 7],
    /// MuJoCo `qvel[0..6]`: linear velocity (world), angular velocity (body).
    pub qvel: [f64; 6],
    /// The whole robot's centre of mass, world x \[m\].
    pub com_x: f64,
    /// Time \[s\].
    pub time_s: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> ObservationLayout {
        ObservationLayout::new(vec![Gait::Trot, Gait::Bound], vec![0.5, 1.0])
            .unwrap_or_else(|e| panic!("{e}"))
    }

    fn inputs<'a>(time_s: f64, com_x: f64, ground: &'a [f64]) -> ObservationInputs<'a> {
        // Yawed 90° (quaternion of a rotation about z by π/2), moving along world +y.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        ObservationInputs {
            base_qpos: [1.0, 2.0, 0.6, h, 0.0, 0.0, h],
            base_qvel: [0.0, 1.5, 0.1, 0.2, 0.3, 0.4],
            com_x,
            time_s,
            command: [1.2, 0.0, -0.3],
            gait: Gait::Bound,
            phase: 0.25,
            mpc_fallbacks: 2,
            mpc_cost: std::f64::consts::E - 1.0,
            gait_switches: 0,
            ground,
        }
    }

    #[test]
    fn names_count_and_order_follow_the_layout() {
        let l = layout();
        let names = l.names();
        assert_eq!(names.len(), l.len());
        assert_eq!(l.len(), 24);
        assert_eq!(names[12], "gait_trot");
        assert_eq!(names[13], "gait_bound");
        assert_eq!(names[17], "progress_0.5s");
        assert_eq!(names[22], "terrain_ahead_0.50m");
        assert_eq!(names[23], "terrain_ahead_1.00m");
    }

    #[test]
    fn a_crafted_state_gives_the_hand_computed_observation() {
        let mut b = ObservationBuilder::new(layout());
        let ground = [0.1, 0.3, 0.05];
        let mut out = vec![0.0f32; 24];
        b.observe(&inputs(10.0, 5.0, &ground), &mut out)
            .unwrap_or_else(|e| panic!("{e}"));
        let want: [f64; 24] = [
            1.5, 0.0, 0.1, // world +y is heading-frame +x at yaw 90°
            0.2, 0.3, 0.4, 0.0, 0.0, 0.5, // height 0.6 − 0.1
            1.2, 0.0, -0.3, 0.0, 1.0, // bound
            1.0, 0.0, // phase 0.25: sin 1, cos 0
            0.0, // the first observation starts the switch clock
            0.0, 0.0, 0.0, // no history yet
            2.0, // every fallback is new
            1.0, // log(1 + e − 1)
            0.2, -0.05,
        ];
        for (i, (o, w)) in out.iter().zip(want).enumerate() {
            assert!((f64::from(*o) - w).abs() < 1e-6, "entry {i}: {o} vs {w}");
        }
        // Half a second later, 0.4 m further, one more fallback, a switch made.
        let mut next = inputs(10.5, 5.4, &ground);
        next.mpc_fallbacks = 3;
        next.gait_switches = 1;
        b.observe(&next, &mut out).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            (out[16] - 0.5).abs() < 1e-6,
            "time since switch {}",
            out[16]
        );
        assert!((out[17] - 0.4).abs() < 1e-6, "progress 0.5 s {}", out[17]);
        assert_eq!(out[18], 0.0, "no sample 1 s back");
        assert_eq!(out[20], 1.0, "one new fallback");
        // The switch counted at the previous decision restarts the clock from then.
        let mut later = inputs(10.75, 5.6, &ground);
        later.mpc_fallbacks = 3;
        later.gait_switches = 1;
        b.observe(&later, &mut out)
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(
            (out[16] - 0.25).abs() < 1e-6,
            "time since switch {}",
            out[16]
        );
        assert_eq!(out[20], 0.0);
        // Reset: a new episode.
        b.reset();
        b.observe(&inputs(0.0, 0.0, &ground), &mut out)
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(out[16], 0.0);
        assert_eq!(out[17], 0.0);
    }

    #[test]
    fn non_finite_inputs_become_zero_and_bad_lengths_are_refused() {
        let mut b = ObservationBuilder::new(layout());
        let ground = [0.1, f64::NAN, 0.05];
        let mut out = vec![9.0f32; 24];
        let mut bad = inputs(1.0, 0.0, &ground);
        bad.base_qvel[3] = f64::INFINITY;
        bad.phase = f64::NAN;
        bad.mpc_cost = f64::NAN;
        b.observe(&bad, &mut out).unwrap_or_else(|e| panic!("{e}"));
        assert!(out.iter().all(|v| v.is_finite()));
        assert_eq!(out[3], 0.0);
        assert_eq!(out[22], 0.0);
        let mut short = vec![0.0f32; 23];
        assert!(matches!(
            b.observe(&inputs(2.0, 0.0, &[0.0, 0.0, 0.0]), &mut short),
            Err(Error::Shape { .. })
        ));
        assert!(matches!(
            b.observe(&inputs(2.0, 0.0, &[0.0]), &mut out),
            Err(Error::Shape { .. })
        ));
    }

    #[test]
    fn bad_layouts_are_refused() {
        assert!(ObservationLayout::new(vec![Gait::Trot], vec![0.5]).is_err());
        assert!(ObservationLayout::new(vec![Gait::Trot, Gait::Trot], vec![0.5]).is_err());
        assert!(ObservationLayout::new(vec![Gait::Trot, Gait::Bound], vec![]).is_err());
        assert!(ObservationLayout::new(vec![Gait::Trot, Gait::Bound], vec![6.0]).is_err());
        assert!(ObservationLayout::new(vec![Gait::Trot, Gait::Bound], vec![f64::NAN]).is_err());
    }

    #[test]
    fn the_history_keeps_its_capacity() {
        let mut b = ObservationBuilder::new(layout());
        let ground = [0.0; 3];
        let mut out = vec![0.0f32; 24];
        for k in 0..200 {
            let t = 0.25 * f64::from(k);
            b.observe(&inputs(t, t, &ground), &mut out)
                .unwrap_or_else(|e| panic!("{e}"));
        }
        assert_eq!(b.history.len(), HISTORY_CAPACITY);
        assert!((out[19] - 2.0).abs() < 1e-5, "2 s progress {}", out[19]);
    }
}
