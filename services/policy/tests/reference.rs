//! tract runs the shipped models like onnxruntime does (references written by
//! policies/export_policies.py), recurrent state included.

mod common;

use common::*;
use doggy_policy::{OnnxPolicy, PolicySpec};

#[test]
fn tract_matches_onnxruntime_on_every_backbone() {
    for name in ["doggybot_mlp", "doggybot_gru", "doggybot_transformer"] {
        let spec = PolicySpec::load(shipped(&format!("{name}.toml"))).unwrap();
        let mut model = OnnxPolicy::load(&spec, 56).unwrap();
        let text = std::fs::read_to_string(fixture(&format!("{name}_reference.json"))).unwrap();
        let reference: serde_json::Value = serde_json::from_str(&text).unwrap();
        let steps = reference["steps"].as_array().unwrap();
        assert_eq!(steps.len(), 3);
        let floats = |v: &serde_json::Value| -> Vec<f32> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect()
        };
        for (k, step) in steps.iter().enumerate() {
            let obs = floats(&step["obs"]);
            let want = floats(&step["actions"]);
            let mut got = [0.0f32; 12];
            assert!(model.step(&obs, &mut got).unwrap());
            for j in 0..12 {
                assert!(
                    (got[j] - want[j]).abs() < 1e-4,
                    "{name} step {k} action {j}: tract {} onnxruntime {}",
                    got[j],
                    want[j]
                );
            }
        }
    }
}
