//! Recorded MPC problems: an owned copy of an [`MpcProblem`] and a compact binary file format,
//! so QPs met in closed-loop runs can be replayed through both backends (the recorded-QP tests
//! and `app/record_mpc_qps.py`).
//!
//! # File format
//!
//! The 8 bytes `QGMPC01\n`, then records back to back, every number a little-endian `f32` (the
//! replay compares two solvers on the same rounded data, so single precision loses nothing
//! that matters and halves the file):
//!
//! ```text
//! horizon N, dt, mu, friction faces, x0 (13), yaw, mass, inertia_body (9, row-major),
//! normal (4 × 3), then per step k = 0..N: x_ref (13), r_foot (4 × 3),
//! contact (FL + 2 FR + 4 HL + 8 HR)
//! ```
//!
//! that is `40 + 26 N` numbers (300 at N = 10, 1200 bytes). The MPC settings a record keeps
//! are the ones the controllers vary (horizon, step, friction); the weights are the defaults.

use super::{MpcConfig, MpcConfigBuilder, MpcProblem};
use crate::error::{Error, Result};

/// The file's first bytes.
pub const MAGIC: &[u8; 8] = b"QGMPC01\n";

/// An owned [`MpcProblem`] with the MPC settings it was solved with.
#[derive(Debug, Clone, PartialEq)]
pub struct MpcRecord {
    /// [`MpcConfig::dt`] \[s\].
    pub dt: f64,
    /// [`MpcConfig::mu`].
    pub mu: f64,
    /// [`MpcConfig::friction_faces`].
    pub friction_faces: usize,
    /// See [`MpcProblem::x0`].
    pub x0: [f64; 13],
    /// See [`MpcProblem::x_ref`].
    pub x_ref: Vec<[f64; 13]>,
    /// See [`MpcProblem::contact`].
    pub contact: Vec<[bool; 4]>,
    /// See [`MpcProblem::r_foot`].
    pub r_foot: Vec<[[f64; 3]; 4]>,
    /// See [`MpcProblem::normal`].
    pub normal: [[f64; 3]; 4],
    /// See [`MpcProblem::mass`].
    pub mass: f64,
    /// See [`MpcProblem::inertia_body`].
    pub inertia_body: [[f64; 3]; 3],
    /// See [`MpcProblem::yaw`].
    pub yaw: f64,
}

impl MpcRecord {
    /// A copy of `problem`, solved with `config`.
    #[must_use]
    pub fn new(problem: &MpcProblem<'_>, config: &MpcConfig) -> Self {
        Self {
            dt: config.dt(),
            mu: config.mu(),
            friction_faces: config.friction_faces(),
            x0: problem.x0,
            x_ref: problem.x_ref.to_vec(),
            contact: problem.contact.to_vec(),
            r_foot: problem.r_foot.to_vec(),
            normal: problem.normal,
            mass: problem.mass,
            inertia_body: problem.inertia_body,
            yaw: problem.yaw,
        }
    }

    /// The problem, borrowing this record's slices.
    #[must_use]
    pub fn problem(&self) -> MpcProblem<'_> {
        MpcProblem {
            x0: self.x0,
            x_ref: &self.x_ref,
            contact: &self.contact,
            r_foot: &self.r_foot,
            normal: self.normal,
            mass: self.mass,
            inertia_body: self.inertia_body,
            yaw: self.yaw,
        }
    }

    /// A builder with the defaults and this record's horizon, step and friction.
    #[must_use]
    pub fn config(&self) -> MpcConfigBuilder {
        MpcConfig::builder()
            .horizon(self.horizon())
            .dt(self.dt)
            .mu(self.mu)
            .friction_faces(self.friction_faces)
    }

    /// Steps in the horizon.
    #[must_use]
    pub fn horizon(&self) -> usize {
        self.x_ref.len()
    }

    /// Appends this record's bytes (module docs; no header) to `out`.
    pub fn encode(&self, out: &mut Vec<u8>) {
        let mut put = |v: f64| out.extend_from_slice(&(v as f32).to_le_bytes());
        put(self.horizon() as f64);
        put(self.dt);
        put(self.mu);
        put(self.friction_faces as f64);
        self.x0.iter().for_each(|&v| put(v));
        put(self.yaw);
        put(self.mass);
        self.inertia_body
            .as_flattened()
            .iter()
            .for_each(|&v| put(v));
        self.normal.as_flattened().iter().for_each(|&v| put(v));
        for k in 0..self.horizon() {
            self.x_ref[k].iter().for_each(|&v| put(v));
            self.r_foot[k].as_flattened().iter().for_each(|&v| put(v));
            let bits = self.contact[k]
                .iter()
                .enumerate()
                .map(|(leg, &down)| if down { 1 << leg } else { 0 })
                .sum::<u32>();
            put(f64::from(bits));
        }
    }
}

