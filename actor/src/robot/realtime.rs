//! Wall-clock pacing and cycle-time statistics (SenseAct's real-time rules): sleep to
//! shortly before each deadline, spin the rest, count overruns, and summarise cycle
//! times and observation ages per episode.

use std::time::{Duration, Instant};

/// Paces a loop at a fixed period on the wall clock.
#[derive(Debug)]
pub struct Pacer {
    period: Duration,
    spin: Duration,
    next: Instant,
    overruns: u64,
}

impl Pacer {
    /// A pacer whose first deadline is one period from now; it sleeps until `spin` before
    /// each deadline and busy-waits the rest (the OS sleep alone overshoots by up to a
    /// scheduler tick, which would be most of a 2 ms emulator cycle).
    pub fn new(period: Duration, spin: Duration) -> Pacer {
        Pacer { period, spin, next: Instant::now() + period, overruns: 0 }
    }

    /// Restarts the grid: the next deadline is one period from now.
    pub fn restart(&mut self) {
        self.next = Instant::now() + self.period;
    }

    /// Waits for the next deadline. Returns `false` on an overrun: the deadline had
    /// already passed (the grid is then re-anchored at now, so a stall is not followed by
    /// a burst of short cycles), or the OS woke the thread more than a tenth of a period
    /// late.
    pub fn wait(&mut self) -> bool {
        let now = Instant::now();
        if now > self.next {
            self.overruns += 1;
            self.next = now + self.period;
            return false;
        }
        if let Some(sleep) = (self.next - now).checked_sub(self.spin) {
            std::thread::sleep(sleep);
        }
        while Instant::now() < self.next {
            // Busy wait on purpose: the last stretch before a real-time deadline.
            std::hint::spin_loop();
        }
        let late = Instant::now() - self.next > self.period / 10;
        self.overruns += u64::from(late);
        self.next += self.period;
        !late
    }

    /// Overruns so far.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }
}

/// Percentiles of one episode's timings.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Summary {
    /// Samples.
    pub n: usize,
    /// Median (ms).
    pub p50_ms: f64,
    /// 99th percentile (ms).
    pub p99_ms: f64,
    /// Maximum (ms).
    pub max_ms: f64,
}

/// Nearest-rank percentile `p` in [0, 1] of sorted samples.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let rank = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1]
}

/// Collects durations and summarises them.
#[derive(Debug, Clone, Default)]
pub struct Timings {
    ms: Vec<f64>,
}

impl Timings {
    /// Records one duration.
    pub fn push(&mut self, d: Duration) {
        self.ms.push(d.as_secs_f64() * 1000.0);
    }

    /// p50, p99 and max; then clears.
    pub fn take(&mut self) -> Summary {
        let mut v = std::mem::take(&mut self.ms);
        v.sort_by(f64::total_cmp);
        Summary {
            n: v.len(),
            p50_ms: percentile(&v, 0.5),
            p99_ms: percentile(&v, 0.99),
            max_ms: v.last().copied().unwrap_or(f64::NAN),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_use_nearest_rank() {
        let mut t = Timings::default();
        for i in 1..=100 {
            t.push(Duration::from_millis(i));
        }
        let s = t.take();
        assert_eq!((s.n, s.p50_ms, s.p99_ms, s.max_ms), (100, 50.0, 99.0, 100.0));
        assert_eq!(t.take().n, 0);
    }

    #[test]
    fn pacer_keeps_the_grid_and_counts_overruns() {
        // The clock starts before the pacer: its first deadline is a period after `new`, and
        // on a loaded machine the thread can be descheduled between the two calls.
        let start = Instant::now();
        let mut p = Pacer::new(Duration::from_millis(5), Duration::from_millis(1));
        for _ in 0..10 {
            // A loaded machine may wake a wait late (counted); it is never early.
            p.wait();
        }
        // Ten deadlines are at least 50 ms after the start.
        assert!(start.elapsed() >= Duration::from_millis(50));
        let before = p.overruns();
        std::thread::sleep(Duration::from_millis(20));
        assert!(!p.wait(), "a missed deadline is an overrun");
        assert_eq!(p.overruns(), before + 1);
    }
}
