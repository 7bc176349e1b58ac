//! Full detection on a 640×480 frame against the same-run memory floor (one plain read pass
//! computing the maximum). Run with `cd bench/criterion && cargo bench --bench detect`.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use emtrack_detect::{DetectorConfig, Frame, benchmark_frame, detect};
use std::hint::black_box;

fn bench(c: &mut Criterion) {
    let data = benchmark_frame(640, 480);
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
