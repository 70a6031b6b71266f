//! A trained gait-selection policy run in Rust: [`MlpPolicy`] reads the exported
//! `NAME.safetensors` (`python -m training.export`) and decides the gait from the observation of
//! [`crate::observation`], as the Python policy (torch) does.
//!
//! The file holds, as safetensors tensors:
//! - `normalizer.mean`, `normalizer.var` (f64, `[n]`): the `VecNormalize` statistics; the
//!   observation is normalised as `clip((obs − mean) / sqrt(var + epsilon), ±clip_obs)` in f64
//!   and cast to f32, as SB3 does;
//! - `actor.hidden.{i}.weight` (f32, `[out, in]`) and `actor.hidden.{i}.bias` (f32, `[out]`)
//!   for each hidden layer, then `actor.logits.weight` (`[K, last]`) and `actor.logits.bias`:
//!   SB3's `MlpPolicy` actor (`mlp_extractor.policy_net` then `action_net`), each hidden layer
//!   followed by the activation named in the metadata (`tanh`, SB3's default, or `relu`);
//!
//! and, in the file's `__metadata__` (strings): `format` ([`POLICY_FORMAT`]),
//! `observation_layout_version`, `obs_names` and `gaits` (JSON lists), `activation`,
//! `hidden_layers`, `epsilon`, `clip_obs`, `decision_s`, `profile`, `start_gait`, and for
//! provenance `config_hash` and `git_commit`.
//!
//! The deterministic decision is the arg-max of the logits over the gaits allowed now (the
//! scheduler's action mask; the first of equal logits wins, as `torch.argmax`), what
//! `MaskablePPO.predict(..., deterministic=True)` returns.

use std::collections::HashMap;
use std::path::Path;

use nalgebra::{DMatrix, DVector, DVectorView, DVectorViewMut};
use safetensors::{Dtype, SafeTensors};

use crate::error::{Error, Result};
use crate::gait::Gait;
use crate::observation::{ObservationLayout, SUPPORTED_LAYOUT_VERSIONS};
use crate::selector::{GaitSelector, SelectorInput};

/// The `format` the metadata of a policy file names.
pub const POLICY_FORMAT: &str = "quadgait-mlp-policy/1";

/// Widest layer (and longest observation) the runtime takes: its buffers live on the stack.
const MAX_WIDTH: usize = 512;

/// tanh in f32 as x·P(x²)/Q(x²), for the actor's hidden layers: the libm `tanhf` call was half
/// of a decision (17 ns each, 128 per decision, measured here).
///
/// The coefficients were fitted here for this purpose: a rational least-squares fit on [0, 9]
/// in the scaled variable (x/9)², linearised by Sanathanan–Koerner iterations (weights 1/Q of
/// the previous iterate) with Lawson reweighting towards the minimax error, then rescaled to
/// x². In f64 the fit is within 6e-9 of tanh; evaluated in f32 (Horner) it is within 3.2e-7
/// (about 5 ulp near ±1) over the whole line (the test checks 5e-7), with |x| clamped at 9
/// where tanh is 1 in f32.
#[must_use]
pub fn tanh(x: f32) -> f32 {
    const P: [f32; 7] = [
        0.999_999_97,
        0.130_791_83,
        0.003_098_675_7,
        1.110_204_5e-5,
        -2.003_045_5e-8,
        5.193_123e-11,
        -8.292_42e-14,
    ];
    const Q: [f32; 4] = [1.0, 0.464_125_03, 0.024_473_847, 0.000_253_863_2];
    if x.is_nan() {
        return x;
    }
    let x = x.clamp(-9.0, 9.0);
    let z = x * x;
    let p = P.iter().rev().fold(0.0f32, |acc, &c| acc * z + c);
    let q = Q.iter().rev().fold(0.0f32, |acc, &c| acc * z + c);
    (x * p / q).clamp(-1.0, 1.0)
}

/// Largest file read [bytes]: a selector actor is tens of kilobytes.
const MAX_FILE_BYTES: u64 = 64 << 20;

/// Hidden-layer activation of the actor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activation {
    /// `tanh`, SB3's default for `MlpPolicy`.
    Tanh,
    /// `relu`.
    Relu,
}

