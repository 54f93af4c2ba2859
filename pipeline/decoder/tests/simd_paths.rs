//! Every instruction-set path this CPU supports (`simd::force`, what `MAKE_PAPER_SIMD`
//! selects) gives the same bits: three training steps of EEGNet-8,2 (forward with dropout,
//! backward through the custom ops, Adam, max-norm, batch-norm statistics) and the inference
//! after them. One test in its own binary, since the level is process-wide.

mod common;

use candle_core::{Device, Tensor};
use decoder::model::{Dropout, EegNet, EegNetConfig};
use decoder::train::{Adam, train_step};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use simd::Level;

/// The losses, the weights and the inference of three steps on the current path.
fn trained(x: &Tensor, e: &eeg::preprocess::Epochs) -> (Vec<u32>, Vec<u8>, Vec<u32>) {
    let cfg = EegNetConfig::published(27, 128, 128.0).unwrap();
    let mut net = EegNet::new(cfg, 7).unwrap();
    let mut adam = Adam::new(1e-3, &net.vars());
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut losses = Vec::new();
    for _ in 0..3 {
        let drop = Dropout { rate: 0.25, rng: &mut rng };
        let loss = train_step(&mut net, &mut adam, x, &e.labels, &[0.75, 1.5], drop).unwrap();
        losses.push(loss.to_scalar::<f32>().unwrap().to_bits());
    }
    let p = net.predict_error_proba(&e.data, e.labels.len(), 8).unwrap();
    (losses, net.to_safetensors().unwrap(), p.into_iter().map(f32::to_bits).collect())
}

#[test]
fn every_supported_path_gives_the_same_bits() {
    let e = common::fixture("s01", 16, 2, 5.0);
    let x = Tensor::from_vec(e.data.clone(), (16, 1, 27, 128), &Device::Cpu).unwrap();
    let runs: Vec<(Level, _)> = simd::supported()
        .map(|level| {
            simd::force(level).unwrap();
            (level, trained(&x, &e))
        })
        .collect();
    eprintln!("paths compared: {:?}", runs.iter().map(|(l, _)| l.name()).collect::<Vec<_>>());
    let (first, reference) = &runs[0];
    for (level, run) in &runs[1..] {
        assert_eq!(run.0, reference.0, "losses differ between {} and {}", first.name(), level.name());
        assert!(run.1 == reference.1, "weights differ between {} and {}", first.name(), level.name());
        assert_eq!(run.2, reference.2, "inference differs between {} and {}", first.name(), level.name());
    }
}
