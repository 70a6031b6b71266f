//! Gait table and gait scheduler.
//!
//! A gait is a periodic contact pattern (Hildebrand, "Symmetrical gaits of horses", Science
//! 1965; and the MIT Cheetah 3 convex-MPC gait description of Di Carlo et al., IROS 2018: one
//! period, one duty factor, one phase offset per leg). The paper this project starts from (Saraf
//! et al. 2021, §V) uses trot and bound; pace, pronk, walk/crawl and gallop are its future work.
//!
//! ## Phase convention
//!
//! The scheduler keeps one *cycle phase* `ψ ∈ [0, 1)` that advances at `1 / period` per second.
//! Leg `i` has the *leg phase* `φᵢ = (ψ − offsetᵢ) mod 1`: the offset is the cycle phase at which
//! the leg **touches down**. Each leg is in stance for `φᵢ ∈ [0, duty)` and in swing for
//! `φᵢ ∈ [duty, 1)`; it lifts off at `φᵢ = duty`. Stance progress is `φᵢ / duty`, swing progress
//! `(φᵢ − duty) / (1 − duty)`, both in `[0, 1)`.
//!
//! ## Gait switching
//!
//! [`GaitScheduler::request`] queues a switch; it takes effect at the earliest **phase-safe
//! instant**, which [`GaitScheduler::advance`] finds exactly (not only at tick boundaries, so a
//! scheduler stepped at 2 ms and a clone stepped at the MPC's 30 ms switch at the same instant).
//! An instant is phase-safe when a new cycle phase `ψ'` exists such that, at that instant,
//!
//! 1. every leg in swing in the old gait is in swing in the new one **with the same swing
//!    progress** (so its swing trajectory continues without a jump), and
//! 2. every leg in stance in the old gait is in stance in the new one.
//!
//! So a switch never turns a swing leg into a stance leg or a stance leg into a swing leg at the
//! switch instant, and no leg is yanked mid-swing. Stance progress may jump (a stance leg's
//! remaining stance time changes); that is the freedom that makes a switch possible at all.
//!
//! How `ψ'` is chosen:
//! - some legs in swing: `ψ'` is fixed by their swing progress (all of them must agree);
//! - all legs in stance, coming from rest (old duty = 1, i.e. [`Gait::Stand`]): the new gait starts
//!   at the end of its last four-foot-support window before its reference leg (the leg with the
//!   smallest offset) lifts off, so legs lift off at once, in the gait's order;
//! - all legs in stance while moving (a four-foot-support window of the old gait): `ψ'` is the
//!   point of the new gait's four-foot-support windows that best preserves each leg's stance
//!   progress (least squares), so legs that have been down longest lift off first.
//!
//! Switching during four-foot support also keeps the centre of mass inside the largest support
//! polygon there is, which the paper (§V) asks of a transition. Because every default gait has
//! four-foot-support windows (duty factors above their legs' touchdown spread, see
//! [`Gait::default_params`]), every switch between default gaits completes within one old-gait
//! period. With duty exactly 0.5, trot and bound share no contact state at any instant (two
//! diagonal legs vs. two front legs in swing), so no phase-safe switch between them exists:
//! [`GaitScheduler::request`] reports such impossible switches instead of waiting forever.
//!
//! The rule is deliberately a single, testable gate ([`GaitScheduler::switch_now_if_safe`],
//! [`GaitScheduler::pending`], [`GaitScheduler::time_to_switch`]) so that transition shaping
//! (blending periods, stretching stances) can be added in front of it later.
//!
//! ## Example
//!
//! ```
//! use quadgait::{Gait, GaitScheduler, Leg};
//! let mut scheduler = GaitScheduler::from_gait(Gait::Stand);
//! scheduler.request(Gait::Trot, Gait::Trot.default_params())?;
//! scheduler.advance(0.002)?; // from stand the switch is immediate
//! assert_eq!(scheduler.current(), Gait::Trot);
//! // The MPC's contact plan: 10 steps of 30 ms.
//! let plan = scheduler.contact_schedule(10, 0.03)?;
//! assert_eq!(plan.len(), 10);
//! assert_eq!(plan[0][Leg::FL.index()], scheduler.in_contact(Leg::FL));
//! # Ok::<(), quadgait::Error>(())
//! ```

use std::fmt;
use std::str::FromStr;

use crate::error::{check_finite, Error, Result};
use crate::robot::Leg;

/// A gait of the gait table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Gait {
    /// All four feet on the ground (duty 1).
    Stand,
    /// Statically stable crawl: one leg at a time, sequence HL, FL, HR, FR.
    Walk,
    /// Diagonal pairs (FL + HR, FR + HL) half a period apart (paper §V).
    Trot,
    /// Lateral pairs (FL + HL, FR + HR) half a period apart.
    Pace,
    /// Front pair and hind pair half a period apart (paper §V).
    Bound,
    /// All four legs together.
    Pronk,
    /// Transverse gallop: a bound whose pairs are split, left leading, FL, FR, HL, HR.
    Gallop,
}

impl Gait {
    /// Every gait, in table order.
    pub const ALL: [Gait; 7] = [
        Gait::Stand,
        Gait::Walk,
        Gait::Trot,
        Gait::Pace,
        Gait::Bound,
        Gait::Pronk,
        Gait::Gallop,
    ];