/// What a policy file says about itself.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyMetadata {
    /// The observation entries it was trained on, in order.
    pub obs_names: Vec<String>,
    /// Its action set, in order.
    pub gaits: Vec<Gait>,
    /// The observation layout version.
    pub layout_version: u32,
    /// Decision period \[s\].
    pub decision_s: f64,
    /// The gait an episode starts in.
    pub start_gait: Gait,
    /// Every metadata entry as written (profile, config hash, git commit…).
    pub raw: HashMap<String, String>,
}

impl PolicyMetadata {
    /// The metadata every policy file holds (safetensors `__metadata__`, ONNX
    /// `metadata_props`): `format`, `observation_layout_version`, `obs_names`, `gaits`,
    /// `decision_s`, `start_gait`; `source` names the file in errors.
    ///
    /// # Errors
    /// [`Error::Policy`] for a missing or malformed entry, or another format.
    pub fn parse(raw: HashMap<String, String>, source: &str) -> Result<Self> {
        let reader = MetaReader { raw: &raw, source };
        let format = reader.get("format")?;
        if format != POLICY_FORMAT {
            return Err(reader.fail(format!("has format {format:?}, expected {POLICY_FORMAT:?}")));
        }
        let layout_version = reader
            .get("observation_layout_version")?
            .parse::<u32>()
            .map_err(|_| {
                reader.fail("metadata observation_layout_version is not a whole number".into())
            })?;
        let obs_names = reader.list("obs_names")?;
        let gaits = reader
            .list("gaits")?
            .iter()
            .map(|g| reader.gait(g))
            .collect::<Result<Vec<_>>>()?;
        let decision_s = reader.number("decision_s")?;
        if decision_s <= 0.0 {
            return Err(reader.fail(format!("decision_s {decision_s} must be positive")));
        }
        let start_gait = reader.gait(reader.get("start_gait")?)?;
        Ok(Self {
            obs_names,
            gaits,
            layout_version,
            decision_s,
            start_gait,
            raw,
        })
    }

    /// Checks that `layout` is the one the policy was trained on (version, entry names and
    /// gaits).
    ///
    /// # Errors
    /// [`Error::Policy`] naming the first difference.
    pub fn check_layout(&self, layout: &ObservationLayout) -> Result<()> {
        let fail = |reason: String| policy_error("check", reason);
        if self.layout_version != layout.version() {
            return Err(fail(format!(
                "observation layout version {} differs from the controller's {} (this build \
                 knows versions {SUPPORTED_LAYOUT_VERSIONS:?})",
                self.layout_version,
                layout.version()
            )));
        }
        if layout.gaits() != self.gaits.as_slice() {
            return Err(fail(format!(
                "the policy selects among {:?}, the controller among {:?}",
                self.gaits,
                layout.gaits()
            )));
        }
        let names = layout.names();
        if names != self.obs_names {
            let first = names
                .iter()
                .zip(&self.obs_names)
                .position(|(a, b)| a != b)
                .unwrap_or(names.len().min(self.obs_names.len()));
            return Err(fail(format!(
                "the policy observes {} values, the controller {} (first difference at entry \
                 {first}: policy {}, controller {})",
                self.obs_names.len(),
                names.len(),
                self.obs_names.get(first).map_or("nothing", String::as_str),
                names.get(first).map_or("nothing", String::as_str)
            )));
        }
        Ok(())
    }
}

/// Reads a policy file's string metadata, naming the file in errors.
struct MetaReader<'a> {
    raw: &'a HashMap<String, String>,
    source: &'a str,
}

impl MetaReader<'_> {
    fn fail(&self, reason: String) -> Error {
        policy_error(self.source, reason)
    }

    fn get(&self, key: &str) -> Result<&str> {
        self.raw
            .get(key)
            .map(String::as_str)
            .ok_or_else(|| self.fail(format!("metadata lacks {key:?}")))
    }

    fn number(&self, key: &str) -> Result<f64> {
        let text = self.get(key)?;
        text.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| self.fail(format!("metadata {key} = {text:?} is not a finite number")))
    }

    fn list(&self, key: &str) -> Result<Vec<String>> {
        serde_json::from_str(self.get(key)?)
            .map_err(|e| self.fail(format!("metadata {key} is not a JSON list of strings: {e}")))
    }

    fn gait(&self, name: &str) -> Result<Gait> {
        name.parse()
            .map_err(|_| self.fail(format!("names an unknown gait {name:?}")))
    }
}

