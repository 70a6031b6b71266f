//! Behind the `onnx` feature: any exported `NAME.onnx` (`python -m training.export`) run by
//! `tract-onnx` (pure Rust), as a [`GaitSelector`] like [`crate::policy::MlpPolicy`].
//!
//! The graph is normalisation → actor → `logits` with input `obs` [batch, n]; its
//! `metadata_props` carry the same metadata as the safetensors file. The batch symbol is bound
//! to 1 when the graph is loaded: the dynamo exporter's `value_info` names a symbolic batch that
//! tract otherwise fails to unify, and a controller decides for one robot at a time.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use tract_onnx::prelude::*;

use crate::error::{Error, Result};
use crate::gait::Gait;
use crate::observation::ObservationLayout;
use crate::policy::{choose, policy_error, PolicyMetadata};
use crate::selector::{GaitSelector, SelectorInput};

/// Prefix tract gives the ONNX `metadata_props` among a model's properties.
const METADATA_PREFIX: &str = "onnx.metadata_props.";

/// An exported ONNX policy, optimised for batch 1.
#[derive(Debug, Clone)]
pub struct OnnxPolicy {
    plan: Arc<TypedRunnableModel>,
    meta: PolicyMetadata,
}

impl OnnxPolicy {
    /// Loads, checks and optimises the ONNX graph at `path`.
    ///
    /// # Errors
    /// [`Error::Policy`] for a file tract cannot load or run at batch 1, or missing metadata.
    pub fn load(path: &Path) -> Result<Self> {
        let name = path.display().to_string();
        let fail =
            |what: &str, e: &dyn std::fmt::Display| policy_error(&name, format!("{what} ({e})"));
        let mut model = tract_onnx::onnx()
            .model_for_path(path)
            .map_err(|e| fail("is not a loadable ONNX graph", &e))?;
        let raw: HashMap<String, String> = model
            .properties
            .iter()
            .filter_map(|(key, value)| {
                let key = key.strip_prefix(METADATA_PREFIX)?;
                let plain = value.try_as_plain_ram().ok()?;
                let value = plain.to_scalar::<String>().ok()?;
                Some((key.to_owned(), value.clone()))
            })
            .collect();
        let meta = PolicyMetadata::parse(raw, &name)?;
        let n = meta.obs_names.len();
        // The exporter's dynamic batch dimension is the symbol `batch` in the declared shapes
        // (value_info included): bind it before analysis, or the Cast after the input fails to
        // unify its symbolic shape with the input's concrete one.
        let batch = model.symbols.sym("batch");
        model
            .set_symbols(&HashMap::from([(batch, TDim::Val(1))]))
            .map_err(|e| fail("cannot bind its batch dimension", &e))?;
        let plan = model
            .with_input_fact(0, f32::fact([1, n]).into())
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(|e| fail("cannot be prepared for one observation", &e))?;
        Ok(Self { plan, meta })
    }

    /// What the file says about the policy.
    #[must_use]
    pub fn metadata(&self) -> &PolicyMetadata {
        &self.meta
    }

    /// Checks that `layout` is the one the policy was trained on.
    ///
    /// # Errors
    /// [`Error::Policy`] naming the first difference.
    pub fn check_layout(&self, layout: &ObservationLayout) -> Result<()> {
        self.meta.check_layout(layout)
    }

    /// The logits (K) for one observation.
    ///
    /// # Errors
    /// [`Error::Shape`] for wrong lengths, [`Error::NonFinite`] for a NaN/inf entry,
    /// [`Error::Policy`] if tract fails to run the graph.
    pub fn logits(&self, obs: &[f64], out: &mut [f32]) -> Result<()> {
        let n = self.meta.obs_names.len();
        let k = self.meta.gaits.len();
        if obs.len() != n {
            return Err(Error::Shape {
                name: "observation",
                expected: n,
                got: obs.len(),
            });
        }
        if out.len() != k {
            return Err(Error::Shape {
                name: "logits",
                expected: k,
                got: out.len(),
            });
        }
        crate::error::check_finite("observation", obs)?;
        let run_error =
            |e: &dyn std::fmt::Display| policy_error("onnx", format!("run failed: {e}"));
        let values: Vec<f32> = obs.iter().map(|v| *v as f32).collect();
        let input =
            tract_ndarray::Array2::from_shape_vec((1, n), values).map_err(|e| run_error(&e))?;
        let outputs = self
            .plan
            .run(tvec!(Tensor::from(input).into()))
            .map_err(|e| run_error(&e))?;
        let plain = outputs[0].try_as_plain_ram().map_err(|e| run_error(&e))?;
        let logits = plain.as_slice::<f32>().map_err(|e| run_error(&e))?;
        if logits.len() != k {
            return Err(run_error(&format!("{} logits for {k} gaits", logits.len())));
        }
        out.copy_from_slice(logits);
        Ok(())
    }

    /// The index of the gait chosen for `obs` among the `allowed` ones (empty: all).
    ///
    /// # Errors
    /// As [`logits`](Self::logits); an `allowed` of the wrong length or allowing nothing.
    pub fn decide_index(&self, obs: &[f64], allowed: &[bool]) -> Result<usize> {
        let mut logits = vec![0.0f32; self.meta.gaits.len()];
        self.logits(obs, &mut logits)?;
        choose(&logits, allowed)
    }
}

impl GaitSelector for OnnxPolicy {
    fn decide(&mut self, input: &SelectorInput<'_>) -> Result<Gait> {
        let i = self.decide_index(input.observation, input.allowed)?;
        Ok(self.meta.gaits[i])
    }
    fn reset(&mut self) {}
    fn kind(&self) -> &'static str {
        "onnx_policy"
    }
}
