//! Hashing throughput of large artifacts: `cargo bench -p engine --bench hash`.
//! The anchor: DVC's md5 reaches about 0.4 GB/s here; blake3 with mmap + rayon about 1.9 GB/s.

use std::io::Write;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};

const SIZE: usize = 1 << 30;

fn hash_one_gib(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("one-gib.bin");
    let mut file = std::fs::File::create(&path).expect("create");
    let block: Vec<u8> = (0..1 << 20).map(|i: u32| (i.wrapping_mul(2_654_435_761) >> 24) as u8).collect();
    for _ in 0..SIZE / block.len() {
        file.write_all(&block).expect("write");
    }
    file.sync_all().expect("sync");
    let mut group = c.benchmark_group("hash_file");
    group.sample_size(10).throughput(Throughput::Bytes(SIZE as u64));
    group.bench_function("1 GiB, blake3 mmap + rayon", |b| b.iter(|| engine::hash_file(&path).expect("hash")));
    group.finish();
}

criterion_group!(benches, hash_one_gib);
criterion_main!(benches);
