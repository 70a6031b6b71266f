//! The crate's one error type.

use crate::robot::Leg;

/// Every error the quadgait core returns. Variants carry the numbers needed to debug them.
#[non_exhaustive]
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Error {
    /// An inverse-kinematics target lies outside the leg's workspace.
    #[error(
        "leg {leg}: foot target {target:?} m (body frame) is unreachable: {reason}; \
         hip-pitch-to-foot distance {distance:.4} m, reach [{reach_min:.4}, {reach_max:.4}] m"
    )]
    Unreachable {
        /// The leg asked to reach.
        leg: Leg,
        /// The requested foot centre in the body frame \[m\].
        target: [f64; 3],
        /// Distance from the hip-pitch axis to the target in the leg plane \[m\] (0 when the
        /// target lies inside the hip-offset cylinder).
        distance: f64,
        /// Shortest reachable hip-pitch-to-foot distance \[m\].
        reach_min: f64,
        /// Longest reachable hip-pitch-to-foot distance \[m\].
        reach_max: f64,
        /// Which condition failed.
        reason: &'static str,
    },
    /// An input value is NaN or infinite.
    #[error("{name}[{index}] must be finite, got {value}")]
    NonFinite {
        /// The input's name.
        name: &'static str,
        /// Flat index of the first bad value.
        index: usize,
        /// The bad value.
        value: f64,
    },
    /// A configuration value is out of its allowed range.
    #[error("invalid configuration: {field} {reason}")]
    InvalidConfig {
        /// The field's name.
        field: &'static str,
        /// What is allowed, and what was given.
        reason: String,
    },
    /// A slice has the wrong length.
    #[error("{name}: expected length {expected}, got {got}")]
    Shape {
        /// The input's name.
        name: &'static str,
        /// The expected length.
        expected: usize,
        /// The received length.
        got: usize,
    },
    /// A policy file is unreadable, of another format, or does not match the controller it is
    /// used with (observation layout, gaits).
    #[error("policy {source_name}: {reason}")]
    Policy {
        /// The file (or "bytes" when read from memory).
        source_name: String,
        /// What is wrong.
        reason: String,
    },
    /// A data file (a recorded observation log) is unreadable or malformed.
    #[error("data file {source_name}: {reason}")]
    DataFile {
        /// The file.
        source_name: String,
        /// What is wrong.
        reason: String,
    },
    /// The MPC's QP solver did not reach a solution (or refused the problem before iterating).
    #[error("MPC not solved: solver status {status} after {iterations} iterations")]
    MpcNotSolved {
        /// The solver's status (clarabel's `SolverStatus` name, or why it refused).
        status: String,
        /// Interior-point iterations run.
        iterations: u32,
    },
}

/// The crate's result type.
pub type Result<T> = std::result::Result<T, Error>;

/// Checks that a setting `value` is finite and within `[lo, hi]`.
///
/// # Errors
/// [`Error::InvalidConfig`] naming `field` and the range.
pub(crate) fn check_range(field: &'static str, value: f64, lo: f64, hi: f64) -> Result<()> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(Error::InvalidConfig {
            field,
            reason: format!("must be in [{lo}, {hi}], got {value}"),
        })
    }
}

/// Returns the first non-finite value of `values` as an [`Error::NonFinite`].
///
/// # Errors
/// [`Error::NonFinite`] naming `name` and the first bad index.
pub fn check_finite(name: &'static str, values: &[f64]) -> Result<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(Error::NonFinite {
            name,
            index,
            value: values[index],
        }),
    }
}

/// Checks each `(field, value, lo, hi)`: `value` in `[lo, hi]` (NaN is not).
///
/// # Errors
/// [`Error::InvalidConfig`] naming the first field out of its range.
pub(crate) fn check_ranges(checks: &[(&'static str, f64, f64, f64)]) -> Result<()> {
    for &(field, value, lo, hi) in checks {
        if !(lo..=hi).contains(&value) {
            return Err(Error::InvalidConfig {
                field,
                reason: format!("must be in [{lo}, {hi}], got {value}"),
            });
        }
    }
    Ok(())
}
