//! The network: shapes, max-norm, overfitting a small fixture, weights round trip.

mod common;

use candle_core::{Device, Tensor};
use decoder::model::{Dropout, EegNet, EegNetConfig, weighted_cross_entropy};
use decoder::train::Adam;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn row_norms(t: &Tensor) -> Vec<f32> {
    t.to_vec2::<f32>().unwrap().iter().map(|r| r.iter().map(|v| v * v).sum::<f32>().sqrt()).collect()
}

fn step(net: &mut EegNet, adam: &mut Adam, x: &Tensor, y: &[u8], rng: &mut ChaCha8Rng, rate: f64) -> f32 {
    let mut d = Dropout { rate, rng };
    let (logits, st) = net.forward(x, Some(&mut d)).unwrap();
    let loss = weighted_cross_entropy(&logits, y, &[1.0, 2.0]).unwrap();
    let g = loss.backward().unwrap();
    adam.step(&net.vars(), &g).unwrap();
    net.apply_max_norm().unwrap();
    net.update_running_stats(&st).unwrap();
    loss.to_scalar::<f32>().unwrap()
}

#[test]
fn shapes_for_27_by_128_input() {
    let cfg = EegNetConfig::published(27, 128, 128.0).unwrap();
    assert_eq!((cfg.kern_length, cfg.f1, cfg.d, cfg.f2, cfg.n_features()), (64, 8, 2, 16, 64));
    let net = EegNet::new(cfg, 3).unwrap();
    let e = common::fixture("s01", 5, 1, 5.0);
    let x = Tensor::from_vec(e.data.clone(), (5, 1, 27, 128), &Device::Cpu).unwrap();
    let (logits, stats) = net.forward(&x, None).unwrap();
    assert_eq!(logits.dims(), &[5, 2]);
    assert!(stats.is_empty(), "inference uses running statistics");
    let p = net.predict_error_proba(&e.data, 5, 2).unwrap();
    assert_eq!(p.len(), 5);
    assert!(p.iter().all(|v| (0.0..=1.0).contains(v)));
    // Batching does not change the result in inference.
    assert_eq!(p, net.predict_error_proba(&e.data, 5, 256).unwrap());
    let names: Vec<(String, Vec<usize>)> = net.named_tensors().unwrap().into_iter().map(|(n, s, _)| (n, s)).collect();
    let get = |n: &str| names.iter().find(|x| x.0 == n).unwrap().1.clone();
    assert_eq!(get("conv_temporal.weight"), vec![8, 1, 1, 64]);
    assert_eq!(get("conv_spatial.weight"), vec![16, 1, 27, 1]);
    assert_eq!(get("conv_separable_depth.weight"), vec![16, 1, 1, 16]);
    assert_eq!(get("conv_separable_point.weight"), vec![16, 16, 1, 1]);
    assert_eq!(get("classifier.weight"), vec![2, 64]);
    assert_eq!(get("bn2.running_var"), vec![16]);
    assert_eq!(get("bn1.num_batches_tracked"), Vec::<usize>::new());
    assert_eq!(names.len(), 6 + 15);
}

#[test]
fn rejects_bad_shapes() {
    assert!(EegNetConfig::published(27, 100, 128.0).is_err(), "T must be divisible by 32");
    assert!(EegNetConfig::published(0, 128, 128.0).is_err());
    let net = EegNet::new(EegNetConfig::published(4, 64, 128.0).unwrap(), 0).unwrap();
    let x = Tensor::zeros((2, 1, 5, 64), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert!(net.forward(&x, None).is_err());
    assert!(net.predict_error_proba(&[0.0; 10], 2, 2).is_err());
}

#[test]
fn max_norm_holds_after_a_step() {
    let cfg = EegNetConfig::published(27, 128, 128.0).unwrap();
    let mut net = EegNet::new(cfg, 5).unwrap();
    // Blow the constrained weights up, take a step, check the constraint again.
    let big = |v: &candle_core::Var, s: f64| v.set(&(v.as_tensor() * s).unwrap()).unwrap();
    big(&net.spatial, 50.0);
    big(&net.dense_w, 50.0);
    assert!(row_norms(net.spatial.as_tensor()).iter().any(|&n| n > 1.5));
    let e = common::fixture("s01", 16, 2, 5.0);
    let x = Tensor::from_vec(e.data.clone(), (16, 1, 27, 128), &Device::Cpu).unwrap();
    let mut adam = Adam::new(1e-3, &net.vars());
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    step(&mut net, &mut adam, &x, &e.labels, &mut rng, 0.25);
    let sn = row_norms(net.spatial.as_tensor());
    let dn = row_norms(net.dense_w.as_tensor());
    assert!(sn.iter().all(|&n| n <= 1.0 + 1e-5), "{sn:?}");
    assert!(sn.iter().all(|&n| n > 0.99), "rows above the limit are scaled to it, not shrunk further");
    assert!(dn.iter().all(|&n| n <= 0.25 + 1e-6), "{dn:?}");
}

#[test]
fn overfits_a_small_fixture() {
    // 24 epochs of pure noise with arbitrary labels: only memorising can fit them.
    let e = common::fixture("s01", 24, 9, 0.0);
    let cfg = EegNetConfig::published(27, 128, 128.0).unwrap();
    let mut net = EegNet::new(cfg, 1).unwrap();
    let x = Tensor::from_vec(e.data.clone(), (24, 1, 27, 128), &Device::Cpu).unwrap();
    let mut adam = Adam::new(1e-2, &net.vars());
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let first = step(&mut net, &mut adam, &x, &e.labels, &mut rng, 0.0);
    let mut last = first;
    for _ in 0..80 {
        last = step(&mut net, &mut adam, &x, &e.labels, &mut rng, 0.0);
    }
    assert!(first > 0.5, "starts near chance: {first}");
    assert!(last < 0.1 * first, "training loss {first} -> {last}");
    // In training mode (batch statistics) every training epoch is classified right.
    let mut d = Dropout { rate: 0.0, rng: &mut rng };
    let (logits, _) = net.forward(&x, Some(&mut d)).unwrap();
    let pred: Vec<u8> = logits.argmax(1).unwrap().to_vec1::<u32>().unwrap().iter().map(|&v| v as u8).collect();
    assert_eq!(pred, e.labels);
}

#[test]
fn weights_round_trip_through_safetensors() {
    let cfg = EegNetConfig::published(27, 128, 128.0).unwrap();
    let mut net = EegNet::new(cfg, 4).unwrap();
    let e = common::fixture("s01", 8, 3, 5.0);
    let x = Tensor::from_vec(e.data.clone(), (8, 1, 27, 128), &Device::Cpu).unwrap();
    let mut adam = Adam::new(1e-3, &net.vars());
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    step(&mut net, &mut adam, &x, &e.labels, &mut rng, 0.25);
    let bytes = net.to_safetensors().unwrap();
    let back = EegNet::from_safetensors(cfg, &bytes).unwrap();
    assert_eq!(back.to_safetensors().unwrap(), bytes);
    assert_eq!(back.steps, 1);
    assert_eq!(back.predict_error_proba(&e.data, 8, 8).unwrap(), net.predict_error_proba(&e.data, 8, 8).unwrap());
    // Different seeds give different weights.
    assert_ne!(
        EegNet::new(cfg, 5).unwrap().to_safetensors().unwrap(),
        EegNet::new(cfg, 6).unwrap().to_safetensors().unwrap()
    );
    assert!(EegNet::from_safetensors(EegNetConfig::published(26, 128, 128.0).unwrap(), &bytes).is_err());
    assert!(EegNet::from_safetensors(cfg, b"not safetensors").is_err());
}
