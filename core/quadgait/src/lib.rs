//! # quadgait core
//!
//! The pure-Rust control core of quadgait: robot facts, leg kinematics and (in later modules)
//! gait scheduling, convex MPC and torque control for a Spot-class quadruped. It knows nothing of
//! Python or MuJoCo: it takes robot states as plain numbers and returns joint-space quantities.
//!
//! ## Conventions
//!
//! - Legs are ordered **FL, FR, HL, HR** ([`Leg`]) in every array; each leg's joints are ordered
//!   hip roll `hx` (about body x), hip pitch `hy` (about y) and knee `kn` (about y).
//! - Frames: world z up; body x forward, y left, z up. A vector's name carries its frame
//!   (`p_foot_body`); `R_world_body` maps body-frame vectors to the world frame.
//! - Units are SI: m, s, kg, N, N·m, rad.
//!
//! ## Example
//!
//! ```
//! use quadgait::{kinematics, Leg, SpotGeometry};
//! let geometry = SpotGeometry::default();
//! let q_leg = [0.0, 1.04, -1.8]; // the home pose
//! let p_foot_body = kinematics::foot_position(&geometry, Leg::FL, q_leg);
//! let q_back = kinematics::inverse_kinematics(&geometry, Leg::FL, p_foot_body)?;
//! assert!((q_back[2] - q_leg[2]).abs() < 1e-12);
//! # Ok::<(), quadgait::Error>(())
//! ```

#![deny(unsafe_code)] // one documented exception: the run-time AVX2 dispatch of the MPC solve (mpc::condensed)

pub mod control;
pub mod decider;
mod error;
pub mod estimator;
pub mod foothold;
pub mod foothold_search;
pub mod friction;
pub mod gait;
pub mod height_map;
pub mod holes;
pub mod inertia;
pub mod kinematics;
pub mod measured;
pub mod mpc;
pub mod npy;
pub mod observation;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod policy;
pub mod raycast;
pub mod reference;
pub mod robot;
pub mod robot_data;
pub mod selector;
pub mod state;
pub mod support;
pub mod swing;
pub mod terrain;
pub mod terrain_features;

pub use error::{check_finite, Error, Result};
pub use foothold::{plan_foothold, Foothold, FootholdConfig, FootholdQuery};
pub use foothold_search::{FootholdSearch, SelectedFoothold};
pub use gait::{Gait, GaitParams, GaitScheduler, LegPhase, PendingSwitch};
pub use height_map::{PerceivedMap, PerceivedMapConfig};
pub use mpc::{ConvexMpc, MpcBackend, MpcConfig, MpcProblem, MpcSolution, MpcStatus};
pub use observation::{ObservationBuilder, ObservationLayout, OBSERVATION_LAYOUT_VERSION};
pub use policy::MlpPolicy;
pub use reference::ReferenceModel;
pub use robot::{Leg, SpotGeometry};
pub use selector::{
    DisplacementHistory, FixedGait, GaitSelector, SegmentOracle, SelectorInput, StallTimer,
    StallTimerConfig,
};
pub use support::support_margin;
pub use swing::SwingTrajectory;
