//! `--load N` of `emtrack bench` and `emtrack soak`: the pipeline measured while N busy loops of
//! the bench's own compete for the cores, as video encoding, a ROS stack or logging would on a
//! companion computer; and the run config without its real-time settings, for the same figures
//! without them side by side.
//!
//! The loops are threads of this process on the fair scheduler at niceness 0, each bounded (it
//! ends at a deadline even if never told to stop) and stopped with the measurement that started
//! it; each reports the CPU time it got (its own thread clock), so the load is a measured figure,
//! not an assumption.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use nix::time::{ClockId, clock_gettime};
use serde::Serialize;

/// Running busy loops; stopped (and joined) by [`BusyLoops::stop`] or on drop.
pub struct BusyLoops {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<f64>>,
    started: Instant,
}

/// What the busy loops did.
#[derive(Debug, Clone, Serialize)]
pub struct LoadFigures {
    /// How many loops ran.
    pub loops: usize,
    /// For how long, s.
    pub wall_s: f64,
    /// CPU time they got, in all, over the wall time: cores' worth of load (N at most).
    pub cores_used: f64,
}

/// One busy loop per core when `--load` is given without a number (0).
pub fn loops_for(asked: usize) -> usize {
    if asked == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        asked
    }
}

fn thread_cpu_s() -> f64 {
    clock_gettime(ClockId::CLOCK_THREAD_CPUTIME_ID)
        .map_or(0.0, |t| t.tv_sec() as f64 + t.tv_nsec() as f64 * 1e-9)
}

impl BusyLoops {
    /// Starts `n` loops, each ending by itself after `bound` at the latest. They take on the
    /// calling thread's policy: call from a thread on the fair scheduler for a load (`emtrack
    /// spin` calls it from a real-time one, to be a stuck real-time process).
    pub fn start(n: usize, bound: Duration) -> Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let end = Instant::now() + bound;
        let threads = (0..n)
            .map(|k| {
                let stop = stop.clone();
                std::thread::Builder::new()
                    .name(format!("busy-loop-{k}"))
                    .spawn(move || {
                        let mut x = k as u64;
                        while !stop.load(Ordering::Relaxed) && Instant::now() < end {
                            for _ in 0..100_000 {
                                x = std::hint::black_box(
                                    x.wrapping_mul(6364136223846793005).wrapping_add(1),
                                );
                            }
                        }
                        thread_cpu_s()
                    })
                    .map_err(|e| anyhow!("starting busy loop {k}: {e}"))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            stop,
            threads,
            started: Instant::now(),
        })
    }

    /// Stops the loops; what they did.
    pub fn stop(mut self) -> LoadFigures {
        self.stop.store(true, Ordering::Relaxed);
        self.join()
    }

    /// Waits for the loops to reach their bound; what they did.
    pub fn wait(mut self) -> LoadFigures {
        self.join()
    }

    fn join(&mut self) -> LoadFigures {
        let loops = self.threads.len();
        let cpu: f64 = self
            .threads
            .drain(..)
            .map(|t| t.join().unwrap_or(0.0))
            .sum();
        let wall_s = self.started.elapsed().as_secs_f64();
        LoadFigures {
            loops,
            wall_s,
            cores_used: cpu / wall_s.max(1e-9),
        }
    }
}

impl Drop for BusyLoops {
    fn drop(&mut self) {
        if !self.threads.is_empty() {
            self.stop.store(true, Ordering::Relaxed);
            self.join();
        }
    }
}

/// The run config's processes without their real-time settings (`sched`, `priority`,
/// `cpu_affinity`, `lock_memory`): every one on the fair scheduler at its `nice`.
pub fn without_realtime(config: &mut toml::Table) {
    if let Some(list) = config.get_mut("process").and_then(|p| p.as_array_mut()) {
        for p in list.iter_mut().filter_map(|p| p.as_table_mut()) {
            for key in ["sched", "priority", "cpu_affinity", "lock_memory"] {
                p.remove(key);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn busy_loops_use_the_cores_they_are_given_and_stop() {
        let bound = Duration::from_secs(30);
        let loops = BusyLoops::start(1, bound).expect("started");
        std::thread::sleep(Duration::from_millis(300));
        let figures = loops.stop();
        assert_eq!(figures.loops, 1);
        // It ran (its thread's own CPU time), on at most the one core it was given (how much of
        // it is this shared machine's business, not the test's).
        assert!(
            figures.cores_used > 0.0 && figures.cores_used <= 1.05,
            "{figures:?}"
        );
        // Stopped when told, not at its bound (a loop that ignored the stop would take it).
        assert!(figures.wall_s < bound.as_secs_f64(), "{figures:?}");
    }

    #[test]
    fn a_config_without_realtime_keeps_everything_else() {
        let mut config: toml::Table = toml::from_str(
            "[[process]]\nname = \"camera\"\nsched = \"fifo\"\npriority = 46\nlock_memory = true\nnice = 3\n",
        )
        .expect("toml");
        without_realtime(&mut config);
        assert_eq!(
            toml::to_string(&config).expect("toml").trim(),
            "[[process]]\nname = \"camera\"\nnice = 3"
        );
    }
}