    /// The gait's lowercase name (`"trot"`, …), as parsed by [`FromStr`].
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Gait::Stand => "stand",
            Gait::Walk => "walk",
            Gait::Trot => "trot",
            Gait::Pace => "pace",
            Gait::Bound => "bound",
            Gait::Pronk => "pronk",
            Gait::Gallop => "gallop",
        }
    }

    /// Default parameters for a 32.5 kg Spot-class robot.
    ///
    /// | gait | period \[s\] | duty | offsets FL, FR, HL, HR (touchdown phase) |
    /// |---|---|---|---|
    /// | stand | 0.5 | 1.0 | 0, 0, 0, 0 |
    /// | walk | 1.0 | 0.8 | 0.25, 0.75, 0, 0.5 |
    /// | trot | 0.5 | 0.6 | 0, 0.5, 0.5, 0 |
    /// | pace | 0.3 | 0.6 | 0, 0.5, 0, 0.5 |
    /// | bound | 0.28 | 0.58 | 0, 0, 0.5, 0.5 |
    /// | pronk | 0.3 | 0.6 | 0, 0, 0, 0 |
    /// | gallop | 0.4 | 0.6 | 0, 0.05, 0.5, 0.55 |
    ///
    /// Why these numbers: a trot of 0.5 s at duty 0.6 gives 0.3 s stance and 0.2 s swing, close
    /// to Spot's own trot and to the 0.5 s cycles used in convex-MPC work (Di Carlo et al. 2018).
    /// Duty factors sit a little above the legs' touchdown spread so that each gait has short
    /// four-foot-support windows (twice per trot/pace/bound/gallop cycle, four times per walk
    /// cycle, the whole pronk stance): those windows are where gait switches can be made
    /// phase-safely (see the module docs). The walk's duty 0.8 with quarter-period spacing
    /// keeps at least three feet down at all times.
    ///
    /// Pace and bound stand on one pair of legs at a time, on one side or at one end of the
    /// body, so the pair's weight tips the body (roll in a pace, pitch in a bound) for as long
    /// as it stands alone; the tilt grows with the square of the period. A bound's period is
    /// bounded from below by its swing: the foot must cover the step length `v · T` in
    /// `(1 − duty) · T`, and at 2 m/s with 0.25 s the hip-pitch motors saturate through the
    /// swing. Measured on the 32.5 kg model with the controller of [`crate::control`], 20 s on
    /// flat ground: bound 0.4 s / duty 0.6 pitched 13° at 1 m/s and fell after 2 s at 2 m/s;
    /// 0.28 s / 0.58 (0.12 s swing, 0.16 s stance) pitches ≤ 6° at 1 and 2 m/s and ran
    /// 0.5–2.5 m/s. Pace 0.5 s / 0.6 rolled 15° at 0.5 m/s, 0.3 s / 0.6 rolls 6.5°.
    ///
    /// Pronk: all four legs fly together, so the duty sets the flight: 0.3 s at duty 0.6 is a
    /// 0.12 s flight (1.8 cm above take-off) after a 0.18 s stance averaging 1.7 m g. The
    /// 0.4 s / 0.5 pronk (0.2 s flight, 2 m g) pitched 6° against 3.9° and landed harder
    /// (lowest torso 0.39 m either way, most of the knee's saturation at landing).
    #[must_use]
    pub const fn default_params(self) -> GaitParams {
        let (period, duty, offsets) = match self {
            Gait::Stand => (0.5, 1.0, [0.0, 0.0, 0.0, 0.0]),
            Gait::Walk => (1.0, 0.8, [0.25, 0.75, 0.0, 0.5]),
            Gait::Trot => (0.5, 0.6, [0.0, 0.5, 0.5, 0.0]),
            Gait::Pace => (0.3, 0.6, [0.0, 0.5, 0.0, 0.5]),
            Gait::Bound => (0.28, 0.58, [0.0, 0.0, 0.5, 0.5]),
            Gait::Pronk => (0.3, 0.6, [0.0, 0.0, 0.0, 0.0]),
            Gait::Gallop => (0.4, 0.6, [0.0, 0.05, 0.5, 0.55]),
        };
        GaitParams {
            period,
            duty,
            offsets,
        }
    }
}

impl fmt::Display for Gait {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Gait {
    type Err = Error;

    /// Parses a lowercase gait name.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming `gait` and listing the allowed names.
    fn from_str(s: &str) -> Result<Self> {
        Gait::ALL
            .into_iter()
            .find(|g| g.name() == s)
            .ok_or_else(|| Error::InvalidConfig {
                field: "gait",
                reason: format!(
                    "must be one of {}, got {s:?}",
                    Gait::ALL.map(Gait::name).join(", ")
                ),
            })
    }
}

/// Timing of one gait: period, duty factor and per-leg touchdown phase offsets.
///
/// Fields are public for easy tuning; they are validated wherever they enter a
/// [`GaitScheduler`] ([`GaitParams::validate`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaitParams {
    /// Gait cycle period \[s\], from [`GaitParams::PERIOD_MIN`] (0.1) to
    /// [`GaitParams::PERIOD_MAX`] (4).
    pub period: f64,
    /// Duty factor: the stance fraction of the period, in (0, 1]; 1 means the legs never swing.
    pub duty: f64,
    /// Cycle phase at which each leg (FL, FR, HL, HR) touches down, each in [0, 1).
    pub offsets: [f64; 4],
}

impl GaitParams {
    /// Shortest allowed gait period \[s\].
    pub const PERIOD_MIN: f64 = 0.1;
    /// Longest allowed gait period \[s\].
    pub const PERIOD_MAX: f64 = 4.0;

    /// The default parameters of `gait` (the table at [`Gait::default_params`]).
    #[must_use]
    pub const fn for_gait(gait: Gait) -> Self {
        gait.default_params()
    }

    /// Validated parameters.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming `period`, `duty` or `offsets` when out of range.
    pub fn new(period: f64, duty: f64, offsets: [f64; 4]) -> Result<Self> {
        let params = Self {
            period,
            duty,
            offsets,
        };
        params.check_ranges()?;
        Ok(params)
    }

    /// Checks the ranges of every field, and that [`Gait::Stand`] has duty 1 (a stand whose
    /// legs swing would be another gait under a misleading name).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming the first bad field (`period`, `duty` or `offsets`).
    pub fn validate(&self, gait: Gait) -> Result<()> {
        self.check_ranges()?;
        if gait == Gait::Stand && self.duty != 1.0 {
            return Err(Error::InvalidConfig {
                field: "duty",
                reason: format!("must be 1 for stand, got {}", self.duty),
            });
        }
        Ok(())
    }

    fn check_ranges(&self) -> Result<()> {
        let (lo, hi) = (Self::PERIOD_MIN, Self::PERIOD_MAX);
        // Written as negated containment so that NaN fails too.
        if !(lo..=hi).contains(&self.period) {
            return Err(Error::InvalidConfig {
                field: "period",
                reason: format!("must be in [{lo}, {hi}] s, got {}", self.period),
            });
        }
        if !(self.duty > 0.0 && self.duty <= 1.0) {
            return Err(Error::InvalidConfig {
                field: "duty",
                reason: format!("must be in (0, 1], got {}", self.duty),
            });
        }
        if let Some((i, o)) = self
            .offsets
            .iter()
            .enumerate()
            .find(|(_, o)| !(0.0..1.0).contains(*o))
        {
            return Err(Error::InvalidConfig {
                field: "offsets",
                reason: format!("each must be in [0, 1), got {o} for {}", Leg::ALL[i].name()),
            });
        }
        Ok(())
    }

    /// Stance time of each leg per cycle \[s\].
    #[must_use]
    pub fn stance_duration(&self) -> f64 {
        self.duty * self.period
    }

    /// Swing time of each leg per cycle \[s\] (0 for duty 1).
    #[must_use]
    pub fn swing_duration(&self) -> f64 {
        (1.0 - self.duty) * self.period
    }

    /// Leg phase `φ = (ψ − offset) mod 1` of `leg` at cycle phase `phase`.
    fn leg_cycle_phase(&self, phase: f64, leg: Leg) -> f64 {
        wrap01(phase - self.offsets[leg.index()])
    }

