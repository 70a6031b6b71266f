//! The ground's friction coefficient, estimated online from stance feet that slide.
//!
//! The MPC's friction pyramid and the foothold search's cone test both use a μ. Planned with a
//! μ above the ground's, the forces leave the real cone and the feet slide: on the paper's
//! course (trot, feet at μ 0.5, the controller assuming 0.6) 4 of 10 courses were lost on the
//! incline, and told μ 0.45 the same controller climbed all four.
//!
//! A loaded stance foot that slides says that the ground's μ is below the tangential-to-normal
//! ratio of the force it was pushing with. So on each slip the estimate drops to
//! [`FrictionConfig::margin`] below the smaller of itself and the largest ratio commanded during
//! the slip, never under [`FrictionConfig::floor`]. It does not rise again: the ground's
//! friction does not come back by itself on one course, and a rising estimate would spend
//! another fall finding it again.
//!
//! A slip is a stance foot that
//! - is planned in stance and on the ground (the controller's touchdown test), past its first
//!   [`FrictionConfig::settle_s`] of stance and not within as long of its lift-off (touchdown's
//!   impact and roll, and the unloading before lift-off, move feet that do not slide);
//! - pushes at least [`FrictionConfig::min_load`] along the ground's normal, at a
//!   tangential-to-normal ratio within [`FrictionConfig::edge_band`] of the estimate (friction
//!   gives way only to a force at the cone's edge; a foot that moves under a gentle push rolled
//!   off an edge or sank);
//! - moves along the ground faster than [`FrictionConfig::slip_speed`] for
//!   [`FrictionConfig::slip_s`] in a row, within 60° of the opposite of its tangential force
//!   (friction opposes a slide; a foot moving with its push is dragged).
//!
//! One slip is counted per stance. The settings were chosen on the paper's course, trot,
//! seeds 0–19, feet at μ 0.4–1.2 (README, "Robustness").

use crate::error::{Error, Result};

/// Settings of the friction estimate (see each field for its unit and default).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrictionConfig {
    /// Speed along the ground above which a loaded stance foot slides [m/s]; default 0.3.
    pub slip_speed: f64,
    /// How long a foot must slide in a row to count \[s\]; default 0.02 (10 physics steps).
    pub slip_s: f64,
    /// Stance time after touchdown before sliding counts, and before lift-off after which it no
    /// longer does \[s\]; default 0.05.
    pub settle_s: f64,
    /// Least normal force for a foot to count as loaded \[N\]; default 40 (an eighth of the
    /// robot's weight).
    pub min_load: f64,
    /// How far below the slipping ratio the estimate drops [-]; default 0.05.
    pub margin: f64,
    /// A slide counts only when the ratio commanded was within this of the estimate (the force
    /// at the cone's edge) [-]; default 0.1.
    pub edge_band: f64,
    /// Least cosine between the foot's slide and the opposite of its tangential force for the
    /// slide to count [-]; default 0.5 (within 60°).
    pub min_alignment: f64,
    /// Lowest estimate [-]; default 0.35.
    pub floor: f64,
}

impl Default for FrictionConfig {
    fn default() -> Self {
        Self {
            slip_speed: 0.3,
            slip_s: 0.02,
            settle_s: 0.05,
            min_load: 40.0,
            margin: 0.05,
            edge_band: 0.1,
            min_alignment: 0.5,
            floor: 0.35,
        }
    }
}

impl FrictionConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the field and its allowed range.
    pub fn validate(&self) -> Result<()> {
        let range = crate::error::check_range;
        range("friction.slip_speed", self.slip_speed, 1e-3, 10.0)?;
        range("friction.slip_s", self.slip_s, 0.0, 1.0)?;
        range("friction.settle_s", self.settle_s, 0.0, 1.0)?;
        range("friction.min_load", self.min_load, 0.0, 1e4)?;
        range("friction.margin", self.margin, 0.0, 1.0)?;
        range("friction.edge_band", self.edge_band, 0.0, 5.0)?;
        range("friction.min_alignment", self.min_alignment, -1.0, 1.0)?;
        range("friction.floor", self.floor, 0.01, 5.0)
    }
}

