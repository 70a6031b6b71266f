//! Gait selectors: rules that pick the gait from what the robot has done.
//!
//! [`StallTimer`] is the paper's rule (§V): run a fast gait (bound); when the torso's
//! displacement along the course over the last `window_s` seconds falls below `epsilon_m`, the
//! fast gait has stalled (typically on an incline or rough ground) and the robot switches to a
//! slower, more stable gait (trot), for good.
//!
//! The same displacement signal ([`DisplacementHistory`]) is what a learned selector observes.
//!
//! Every arm of the gait-selection benchmark is a [`GaitSelector`]: at each decision period it
//! gets a [`SelectorInput`] (the environment's observation, and what the rules need) and returns
//! the gait to run. [`FixedGait`], [`StallTimer`], [`SlopeSelector`] and [`SegmentOracle`]
//! implement it here; a learned policy implements it too.

use std::collections::VecDeque;

use crate::error::{Error, Result};
use crate::gait::Gait;

/// Settings of the [`StallTimer`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StallTimerConfig {
    /// The window T over which displacement is measured \[s\], in (0, 60]; default 0.5.
    pub window_s: f64,
    /// The stall threshold ε on the displacement over the window \[m\], in [0, 10]; default 0.02.
    pub epsilon_m: f64,
    /// Time after start before the rule may fire \[s\], in [0, 600]; default 1.0. From rest the
    /// displacement over the first window is small however well the gait runs (the command
    /// ramps up): without a grace time the rule fires at once.
    pub grace_s: f64,
    /// The gait started in; default bound.
    pub from: Gait,
    /// The gait switched to on a stall; default trot.
    pub to: Gait,
}

impl Default for StallTimerConfig {
    fn default() -> Self {
        Self {
            window_s: 0.5,
            epsilon_m: 0.02,
            grace_s: 1.0,
            from: Gait::Bound,
            to: Gait::Trot,
        }
    }
}

impl StallTimerConfig {
    /// Checks every field.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the field and its allowed range.
    pub fn validate(&self) -> Result<()> {
        let check = |field: &'static str, v: f64, lo: f64, hi: f64, lo_open: bool| {
            let ok = v.is_finite() && v <= hi && (v > lo || (!lo_open && v == lo));
            if ok {
                Ok(())
            } else {
                let open = if lo_open { "(" } else { "[" };
                Err(Error::InvalidConfig {
                    field,
                    reason: format!("must be in {open}{lo}, {hi}], got {v}"),
                })
            }
        };
        check("window_s", self.window_s, 0.0, 60.0, true)?;
        check("epsilon_m", self.epsilon_m, 0.0, 10.0, false)?;
        check("grace_s", self.grace_s, 0.0, 600.0, false)
    }
}

/// Progress samples (time, distance along the course) kept over a bounded span, answering
/// "how far did the torso move over the last T seconds".
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DisplacementHistory {
    samples: VecDeque<(f64, f64)>,
    span_s: f64,
}

impl DisplacementHistory {
    /// A history answering for windows up to `span_s` seconds.
    #[must_use]
    pub fn new(span_s: f64) -> Self {
        Self {
            samples: VecDeque::new(),
            span_s,
        }
    }

    /// Records `progress` \[m\] at time `t` \[s\] (times must not decrease; an earlier time clears
    /// the history, as after a reset).
    pub fn push(&mut self, t: f64, progress: f64) {
        if self.samples.back().is_some_and(|&(last, _)| t < last) {
            self.samples.clear();
        }
        self.samples.push_back((t, progress));
        // Keep one sample at or before t − span so a full window always has its start.
        while self.samples.len() >= 2 && self.samples[1].0 <= t - self.span_s {
            self.samples.pop_front();
        }
    }

    /// Progress over the last `window_s` seconds \[m\]: now minus the latest sample at or before
    /// `now − window_s`; `None` until the history spans the window.
    #[must_use]
    pub fn displacement(&self, window_s: f64) -> Option<f64> {
        let &(t_now, x_now) = self.samples.back()?;
        let start = t_now - window_s;
        // Rounding: a sample within a nanosecond of the window start counts as at it.
        let &(_, x_then) = self
            .samples
            .iter()
            .rev()
            .find(|&&(t, _)| t <= start + 1e-9)?;
        Some(x_now - x_then)
    }