/// The index of the largest of `logits` among the `allowed` ones (empty: all); the first of
/// equal logits wins, as `torch.argmax`.
///
/// # Errors
/// [`Error::Shape`] for an `allowed` of another length, [`Error::InvalidConfig`] if it allows
/// nothing.
pub(crate) fn choose(logits: &[f32], allowed: &[bool]) -> Result<usize> {
    if !allowed.is_empty() && allowed.len() != logits.len() {
        return Err(Error::Shape {
            name: "allowed",
            expected: logits.len(),
            got: allowed.len(),
        });
    }
    let mut best: Option<(usize, f32)> = None;
    for (i, &l) in logits.iter().enumerate() {
        if !allowed.is_empty() && !allowed[i] {
            continue;
        }
        if best.is_none_or(|(_, b)| l > b) {
            best = Some((i, l));
        }
    }
    best.map(|(i, _)| i).ok_or_else(|| Error::InvalidConfig {
        field: "allowed",
        reason: "allows no gait".to_owned(),
    })
}

pub(crate) fn policy_error(source: &str, reason: impl Into<String>) -> Error {
    Error::Policy {
        source_name: source.to_owned(),
        reason: reason.into(),
    }
}

/// A dense layer: `y = W x + b`.
#[derive(Debug, Clone)]
struct Layer {
    weight: DMatrix<f32>,
    bias: DVector<f32>,
}

/// SB3's MLP actor with its observation normaliser.
#[derive(Debug, Clone)]
pub struct MlpPolicy {
    meta: PolicyMetadata,
    hidden: Vec<Layer>,
    logits: Layer,
    activation: Activation,
    mean: Vec<f64>,
    /// sqrt(var + epsilon) per entry.
    scale: Vec<f64>,
    clip: f64,
}

impl MlpPolicy {
    /// Loads and checks the policy file at `path`.
    ///
    /// # Errors
    /// [`Error::Policy`] naming the file and what is wrong with it.
    pub fn load(path: &Path) -> Result<Self> {
        let name = path.display().to_string();
        let size = std::fs::metadata(path)
            .map_err(|e| policy_error(&name, format!("cannot be read: {e}")))?
            .len();
        if size > MAX_FILE_BYTES {
            return Err(policy_error(
                &name,
                format!("is {size} bytes, more than a policy file's {MAX_FILE_BYTES}"),
            ));
        }
        let bytes =
            std::fs::read(path).map_err(|e| policy_error(&name, format!("cannot be read: {e}")))?;
        Self::from_bytes(&bytes, &name)
    }

