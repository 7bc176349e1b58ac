//! Predict + update cost of every estimator on a converged track: the paper's radial geometry
//! (range ~5 m, 50 Hz, the paper's noise), each iteration one 20 ms predict and one update, the
//! filter created once and stepped as the estimator service steps it.
//! Run with `cargo bench -p emtrack-core --bench filters`.

use criterion::{Criterion, criterion_group, criterion_main};
use emtrack_core::filter::{
    Belief, Covariance, FilterKind, FilterOptions, Measurement, State, new_estimator,
};
use emtrack_core::geometry::Vec3;
use std::hint::black_box;

const FRAME_NS: u64 = 20_000_000;

fn converged_prior() -> Belief<7> {
    let mut p = Covariance::identity() * 1e-4;
    p[(6, 6)] = 1e-5;
    Belief {
        x: State::from_column_slice(&[0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
        p,
        stamp_ns: 0,
    }
}

/// A frame consistent with an emitter at (0, 10, 0), c = 1, seen from (0, 5, 0), with a small
/// fixed noise so the update does work.
fn measurement(stamp_ns: u64) -> Measurement {
    Measurement {
        stamp_ns,
        sensor_position: Vec3::new(0.0, 5.0, 0.0),
        bearing: Vec3::new(0.004, 1.0, -0.003).normalize(),
        strength: Some(0.0401),
        sqrt_strength_sigma: None,
    }
}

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
