//! One EEGNet training step (forward + backward + Adam + max-norm) at batch 64 on 27 x 128
//! epochs, and inference throughput, at 1 and 2 threads.

use candle_core::{Device, Tensor};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use decoder::model::{Dropout, EegNet, EegNetConfig};
use decoder::train::{Adam, train_step};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn bench(c: &mut Criterion) {
    decoder::tune_allocator();
    let cfg = EegNetConfig::published(27, 128, 128.0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let b = 64;
    let x: Vec<f32> = (0..b * 27 * 128).map(|_| rng.random_range(-20.0f32..20.0)).collect();
    let labels: Vec<u8> = (0..b).map(|i| (i % 3 == 0) as u8).collect();
    let xt = Tensor::from_vec(x.clone(), (b, 1, 27, 128), &Device::Cpu).unwrap();
    for threads in [1usize, 2] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let mut net = EegNet::new(cfg, 1).unwrap();
        let mut adam = Adam::new(1e-3, &net.vars());
        let mut drng = ChaCha8Rng::seed_from_u64(2);
        let mut g = c.benchmark_group(format!("eegnet_{threads}t"));
        g.sample_size(30);
        g.bench_function("train_step_b64", |bch| {
            bch.iter(|| {
                pool.install(|| {
                    let d = Dropout { rate: 0.25, rng: &mut drng };
                    train_step(&mut net, &mut adam, &xt, &labels, &[1.0, 1.5], d).unwrap()
                })
            })
        });
        let n_inf = 512;
        let xi: Vec<f32> = (0..n_inf * 27 * 128).map(|i| x[i % x.len()]).collect();
        g.throughput(Throughput::Elements(n_inf as u64));
        g.bench_function("inference_512", |bch| {
            bch.iter(|| pool.install(|| net.predict_error_proba(&xi, n_inf, 256).unwrap()))
        });
        g.finish();
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
