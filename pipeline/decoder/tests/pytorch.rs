//! Our forward pass against PyTorch's on the same weights: `fixtures/pytorch/weights.safetensors`
//! (the quick profile's decoder[s02]) loaded into the crate docs' PyTorch module by
//! `benches/peers/braindecode_eegnet.py load --fixture`, whose eval-mode logits on a formula
//! input are in `fixtures/pytorch/torch_output.json`.

use candle_core::{Device, Tensor};
use decoder::model::{EegNet, EegNetConfig};

#[test]
fn eval_forward_matches_pytorch_on_the_documented_module() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/pytorch");
    let weights = std::fs::read(dir.join("weights.safetensors")).unwrap();
    let expected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("torch_output.json")).unwrap()).unwrap();
    let size = |k: &str| expected[k].as_u64().unwrap() as usize;
    let (n, c, t) = (size("n"), size("n_channels"), size("n_times"));
    let cfg = EegNetConfig::published(c, t, 128.0).unwrap();
    let net = EegNet::from_safetensors(cfg, &weights).unwrap();
    // The script's fixture_input: computed in f64, stored as f32.
    let mut x = Vec::with_capacity(n * c * t);
    for i in 0..n {
        for ch in 0..c {
            for s in 0..t {
                let (i, ch, s) = (i as f64, ch as f64, s as f64);
                let v = (1.0 + 2.0 * i) * (0.05 * (s + 1.0) * (ch + 1.0) + 0.7 * i).sin() + 3.0 * (0.3 * s + ch).cos();
                x.push(v as f32);
            }
        }
    }
    let xt = Tensor::from_vec(x.clone(), (n, 1, c, t), &Device::Cpu).unwrap();
    let (logits, _) = net.forward(&xt, None).unwrap();
    let logits = logits.to_vec2::<f32>().unwrap();
    let want = expected["logits"].as_array().unwrap();
    assert_eq!(logits.len(), want.len());
    for (row, w) in logits.iter().zip(want) {
        for (a, b) in row.iter().zip(w.as_array().unwrap()) {
            let b = b.as_f64().unwrap() as f32;
            assert!((a - b).abs() <= 1e-4 * (1.0 + b.abs()), "logit {a} vs PyTorch {b}");
        }
    }
    let p = net.predict_error_proba(&x, n, 256).unwrap();
    for (a, b) in p.iter().zip(expected["p_error"].as_array().unwrap()) {
        assert!((a - b.as_f64().unwrap() as f32).abs() <= 1e-5);
    }
}
