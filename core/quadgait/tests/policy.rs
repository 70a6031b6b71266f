//! `MlpPolicy`: a crafted policy file gives the hand-computed logits and decisions, the shipped
//! policy gives torch's logits on its recorded observations, bad files are typed errors.

use std::collections::HashMap;
use std::path::PathBuf;

use quadgait::gait::Gait;
use quadgait::npy::read_matrix;
use quadgait::observation::{default_strip_m, ObservationLayout};
use quadgait::policy::{MlpPolicy, POLICY_FORMAT};
use quadgait::selector::{GaitSelector, SelectorInput};
use quadgait::Error;
use safetensors::tensor::TensorView;
use safetensors::Dtype;

fn layout() -> ObservationLayout {
    ObservationLayout::new(vec![Gait::Trot, Gait::Bound], vec![0.5])
        .unwrap_or_else(|e| panic!("{e}"))
}

fn bytes_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn bytes_f64(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// A policy over `layout()` (23 entries): one hidden tanh layer of 2 units reading entries 0 and
/// 1, logits = [h0 − h1, h1]; the normaliser centres entry 0 at 1 with variance 4.
fn crafted(meta_edit: impl Fn(&mut HashMap<String, String>)) -> Vec<u8> {
    let names = layout().names();
    let n = names.len();
    let mut mean = vec![0.0; n];
    mean[0] = 1.0;
    let mut var = vec![1.0; n];
    var[0] = 4.0;
    let mut w1 = vec![0.0f32; 2 * n];
    w1[0] = 1.0; // h0 = tanh(z0 + 0.5)
    w1[n + 1] = 2.0; // h1 = tanh(2 z1)
    let b1 = [0.5f32, 0.0];
    let w2 = [1.0f32, -1.0, 0.0, 1.0];
    let b2 = [0.0f32, 0.0];
    let data: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
        ("normalizer.mean", Dtype::F64, vec![n], bytes_f64(&mean)),
        ("normalizer.var", Dtype::F64, vec![n], bytes_f64(&var)),
        (
            "actor.hidden.0.weight",
            Dtype::F32,
            vec![2, n],
            bytes_f32(&w1),
        ),
        ("actor.hidden.0.bias", Dtype::F32, vec![2], bytes_f32(&b1)),
        (
            "actor.logits.weight",
            Dtype::F32,
            vec![2, 2],
            bytes_f32(&w2),
        ),
        ("actor.logits.bias", Dtype::F32, vec![2], bytes_f32(&b2)),
    ];
    let views: Vec<(String, TensorView<'_>)> = data
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            let view =
                TensorView::new(*dtype, shape.clone(), bytes).unwrap_or_else(|e| panic!("{e}"));
            ((*name).to_owned(), view)
        })
        .collect();
    let mut meta: HashMap<String, String> = [
        ("format", POLICY_FORMAT.to_owned()),
        ("observation_layout_version", "1".to_owned()),
        (
            "obs_names",
            serde_json::to_string(&names).unwrap_or_default(),
        ),
        ("gaits", r#"["trot", "bound"]"#.to_owned()),
        ("activation", "tanh".to_owned()),
        ("hidden_layers", "1".to_owned()),
        ("epsilon", "0.0".to_owned()),
        ("clip_obs", "10.0".to_owned()),
        ("decision_s", "0.25".to_owned()),
        ("start_gait", "trot".to_owned()),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_owned(), v))
    .collect();
    meta_edit(&mut meta);
    safetensors::serialize(views, Some(meta)).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn a_crafted_policy_gives_the_hand_computed_logits_and_decisions() {
    let policy =
        MlpPolicy::from_bytes(&crafted(|_| {}), "crafted").unwrap_or_else(|e| panic!("{e}"));
    policy
        .check_layout(&layout())
        .unwrap_or_else(|e| panic!("{e}"));
    let mut obs = vec![0.0; 23];
    obs[0] = 3.0; // z0 = (3 − 1) / 2 = 1
    obs[1] = 0.25; // z1 = 0.25
    let (h0, h1) = ((1.5f64).tanh(), (0.5f64).tanh());
    let mut logits = [0.0f32; 2];
    policy
        .logits(&obs, &mut logits)
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        (f64::from(logits[0]) - (h0 - h1)).abs() < 1e-6,
        "{logits:?}"
    );
    assert!((f64::from(logits[1]) - h1).abs() < 1e-6, "{logits:?}");
    // h0 − h1 = 0.44 < h1 = 0.46: bound; unless bound is masked.
    assert_eq!(policy.decide_index(&obs, &[]).ok(), Some(1));
    assert_eq!(policy.decide_index(&obs, &[true, false]).ok(), Some(0));
    // Clipping: z0 = 10 at most however large the entry.
    obs[0] = 1e9;
    policy
        .logits(&obs, &mut logits)
        .unwrap_or_else(|e| panic!("{e}"));
    assert!((f64::from(logits[0]) - ((10.5f64).tanh() - h1)).abs() < 1e-6);
    // Through the selector trait, as the rules decide.
    let mut selector: Box<dyn GaitSelector> = Box::new(policy.clone());
    let input = SelectorInput {
        t: 0.0,
        x: 0.0,
        slope_ahead_rad: 0.0,
        observation: &obs,
        allowed: &[],
    };
    assert_eq!(selector.decide(&input).ok(), Some(Gait::Trot));
    assert_eq!(selector.kind(), "policy");
}

