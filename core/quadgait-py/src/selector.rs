//! `envs._core.StallTimer`: the paper's stall-timer gait selector.

use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyUntypedArrayMethods};

use crate::arrays::PyReadonlyArray2;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use quadgait::gait::Gait;
use quadgait::observation::ObservationLayout;
use quadgait::policy::MlpPolicy;
use quadgait::selector::{
    FixedGait, GaitSelector, SegmentOracle, SelectorInput, SlopeSelector, SlopeSelectorConfig,
    StallTimer, StallTimerConfig,
};

use crate::{check_shape, PyFailure};

/// The stall timer's settings from the Python arguments.
fn stall_timer_config(
    window_s: f64,
    epsilon_m: f64,
    grace_s: f64,
    from_gait: &str,
    to_gait: &str,
) -> quadgait::Result<StallTimerConfig> {
    Ok(StallTimerConfig {
        window_s,
        epsilon_m,
        grace_s,
        from: from_gait.parse()?,
        to: to_gait.parse()?,
    })
}

/// The slope rule's settings from the Python arguments (degrees).
fn slope_config(
    threshold_deg: f64,
    hysteresis_deg: f64,
    hold_s: f64,
    fast_gait: &str,
    slow_gait: &str,
) -> quadgait::Result<SlopeSelectorConfig> {
    Ok(SlopeSelectorConfig {
        threshold_rad: threshold_deg.to_radians(),
        hysteresis_rad: hysteresis_deg.to_radians(),
        hold_s,
        fast: fast_gait.parse()?,
        slow: slow_gait.parse()?,
    })
}

/// The paper's stall-timer rule: run ``from_gait`` (bound); when the torso's progress along the
/// course over the last ``window_s`` seconds is below ``epsilon_m``, switch to ``to_gait``
/// (trot) for good. The rule waits ``grace_s`` after the start (from rest the first window's
/// progress is small however well the gait runs).
#[pyclass(name = "StallTimer", module = "envs._core")]
pub(crate) struct PyStallTimer {
    inner: StallTimer,
}

#[pymethods]
impl PyStallTimer {
    #[new]
    #[pyo3(signature = (window_s=0.5, epsilon_m=0.02, *, grace_s=1.0, from_gait="bound", to_gait="trot"))]
    fn new(
        py: Python<'_>,
        window_s: f64,
        epsilon_m: f64,
        grace_s: f64,
        from_gait: &str,
        to_gait: &str,
    ) -> PyResult<Self> {
        let fail = |e: quadgait::Error| PyFailure::Core(e).into_pyerr(py, "StallTimer");
        let config =
            stall_timer_config(window_s, epsilon_m, grace_s, from_gait, to_gait).map_err(fail)?;
        Ok(Self {
            inner: StallTimer::new(config).map_err(fail)?,
        })
    }

    /// Records ``progress`` [m] along the course at time ``t`` [s]; returns the gait to run.
    fn update(&mut self, py: Python<'_>, t: f64, progress: f64) -> PyResult<&'static str> {
        self.inner
            .update(t, progress)
            .map(Gait::name)
            .map_err(|e| PyFailure::Core(e).into_pyerr(py, "StallTimer.update"))
    }

    /// The gait the rule now selects.
    #[getter]
    fn gait(&self) -> &'static str {
        self.inner.gait().name()
    }

    /// When the rule fired [s], or None.
    #[getter]
    fn fired_at(&self) -> Option<f64> {
        self.inner.fired_at()
    }

    /// The window T [s].
    #[getter]
    fn window_s(&self) -> f64 {
        self.inner.config().window_s
    }

    /// The threshold ε [m].
    #[getter]
    fn epsilon_m(&self) -> f64 {
        self.inner.config().epsilon_m
    }

    /// Back to the start gait with an empty history.
    fn reset(&mut self) {
        self.inner.reset();
    }
}

/// A perception-based gait selector: ``slow_gait`` (trot) while the ground ahead is steeper than
/// ``threshold_deg``, ``fast_gait`` (bound) again once it has been gentler than
/// ``threshold_deg − hysteresis_deg`` for ``hold_s``. Feed it ``Controller.slope_ahead()``.
#[pyclass(name = "SlopeSelector", module = "envs._core")]
pub(crate) struct PySlopeSelector {
    inner: SlopeSelector,
}

#[pymethods]
impl PySlopeSelector {
    #[new]
    #[pyo3(signature = (threshold_deg=10.0, hysteresis_deg=5.0, hold_s=1.0, *, fast_gait="bound", slow_gait="trot"))]
    fn new(
        py: Python<'_>,
        threshold_deg: f64,
        hysteresis_deg: f64,
        hold_s: f64,
        fast_gait: &str,
        slow_gait: &str,
    ) -> PyResult<Self> {
        let fail = |e: quadgait::Error| PyFailure::Core(e).into_pyerr(py, "SlopeSelector");
        let config = slope_config(threshold_deg, hysteresis_deg, hold_s, fast_gait, slow_gait)
            .map_err(fail)?;
        Ok(Self {
            inner: SlopeSelector::new(config).map_err(fail)?,
        })
    }

