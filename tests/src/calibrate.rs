//! The machine's own limits, measured before the stages so that each stage can be read as a
//! fraction of them and two results files from different machines compare as ratios:
//! the FP32 FMA peak of one core and of every core (a fixed kernel of independent FMA
//! chains, the widest vector path the CPU has), the memory bandwidth of a triad
//! `a[i] = b[i] + s·c[i]` over arrays far larger than any cache (one thread and every
//! thread), and the CPU model and the flags that decide the kernel path.
//!
//! The FLOP counts the stages are divided by are in [`flops_per_sample_epoch`] and
//! [`flops_per_inference`]: multiply–adds of the matrix products only (tanh, the loss and
//! Adam are left out), so a fraction is an upper bound on how much of the peak the products
//! reach.

use std::time::Instant;

use serde_json::{Value, json};

/// Independent accumulators per thread: enough to hide the FMA latency (4 cycles, 2 ports).
const CHAINS: usize = 12;

/// FMAs per chain between clock reads.
const STEPS: usize = 1 << 24;

/// The widest FMA path this CPU runs, and its FP32 lanes.
fn fma_path() -> (&'static str, usize) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return ("avx512", 16);
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
            return ("avx2+fma", 8);
        }
    }
    ("scalar", 1)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_chains_avx512(steps: usize) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm512_set1_ps(0.999_999);
    let b = _mm512_set1_ps(1e-7);
    let mut acc = [_mm512_set1_ps(1.0); CHAINS];
    for _ in 0..steps {
        for x in acc.iter_mut() {
            *x = _mm512_fmadd_ps(*x, a, b);
        }
    }
    let mut sum = _mm512_setzero_ps();
    for x in acc {
        sum = _mm512_add_ps(sum, x);
    }
    _mm512_reduce_add_ps(sum)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_chains_avx2(steps: usize) -> f32 {
    use std::arch::x86_64::*;
    let a = _mm256_set1_ps(0.999_999);
    let b = _mm256_set1_ps(1e-7);
    let mut acc = [_mm256_set1_ps(1.0); CHAINS];
    for _ in 0..steps {
        for x in acc.iter_mut() {
            *x = _mm256_fmadd_ps(*x, a, b);
        }
    }
    let mut out = [0f32; 8];
    let mut sum = _mm256_setzero_ps();
    for x in acc {
        sum = _mm256_add_ps(sum, x);
    }
    // SAFETY: `out` holds exactly the 8 lanes stored.
    unsafe { _mm256_storeu_ps(out.as_mut_ptr(), sum) };
    out.iter().sum()
}

fn fma_chains_scalar(steps: usize) -> f32 {
    let (a, b) = (std::hint::black_box(0.999_999f32), std::hint::black_box(1e-7f32));
    let mut acc = [1f32; CHAINS];
    for _ in 0..steps {
        for x in acc.iter_mut() {
            *x = x.mul_add(a, b);
        }
    }
    acc.iter().sum()
}

/// FLOP/s of one thread running the FMA chains once (`steps` FMAs per chain).
fn fma_flops_once(path: &str, lanes: usize, steps: usize) -> f64 {
    let t = Instant::now();
    let r = match path {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `fma_path` found the CPU feature before choosing this path.
        "avx512" => unsafe { fma_chains_avx512(steps) },
        #[cfg(target_arch = "x86_64")]
        // SAFETY: as above.
        "avx2+fma" => unsafe { fma_chains_avx2(steps) },
        _ => fma_chains_scalar(steps),
    };
    std::hint::black_box(r);
    (2 * lanes * CHAINS * steps) as f64 / t.elapsed().as_secs_f64()
}

/// The best FLOP/s over `reps` runs on each of `threads` threads at once, summed.
fn fma_peak(threads: usize, reps: usize, steps: usize) -> f64 {
    let (path, lanes) = fma_path();
    let per_thread: Vec<f64> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| s.spawn(move || (0..reps).map(|_| fma_flops_once(path, lanes, steps)).fold(0.0, f64::max)))
            .collect();
        handles.into_iter().map(|h| h.join().expect("fma thread")).collect()
    });
    per_thread.iter().sum()
}

