//! Predict + update cost of every estimator on a converged track (`filter::fixture`: the
//! paper's radial geometry, range ~5 m, 50 Hz, the paper's noise), each iteration one 20 ms
//! predict and one update, the filter created once and stepped as the estimator service steps it.
//! Run with `cd bench/criterion && cargo bench --bench filters`; `emtrack bench` times the same case.

use criterion::{Criterion, criterion_group, criterion_main};
use emtrack_core::filter::fixture::{FRAME_NS, converged_prior, measurement};
use emtrack_core::filter::{FilterKind, FilterOptions, new_estimator};
use std::hint::black_box;

fn predict_update(c: &mut Criterion) {
    let mut group = c.benchmark_group("predict+update");
    for kind in FilterKind::ALL {
        let mut filter =
            new_estimator(kind, &converged_prior(), FilterOptions::paper()).expect("valid prior");
        let mut stamp = 0;
        group.bench_function(kind.name(), |b| {
            b.iter(|| {
                stamp += FRAME_NS;
                filter.predict(black_box(stamp)).expect("forward");
                black_box(
                    filter
                        .update(black_box(&measurement(stamp)))
                        .expect("valid"),
                )
            })
        });
    }
    group.finish();
}

criterion_group!(benches, predict_update);
criterion_main!(benches);