/// The file bytes (header and records) for `records`.
#[must_use]
pub fn encode_file(records: &[MpcRecord]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    for record in records {
        record.encode(&mut out);
    }
    out
}

/// Reads a file written by [`encode_file`] (or the header followed by concatenated
/// [`MpcRecord::encode`] outputs).
///
/// # Errors
/// [`Error::InvalidConfig`] naming `mpc_records` for a missing header, a truncated record or a
/// bad horizon.
pub fn decode_file(bytes: &[u8]) -> Result<Vec<MpcRecord>> {
    let bad = |reason: String| Error::InvalidConfig {
        field: "mpc_records",
        reason,
    };
    let body = bytes
        .strip_prefix(MAGIC.as_slice())
        .ok_or_else(|| bad("missing the QGMPC01 header".to_owned()))?;
    if body.len() % 4 != 0 {
        return Err(bad(format!("{} bytes is not whole f32s", body.len())));
    }
    let values: Vec<f64> = body
        .chunks_exact(4)
        .map(|c| f64::from(f32::from_le_bytes([c[0], c[1], c[2], c[3]])))
        .collect();
    let mut records = Vec::new();
    let mut at = 0;
    while at < values.len() {
        let horizon = values[at];
        if !((1.0..=200.0).contains(&horizon) && horizon.fract() == 0.0) {
            return Err(bad(format!("record {}: horizon {horizon}", records.len())));
        }
        let horizon = horizon as usize;
        let len = 40 + 26 * horizon;
        let Some(v) = values.get(at..at + len) else {
            return Err(bad(format!("record {} is truncated", records.len())));
        };
        let mut it = v[1..].iter().copied();
        let mut take = || it.next().unwrap_or(f64::NAN);
        let dt = take();
        let mu = take();
        let friction_faces = take() as usize;
        let x0 = std::array::from_fn(|_| take());
        let yaw = take();
        let mass = take();
        let inertia_body = std::array::from_fn(|_| std::array::from_fn(|_| take()));
        let normal = std::array::from_fn(|_| std::array::from_fn(|_| take()));
        let mut record = MpcRecord {
            dt,
            mu,
            friction_faces,
            x0,
            x_ref: Vec::with_capacity(horizon),
            contact: Vec::with_capacity(horizon),
            r_foot: Vec::with_capacity(horizon),
            normal,
            mass,
            inertia_body,
            yaw,
        };
        for _ in 0..horizon {
            record.x_ref.push(std::array::from_fn(|_| take()));
            record
                .r_foot
                .push(std::array::from_fn(|_| std::array::from_fn(|_| take())));
            let bits = take() as u32;
            record
                .contact
                .push(std::array::from_fn(|leg| bits & (1 << leg) != 0));
        }
        records.push(record);
        at += len;
    }
    Ok(records)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_round_trip_through_the_file_format() {
        let mut x0 = [0.0; 13];
        x0[5] = 0.5;
        x0[12] = -9.75;
        let record = MpcRecord {
            dt: 0.03125,
            mu: 0.5,
            friction_faces: 8,
            x0,
            x_ref: vec![x0; 3],
            contact: vec![[true, false, false, true], [false; 4], [true; 4]],
            r_foot: vec![[[0.25, 0.5, -0.5]; 4]; 3],
            normal: [[0.0, 0.0, 1.0]; 4],
            mass: 32.5,
            inertia_body: [[0.5, 0.0, 0.0], [0.0, 2.5, 0.0], [0.0, 0.0, 2.75]],
            yaw: 0.25,
        };
        let bytes = encode_file(&[record.clone(), record.clone()]);
        assert_eq!(bytes.len(), 8 + 2 * 4 * (40 + 26 * 3));
        let back = decode_file(&bytes).expect("decodes");
        assert_eq!(back.len(), 2);
        // Every value above is exact in f32.
        assert_eq!(back[1], record);
        assert!(decode_file(&bytes[..bytes.len() - 4]).is_err());
        assert!(decode_file(&bytes[8..]).is_err());
    }
}