    /// Reads a policy from the bytes of a file; `source` names it in errors.
    ///
    /// # Errors
    /// [`Error::Policy`] for another format, a missing tensor or metadata entry, or shapes that
    /// do not chain.
    pub fn from_bytes(bytes: &[u8], source: &str) -> Result<Self> {
        let fail = |reason: String| policy_error(source, reason);
        let (_, header) = SafeTensors::read_metadata(bytes)
            .map_err(|e| fail(format!("is not a safetensors file ({e})")))?;
        let tensors = SafeTensors::deserialize(bytes)
            .map_err(|e| fail(format!("is not a safetensors file ({e})")))?;
        let raw = header
            .metadata()
            .clone()
            .ok_or_else(|| fail("has no __metadata__".to_owned()))?;
        let reader = MetaReader { raw: &raw, source };
        let activation = match reader.get("activation")? {
            "tanh" => Activation::Tanh,
            "relu" => Activation::Relu,
            other => return Err(fail(format!("has an unknown activation {other:?}"))),
        };
        let hidden_layers = reader.number("hidden_layers")?;
        let epsilon = reader.number("epsilon")?;
        let clip = reader.number("clip_obs")?;
        if !(0.0..=64.0).contains(&hidden_layers) || hidden_layers.fract() != 0.0 {
            return Err(fail(format!(
                "hidden_layers {hidden_layers} is not in 0..=64"
            )));
        }
        if epsilon < 0.0 || clip <= 0.0 {
            return Err(fail(format!(
                "epsilon {epsilon} must be ≥ 0 and clip_obs {clip} positive"
            )));
        }
        let meta = PolicyMetadata::parse(raw.clone(), source)?;
        let obs_names = &meta.obs_names;
        let gaits = &meta.gaits;

        let f64s = |name: &str, len: usize| -> Result<Vec<f64>> {
            let t = tensors
                .tensor(name)
                .map_err(|_| fail(format!("lacks tensor {name}")))?;
            if t.dtype() != Dtype::F64 || t.shape() != [len] {
                return Err(fail(format!(
                    "tensor {name} is {:?} {:?}, expected F64 [{len}]",
                    t.dtype(),
                    t.shape()
                )));
            }
            Ok(t.data()
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                .collect())
        };
        let layer = |prefix: &str, inputs: usize| -> Result<Layer> {
            let w_name = format!("{prefix}.weight");
            let b_name = format!("{prefix}.bias");
            let w = tensors
                .tensor(&w_name)
                .map_err(|_| fail(format!("lacks tensor {w_name}")))?;
            let b = tensors
                .tensor(&b_name)
                .map_err(|_| fail(format!("lacks tensor {b_name}")))?;
            let (rows, cols) = match w.shape() {
                [r, c] => (*r, *c),
                s => {
                    return Err(fail(format!(
                        "tensor {w_name} has shape {s:?}, expected 2-D"
                    )))
                }
            };
            if w.dtype() != Dtype::F32 || b.dtype() != Dtype::F32 {
                return Err(fail(format!("tensors {w_name} and {b_name} must be F32")));
            }
            if rows > MAX_WIDTH {
                return Err(fail(format!(
                    "layer {prefix} has {rows} units, more than the runtime's {MAX_WIDTH}"
                )));
            }
            if cols != inputs || b.shape() != [rows] || rows == 0 {
                return Err(fail(format!(
                    "layer {prefix} is {:?} + {:?}, expected [_, {inputs}] + [rows]",
                    w.shape(),
                    b.shape()
                )));
            }
            let floats = |data: &[u8]| -> Vec<f32> {
                data.chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect()
            };
            let weight = DMatrix::from_row_slice(rows, cols, &floats(w.data()));
            let bias = DVector::from_vec(floats(b.data()));
            if weight.iter().chain(bias.iter()).any(|v| !v.is_finite()) {
                return Err(fail(format!("layer {prefix} holds NaN or infinity")));
            }
            Ok(Layer { weight, bias })
        };

        let n = obs_names.len();
        if n == 0 || n > MAX_WIDTH {
            return Err(fail(format!(
                "observes {n} values, expected 1 to {MAX_WIDTH}"
            )));
        }
        let mean = f64s("normalizer.mean", n)?;
        let var = f64s("normalizer.var", n)?;
        if mean.iter().chain(&var).any(|v| !v.is_finite()) || var.iter().any(|v| *v < 0.0) {
            return Err(fail(
                "normaliser holds NaN, infinity or a negative variance".into(),
            ));
        }
        let scale: Vec<f64> = var.iter().map(|v| (v + epsilon).sqrt()).collect();
        if scale.iter().any(|s| *s <= 0.0) {
            return Err(fail(
                "normaliser has a zero scale (var + epsilon = 0)".into(),
            ));
        }
        let mut hidden = Vec::new();
        let mut width = n;
        for i in 0..hidden_layers as usize {
            let l = layer(&format!("actor.hidden.{i}"), width)?;
            width = l.weight.nrows();
            hidden.push(l);
        }
        let logits = layer("actor.logits", width)?;
        if logits.weight.nrows() != gaits.len() {
            return Err(fail(format!(
                "has {} logits for {} gaits",
                logits.weight.nrows(),
                gaits.len()
            )));
        }
        Ok(Self {
            meta,
            hidden,
            logits,
            activation,
            mean,
            scale,
            clip,
        })
    }

    /// What the file says about the policy.
    #[must_use]
    pub fn metadata(&self) -> &PolicyMetadata {
        &self.meta
    }

    /// Length of the observation it takes.
    #[must_use]
    pub fn obs_len(&self) -> usize {
        self.mean.len()
    }

    /// The gaits of its logits, in order.
    #[must_use]
    pub fn gaits(&self) -> &[Gait] {
        &self.meta.gaits
    }

