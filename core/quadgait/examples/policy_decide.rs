//! Decides the gait for every row of a recorded observation log with an exported policy, in
//! Rust alone (no Python):
//!
//! ```text
//! cargo run --release -p quadgait --example policy_decide -- \
//!     policies/mixed-ppo/mixed-ppo.safetensors policies/mixed-ppo/mixed-ppo.sample_obs.npy \
//!     [policies/mixed-ppo/mixed-ppo.sample_logits.npy]
//! ```
//!
//! Prints how often each gait is chosen and the median time of one decision; given the logits
//! torch computed for the same rows (written by `python -m training.export`), also the largest
//! difference and the number of differing decisions, and exits with status 1 when the logits
//! differ by more than 1e-5 or any decision differs. Bad files exit with status 2.

#![allow(clippy::print_stdout)] // reason: a command-line tool reports on stdout

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use quadgait::npy::read_matrix;
use quadgait::policy::MlpPolicy;

fn run(args: &[String]) -> Result<bool, quadgait::Error> {
    let policy = MlpPolicy::load(&PathBuf::from(&args[0]))?;
    let obs = read_matrix(&PathBuf::from(&args[1]))?;
    if obs.cols != policy.obs_len() {
        return Err(quadgait::Error::Shape {
            name: "observation log columns",
            expected: policy.obs_len(),
            got: obs.cols,
        });
    }
    let k = policy.gaits().len();
    let mut counts = vec![0usize; k];
    let mut logits = vec![0.0f32; obs.rows * k];
    let mut times = Vec::with_capacity(obs.rows);
    for i in 0..obs.rows {
        let started = Instant::now();
        let choice = policy.decide_index(obs.row(i), &[])?;
        times.push(started.elapsed().as_secs_f64());
        counts[choice] += 1;
        policy.logits(obs.row(i), &mut logits[i * k..(i + 1) * k])?;
    }
    times.sort_by(f64::total_cmp);
    let median_us = times.get(times.len() / 2).copied().unwrap_or(0.0) * 1e6;
    println!(
        "{} observations, median decision {median_us:.2} µs",
        obs.rows
    );
    for (gait, count) in policy.gaits().iter().zip(&counts) {
        println!("  {:8} {count}", gait.name());
    }
    let Some(reference) = args.get(2) else {
        return Ok(true);
    };
    let want = read_matrix(&PathBuf::from(reference))?;
    if (want.rows, want.cols) != (obs.rows, k) {
        return Err(quadgait::Error::Shape {
            name: "reference logits",
            expected: obs.rows * k,
            got: want.rows * want.cols,
        });
    }
    let argmax =
        |row: &[f64]| (0..row.len()).fold(0, |best, j| if row[j] > row[best] { j } else { best });
    let mut max_diff = 0.0f64;
    let mut differing = 0;
    for i in 0..obs.rows {
        let ours: Vec<f64> = logits[i * k..(i + 1) * k]
            .iter()
            .map(|v| f64::from(*v))
            .collect();
        for (a, b) in ours.iter().zip(want.row(i)) {
            max_diff = max_diff.max((a - b).abs());
        }
        differing += usize::from(argmax(&ours) != argmax(want.row(i)));
    }
    println!("against the reference: max |Δlogit| {max_diff:.3e}, {differing} decisions differ");
    Ok(max_diff <= 1e-5 && differing == 0)
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 || args.len() > 3 {
        eprintln!("usage: policy_decide POLICY.safetensors OBS.npy [LOGITS.npy]");
        return ExitCode::from(2);
    }
    match run(&args) {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::from(1),
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(2)
        }
    }
}