    /// Stance/swing state of `leg` at cycle phase `phase`.
    fn leg_phase(&self, phase: f64, leg: Leg) -> LegPhase {
        let phi = self.leg_cycle_phase(phase, leg);
        if phi < self.duty {
            LegPhase::Stance {
                progress: (phi / self.duty).min(PROGRESS_MAX),
            }
        } else {
            LegPhase::Swing {
                progress: ((phi - self.duty) / (1.0 - self.duty)).min(PROGRESS_MAX),
            }
        }
    }

    /// Whether the legs ever swing (duty below 1).
    fn has_swing(&self) -> bool {
        self.duty < 1.0
    }
}

/// Largest progress value reported: progress is in [0, 1), and rounding must not report 1.
const PROGRESS_MAX: f64 = 1.0 - f64::EPSILON;

/// Wraps `x` into [0, 1). `rem_euclid` alone returns 1.0 for tiny negative inputs.
fn wrap01(x: f64) -> f64 {
    let w = x.rem_euclid(1.0);
    if w >= 1.0 {
        0.0
    } else {
        w
    }
}

/// Planned state of one leg.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LegPhase {
    /// On the ground; `progress` ∈ [0, 1) is the elapsed fraction of the stance.
    Stance {
        /// Elapsed fraction of the stance, in [0, 1).
        progress: f64,
    },
    /// In the air; `progress` ∈ [0, 1) is the elapsed fraction of the swing.
    Swing {
        /// Elapsed fraction of the swing, in [0, 1).
        progress: f64,
    },
}

impl LegPhase {
    /// Whether the leg is planned to be on the ground.
    #[must_use]
    pub const fn is_stance(self) -> bool {
        matches!(self, LegPhase::Stance { .. })
    }

    /// The elapsed fraction of the current stance or swing, in [0, 1).
    #[must_use]
    pub const fn progress(self) -> f64 {
        match self {
            LegPhase::Stance { progress } | LegPhase::Swing { progress } => progress,
        }
    }
}

/// A queued gait change, waiting for its phase-safe instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PendingSwitch {
    /// The gait to switch to.
    pub gait: Gait,
    /// Its (validated) parameters.
    pub params: GaitParams,
}

/// The gait clock of one robot: cycle phase, current gait and a queued gait change.
///
/// A plain value (clone it to predict, make one per simulated robot). See the module docs for
/// the phase convention and the phase-safe switching rule.
#[derive(Debug, Clone, PartialEq)]
pub struct GaitScheduler {
    gait: Gait,
    params: GaitParams,
    /// Cycle phase ψ ∈ [0, 1).
    phase: f64,
    pending: Option<PendingSwitch>,
}

/// Longest contact schedule [`GaitScheduler::contact_schedule`] builds (steps).
const MAX_HORIZON: usize = 100_000;

/// How far inside an interval a candidate switch instant is placed [cycle phase]: keeps the
/// stance/swing classification at the switch instant clear of rounding at event boundaries.
const NUDGE: f64 = 1e-9;

/// Allowed mismatch of swing progress across a switch, and between swing legs' alignments.
const ALIGN_TOL: f64 = 1e-9;

impl GaitScheduler {
    /// A scheduler running `gait` with `params`, started as if from rest: at the end of the
    /// gait's last four-foot-support window before its reference leg lifts off (or at phase 0
    /// if the gait has no such window).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] from [`GaitParams::validate`].
    pub fn new(gait: Gait, params: GaitParams) -> Result<Self> {
        params.validate(gait)?;
        let phase = start_from_rest(&params).unwrap_or(0.0);
        Ok(Self {
            gait,
            params,
            phase,
            pending: None,
        })
    }

    /// A scheduler running `gait` with its [`Gait::default_params`].
    #[must_use]
    pub fn from_gait(gait: Gait) -> Self {
        let params = gait.default_params();
        Self {
            gait,
            params,
            phase: start_from_rest(&params).unwrap_or(0.0),
            pending: None,
        }
    }

    /// The gait now running.
    #[must_use]
    pub fn current(&self) -> Gait {
        self.gait
    }

    /// The parameters of the gait now running.
    #[must_use]
    pub fn params(&self) -> &GaitParams {
        &self.params
    }

    /// The queued gait change, if any.
    #[must_use]
    pub fn pending(&self) -> Option<&PendingSwitch> {
        self.pending.as_ref()
    }

    /// The cycle phase ψ ∈ [0, 1).
    #[must_use]
    pub fn phase(&self) -> f64 {
        self.phase
    }

    /// Sets the cycle phase (e.g. to randomise a reset). A queued switch stays queued.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] naming `phase` unless it lies in [0, 1).
    pub fn set_phase(&mut self, phase: f64) -> Result<()> {
        if !(0.0..1.0).contains(&phase) {
            return Err(Error::InvalidConfig {
                field: "phase",
                reason: format!("must be in [0, 1), got {phase}"),
            });
        }
        self.phase = phase;
        Ok(())
    }

    /// Stance time of each leg per cycle of the current gait \[s\].
    #[must_use]
    pub fn stance_duration(&self) -> f64 {
        self.params.stance_duration()
    }

    /// Swing time of each leg per cycle of the current gait \[s\] (0 when standing).
    #[must_use]
    pub fn swing_duration(&self) -> f64 {
        self.params.swing_duration()
    }

    /// The leg phase φ ∈ [0, 1) of `leg` (0 = touchdown, duty = lift-off).
    #[must_use]
    pub fn leg_cycle_phase(&self, leg: Leg) -> f64 {
        self.params.leg_cycle_phase(self.phase, leg)
    }

    /// The planned stance/swing state of `leg` now.
    #[must_use]
    pub fn leg_phase(&self, leg: Leg) -> LegPhase {
        self.params.leg_phase(self.phase, leg)
    }

    /// Whether `leg` is planned to be on the ground now.
    #[must_use]
    pub fn in_contact(&self, leg: Leg) -> bool {
        self.leg_phase(leg).is_stance()
    }

    /// The planned contact of every leg now (FL, FR, HL, HR).
    #[must_use]
    pub fn contacts(&self) -> [bool; 4] {
        Leg::ALL.map(|leg| self.in_contact(leg))
    }

