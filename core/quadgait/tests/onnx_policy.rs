//! The `onnx` feature (the slow run: `cargo test -p quadgait --features onnx --release`): the
//! shipped policy's ONNX graph, run by tract, gives torch's logits on the recorded
//! observations and the same decisions as the safetensors path.
#![cfg(feature = "onnx")]

use std::path::PathBuf;

use quadgait::npy::read_matrix;
use quadgait::onnx::OnnxPolicy;
use quadgait::policy::MlpPolicy;

#[test]
fn the_onnx_graph_gives_torchs_logits_and_the_safetensors_decisions() {
    let folder = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../policies/mixed-ppo");
    let onnx = OnnxPolicy::load(&folder.join("mixed-ppo.onnx")).unwrap_or_else(|e| panic!("{e}"));
    let mlp =
        MlpPolicy::load(&folder.join("mixed-ppo.safetensors")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(onnx.metadata().gaits, mlp.metadata().gaits);
    assert_eq!(onnx.metadata().obs_names, mlp.metadata().obs_names);
    let obs =
        read_matrix(&folder.join("mixed-ppo.sample_obs.npy")).unwrap_or_else(|e| panic!("{e}"));
    let want =
        read_matrix(&folder.join("mixed-ppo.sample_logits.npy")).unwrap_or_else(|e| panic!("{e}"));
    let mut max_diff = 0.0f64;
    for i in 0..obs.rows {
        let mut logits = [0.0f32; 2];
        onnx.logits(obs.row(i), &mut logits)
            .unwrap_or_else(|e| panic!("{e}"));
        for (a, b) in logits.iter().zip(want.row(i)) {
            max_diff = max_diff.max((f64::from(*a) - b).abs());
        }
        assert_eq!(
            onnx.decide_index(obs.row(i), &[]).ok(),
            mlp.decide_index(obs.row(i), &[]).ok(),
            "row {i}"
        );
    }
    assert!(max_diff <= 1e-5, "max |Δlogit| {max_diff}");
    let mut bad = obs.row(0).to_vec();
    bad[3] = f64::NAN;
    assert!(onnx.decide_index(&bad, &[]).is_err());
    let missing = OnnxPolicy::load(&folder.join("model.zip"));
    assert!(missing.is_err());
}