    /// Drops every sample.
    pub fn clear(&mut self) {
        self.samples.clear();
    }
}

/// The paper's stall-timer gait selector (module docs).
#[derive(Debug, Clone, PartialEq)]
pub struct StallTimer {
    config: StallTimerConfig,
    history: DisplacementHistory,
    /// When the rule fired [s].
    fired_at: Option<f64>,
}

impl StallTimer {
    /// A stall timer with `config`.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] from [`StallTimerConfig::validate`].
    pub fn new(config: StallTimerConfig) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            history: DisplacementHistory::new(config.window_s),
            config,
            fired_at: None,
        })
    }

    /// Its settings.
    #[must_use]
    pub fn config(&self) -> &StallTimerConfig {
        &self.config
    }

    /// Records the torso's `progress` along the course \[m\] at time `t` \[s\] and returns the
    /// gait to run: `from` until a stall, `to` from then on.
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a NaN/inf `t` or `progress`; the timer is then unchanged.
    pub fn update(&mut self, t: f64, progress: f64) -> Result<Gait> {
        crate::error::check_finite("t", &[t])?;
        crate::error::check_finite("progress", &[progress])?;
        self.history.push(t, progress);
        if self.fired_at.is_none() && t >= self.config.grace_s {
            if let Some(d) = self.history.displacement(self.config.window_s) {
                if d < self.config.epsilon_m {
                    self.fired_at = Some(t);
                }
            }
        }
        Ok(self.gait())
    }

    /// The gait the rule now selects.
    #[must_use]
    pub fn gait(&self) -> Gait {
        if self.fired_at.is_some() {
            self.config.to
        } else {
            self.config.from
        }
    }

    /// When the rule fired \[s\], if it has.
    #[must_use]
    pub fn fired_at(&self) -> Option<f64> {
        self.fired_at
    }

    /// Back to the start: `from`, empty history.
    pub fn reset(&mut self) {
        self.history.clear();
        self.fired_at = None;
    }
}

/// Settings of the [`SlopeSelector`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlopeSelectorConfig {
    /// Slope of the ground ahead above which the slow gait runs \[rad\], in (0, π/2); default
    /// 10° (0.1745).
    pub threshold_rad: f64,
    /// Hysteresis: the fast gait comes back only below `threshold_rad − hysteresis_rad` \[rad\],
    /// in [0, threshold]; default 5° (0.0873).
    pub hysteresis_rad: f64,
    /// Time the slope must stay below the lower threshold before switching back \[s\], in
    /// [0, 60]; default 1.0.
    pub hold_s: f64,
    /// The fast gait (flat ground); default bound.
    pub fast: Gait,
    /// The slow gait (slopes); default trot.
    pub slow: Gait,
}

impl Default for SlopeSelectorConfig {
    fn default() -> Self {
        Self {
            threshold_rad: 10f64.to_radians(),
            hysteresis_rad: 5f64.to_radians(),
            hold_s: 1.0,
            fast: Gait::Bound,
            slow: Gait::Trot,
        }
    }
}

/// A perception-based gait selector (the paper's future work, in its simplest form): it looks
/// at the terrain map ahead of the robot instead of waiting for the fast gait to stall. Slow
/// gait while the ground ahead is steeper than the threshold; fast gait again once it has been
/// gentler than the threshold minus the hysteresis for `hold_s`.
#[derive(Debug, Clone, PartialEq)]
pub struct SlopeSelector {
    config: SlopeSelectorConfig,
    gait: Gait,
    gentle_since: Option<f64>,
}