    /// Records the slope ahead [rad] at time ``t`` [s]; returns the gait to run.
    fn update(&mut self, py: Python<'_>, t: f64, slope_rad: f64) -> PyResult<&'static str> {
        self.inner
            .update(t, slope_rad)
            .map(Gait::name)
            .map_err(|e| PyFailure::Core(e).into_pyerr(py, "SlopeSelector.update"))
    }

    /// The gait now selected.
    #[getter]
    fn gait(&self) -> &'static str {
        self.inner.gait().name()
    }
}

/// One arm of the gait-selection benchmark, any rule behind one interface
/// (``quadgait::selector::GaitSelector``): build it with ``Selector.fixed``,
/// ``Selector.stall_timer``, ``Selector.slope_rule`` or ``Selector.oracle``; call ``decide`` at
/// every decision period and ``reset`` at every episode start.
#[pyclass(name = "Selector", module = "envs._core")]
pub(crate) struct PySelector {
    inner: Box<dyn GaitSelector>,
}

fn selector_error<'py>(
    py: Python<'py>,
    context: &'static str,
) -> impl Fn(quadgait::Error) -> PyErr + 'py {
    move |e| PyFailure::Core(e).into_pyerr(py, context)
}

#[pymethods]
impl PySelector {
    /// Always ``gait``.
    #[staticmethod]
    fn fixed(py: Python<'_>, gait: &str) -> PyResult<Self> {
        let gait: Gait = gait.parse().map_err(selector_error(py, "Selector.fixed"))?;
        Ok(Self {
            inner: Box::new(FixedGait(gait)),
        })
    }

    /// The paper's stall timer (``StallTimer``'s arguments).
    #[staticmethod]
    #[pyo3(signature = (window_s=0.5, epsilon_m=0.02, *, grace_s=1.0, from_gait="bound", to_gait="trot"))]
    fn stall_timer(
        py: Python<'_>,
        window_s: f64,
        epsilon_m: f64,
        grace_s: f64,
        from_gait: &str,
        to_gait: &str,
    ) -> PyResult<Self> {
        let fail = selector_error(py, "Selector.stall_timer");
        let config =
            stall_timer_config(window_s, epsilon_m, grace_s, from_gait, to_gait).map_err(&fail)?;
        Ok(Self {
            inner: Box::new(StallTimer::new(config).map_err(&fail)?),
        })
    }

    /// The slope-ahead rule (``SlopeSelector``'s arguments).
    #[staticmethod]
    #[pyo3(signature = (threshold_deg=10.0, hysteresis_deg=5.0, hold_s=1.0, *, fast_gait="bound", slow_gait="trot"))]
    fn slope_rule(
        py: Python<'_>,
        threshold_deg: f64,
        hysteresis_deg: f64,
        hold_s: f64,
        fast_gait: &str,
        slow_gait: &str,
    ) -> PyResult<Self> {
        let fail = selector_error(py, "Selector.slope_rule");
        let config = slope_config(threshold_deg, hysteresis_deg, hold_s, fast_gait, slow_gait)
            .map_err(&fail)?;
        Ok(Self {
            inner: Box::new(SlopeSelector::new(config).map_err(&fail)?),
        })
    }

    /// The oracle: ``start_gait`` until the first ``(x_from, gait)`` of ``plan`` is reached.
    #[staticmethod]
    fn oracle(py: Python<'_>, start_gait: &str, plan: Vec<(f64, String)>) -> PyResult<Self> {
        let fail = selector_error(py, "Selector.oracle");
        let start: Gait = start_gait.parse().map_err(&fail)?;
        let plan = plan
            .into_iter()
            .map(|(x, g)| g.parse().map(|g: Gait| (x, g)))
            .collect::<Result<Vec<_>, _>>()
            .map_err(&fail)?;
        Ok(Self {
            inner: Box::new(SegmentOracle::new(start, plan).map_err(&fail)?),
        })
    }

    /// The gait to run now, from the time since the episode started ``t`` [s], the CoM's
    /// position along the course ``x`` [m], the slope of the map ahead [rad] and the
    /// environment's ``observation``.
    /// ``allowed``: per gait of the selector's action set, whether it may be chosen now (the
    /// action mask; None: all; the rules ignore it).
    #[pyo3(signature = (t, x, slope_ahead_rad=0.0, observation=None, allowed=None))]
    fn decide(
        &mut self,
        py: Python<'_>,
        t: f64,
        x: f64,
        slope_ahead_rad: f64,
        observation: Option<Vec<f64>>,
        allowed: Option<Vec<bool>>,
    ) -> PyResult<&'static str> {
        let observation = observation.unwrap_or_default();
        let allowed = allowed.unwrap_or_default();
        let input = SelectorInput {
            t,
            x,
            slope_ahead_rad,
            observation: &observation,
            allowed: &allowed,
        };
        self.inner
            .decide(&input)
            .map(Gait::name)
            .map_err(selector_error(py, "Selector.decide"))
    }

    /// A trained policy exported to ``path`` (``NAME.safetensors``), run in Rust (``MlpPolicy``).
    #[staticmethod]
    fn policy(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Self> {
        let policy = MlpPolicy::load(&path).map_err(selector_error(py, "Selector.policy"))?;
        Ok(Self {
            inner: Box::new(policy),
        })
    }

    /// Back to the start of an episode.
    fn reset(&mut self) {
        self.inner.reset();
    }

    /// ``fixed``, ``stall_timer``, ``slope_rule``, ``oracle`` or ``policy``.
    #[getter]
    fn kind(&self) -> &'static str {
        self.inner.kind()
    }
}

