//! A gait selector owned by the controller: the runtime decides the gait itself.
//!
//! [`GaitDecider`] holds a [`GaitSelector`] (a rule or a trained [`crate::policy::MlpPolicy`])
//! and the [`ObservationBuilder`] of its layout. Given to
//! [`Controller::set_decider`](crate::control::Controller::set_decider), it runs at the first
//! control step and then every decision period, before the step's torques, as the training
//! environment decides before each period's physics steps: it builds the observation from the
//! measured state and the controller's own gait, phase, counters and terrain map, asks the
//! selector (with the scheduler's action mask), requests the gait chosen, and from then on
//! commands that gait's nominal speed (the environment's MDP: each gait runs at its speed).

use crate::error::{Error, Result};
use crate::gait::Gait;
use crate::observation::{
    BaseMeasurement, ObservationBuilder, ObservationLayout, ObservedController,
};
use crate::selector::{GaitSelector, SelectorInput};

/// How far ahead the slope given to the rules is read [m] (the benchmark's slope rule's).
const SLOPE_LOOKAHEAD_M: f64 = 1.0;

/// What the controller measured at a decision: the floating base and the CoM (its own mass
/// model's), the command the caller gave.
#[derive(Debug, Clone, Copy)]
pub(crate) struct DecisionInputs {
    pub(crate) base: BaseMeasurement,
    pub(crate) command: [f64; 3],
}

/// What a decision reads of the controller that runs it: what the observation reads, which
/// gaits it could switch to now, and the slope ahead (for the rules).
///
/// [`crate::control::Controller`] implements it; the decider depends on this view, not on the
/// controller that owns it.
pub trait DecisionContext: ObservedController {
    /// Whether the controller would accept a request for `gait` now (the gait running, or one
    /// its scheduler can switch to at some phase-safe instant).
    fn can_switch_to(&self, gait: Gait) -> bool;
}

/// A selector deciding the gait every `decision_steps` control steps.
pub struct GaitDecider {
    selector: Box<dyn GaitSelector>,
    builder: ObservationBuilder,
    decision_steps: usize,
    steps_to_decision: usize,
    gait_speeds: Vec<f64>,
    chosen: Option<Gait>,
    observation: Vec<f32>,
    decisions: u64,
    start_time: Option<f64>,
}

impl std::fmt::Debug for GaitDecider {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GaitDecider")
            .field("selector", &self.selector.kind())
            .field("decision_steps", &self.decision_steps)
            .field("chosen", &self.chosen)
            .field("decisions", &self.decisions)
            .finish_non_exhaustive()
    }
}

impl GaitDecider {
    /// A decider running `selector` every `decision_steps` ≥ 1 control steps on observations of
    /// `layout`; `gait_speeds` [m/s] per gait of the layout is the forward command while that
    /// gait is chosen (empty: the caller's command stands).
    ///
    /// # Errors
    /// [`Error::InvalidConfig`] for a zero period, or speeds that are not one finite value per
    /// gait.
    pub fn new(
        selector: Box<dyn GaitSelector>,
        layout: ObservationLayout,
        decision_steps: usize,
        gait_speeds: Vec<f64>,
    ) -> Result<Self> {
        if decision_steps == 0 {
            return Err(Error::InvalidConfig {
                field: "decision_steps",
                reason: "must be at least 1".into(),
            });
        }
        let speeds_ok = gait_speeds.is_empty()
            || (gait_speeds.len() == layout.gaits().len()
                && gait_speeds.iter().all(|v| v.is_finite()));
        if !speeds_ok {
            return Err(Error::InvalidConfig {
                field: "gait_speeds",
                reason: format!(
                    "must be empty or one finite speed per gait of {:?}, got {gait_speeds:?}",
                    layout.gaits()
                ),
            });
        }
        let observation = vec![0.0; layout.len()];
        Ok(Self {
            selector,
            builder: ObservationBuilder::new(layout),
            decision_steps,
            steps_to_decision: 0,
            gait_speeds,
            chosen: None,
            observation,
            decisions: 0,
            start_time: None,
        })
    }

    /// The gait chosen at the last decision (None before the first).
    #[must_use]
    pub fn chosen(&self) -> Option<Gait> {
        self.chosen
    }

    /// Decisions made so far.
    #[must_use]
    pub fn decisions(&self) -> u64 {
        self.decisions
    }

    /// The observation of the last decision.
    #[must_use]
    pub fn last_observation(&self) -> &[f32] {
        &self.observation
    }

    /// The selector's kind (`"policy"`, `"stall_timer"`…).
    #[must_use]
    pub fn kind(&self) -> &'static str {
        self.selector.kind()
    }

    /// Back to the start of an episode (the controller's reset).
    pub fn reset(&mut self) {
        self.selector.reset();
        self.builder.reset();
        self.steps_to_decision = 0;
        self.chosen = None;
        self.decisions = 0;
        self.start_time = None;
    }

    /// Whether this control step is a decision; counts the step.
    pub(crate) fn due(&mut self) -> bool {
        let due = self.steps_to_decision == 0;
        self.steps_to_decision = if due {
            self.decision_steps - 1
        } else {
            self.steps_to_decision - 1
        };
        due
    }

    /// One decision for `controller` at `inputs`: the gait to request (the selector's choice).
    pub(crate) fn decide<C: DecisionContext + ?Sized>(
        &mut self,
        controller: &C,
        inputs: &DecisionInputs,
    ) -> Result<Gait> {
        self.builder.observe_controller(
            controller,
            &inputs.base,
            inputs.command,
            &mut self.observation,
        )?;
        let layout = self.builder.layout();
        let current = controller.gait();
        let allowed: Vec<bool> = layout
            .gaits()
            .iter()
            .map(|&g| g == current || controller.can_switch_to(g))
            .collect();
        let observation: Vec<f64> = self.observation.iter().map(|&v| f64::from(v)).collect();
        let start = *self.start_time.get_or_insert(inputs.base.time_s);
        let input = SelectorInput {
            t: inputs.base.time_s - start,
            x: inputs.base.com_x,
            slope_ahead_rad: controller
                .slope_ahead(SLOPE_LOOKAHEAD_M)
                .filter(|s| s.is_finite())
                .unwrap_or(0.0),
            observation: &observation,
            allowed: &allowed,
        };
        let gait = self.selector.decide(&input)?;
        self.chosen = Some(gait);
        self.decisions += 1;
        Ok(gait)
    }

    /// The forward command [m/s] for the chosen gait (None: the caller's stands).
    pub(crate) fn speed(&self) -> Option<f64> {
        let chosen = self.chosen?;
        let index = self
            .builder
            .layout()
            .gaits()
            .iter()
            .position(|&g| g == chosen)?;
        self.gait_speeds.get(index).copied()
    }
}