impl SlopeSelector {
    /// A selector with `config`, starting in the fast gait.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the field and its allowed range.
    pub fn new(config: SlopeSelectorConfig) -> Result<Self> {
        let half_pi = std::f64::consts::FRAC_PI_2;
        if !(config.threshold_rad.is_finite()
            && config.threshold_rad > 0.0
            && config.threshold_rad < half_pi)
        {
            return Err(Error::InvalidConfig {
                field: "threshold_rad",
                reason: format!("must be in (0, π/2), got {}", config.threshold_rad),
            });
        }
        if !(config.hysteresis_rad.is_finite()
            && (0.0..=config.threshold_rad).contains(&config.hysteresis_rad))
        {
            return Err(Error::InvalidConfig {
                field: "hysteresis_rad",
                reason: format!(
                    "must be in [0, threshold_rad = {}], got {}",
                    config.threshold_rad, config.hysteresis_rad
                ),
            });
        }
        if !(config.hold_s.is_finite() && (0.0..=60.0).contains(&config.hold_s)) {
            return Err(Error::InvalidConfig {
                field: "hold_s",
                reason: format!("must be in [0, 60], got {}", config.hold_s),
            });
        }
        Ok(Self {
            gait: config.fast,
            config,
            gentle_since: None,
        })
    }

    /// Records the slope of the ground ahead \[rad\] (its magnitude counts: up or down) at time
    /// `t` \[s\]; returns the gait to run.
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a NaN/inf input; the selector is then unchanged.
    pub fn update(&mut self, t: f64, slope_rad: f64) -> Result<Gait> {
        crate::error::check_finite("t", &[t])?;
        crate::error::check_finite("slope_rad", &[slope_rad])?;
        let slope = slope_rad.abs();
        if slope > self.config.threshold_rad {
            self.gait = self.config.slow;
            self.gentle_since = None;
        } else if self.gait == self.config.slow
            && slope < self.config.threshold_rad - self.config.hysteresis_rad
        {
            let since = *self.gentle_since.get_or_insert(t);
            if t - since >= self.config.hold_s {
                self.gait = self.config.fast;
                self.gentle_since = None;
            }
        } else {
            self.gentle_since = None;
        }
        Ok(self.gait)
    }

    /// The gait now selected.
    #[must_use]
    pub fn gait(&self) -> Gait {
        self.gait
    }
}

/// What a selector sees at a decision.
#[derive(Debug, Clone, Copy)]
pub struct SelectorInput<'a> {
    /// Time since the episode started \[s\].
    pub t: f64,
    /// The torso's (CoM's) position along the course \[m\].
    pub x: f64,
    /// Slope of the terrain map ahead of the robot \[rad\] (positive uphill).
    pub slope_ahead_rad: f64,
    /// The environment's observation (its layout is the environment's).
    pub observation: &'a [f64],
    /// Per gait of the selector's action set, whether the scheduler can switch to it now (the
    /// action mask; empty: all). The rules ignore it; a learned policy chooses among these.
    pub allowed: &'a [bool],
}

/// A gait selector: one decision per call, its own state reset per episode.
pub trait GaitSelector: Send + Sync {
    /// The gait to run now.
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a NaN/inf input the selector reads; its state is then unchanged.
    fn decide(&mut self, input: &SelectorInput<'_>) -> Result<Gait>;
    /// Back to the start of an episode.
    fn reset(&mut self);
    /// A short name (`"fixed"`, `"stall_timer"`, …).
    fn kind(&self) -> &'static str;
}

/// Always the same gait.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FixedGait(pub Gait);

impl GaitSelector for FixedGait {
    fn decide(&mut self, _input: &SelectorInput<'_>) -> Result<Gait> {
        Ok(self.0)
    }
    fn reset(&mut self) {}
    fn kind(&self) -> &'static str {
        "fixed"
    }
}

impl GaitSelector for StallTimer {
    fn decide(&mut self, input: &SelectorInput<'_>) -> Result<Gait> {
        self.update(input.t, input.x)
    }
    fn reset(&mut self) {
        StallTimer::reset(self);
    }
    fn kind(&self) -> &'static str {
        "stall_timer"
    }
}

impl GaitSelector for SlopeSelector {
    fn decide(&mut self, input: &SelectorInput<'_>) -> Result<Gait> {
        self.update(input.t, input.slope_ahead_rad)
    }
    fn reset(&mut self) {
        self.gait = self.config.fast;
        self.gentle_since = None;
    }
    fn kind(&self) -> &'static str {
        "slope_rule"
    }
}