#[test]
fn bad_inputs_and_files_are_typed_errors() {
    let policy =
        MlpPolicy::from_bytes(&crafted(|_| {}), "crafted").unwrap_or_else(|e| panic!("{e}"));
    let mut obs = vec![0.0; 23];
    obs[5] = f64::NAN;
    assert!(matches!(
        policy.decide_index(&obs, &[]),
        Err(Error::NonFinite { .. })
    ));
    assert!(matches!(
        policy.decide_index(&[0.0; 22], &[]),
        Err(Error::Shape { .. })
    ));
    assert!(matches!(
        policy.decide_index(&[0.0; 23], &[false, false]),
        Err(Error::InvalidConfig { .. })
    ));
    let other = ObservationLayout::new(vec![Gait::Trot, Gait::Bound], vec![0.5, 1.0])
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(matches!(
        policy.check_layout(&other),
        Err(Error::Policy { .. })
    ));
    let swapped = ObservationLayout::new(vec![Gait::Bound, Gait::Trot], vec![0.5])
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(matches!(
        policy.check_layout(&swapped),
        Err(Error::Policy { .. })
    ));
    let good = crafted(|_| {});
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (good[..good.len() / 2].to_vec(), "not a safetensors file"),
        (b"PK\x03\x04 a zip".to_vec(), "not a safetensors file"),
        (crafted(|m| drop(m.remove("gaits"))), "lacks \"gaits\""),
        (
            crafted(|m| drop(m.insert("format".into(), "x".into()))),
            "format",
        ),
        (
            crafted(|m| drop(m.insert("gaits".into(), r#"["trot"]"#.into()))),
            "logits for 1 gaits",
        ),
        (
            crafted(|m| drop(m.insert("hidden_layers".into(), "2".into()))),
            "actor.hidden.1",
        ),
        (
            crafted(|m| drop(m.insert("clip_obs".into(), "inf".into()))),
            "clip_obs",
        ),
    ];
    for (bytes, want) in cases {
        let err = MlpPolicy::from_bytes(&bytes, "case")
            .map_or_else(|e| e.to_string(), |_| "loaded".to_owned());
        assert!(err.contains(want), "{err:?} lacks {want:?}");
    }
    let missing = MlpPolicy::load(&PathBuf::from("no/such/policy.safetensors"));
    assert!(matches!(missing, Err(Error::Policy { .. })));
}

/// The shipped policy and the observations `python -m training.export` recorded with it, and
/// torch's logits for them: the Rust runtime must give the same numbers.
#[test]
fn the_shipped_policy_gives_torchs_logits_on_recorded_observations() {
    let folder = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../policies/mixed-ppo");
    let policy =
        MlpPolicy::load(&folder.join("mixed-ppo.safetensors")).unwrap_or_else(|e| panic!("{e}"));
    let obs =
        read_matrix(&folder.join("mixed-ppo.sample_obs.npy")).unwrap_or_else(|e| panic!("{e}"));
    let want =
        read_matrix(&folder.join("mixed-ppo.sample_logits.npy")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((obs.rows, obs.cols), (want.rows, policy.obs_len()));
    assert!(obs.rows >= 100);
    let layout = ObservationLayout::for_version(
        policy.metadata().layout_version,
        vec![Gait::Trot, Gait::Bound],
        default_strip_m(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    policy
        .check_layout(&layout)
        .unwrap_or_else(|e| panic!("{e}"));
    let mut max_diff = 0.0f64;
    let mut chosen = [0usize; 2];
    for i in 0..obs.rows {
        let mut logits = [0.0f32; 2];
        policy
            .logits(obs.row(i), &mut logits)
            .unwrap_or_else(|e| panic!("{e}"));
        for (a, b) in logits.iter().zip(want.row(i)) {
            max_diff = max_diff.max((f64::from(*a) - b).abs());
        }
        chosen[policy.decide_index(obs.row(i), &[]).unwrap_or(9)] += 1;
    }
    assert!(max_diff <= 1e-5, "max |Δlogit| {max_diff}");
    assert!(chosen[0] + chosen[1] == obs.rows);
}
