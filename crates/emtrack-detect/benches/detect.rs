//! Full detection on a 640×480 frame against the same-run memory floor (one plain read pass
//! computing the maximum). Run with `cargo bench -p emtrack-detect`.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use emtrack_detect::{DetectorConfig, Frame, detect};
use std::hint::black_box;

fn frame() -> Vec<u8> {
    let (w, h) = (640usize, 480usize);
    let mut state = 0x2545_f491_4f6c_dd1du64;
    (0..w * h)
        .map(|i| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            let spot = 150.0 * (-((x - 401.3).powi(2) + (y - 233.7).powi(2)) / 2.88).exp();
            (10.0 + spot + (state % 5) as f64).min(255.0) as u8
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let data = frame();
    let f = Frame::new(&data, 640, 480, 640).expect("valid");
    let config = DetectorConfig::default();
    let mut group = c.benchmark_group("640x480");
    group.throughput(Throughput::Bytes(data.len() as u64));
    group.bench_function("memory floor (max fold)", |b| {
        b.iter(|| black_box(black_box(&f).max_value()))
    });
    group.bench_function("argmax (fold + memchr)", |b| {
        b.iter(|| black_box(black_box(&f).argmax()))
    });
    group.bench_function("full detection", |b| {
        b.iter(|| black_box(detect(black_box(&f), &config)))
    });
    group.bench_function("naive max_by_key", |b| {
        b.iter(|| {
            black_box(
                black_box(&data)
                    .iter()
                    .enumerate()
                    .max_by_key(|(_, v)| **v)
                    .map(|(i, _)| i),
            )
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