    /// Checks that `layout` is the one the policy was trained on (version, gaits and entry
    /// names).
    ///
    /// # Errors
    /// [`Error::Policy`] naming the first difference.
    pub fn check_layout(&self, layout: &ObservationLayout) -> Result<()> {
        self.meta.check_layout(layout)
    }

    /// The logits (K) for one observation.
    ///
    /// # Errors
    /// [`Error::Shape`] for a wrong observation or output length, [`Error::NonFinite`] for a
    /// NaN/inf observation entry.
    pub fn logits(&self, obs: &[f64], out: &mut [f32]) -> Result<()> {
        if obs.len() != self.obs_len() {
            return Err(Error::Shape {
                name: "observation",
                expected: self.obs_len(),
                got: obs.len(),
            });
        }
        if out.len() != self.meta.gaits.len() {
            return Err(Error::Shape {
                name: "logits",
                expected: self.meta.gaits.len(),
                got: out.len(),
            });
        }
        crate::error::check_finite("observation", obs)?;
        // Two stack buffers, used in turn as a layer's input and output: no allocation per
        // decision (the loader keeps every width within MAX_WIDTH).
        let mut input = [0.0f32; MAX_WIDTH];
        let mut output = [0.0f32; MAX_WIDTH];
        for (z, ((o, m), s)) in input
            .iter_mut()
            .zip(obs.iter().zip(&self.mean).zip(&self.scale))
        {
            *z = ((o - m) / s).clamp(-self.clip, self.clip) as f32;
        }
        let mut width = obs.len();
        let layers = self.hidden.len() + 1;
        for (i, layer) in self
            .hidden
            .iter()
            .chain(std::iter::once(&self.logits))
            .enumerate()
        {
            let rows = layer.weight.nrows();
            let x = DVectorView::from_slice(&input[..width], width);
            let mut y = DVectorViewMut::from_slice(&mut output[..rows], rows);
            y.copy_from(&layer.bias);
            y.gemv(1.0, &layer.weight, &x, 1.0);
            if i + 1 == layers {
                out.copy_from_slice(&output[..rows]);
                break;
            }
            for v in &mut output[..rows] {
                *v = match self.activation {
                    Activation::Tanh => tanh(*v),
                    Activation::Relu => v.max(0.0),
                };
            }
            std::mem::swap(&mut input, &mut output);
            width = rows;
        }
        Ok(())
    }

    /// The index of the gait chosen for `obs` among the `allowed` ones (empty: every gait; the
    /// gait running should always be allowed).
    ///
    /// # Errors
    /// As [`logits`](Self::logits); [`Error::Shape`] for an `allowed` of the wrong length,
    /// [`Error::InvalidConfig`] if it allows no gait.
    pub fn decide_index(&self, obs: &[f64], allowed: &[bool]) -> Result<usize> {
        let k = self.meta.gaits.len();
        let mut logits = [0.0f32; 16];
        let logits = logits
            .get_mut(..k)
            .ok_or_else(|| policy_error("decide", format!("{k} gaits, at most 16 supported")))?;
        self.logits(obs, logits)?;
        choose(logits, allowed)
    }
}

impl GaitSelector for MlpPolicy {
    fn decide(&mut self, input: &SelectorInput<'_>) -> Result<Gait> {
        let i = self.decide_index(input.observation, input.allowed)?;
        Ok(self.meta.gaits[i])
    }
    fn reset(&mut self) {}
    fn kind(&self) -> &'static str {
        "policy"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rational_tanh_is_within_5e_7_of_tanh_everywhere() {
        let mut worst = 0.0f64;
        for k in -300_000..=300_000 {
            let x = k as f32 * 4e-5; // [-12, 12]
            let err = (f64::from(tanh(x)) - f64::from(x).tanh()).abs();
            worst = worst.max(err);
        }
        assert!(worst < 5e-7, "max error {worst}");
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(f32::INFINITY), 1.0);
        assert_eq!(tanh(f32::NEG_INFINITY), -1.0);
        assert!(tanh(f32::NAN).is_nan());
        // Odd, and small arguments keep their relative precision.
        assert_eq!(tanh(-0.7), -tanh(0.7));
        assert!((f64::from(tanh(1e-6)) / 1e-6 - 1.0).abs() < 1e-6);
    }
}