/// A trained gait-selection policy run in Rust (``quadgait::policy::MlpPolicy``): the actor and
/// its observation normaliser, read from an exported ``NAME.safetensors``
/// (``python -m training.export``). Decides a whole batch per call.
#[pyclass(name = "MlpPolicy", module = "envs._core")]
pub(crate) struct PyMlpPolicy {
    inner: MlpPolicy,
}

#[pymethods]
impl PyMlpPolicy {
    #[new]
    fn new(py: Python<'_>, path: std::path::PathBuf) -> PyResult<Self> {
        let inner = MlpPolicy::load(&path).map_err(selector_error(py, "MlpPolicy"))?;
        Ok(Self { inner })
    }

    /// The policy from the bytes of a file (``source`` names it in errors).
    #[staticmethod]
    #[pyo3(signature = (data, source="bytes"))]
    fn from_bytes(py: Python<'_>, data: Vec<u8>, source: &str) -> PyResult<Self> {
        let inner = MlpPolicy::from_bytes(&data, source)
            .map_err(selector_error(py, "MlpPolicy.from_bytes"))?;
        Ok(Self { inner })
    }

    /// The action set, in logit order.
    #[getter]
    fn gaits(&self) -> Vec<&'static str> {
        self.inner.gaits().iter().map(|g| g.name()).collect()
    }

    /// The observation entries the policy takes, in order.
    #[getter]
    fn obs_names(&self) -> Vec<String> {
        self.inner.metadata().obs_names.clone()
    }

    /// Every metadata entry of the file (strings).
    #[getter]
    fn metadata<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (k, v) in &self.inner.metadata().raw {
            d.set_item(k, v)?;
        }
        Ok(d)
    }

    /// PolicyError unless the observation layout ``version`` of ``gaits`` and ``strip`` (as
    /// ``BatchController.set_observation``) is the policy's.
    #[pyo3(signature = (gaits, strip, version=1))]
    fn check_layout(
        &self,
        py: Python<'_>,
        gaits: Vec<String>,
        strip: Vec<f64>,
        version: u32,
    ) -> PyResult<()> {
        let fail = selector_error(py, "MlpPolicy.check_layout");
        let gaits = gaits
            .iter()
            .map(|g| g.parse())
            .collect::<Result<Vec<Gait>, _>>()
            .map_err(&fail)?;
        let layout = ObservationLayout::for_version(version, gaits, strip).map_err(&fail)?;
        self.inner.check_layout(&layout).map_err(&fail)
    }

    /// Logits (N, K) float32 for observations ``obs`` (N, n).
    fn logits<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let context = "MlpPolicy.logits";
        let n = self.inner.obs_len();
        check_shape("obs", obs.shape(), &[None, Some(n)]).map_err(|f| f.into_pyerr(py, context))?;
        let rows = obs.shape()[0];
        let k = self.inner.gaits().len();
        let obs = crate::to_vec(&obs);
        let mut out = vec![0.0f32; rows * k];
        for (o, row) in out.chunks_mut(k).zip(obs.chunks(n)) {
            self.inner
                .logits(row, o)
                .map_err(selector_error(py, context))?;
        }
        out.into_pyarray(py).reshape([rows, k])
    }

    /// The gait index (N,) chosen for each row of ``obs`` (N, n) among the gaits ``masks``
    /// (N, K) allows (None: all), as ``MaskablePPO.predict(..., deterministic=True)``.
    #[pyo3(signature = (obs, masks=None))]
    fn decide<'py>(
        &self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f64>,
        masks: Option<PyReadonlyArray2<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray1<i64>>> {
        let context = "MlpPolicy.decide";
        let n = self.inner.obs_len();
        let k = self.inner.gaits().len();
        let shape_err = |f: crate::PyFailure| f.into_pyerr(py, context);
        check_shape("obs", obs.shape(), &[None, Some(n)]).map_err(shape_err)?;
        let rows = obs.shape()[0];
        let masks = match &masks {
            Some(m) => {
                check_shape("masks", m.shape(), &[Some(rows), Some(k)])
                    .map_err(|f| f.into_pyerr(py, context))?;
                crate::to_vec(m)
            }
            None => Vec::new(),
        };
        let obs = crate::to_vec(&obs);
        let mut out = Vec::with_capacity(rows);
        for (i, row) in obs.chunks(n).enumerate() {
            let allowed = if masks.is_empty() {
                &[][..]
            } else {
                &masks[k * i..k * (i + 1)]
            };
            let index = self
                .inner
                .decide_index(row, allowed)
                .map_err(selector_error(py, context))?;
            out.push(index as i64);
        }
        Ok(out.into_pyarray(py))
    }
}