    /// Queues a change to `gait` with `params`, replacing any earlier request. It takes effect
    /// during a later [`advance`](Self::advance) at the earliest phase-safe instant (possibly
    /// at once). Requesting the gait and parameters already running cancels a pending request.
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] from [`GaitParams::validate`], or naming `gait` when no
    /// phase-safe instant exists in a whole period of the current gait (and so never will); the
    /// scheduler is then unchanged.
    pub fn request(&mut self, gait: Gait, params: GaitParams) -> Result<()> {
        params.validate(gait)?;
        if gait == self.gait && params == self.params {
            self.pending = None;
            return Ok(());
        }
        if find_switch(&self.params, self.phase, &params).is_none() {
            return Err(Error::InvalidConfig {
                field: "gait",
                reason: format!(
                    "no phase-safe instant to switch from {} {:?} to {} {:?}: at no phase do \
                     the two gaits agree on which legs swing (with equal swing progress); \
                     give one of them four-foot-support windows (duty above the touchdown \
                     spread)",
                    self.gait, self.params, gait, params
                ),
            });
        }
        self.pending = Some(PendingSwitch { gait, params });
        Ok(())
    }

    /// Drops a queued gait change.
    pub fn cancel_request(&mut self) {
        self.pending = None;
    }

    /// Switches to the queued gait now if this instant is phase-safe; returns whether it did.
    pub fn switch_now_if_safe(&mut self) -> bool {
        let Some(next) = self.pending else {
            return false;
        };
        match alignment(&self.params, self.phase, &next.params) {
            Some(phase) => {
                self.gait = next.gait;
                self.params = next.params;
                self.phase = phase;
                self.pending = None;
                true
            }
            None => false,
        }
    }

    /// Time until the queued gait change takes effect \[s\], or `None` when nothing is queued.
    #[must_use]
    pub fn time_to_switch(&self) -> Option<f64> {
        self.planned_switch().map(|(tau, _)| tau)
    }

    /// The queued switch's time from now [s] and the new gait's cycle phase at that instant.
    fn planned_switch(&self) -> Option<(f64, f64)> {
        let next = self.pending?;
        find_switch(&self.params, self.phase, &next.params)
    }

    /// Advances the gait clock by `dt` \[s\], making a queued switch at its phase-safe instant
    /// inside the step and running the new gait for the rest of it.
    ///
    /// # Errors
    /// [`Error::NonFinite`] for a NaN/inf `dt`, [`Error::InvalidConfig`] naming `dt` for a
    /// negative one; the scheduler is then unchanged.
    pub fn advance(&mut self, dt: f64) -> Result<()> {
        check_dt(dt)?;
        let mut remaining = dt;
        // A switch found by the search is re-checked at the phase actually reached; a few tries
        // absorb the (never observed) case where rounding makes that check fail.
        for _ in 0..4 {
            let Some((tau, _)) = self.planned_switch() else {
                break;
            };
            if tau > remaining {
                break;
            }
            self.phase = wrap01(self.phase + tau / self.params.period);
            remaining -= tau;
            if self.switch_now_if_safe() {
                break;
            }
        }
        self.phase = wrap01(self.phase + remaining / self.params.period);
        Ok(())
    }

    /// The planned contact of each leg (FL, FR, HL, HR) at the start of each of the next
    /// `horizon` steps of `dt` \[s\]: entry 0 is now, entry k is after k·dt. A queued switch is
    /// included: the result equals stepping a clone of the scheduler.
    ///
    /// # Errors
    /// As [`advance`](Self::advance) for a bad `dt`; [`Error::InvalidConfig`] naming `horizon`
    /// above 100 000 steps.
    pub fn contact_schedule(&self, horizon: usize, dt: f64) -> Result<Vec<[bool; 4]>> {
        if horizon > MAX_HORIZON {
            return Err(Error::InvalidConfig {
                field: "horizon",
                reason: format!("must be at most {MAX_HORIZON} steps, got {horizon}"),
            });
        }
        check_dt(dt)?;
        let mut clone = self.clone();
        let mut plan = Vec::with_capacity(horizon);
        for k in 0..horizon {
            if k > 0 {
                clone.advance(dt)?;
            }
            plan.push(clone.contacts());
        }
        Ok(plan)
    }

    /// Time until `leg` next touches down \[s\] (for a stance leg: after its coming swing),
    /// including a queued switch; `None` when it never will (the gait has no swing).
    #[must_use]
    pub fn time_to_touchdown(&self, leg: Leg) -> Option<f64> {
        self.time_to_event(leg, Event::Touchdown)
    }

    /// Time until `leg` next lifts off \[s\] (for a swing leg: after its coming stance),
    /// including a queued switch; `None` when it never will (the gait has no swing).
    #[must_use]
    pub fn time_to_liftoff(&self, leg: Leg) -> Option<f64> {
        self.time_to_event(leg, Event::Liftoff)
    }

    fn time_to_event(&self, leg: Leg, event: Event) -> Option<f64> {
        let now = event_time(&self.params, self.phase, leg, event);
        let Some((tau, new_phase)) = self.planned_switch() else {
            return now;
        };
        match now {
            // Contact states agree at the switch, so an event before it is the next one.
            Some(t) if t < tau => Some(t),
            _ => {
                let params = self.pending.as_ref().map_or(&self.params, |p| &p.params);
                event_time(params, new_phase, leg, event).map(|t| tau + t)
            }
        }
    }
}

/// A time step must be finite and non-negative.
fn check_dt(dt: f64) -> Result<()> {
    check_finite("dt", &[dt])?;
    if dt < 0.0 {
        return Err(Error::InvalidConfig {
            field: "dt",
            reason: format!("must be ≥ 0 s, got {dt}"),
        });
    }
    Ok(())
}

#[derive(Debug, Clone, Copy)]
enum Event {
    Touchdown,
    Liftoff,
}

/// Time from cycle phase `phase` until `leg`'s next `event` under `params` [s].
fn event_time(params: &GaitParams, phase: f64, leg: Leg, event: Event) -> Option<f64> {
    if !params.has_swing() {
        return None;
    }
    let phi = params.leg_cycle_phase(phase, leg);
    let until = match event {
        // Touchdown is the wrap of the leg phase.
        Event::Touchdown => 1.0 - phi,
        Event::Liftoff => wrap01(params.duty - phi),
    };
    // An event happening exactly now is not "next": report the one a period later.
    let until = if until <= 0.0 { 1.0 } else { until };
    Some(until * params.period)
}

/// Arcs of cycle phase `(start, length)` with all four legs in stance; at most 4 arcs.
fn all_stance_arcs(params: &GaitParams) -> ([(f64, f64); 8], usize) {
    let mut arcs = [(0.0, 0.0); 8];
    if !params.has_swing() {
        arcs[0] = (0.0, 1.0);
        return (arcs, 1);
    }
    let mut points = [0.0; 8];
    for (i, &o) in params.offsets.iter().enumerate() {
        points[2 * i] = o;
        points[2 * i + 1] = wrap01(o + params.duty);
    }
    points.sort_by(f64::total_cmp);
    let all_stance = |psi: f64| {
        Leg::ALL
            .iter()
            .all(|&leg| params.leg_phase(psi, leg).is_stance())
    };
    // Good segments between consecutive event points, merged when adjacent.
    let mut count = 0;
    for k in 0..8 {
        let start = points[k];
        let end = if k + 1 < 8 {
            points[k + 1]
        } else {
            points[0] + 1.0
        };
        if end - start <= 0.0 || !all_stance(wrap01(0.5 * (start + end))) {
            continue;
        }
        if count > 0 && (arcs[count - 1].0 + arcs[count - 1].1 - start).abs() < 1e-15 {
            arcs[count - 1].1 = end - arcs[count - 1].0;
        } else {
            arcs[count] = (start, end - start);
            count += 1;
        }
    }
    // Join the last arc to the first across the wrap.
    if count > 1 && (arcs[count - 1].0 + arcs[count - 1].1 - (arcs[0].0 + 1.0)).abs() < 1e-15 {
        arcs[0] = (arcs[count - 1].0, arcs[count - 1].1 + arcs[0].1);
        count -= 1;
    }
    (arcs, count)
}