/// The oracle: a gait per stretch of the course, chosen in advance with knowledge of the
/// course (which segment lies where) and of the per-gait map (which gait fares best on it).
/// `plan` lists `(x_from, gait)`: from the first `x_from` at or below the robot's position the
/// gait holds until the next entry's `x_from`.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentOracle {
    plan: Vec<(f64, Gait)>,
    start: Gait,
}

impl SegmentOracle {
    /// An oracle running `start` before the first entry of `plan`.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a non-finite or decreasing `x_from`.
    pub fn new(start: Gait, plan: Vec<(f64, Gait)>) -> Result<Self> {
        let ordered = plan.windows(2).all(|w| w[0].0 <= w[1].0);
        if !ordered || plan.iter().any(|(x, _)| !x.is_finite()) {
            return Err(Error::InvalidConfig {
                field: "plan",
                reason: "x_from must be finite and non-decreasing".into(),
            });
        }
        Ok(Self { plan, start })
    }
}

impl GaitSelector for SegmentOracle {
    fn decide(&mut self, input: &SelectorInput<'_>) -> Result<Gait> {
        crate::error::check_finite("x", &[input.x])?;
        Ok(self
            .plan
            .iter()
            .rev()
            .find(|(x_from, _)| *x_from <= input.x)
            .map_or(self.start, |&(_, g)| g))
    }
    fn reset(&mut self) {}
    fn kind(&self) -> &'static str {
        "oracle"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn timer(window_s: f64, epsilon_m: f64) -> StallTimer {
        let config = StallTimerConfig {
            window_s,
            epsilon_m,
            grace_s: 1.0,
            ..StallTimerConfig::default()
        };
        StallTimer::new(config).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn a_moving_robot_keeps_bounding_and_a_stalled_one_switches_for_good() {
        let mut t = timer(0.5, 0.02);
        let dt = 0.01;
        // 1 m/s for 3 s: never fires (0.5 m per window).
        for k in 0..300 {
            let time = f64::from(k) * dt;
            assert_eq!(t.update(time, time).ok(), Some(Gait::Bound));
        }
        // Stalls at x = 3: fires once the window holds only the stall, 0.48–0.5 s later.
        let mut fired = None;
        for k in 300..400 {
            let time = f64::from(k) * dt;
            if t.update(time, 3.0).ok() == Some(Gait::Trot) && fired.is_none() {
                fired = Some(time);
            }
        }
        let fired = fired.unwrap_or(f64::NAN);
        assert!((fired - 3.0 - 0.49).abs() < 0.02, "{fired}");
        // Moving again does not switch back.
        assert_eq!(t.update(5.0, 10.0).ok(), Some(Gait::Trot));
        assert_eq!(t.fired_at(), Some(fired));
        t.reset();
        assert_eq!(t.gait(), Gait::Bound);
    }

    #[test]
    fn the_grace_time_holds_the_rule_from_rest() {
        let mut t = timer(0.25, 0.05);
        for k in 0..100 {
            let time = f64::from(k) * 0.01;
            // Accelerating from rest at 1 m/s²: 3 cm in the first quarter second.
            assert_eq!(t.update(time, 0.5 * time * time).ok(), Some(Gait::Bound));
        }
        assert_eq!(t.update(1.0, 0.5).ok(), Some(Gait::Bound));
    }

    #[test]
    fn bad_settings_and_inputs_are_refused() {
        for (w, e) in [(0.0, 0.02), (-1.0, 0.02), (0.5, -0.01), (f64::NAN, 0.02)] {
            let config = StallTimerConfig {
                window_s: w,
                epsilon_m: e,
                ..StallTimerConfig::default()
            };
            assert!(StallTimer::new(config).is_err(), "{w} {e}");
        }
        let mut t = timer(0.5, 0.02);
        assert!(t.update(f64::NAN, 0.0).is_err());
        assert!(t.update(0.0, f64::INFINITY).is_err());
    }

    #[test]
    fn displacement_needs_a_full_window() {
        let mut h = DisplacementHistory::new(1.0);
        h.push(0.0, 0.0);
        h.push(0.4, 0.4);
        assert_eq!(h.displacement(0.5), None);
        h.push(0.6, 0.6);
        assert_eq!(h.displacement(0.5), Some(0.6));
        h.push(2.0, 2.0);
        // Only one sample older than the span is kept.
        assert_eq!(h.displacement(1.0), Some(1.4));
    }
    #[test]
    fn the_slope_selector_trots_on_slopes_and_bounds_again_after_the_hold() {
        let mut s =
            SlopeSelector::new(SlopeSelectorConfig::default()).unwrap_or_else(|e| panic!("{e}"));
        let deg = f64::to_radians;
        assert_eq!(s.update(0.0, deg(3.0)).ok(), Some(Gait::Bound));
        assert_eq!(s.update(0.1, deg(-12.0)).ok(), Some(Gait::Trot));
        // Inside the hysteresis band: stays.
        assert_eq!(s.update(0.2, deg(7.0)).ok(), Some(Gait::Trot));
        assert_eq!(s.update(5.0, deg(7.0)).ok(), Some(Gait::Trot));
        // Gentle, but not yet for the hold time.
        assert_eq!(s.update(5.1, deg(2.0)).ok(), Some(Gait::Trot));
        assert_eq!(s.update(5.6, deg(2.0)).ok(), Some(Gait::Trot));
        assert_eq!(s.update(6.2, deg(2.0)).ok(), Some(Gait::Bound));
        assert!(s.update(6.3, f64::NAN).is_err());
        let bad = SlopeSelectorConfig {
            hysteresis_rad: 1.0,
            ..SlopeSelectorConfig::default()
        };
        assert!(SlopeSelector::new(bad).is_err());
    }

    fn input(t: f64, x: f64, slope: f64) -> SelectorInput<'static> {
        SelectorInput {
            t,
            x,
            slope_ahead_rad: slope,
            observation: &[],
            allowed: &[],
        }
    }