/// Bytes/s of the triad `a = b + s·c` over `len` f32 on each of `threads` threads (each its
/// own arrays), best of `reps`, summed. A pass moves 12 B per element (two reads, one write;
/// the write-allocate read is not counted, as in STREAM).
fn triad_bandwidth(threads: usize, reps: usize, len: usize) -> f64 {
    let per_thread: Vec<f64> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|t| {
                s.spawn(move || {
                    let b = vec![1.0f32 + t as f32; len];
                    let c = vec![2.0f32; len];
                    let mut a = vec![0f32; len];
                    let scale = std::hint::black_box(3.0f32);
                    let mut best: f64 = 0.0;
                    for _ in 0..reps {
                        let t0 = Instant::now();
                        for ((x, y), z) in a.iter_mut().zip(&b).zip(&c) {
                            *x = y + scale * z;
                        }
                        std::hint::black_box(&a);
                        best = best.max((12 * len) as f64 / t0.elapsed().as_secs_f64());
                    }
                    best
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("triad thread")).collect()
    });
    per_thread.iter().sum()
}

/// The CPU flags that matter for the kernel path, as `/proc/cpuinfo` lists them.
fn cpu_flags() -> Vec<String> {
    const WANTED: [&str; 8] = ["sse4_2", "avx", "avx2", "fma", "avx512f", "avx512bw", "avx512vl", "avx512_vnni"];
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let flags = info.lines().find(|l| l.starts_with("flags")).and_then(|l| l.split(':').nth(1)).unwrap_or("");
    let have: Vec<&str> = flags.split_whitespace().collect();
    WANTED.iter().filter(|w| have.contains(w)).map(|w| w.to_string()).collect()
}

/// The CPU model as `/proc/cpuinfo` names it.
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines().find(|l| l.starts_with("model name")).map(|l| l.split(':').nth(1).unwrap_or("").trim().to_owned())
        })
        .unwrap_or_else(|| "unknown".into())
}

/// Measures the machine: FMA peak and triad bandwidth on one thread and on every core.
pub fn calibrate(quick: bool) -> Value {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let (reps, steps) = if quick { (3, STEPS / 4) } else { (7, STEPS) };
    // 3 × 64 MiB per thread: far beyond any last-level cache here.
    let len = 16 << 20;
    let (path, lanes) = fma_path();
    let one = fma_peak(1, reps, steps);
    let all = fma_peak(cores, reps, steps);
    let bw_one = triad_bandwidth(1, reps, len);
    let bw_all = triad_bandwidth(cores, reps, len);
    json!({
        "what": "FP32 FMA peak (independent FMA chains, widest vector path) and triad memory bandwidth, best of repetitions",
        "fma_path": path,
        "fp32_lanes": lanes,
        "cores": cores,
        "fma_gflops_one_core": one / 1e9,
        "fma_gflops_all_cores": all / 1e9,
        "triad_gb_per_s_one_core": bw_one / 1e9,
        "triad_gb_per_s_all_cores": bw_all / 1e9,
        "cpu_model": cpu_model(),
        "cpu_flags": cpu_flags(),
    })
}

/// Multiply–add FLOPs of the two 9-64-64 MLPs (policy to 2 means, value to 1) in one
/// sample-epoch of a PPO update: forward, then the backward pass's two products per layer
/// (input gradient and weight gradient), so 3× the forward products.
pub fn flops_per_sample_epoch() -> f64 {
    let forward = |out: usize| 2 * (9 * 64 + 64 * 64 + 64 * out);
    (3 * (forward(2) + forward(1))) as f64
}

/// Multiply–add FLOPs of one policy forward pass (9-64-64-2), the actor's inference.
pub fn flops_per_inference() -> f64 {
    (2 * (9 * 64 + 64 * 64 + 64 * 2)) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_flop_counts_are_those_of_the_two_networks() {
        // 9·64 + 64·64 + 64·2 = 4800 multiply–adds in the policy, 4736 in the value net.
        assert_eq!(flops_per_inference(), 9600.0);
        assert_eq!(flops_per_sample_epoch(), 3.0 * (9600.0 + 9472.0));
    }

    #[test]
    fn the_fma_kernel_counts_what_it_runs() {
        let (path, lanes) = fma_path();
        // Whatever the path, a short run gives a finite, positive rate; each path runs
        // `lanes` FMAs per instruction, and the scalar path only one.
        let r = fma_flops_once(path, lanes, 1 << 12);
        assert!(r.is_finite() && r > 0.0, "{path}: {r}");
        assert!(lanes == 1 || path != "scalar");
    }
}