/// Margin kept from an all-stance arc's ends when placing a phase in it [cycle phase].
fn arc_margin(len: f64) -> f64 {
    (0.25 * len).min(1e-7)
}

/// The cycle phase at which `params` starts from rest: the end (less a hair) of the last
/// all-stance arc before the reference leg (smallest offset) lifts off. `None` without arcs.
fn start_from_rest(params: &GaitParams) -> Option<f64> {
    let (arcs, count) = all_stance_arcs(params);
    if count == 0 {
        return None;
    }
    if !params.has_swing() {
        return Some(0.0);
    }
    let reference = params.offsets.iter().copied().fold(f64::INFINITY, f64::min);
    let liftoff = wrap01(reference + params.duty);
    arcs[..count]
        .iter()
        .map(|&(start, len)| {
            // An arc ending exactly at the lift-off must score 0, not nearly 1, after rounding.
            let before = wrap01(liftoff - (start + len));
            let before = if before > 1.0 - 1e-9 { 0.0 } else { before };
            (before, start, len)
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, start, len)| wrap01(start + len - arc_margin(len)))
}

/// The new gait's cycle phase if switching from `old` at cycle phase `phase` to `new` is
/// phase-safe now (module docs), else `None`.
fn alignment(old: &GaitParams, phase: f64, new: &GaitParams) -> Option<f64> {
    let old_states = Leg::ALL.map(|leg| old.leg_phase(phase, leg));
    // The new phase that continues leg i's swing at progress s.
    let at = |i: usize, s: f64| wrap01(new.offsets[i] + new.duty + s * (1.0 - new.duty));
    let mut swing_aligned: Option<f64> = None;
    for (i, state) in old_states.iter().enumerate() {
        if let LegPhase::Swing { progress } = *state {
            if !new.has_swing() {
                return None;
            }
            let psi = at(i, progress);
            match swing_aligned {
                None => swing_aligned = Some(psi),
                Some(first) if circular_distance(psi, first) > ALIGN_TOL => return None,
                Some(_) => {}
            }
        }
    }
    let candidate = match swing_aligned {
        Some(psi) => psi,
        None if !old.has_swing() => start_from_rest(new)?,
        None => best_stance_alignment(&old_states, new)?,
    };
    // Check with the same code that will report the states after the switch.
    let safe = Leg::ALL.iter().zip(old_states).all(|(&leg, before)| {
        let after = new.leg_phase(candidate, leg);
        match (before, after) {
            (LegPhase::Stance { .. }, LegPhase::Stance { .. }) => true,
            (LegPhase::Swing { progress: a }, LegPhase::Swing { progress: b }) => {
                (a - b).abs() <= ALIGN_TOL
            }
            _ => false,
        }
    });
    safe.then_some(candidate)
}

/// Circular distance between two cycle phases.
fn circular_distance(a: f64, b: f64) -> f64 {
    let d = wrap01(a - b);
    d.min(1.0 - d)
}

/// The phase in `new`'s all-stance arcs that best keeps each leg's stance progress (least
/// squares), for a switch made while all four legs are down.
fn best_stance_alignment(old_states: &[LegPhase; 4], new: &GaitParams) -> Option<f64> {
    if !new.has_swing() {
        return Some(0.0);
    }
    let (arcs, count) = all_stance_arcs(new);
    let mut best: Option<(f64, f64)> = None;
    for &(start, len) in &arcs[..count] {
        // Leg phases at the arc start; inside the arc each grows as start + t, without wrapping.
        let x = Leg::ALL.map(|leg| new.leg_cycle_phase(start, leg));
        let target = |i: usize| old_states[i].progress() * new.duty - x[i];
        let mean = (0..4).map(target).sum::<f64>() / 4.0;
        let m = arc_margin(len);
        let t = mean.clamp(m, (len - m).max(m));
        let cost: f64 = (0..4).map(|i| (target(i) - t).powi(2)).sum();
        if best.is_none_or(|(c, _)| cost < c) {
            best = Some((cost, wrap01(start + t)));
        }
    }
    best.map(|(_, psi)| psi)
}

/// Earliest phase-safe instant within one period of `old` from cycle phase `phase`: its time
/// from now [s] and the new gait's cycle phase there. `None` when no instant in a whole period
/// is safe, and so none ever is (the old gait is periodic).
///
/// The old gait's lift-off and touchdown events cut its period into intervals with fixed sets
/// of swing legs. In an all-stance interval the answer is its start. In an interval with swing
/// legs the new phase is tied to their swing progress and moves linearly, so the safe set is an
/// intersection of half-open intervals, and its earliest point is the interval start or the
/// instant some stance leg's new leg phase enters stance: those candidates are tried in order.
fn find_switch(old: &GaitParams, phase: f64, new: &GaitParams) -> Option<(f64, f64)> {
    // Event points in old-phase units from now, in [0, 1].
    let mut points = [0.0; 10];
    let mut n = 1;
    for &o in &old.offsets {
        points[n] = wrap01(o - phase);
        n += 1;
        if old.has_swing() {
            points[n] = wrap01(o + old.duty - phase);
            n += 1;
        }
    }
    points[n] = 1.0;
    n += 1;
    let points = &mut points[..n];
    points.sort_by(f64::total_cmp);

    let mut candidates = [0.0; 12];
    for w in points.windows(2) {
        let (a, b) = (w[0], w[1]);
        if b - a <= 0.0 {
            continue;
        }
        let nudge = NUDGE.min(0.5 * (b - a));
        let mut count = 0;
        candidates[count] = a + nudge;
        count += 1;
        let mid = 0.5 * (a + b);
        let mid_states = Leg::ALL.map(|leg| old.leg_phase(phase + mid, leg));
        let swing_leg = mid_states.iter().position(|s| !s.is_stance());
        if let (Some(k), true) = (swing_leg, new.has_swing()) {
            // Swing progress of leg k, extended linearly from mid to the interval start.
            let s_a = mid_states[k].progress() - (mid - a) / (1.0 - old.duty);
            let psi_a = new.offsets[k] + new.duty + s_a * (1.0 - new.duty);
            let rate = (1.0 - new.duty) / (1.0 - old.duty);
            for (j, state) in mid_states.iter().enumerate() {
                if !state.is_stance() {
                    continue;
                }
                let c = wrap01(psi_a - new.offsets[j]);
                for wraps in [1.0, 2.0] {
                    let u = a + (wraps - c) / rate + NUDGE;
                    if u > a && u < b && count < candidates.len() {
                        candidates[count] = u;
                        count += 1;
                    }
                }
            }
        }
        let found = &mut candidates[..count];
        found.sort_by(f64::total_cmp);
        for &u in found.iter() {
            if let Some(psi) = alignment(old, wrap01(phase + u), new) {
                return Some((u * old.period, psi));
            }
        }
    }
    None
}