/// One stance leg's reading for a step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StanceFoot {
    /// Whether the foot is planned in stance and on the ground.
    pub down: bool,
    /// The foot's speed along the ground [m/s].
    pub tangential_speed: f64,
    /// The commanded force's component along the ground's normal \[N\].
    pub normal_force: f64,
    /// The commanded force's component along the ground \[N\].
    pub tangential_force: f64,
    /// Time until the leg's planned lift-off \[s\].
    pub lift_off_in: f64,
    /// Cosine of the angle between the foot's velocity along the ground and the opposite of the
    /// commanded tangential force (1: the foot gives way to the push) [-].
    pub against_force: f64,
}

impl StanceFoot {
    /// A leg that is not down (in swing, or planned in stance but not on the ground yet).
    pub const AIR: Self = Self {
        down: false,
        tangential_speed: 0.0,
        normal_force: 0.0,
        tangential_force: 0.0,
        lift_off_in: 0.0,
        against_force: 0.0,
    };
}

/// Per leg: how long it has been down and sliding.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct LegSlip {
    stance_s: f64,
    slip_s: f64,
    /// Largest tangential-to-normal ratio commanded while sliding.
    ratio: f64,
    counted: bool,
}

/// The online estimate ([module docs](self)).
#[derive(Debug, Clone, PartialEq)]
pub struct FrictionEstimate {
    config: FrictionConfig,
    estimate: f64,
    legs: [LegSlip; 4],
    slips: u64,
}

impl FrictionEstimate {
    /// Starts at `nominal` (the μ the controller was configured with).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for an invalid config or a `nominal` outside (0, 5].
    pub fn new(config: FrictionConfig, nominal: f64) -> Result<Self> {
        config.validate()?;
        if !(nominal.is_finite() && nominal > 0.0 && nominal <= 5.0) {
            return Err(Error::InvalidConfig {
                field: "mu",
                reason: format!("must be in (0, 5], got {nominal}"),
            });
        }
        Ok(Self {
            config,
            estimate: nominal,
            legs: [LegSlip::default(); 4],
            slips: 0,
        })
    }

    /// The current estimate of μ.
    #[must_use]
    pub fn mu(&self) -> f64 {
        self.estimate
    }

    /// Slips counted so far.
    #[must_use]
    pub fn slips(&self) -> u64 {
        self.slips
    }