    #[test]
    fn every_rule_decides_through_the_one_trait() {
        let mut arms: Vec<Box<dyn GaitSelector>> = vec![
            Box::new(FixedGait(Gait::Trot)),
            Box::new(timer(0.5, 0.1)),
            Box::new(
                SlopeSelector::new(SlopeSelectorConfig::default())
                    .unwrap_or_else(|e| panic!("{e}")),
            ),
            Box::new(
                SegmentOracle::new(Gait::Bound, vec![(4.0, Gait::Trot), (8.0, Gait::Bound)])
                    .unwrap_or_else(|e| panic!("{e}")),
            ),
        ];
        // Crafted: stalled at x = 5 on a 20° slope from t = 2 s.
        let mut last = Vec::new();
        for arm in &mut arms {
            let mut g = Gait::Stand;
            for k in 0..=40 {
                let t = 0.1 * f64::from(k);
                let x = t.min(2.0) + 3.0;
                let slope = if t >= 2.0 { 20f64.to_radians() } else { 0.0 };
                g = arm
                    .decide(&input(t, x, slope))
                    .unwrap_or_else(|e| panic!("{e}"));
            }
            last.push(g);
        }
        assert_eq!(last, vec![Gait::Trot, Gait::Trot, Gait::Trot, Gait::Trot]);
        // The oracle by position: bound before 4 m and after 8 m.
        let oracle = &mut arms[3];
        assert_eq!(oracle.decide(&input(0.0, 1.0, 0.0)).ok(), Some(Gait::Bound));
        assert_eq!(oracle.decide(&input(0.0, 9.0, 0.0)).ok(), Some(Gait::Bound));
        assert!(oracle.decide(&input(0.0, f64::NAN, 0.0)).is_err());
        // Reset brings the rules back to their start gait.
        for arm in &mut arms[1..3] {
            arm.reset();
            assert_eq!(
                arm.decide(&input(0.0, 0.0, 0.0)).ok(),
                Some(Gait::Bound),
                "{}",
                arm.kind()
            );
        }
        assert!(
            SegmentOracle::new(Gait::Bound, vec![(4.0, Gait::Trot), (1.0, Gait::Bound)]).is_err()
        );
    }
}