#[cfg(test)]
#[allow(
    clippy::unwrap_used,
    reason = "in a test a failed unwrap is the failure report"
)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;

    fn sched(gait: Gait) -> GaitScheduler {
        GaitScheduler::from_gait(gait)
    }

    /// Leg phase difference b − a, wrapped to [0, 1).
    fn lag(s: &GaitScheduler, a: Leg, b: Leg) -> f64 {
        wrap01(s.leg_cycle_phase(a) - s.leg_cycle_phase(b))
    }

    #[test]
    fn names_round_trip_and_bad_names_are_rejected() {
        for g in Gait::ALL {
            assert_eq!(g.name().parse::<Gait>(), Ok(g));
            assert_eq!(g.to_string(), g.name());
        }
        match "canter".parse::<Gait>() {
            Err(Error::InvalidConfig { field, reason }) => {
                assert_eq!(field, "gait");
                assert!(
                    reason.contains("trot") && reason.contains("gallop"),
                    "{reason}"
                );
            }
            other => panic!("{other:?}"),
        }
        assert!("Trot".parse::<Gait>().is_err());
    }

    #[test]
    fn default_params_are_valid() {
        for g in Gait::ALL {
            g.default_params().validate(g).unwrap();
            GaitScheduler::new(g, g.default_params()).unwrap();
        }
    }

    #[test]
    fn invalid_params_name_the_field() {
        let field_of = |r: Result<GaitParams>| match r {
            Err(Error::InvalidConfig { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        assert_eq!(field_of(GaitParams::new(0.0, 0.5, [0.0; 4])), "period");
        assert_eq!(field_of(GaitParams::new(f64::NAN, 0.5, [0.0; 4])), "period");
        assert_eq!(field_of(GaitParams::new(9.0, 0.5, [0.0; 4])), "period");
        assert_eq!(field_of(GaitParams::new(0.5, 0.0, [0.0; 4])), "duty");
        assert_eq!(field_of(GaitParams::new(0.5, 1.5, [0.0; 4])), "duty");
        assert_eq!(field_of(GaitParams::new(0.5, f64::NAN, [0.0; 4])), "duty");
        assert_eq!(
            field_of(GaitParams::new(0.5, 0.5, [0.0, 1.0, 0.0, 0.0])),
            "offsets"
        );
        assert_eq!(
            field_of(GaitParams::new(0.5, 0.5, [0.0, -0.1, 0.0, 0.0])),
            "offsets"
        );
        let mut stand = Gait::Stand.default_params();
        stand.duty = 0.6;
        match GaitScheduler::new(Gait::Stand, stand) {
            Err(Error::InvalidConfig { field: "duty", .. }) => {}
            other => panic!("{other:?}"),
        }
        let mut s = sched(Gait::Trot);
        let mut bad = Gait::Bound.default_params();
        bad.period = -1.0;
        let before = s.clone();
        assert!(matches!(
            s.request(Gait::Bound, bad),
            Err(Error::InvalidConfig {
                field: "period",
                ..
            })
        ));
        assert_eq!(s, before);
        assert!(matches!(s.advance(f64::NAN), Err(Error::NonFinite { .. })));
        assert!(matches!(
            s.advance(-1.0),
            Err(Error::InvalidConfig { field: "dt", .. })
        ));
        assert!(matches!(
            s.contact_schedule(10, f64::INFINITY),
            Err(Error::NonFinite { .. })
        ));
        assert!(matches!(
            s.contact_schedule(usize::MAX, 0.01),
            Err(Error::InvalidConfig {
                field: "horizon",
                ..
            })
        ));
        assert!(s.set_phase(1.0).is_err());
        assert_eq!(s, before);
    }

    #[test]
    fn duty_factor_of_every_gait_matches_its_params() {
        for g in Gait::ALL {
            let mut s = sched(g);
            let p = g.default_params();
            let steps = (p.period / DT).round() as usize;
            let mut down = [0usize; 4];
            for _ in 0..steps {
                for leg in Leg::ALL {
                    down[leg.index()] += usize::from(s.in_contact(leg));
                }
                s.advance(DT).unwrap();
            }
            for leg in Leg::ALL {
                let duty = down[leg.index()] as f64 / steps as f64;
                assert!(
                    (duty - p.duty).abs() <= 2.0 / steps as f64,
                    "{g} {leg} {duty}"
                );
            }
        }
    }

    #[test]
    fn pair_structure_of_each_gait() {
        let same = |s: &GaitScheduler, a: Leg, b: Leg| {
            let l = lag(s, a, b);
            l.min(1.0 - l) < 1e-12
        };
        let half = |s: &GaitScheduler, a: Leg, b: Leg| (lag(s, a, b) - 0.5).abs() < 1e-12;
        for g in Gait::ALL {
            let mut s = sched(g);
            let steps = (2.0 * s.params().period / DT) as usize;
            for _ in 0..steps {
                use Leg::*;
                match g {
                    Gait::Stand => assert!(s.contacts().iter().all(|&c| c)),
                    Gait::Trot => {
                        assert!(same(&s, FL, HR) && same(&s, FR, HL) && half(&s, FL, FR));
                        assert_eq!(s.in_contact(FL), s.in_contact(HR));
                    }
                    Gait::Pace => {
                        assert!(same(&s, FL, HL) && same(&s, FR, HR) && half(&s, FL, FR));
                    }
                    Gait::Bound => {
                        assert!(same(&s, FL, FR) && same(&s, HL, HR) && half(&s, FL, HL));
                    }
                    Gait::Pronk => {
                        assert!(Leg::ALL.iter().all(|&l| same(&s, FL, l)));
                        let c = s.contacts();
                        assert!(c.iter().all(|&x| x == c[0]));
                    }
                    Gait::Walk => {
                        let down = s.contacts().iter().filter(|&&c| c).count();
                        assert!(down >= 3, "walk with {down} feet down at {}", s.phase());
                    }
                    Gait::Gallop => {
                        // Transverse: the left leg leads in both girdles, fronts lead hinds.
                        assert!((lag(&s, FL, FR) - 0.05).abs() < 1e-12);
                        assert!((lag(&s, HL, HR) - 0.05).abs() < 1e-12);
                        assert!((lag(&s, FL, HL) - 0.5).abs() < 1e-12);
                    }
                }
                s.advance(DT).unwrap();
            }
        }
    }

    #[test]
    fn walk_lifts_legs_in_sequence_hl_fl_hr_fr() {
        let mut s = sched(Gait::Walk);
        let mut order = Vec::new();
        let mut before = s.contacts();
        for _ in 0..1200 {
            s.advance(DT).unwrap();
            let now = s.contacts();
            for leg in Leg::ALL {
                if before[leg.index()] && !now[leg.index()] {
                    order.push(leg);
                }
            }
            before = now;
        }
        // Starting from rest, the reference leg HL (offset 0) lifts off first.
        assert_eq!(&order[..4], &[Leg::HL, Leg::FL, Leg::HR, Leg::FR]);
    }

    #[test]
    fn phase_advances_with_dt_and_wraps() {
        let mut s = sched(Gait::Trot);
        let start = s.phase();
        let period = s.params().period;
        for k in 1..=2000 {
            s.advance(DT).unwrap();
            let expected = wrap01(start + k as f64 * DT / period);
            assert!(circular_distance(s.phase(), expected) < 1e-9);
            assert!((0.0..1.0).contains(&s.phase()));
        }
        // Progress runs at 1 / stance (or swing) duration.
        s.set_phase(0.1).unwrap();
        let LegPhase::Stance { progress: p0 } = s.leg_phase(Leg::FL) else {
            panic!()
        };
        s.advance(0.01).unwrap();
        let LegPhase::Stance { progress: p1 } = s.leg_phase(Leg::FL) else {
            panic!()
        };
        assert!((p1 - p0 - 0.01 / s.stance_duration()).abs() < 1e-12);
        // A step of several periods wraps.
        s.advance(3.0 * period + 0.01).unwrap();
        assert!((0.0..1.0).contains(&s.phase()));
        s.advance(0.0).unwrap();
    }

    #[test]
    fn durations() {
        let s = sched(Gait::Trot);
        assert!((s.stance_duration() - 0.3).abs() < 1e-12);
        assert!((s.swing_duration() - 0.2).abs() < 1e-12);
        assert_eq!(sched(Gait::Stand).swing_duration(), 0.0);
    }

    #[test]
    fn contact_schedule_equals_stepping_a_clone() {
        let check = |s: &GaitScheduler, dt: f64| {
            let plan = s.contact_schedule(40, dt).unwrap();
            let mut c = s.clone();
            for (k, row) in plan.iter().enumerate() {
                if k > 0 {
                    c.advance(dt).unwrap();
                }
                assert_eq!(*row, c.contacts(), "step {k}");
            }
        };
        for g in Gait::ALL {
            let mut s = sched(g);
            s.advance(0.123).unwrap();
            check(&s, 0.03);
            for h in Gait::ALL {
                let mut t = s.clone();
                t.request(h, h.default_params()).unwrap();
                check(&t, 0.03);
                check(&t, 0.01);
            }
        }
        assert!(sched(Gait::Trot)
            .contact_schedule(0, 0.03)
            .unwrap()
            .is_empty());
    }

    #[test]
    fn schedule_with_coarse_steps_sees_the_switch_at_the_fine_instant() {
        // The switch instant does not depend on the step size.
        let mut s = sched(Gait::Trot);
        s.advance(0.071).unwrap();
        s.request(Gait::Bound, Gait::Bound.default_params())
            .unwrap();
        let tau = s.time_to_switch().unwrap();
        let mut fine = s.clone();
        let mut coarse = s.clone();
        let mut t = 0.0;
        while fine.current() == Gait::Trot {
            fine.advance(0.0005).unwrap();
            t += 0.0005;
        }
        assert!(t >= tau && t < tau + 0.0005 + 1e-9);
        coarse.advance(t).unwrap();
        assert_eq!(coarse.current(), Gait::Bound);
        assert!(circular_distance(coarse.phase(), fine.phase()) < 1e-9);
    }

    /// Checks the switch instant of `from` → `to`, requested at cycle phase `phase`.
    fn check_switch(from: Gait, to: Gait, phase: f64) {
        let mut s = sched(from);
        s.set_phase(phase).unwrap();
        s.request(to, to.default_params()).unwrap();
        if from == to {
            assert!(s.pending().is_none());
            return;
        }
        let tau = s.time_to_switch().unwrap();
        let period = from.default_params().period;
        assert!(
            (0.0..period).contains(&tau),
            "{from}->{to}: {tau} s ≥ one period"
        );
        let mut old = s.clone();
        old.cancel_request();
        s.advance(tau).unwrap();
        old.advance(tau).unwrap();
        assert_eq!(s.current(), to, "{from}->{to} at {phase}");
        assert!(s.pending().is_none());
        for leg in Leg::ALL {
            match (old.leg_phase(leg), s.leg_phase(leg)) {
                (LegPhase::Stance { .. }, LegPhase::Stance { .. }) => {}
                (LegPhase::Swing { progress: a }, LegPhase::Swing { progress: b }) => {
                    assert!((a - b).abs() < 1e-8, "{from}->{to} {leg}: {a} vs {b}");
                }
                (a, b) => panic!("{from}->{to} at {phase}: {leg} {a:?} -> {b:?}"),
            }
        }
    }

    #[test]
    fn every_switch_is_phase_safe_and_completes_within_one_old_period() {
        for from in Gait::ALL {
            for to in Gait::ALL {
                for i in 0..40 {
                    check_switch(from, to, f64::from(i) / 40.0 + 0.0013);
                }
            }
        }
    }

    /// Steps `s` at `dt` and checks that no leg's state changes except by a natural touchdown
    /// (swing progress near 1 → stance) or lift-off (→ swing progress near 0), and that swing
    /// progress never jumps.
    fn step_and_check_continuity(s: &mut GaitScheduler, dt: f64, steps: usize) -> usize {
        let mut switches = 0;
        for _ in 0..steps {
            let before: Vec<(LegPhase, f64, f64)> = Leg::ALL
                .iter()
                .map(|&l| (s.leg_phase(l), s.stance_duration(), s.swing_duration()))
                .collect();
            let gait = s.current();
            s.advance(dt).unwrap();
            let switched = s.current() != gait;
            switches += usize::from(switched);
            let (stance_after, swing_after) = (s.stance_duration(), s.swing_duration());
            for (leg, (b, stance_b, swing_b)) in Leg::ALL.iter().zip(before) {
                let a = s.leg_phase(*leg);
                // Largest progress increment in one step under either gait.
                let max_swing = dt / swing_b.min(swing_after).max(1e-12) + 1e-9;
                let max_stance = dt / stance_b.min(stance_after) + 1e-9;
                match (b, a) {
                    (LegPhase::Swing { progress: p }, LegPhase::Swing { progress: q }) => {
                        assert!(q >= p && q - p <= max_swing, "{leg}: swing {p} -> {q}");
                    }
                    (LegPhase::Swing { progress: p }, LegPhase::Stance { progress: q }) => {
                        // A natural touchdown. A switch later in the same step may move the
                        // stance progress (the rule keeps contact, not stance timing).
                        assert!(p >= 1.0 - max_swing, "{leg}: touchdown from swing {p}");
                        assert!(switched || q <= max_stance, "{leg}: {p} -> {q}");
                    }
                    (LegPhase::Stance { .. }, LegPhase::Swing { progress: q }) => {
                        assert!(q <= max_swing, "{leg}: lift-off into swing progress {q}");
                    }
                    (LegPhase::Stance { .. }, LegPhase::Stance { .. }) => {}
                }
            }
        }
        switches
    }

    #[test]
    fn switching_while_stepping_never_yanks_a_leg() {
        for from in Gait::ALL {
            for to in Gait::ALL {
                if from == to {
                    continue;
                }
                let mut s = sched(from);
                s.advance(0.0371).unwrap();
                s.request(to, to.default_params()).unwrap();
                let n = step_and_check_continuity(&mut s, 0.002, 600);
                assert_eq!(n, 1, "{from}->{to}");
                assert_eq!(s.current(), to);
            }
        }
    }

    #[test]
    fn bound_trot_bound_round_trip() {
        // The paper's transition, both ways, repeatedly.
        let mut s = sched(Gait::Bound);
        let mut t = 0.0;
        for k in 0..6 {
            let to = if k % 2 == 0 { Gait::Trot } else { Gait::Bound };
            s.request(to, to.default_params()).unwrap();
            let tau = s.time_to_switch().unwrap();
            t += tau;
            assert!(tau < 0.5);
            step_and_check_continuity(&mut s, 0.002, 300);
            assert_eq!(s.current(), to);
        }
        assert!(t > 0.0);
    }

    #[test]
    fn stand_to_gait_starts_with_the_reference_legs_lifting_off() {
        let mut s = sched(Gait::Stand);
        s.advance(0.3).unwrap();
        s.request(Gait::Trot, Gait::Trot.default_params()).unwrap();
        assert!(s.time_to_switch().unwrap() < 1e-6);
        s.advance(0.001).unwrap();
        assert_eq!(s.current(), Gait::Trot);
        // FL and HR (offset 0) lift off first, at once.
        assert!(!s.in_contact(Leg::FL) && !s.in_contact(Leg::HR));
        assert!(s.in_contact(Leg::FR) && s.in_contact(Leg::HL));
        let LegPhase::Swing { progress } = s.leg_phase(Leg::FL) else {
            panic!()
        };
        assert!(progress < 0.01);
    }

    #[test]
    fn gait_to_stand_waits_for_four_feet_down() {
        for g in Gait::ALL {
            let mut s = sched(g);
            s.advance(0.05).unwrap();
            s.request(Gait::Stand, Gait::Stand.default_params())
                .unwrap();
            let tau = s.time_to_switch().unwrap_or(0.0);
            assert!(tau < g.default_params().period);
            step_and_check_continuity(&mut s, 0.002, 500);
            assert_eq!(s.current(), Gait::Stand);
            assert!(s.contacts().iter().all(|&c| c));
        }
    }

    #[test]
    fn same_gait_new_period_switches_at_once_through_swing_alignment() {
        let mut s = sched(Gait::Trot);
        s.set_phase(0.3).unwrap(); // FR, HL in swing
        let mut slow = Gait::Trot.default_params();
        slow.period = 0.7;
        s.request(Gait::Trot, slow).unwrap();
        assert!(s.time_to_switch().unwrap() < 1e-6);
        let before = s.leg_phase(Leg::FR);
        assert!(s.switch_now_if_safe());
        // The search nudges by 1e-9 of a phase; switching right now is also safe here.
        assert_eq!(s.params().period, 0.7);
        assert!((s.leg_phase(Leg::FR).progress() - before.progress()).abs() < 1e-9);
        // Requesting what runs cancels.
        s.request(Gait::Bound, Gait::Bound.default_params())
            .unwrap();
        s.request(Gait::Trot, slow).unwrap();
        assert!(s.pending().is_none());
    }

    #[test]
    fn impossible_switch_is_reported() {
        let trot = GaitParams::new(0.5, 0.5, [0.0, 0.5, 0.5, 0.0]).unwrap();
        let bound = GaitParams::new(0.5, 0.5, [0.0, 0.0, 0.5, 0.5]).unwrap();
        let mut s = GaitScheduler::new(Gait::Trot, trot).unwrap();
        match s.request(Gait::Bound, bound) {
            Err(Error::InvalidConfig { field: "gait", .. }) => {}
            other => panic!("{other:?}"),
        }
        assert!(s.pending().is_none());
    }

    #[test]
    fn event_times_match_stepping() {
        let first_change = |s: &GaitScheduler, leg: Leg, to_stance: bool| {
            let mut c = s.clone();
            let dt = 1e-4;
            let mut t = 0.0;
            let mut was = c.in_contact(leg);
            for _ in 0..40_000 {
                c.advance(dt).unwrap();
                t += dt;
                let now = c.in_contact(leg);
                if now != was && now == to_stance {
                    return Some(t);
                }
                was = now;
            }
            None
        };
        let mut cases = Vec::new();
        for g in [Gait::Trot, Gait::Walk, Gait::Gallop] {
            let mut s = sched(g);
            s.advance(0.0777).unwrap();
            cases.push(s.clone());
            s.request(Gait::Bound, Gait::Bound.default_params())
                .unwrap();
            cases.push(s);
        }
        for s in &cases {
            for leg in Leg::ALL {
                let td = s.time_to_touchdown(leg).unwrap();
                let lo = s.time_to_liftoff(leg).unwrap();
                let td_step = first_change(s, leg, true).unwrap();
                let lo_step = first_change(s, leg, false).unwrap();
                assert!(
                    td_step >= td - 1e-9 && td_step - td < 1.1e-4,
                    "{td} {td_step}"
                );
                assert!(
                    lo_step >= lo - 1e-9 && lo_step - lo < 1.1e-4,
                    "{lo} {lo_step}"
                );
            }
        }
        assert_eq!(sched(Gait::Stand).time_to_touchdown(Leg::FL), None);
        assert_eq!(sched(Gait::Stand).time_to_liftoff(Leg::FL), None);
    }
}
