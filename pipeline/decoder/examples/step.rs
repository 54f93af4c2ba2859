//! Times the pieces of one EEGNet training step (batch 64, 27 x 128).
use candle_core::{Device, Tensor};
use decoder::model::{Dropout, EegNet, EegNetConfig, weighted_cross_entropy};
use decoder::ops::{BatchNorm, ChannelMix, TemporalConv};
use decoder::train::Adam;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::time::Instant;

fn time<R>(name: &str, reps: usize, mut f: impl FnMut() -> R) {
    f();
    let t = Instant::now();
    for _ in 0..reps {
        std::hint::black_box(f());
    }
    println!("{name:>28}: {:8.2} ms", t.elapsed().as_secs_f64() * 1e3 / reps as f64);
}

fn main() {
    let threads: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    if std::env::var("NO_TUNE").is_err() {
        decoder::tune_allocator();
    }
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let cfg = EegNetConfig::published(27, 128, 128.0).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let b = 64;
        let x: Vec<f32> = (0..b * 27 * 128).map(|_| rng.random_range(-20.0f32..20.0)).collect();
        let labels: Vec<u8> = (0..b).map(|i| (i % 3 == 0) as u8).collect();
        let xt = Tensor::from_vec(x, (b, 1, 27, 128), &Device::Cpu).unwrap();
        let mut net = EegNet::new(cfg, 1).unwrap();
        let mut adam = Adam::new(1e-3, &net.vars());
        let mut drng = ChaCha8Rng::seed_from_u64(2);
        if std::env::args().nth(2).as_deref() == Some("steps") {
            time("full step", 40, || {
                let mut d = Dropout { rate: 0.25, rng: &mut drng };
                let (logits, st) = net.forward(&xt, Some(&mut d)).unwrap();
                let loss = weighted_cross_entropy(&logits, &labels, &[1.0, 1.5]).unwrap();
                let grads = loss.backward().unwrap();
                adam.step(&net.vars(), &grads).unwrap();
                net.apply_max_norm().unwrap();
                net.update_running_stats(&st).unwrap();
            });
            return;
        }
        let w1 = net.temporal.as_tensor().clone();
        time("temporal fwd", 10, || TemporalConv { input_grad: false }.apply(&xt, &w1).unwrap());
        let h1 = TemporalConv { input_grad: false }.apply(&xt, &w1).unwrap();
        time("temporal fwd+bwd", 10, || {
            let v = candle_core::Var::from_tensor(&w1).unwrap();
            TemporalConv { input_grad: false }.apply(&xt, v.as_tensor()).unwrap().sum_all().unwrap().backward().unwrap()
        });
        let g = net.bn1.gamma.as_tensor().clone();
        let be = net.bn1.beta.as_tensor().clone();
        time("bn1 fwd", 10, || BatchNorm::train(1e-3).0.apply(&h1, &g, &be).unwrap());
        let sp = net.spatial.as_tensor().clone();
        time("spatial fwd", 10, || ChannelMix { input_grad: true }.apply(&h1, &sp).unwrap());
        time("forward train", 10, || {
            let mut d = Dropout { rate: 0.25, rng: &mut drng };
            net.forward(&xt, Some(&mut d)).unwrap()
        });
        time("forward+backward", 10, || {
            let mut d = Dropout { rate: 0.25, rng: &mut drng };
            let (logits, _) = net.forward(&xt, Some(&mut d)).unwrap();
            weighted_cross_entropy(&logits, &labels, &[1.0, 1.5]).unwrap().backward().unwrap()
        });
        time("full step", 10, || {
            let mut d = Dropout { rate: 0.25, rng: &mut drng };
            let (logits, st) = net.forward(&xt, Some(&mut d)).unwrap();
            let loss = weighted_cross_entropy(&logits, &labels, &[1.0, 1.5]).unwrap();
            let grads = loss.backward().unwrap();
            adam.step(&net.vars(), &grads).unwrap();
            net.apply_max_norm().unwrap();
            net.update_running_stats(&st).unwrap();
        });
    });
}
