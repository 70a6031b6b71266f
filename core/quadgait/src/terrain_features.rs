//! The perceptive summary of the ground ahead that observation layout 2 carries: what a gait
//! selector needs to tell stairs from a ramp, rocks from a slope, and a step it can take from
//! one it cannot, read from the controller's own map (exact or perceived).
//!
//! Along the heading, from the torso out to [`REACH_M`], the ground is sampled every
//! [`SAMPLE_M`] on three lines: the centre line and one [`LATERAL_M`] to each side (where the
//! feet go). The samples are grouped in [`BINS`] bins of [`BIN_M`]; per bin:
//! - on the centre line, the mean height above the ground under the torso, the slope of the
//!   least-squares line through the samples (as an angle), the largest riser (the largest
//!   height change between neighbouring samples: a stair's rise), and the roughness (the RMS
//!   residual about that line);
//! - on each lateral line, its slope, largest riser and roughness;
//! - the fraction of the bin's samples the map has seen (1 on the exact map; a perceived map
//!   sees about 2 m ahead), so that a policy can tell "flat" from "not seen yet".
//!
//! At 1 m/s, [`REACH_M`] is 3 s ahead: a switch waits up to 0.5 s for its phase-safe instant
//! and up to 1 s for support margin before the speed ramp.

use crate::terrain::TerrainMap;

/// Width of a bin along the heading \[m\].
pub const BIN_M: f64 = 0.5;
/// Number of bins.
pub const BINS: usize = 6;
/// How far ahead the summary reaches \[m\].
pub const REACH_M: f64 = BIN_M * BINS as f64;
/// Spacing of the samples along each line \[m\] (finer than a stair's tread, 0.26–0.3 m).
pub const SAMPLE_M: f64 = 0.05;
/// Lateral offset of the side lines from the centre line \[m\] (about the feet's track).
pub const LATERAL_M: f64 = 0.2;
/// Samples per bin and line (both ends included: neighbouring bins share one).
const SAMPLES: usize = 11;
/// Entries per bin: centre height, slope, riser, roughness; each side's slope, riser,
/// roughness; the seen fraction.
pub const PER_BIN: usize = 11;
/// Entries of the whole summary.
pub const LEN: usize = PER_BIN * BINS;

/// The summary's entry names, in order (`bin2_left_riser`: bin 2, the left line's largest
/// riser).
#[must_use]
pub fn names() -> Vec<String> {
    let mut out = Vec::with_capacity(LEN);
    for b in 0..BINS {
        for what in ["height", "slope", "riser", "rough"] {
            out.push(format!("bin{b}_{what}"));
        }
        for side in ["left", "right"] {
            for what in ["slope", "riser", "rough"] {
                out.push(format!("bin{b}_{side}_{what}"));
            }
        }
        out.push(format!("bin{b}_seen"));
    }
    out
}

/// The line fit of heights `h` sampled every [`SAMPLE_M`]: slope angle \[rad\], largest riser
/// \[m\] (absolute) and RMS residual \[m\].
fn line_features(h: &[f64; SAMPLES]) -> [f64; 3] {
    let n = SAMPLES as f64;
    let d = |k: usize| k as f64 * SAMPLE_M;
    let d_mean = (0..SAMPLES).map(d).sum::<f64>() / n;
    let h_mean = h.iter().sum::<f64>() / n;
    let (mut cov, mut var) = (0.0, 0.0);
    for (k, &hk) in h.iter().enumerate() {
        cov += (d(k) - d_mean) * (hk - h_mean);
        var += (d(k) - d_mean).powi(2);
    }
    let m = cov / var;
    let residual = h
        .iter()
        .enumerate()
        .map(|(k, &hk)| (hk - h_mean - m * (d(k) - d_mean)).powi(2))
        .sum::<f64>()
        / n;
    let riser = h
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .fold(0.0, f64::max);
    [m.atan(), riser, residual.sqrt()]
}

/// Writes the summary (see the module docs) of `map` ahead of the torso at `(x, y)` heading
/// `yaw` \[rad\], heights relative to `ground_under` \[m\], into `out` (length [`LEN`]).
///
/// # Panics
/// Never for a wrong `out` length: only its first [`LEN`] entries are written.
pub fn summarize(map: &TerrainMap, x: f64, y: f64, yaw: f64, ground_under: f64, out: &mut [f64]) {
    let (s, c) = yaw.sin_cos();
    for (b, chunk) in out.chunks_mut(PER_BIN).take(BINS).enumerate() {
        let mut seen = 0usize;
        let mut lines = [[0.0; SAMPLES]; 3];
        for (line, offset) in lines.iter_mut().zip([0.0, LATERAL_M, -LATERAL_M]) {
            for (k, h) in line.iter_mut().enumerate() {
                let d = b as f64 * BIN_M + k as f64 * SAMPLE_M;
                let (px, py) = (x + c * d - s * offset, y + s * d + c * offset);
                *h = map.height(px, py);
                seen += usize::from(map.is_known(px, py));
            }
        }
        let centre = line_features(&lines[0]);
        let left = line_features(&lines[1]);
        let right = line_features(&lines[2]);
        let height = lines[0].iter().sum::<f64>() / SAMPLES as f64 - ground_under;
        chunk[0] = height;
        chunk[1..4].copy_from_slice(&centre);
        chunk[4..7].copy_from_slice(&left);
        chunk[7..10].copy_from_slice(&right);
        chunk[10] = seen as f64 / (3 * SAMPLES) as f64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_straight_line_has_its_slope_no_riser_beyond_a_step_and_no_roughness() {
        let rise = 0.1f64.atan(); // 10 % grade
        let h: [f64; SAMPLES] = std::array::from_fn(|k| 0.1 * k as f64 * SAMPLE_M);
        let [slope, riser, rough] = line_features(&h);
        assert!((slope - rise).abs() < 1e-12);
        assert!((riser - 0.1 * SAMPLE_M).abs() < 1e-12);
        assert!(rough < 1e-12);
    }

    #[test]
    fn a_stair_shows_its_rise_as_the_riser() {
        let h: [f64; SAMPLES] = std::array::from_fn(|k| if k < 6 { 0.0 } else { 0.18 });
        let [_, riser, rough] = line_features(&h);
        assert!((riser - 0.18).abs() < 1e-12);
        assert!(rough > 0.03);
        assert_eq!(names().len(), LEN);
    }
}