    /// Takes one step's readings (`dt` \[s\]); returns whether the estimate changed.
    pub fn update(&mut self, feet: &[StanceFoot; 4], dt: f64) -> bool {
        let c = self.config;
        let before = self.estimate;
        for (leg, foot) in self.legs.iter_mut().zip(feet) {
            if !foot.down {
                *leg = LegSlip::default();
                continue;
            }
            leg.stance_s += dt;
            let loaded = foot.normal_force >= c.min_load.max(f64::MIN_POSITIVE);
            // Touchdown's impact and roll, and the unloading before lift-off, move a foot that is
            // not sliding.
            let settled = leg.stance_s > c.settle_s && foot.lift_off_in > c.settle_s;
            // Friction opposes sliding, so a foot giving way moves against the force it pushes
            // the ground with; one that moves with it is dragged, not slipping.
            let gives_way = foot.against_force >= c.min_alignment;
            let sliding = loaded && settled && gives_way && foot.tangential_speed > c.slip_speed;
            if !sliding {
                leg.slip_s = 0.0;
                leg.ratio = 0.0;
                continue;
            }
            leg.slip_s += dt;
            leg.ratio = leg.ratio.max(foot.tangential_force / foot.normal_force);
            // Friction gives way only to a force at the cone's edge: a foot that slides under a
            // steep-enough push says μ is lower; one that slides under a gentle push rolled off
            // an edge or sank, and says nothing of μ.
            let at_edge = leg.ratio >= self.estimate - c.edge_band;
            if !leg.counted && leg.slip_s >= c.slip_s && at_edge {
                leg.counted = true;
                self.slips += 1;
                let dropped = (self.estimate.min(leg.ratio) - c.margin).max(c.floor);
                self.estimate = self.estimate.min(dropped);
            }
        }
        self.estimate != before
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn foot(speed: f64, fn_: f64, ft: f64) -> StanceFoot {
        StanceFoot {
            down: true,
            tangential_speed: speed,
            normal_force: fn_,
            tangential_force: ft,
            lift_off_in: 1.0,
            against_force: 1.0,
        }
    }

    const AIR: StanceFoot = StanceFoot::AIR;

    fn run(est: &mut FrictionEstimate, feet: [StanceFoot; 4], steps: usize) {
        for _ in 0..steps {
            est.update(&feet, 0.002);
        }
    }

    #[test]
    fn a_loaded_foot_sliding_drops_the_estimate_below_its_ratio() {
        let mut est =
            FrictionEstimate::new(FrictionConfig::default(), 0.6).expect("valid defaults");
        // Settle (25 steps = 0.05 s) held, then slide at ratio 0.55 for 0.02 s.
        run(&mut est, [foot(0.0, 150.0, 80.0), AIR, AIR, AIR], 26);
        assert_eq!(est.mu(), 0.6);
        run(&mut est, [foot(0.5, 150.0, 82.5), AIR, AIR, AIR], 11);
        assert!((est.mu() - 0.5).abs() < 1e-12, "{}", est.mu());
        assert_eq!(est.slips(), 1);
        // The same stance slides on: counted once.
        run(&mut est, [foot(0.5, 150.0, 82.5), AIR, AIR, AIR], 50);
        assert_eq!(est.slips(), 1);
        // The next stance slides at ratio 0.45, near the estimate's edge: lower again.
        run(&mut est, [AIR; 4], 1);
        run(&mut est, [foot(0.5, 150.0, 67.5), AIR, AIR, AIR], 60);
        assert_eq!(est.slips(), 2);
        assert!((est.mu() - 0.4).abs() < 1e-12, "{}", est.mu());
        // One sliding under a gentle push (ratio 0.1) says nothing of μ.
        run(&mut est, [AIR; 4], 1);
        run(&mut est, [foot(0.5, 150.0, 15.0), AIR, AIR, AIR], 60);
        assert_eq!(est.slips(), 2);
        // Nor one moving with its push (dragged, not giving way).
        run(&mut est, [AIR; 4], 1);
        let dragged = StanceFoot {
            against_force: -0.9,
            ..foot(0.5, 150.0, 60.0)
        };
        run(&mut est, [dragged, AIR, AIR, AIR], 60);
        assert_eq!(est.slips(), 2);
        // Never under the floor.
        for _ in 0..5 {
            run(&mut est, [AIR; 4], 1);
            let at_edge = foot(0.5, 150.0, 150.0 * est.mu());
            run(&mut est, [at_edge, AIR, AIR, AIR], 60);
        }
        assert_eq!(est.mu(), FrictionConfig::default().floor);
    }

    #[test]
    fn touchdown_unloaded_slow_and_brief_slides_are_not_slips() {
        let mut est =
            FrictionEstimate::new(FrictionConfig::default(), 0.6).expect("valid defaults");
        // Sliding from touchdown on: only after settle_s does it count.
        run(&mut est, [foot(0.5, 150.0, 80.0), AIR, AIR, AIR], 20);
        assert_eq!(est.slips(), 0);
        // Unloaded, slow, or sliding for less than slip_s in a row.
        run(&mut est, [AIR; 4], 1);
        run(
            &mut est,
            [foot(0.5, 10.0, 5.0), foot(0.1, 150.0, 80.0), AIR, AIR],
            100,
        );
        for _ in 0..10 {
            run(&mut est, [foot(0.5, 150.0, 80.0), AIR, AIR, AIR], 5);
            run(&mut est, [foot(0.0, 150.0, 80.0), AIR, AIR, AIR], 1);
        }
        assert_eq!(est.slips(), 0);
        assert_eq!(est.mu(), 0.6);
    }

    #[test]
    fn bad_settings_are_named() {
        let bad = FrictionConfig {
            floor: 0.0,
            ..FrictionConfig::default()
        };
        let err = FrictionEstimate::new(bad, 0.6).expect_err("a zero floor");
        assert!(err.to_string().contains("friction.floor"), "{err}");
        assert!(FrictionEstimate::new(FrictionConfig::default(), f64::NAN).is_err());
    }
}
