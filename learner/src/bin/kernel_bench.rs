//! `kernel_bench`: what the canonical summation order costs. Times `common::kernel::matmul`
//! on every path this CPU has against the `gemm` crate (the kernel the learner used before,
//! whose run-time choice of micro-kernel made the bits depend on the CPU) on the products of
//! one fused PPO step at the paper's 40-row minibatches (and 400 rows), and prints one JSON
//! array on stdout. Timings are medians of wall-clock repetitions; it asserts nothing.
//!
//! ```text
//! cargo run --release -p learner --bin kernel_bench [-- --quick]
//! ```

use clap::Parser;
use common::kernel::{self, KernelPath};
use std::time::Instant;

/// Times the canonical kernel against `gemm`.
#[derive(Parser, Debug)]
struct Args {
    /// Fewer repetitions, for a quick look.
    #[arg(long)]
    quick: bool,
}

/// One product of the step: (what, m, n, k, lhs transposed, rhs transposed).
const SHAPES: [(&str, usize, usize, usize, bool, bool); 7] = [
    ("layer 1 forward, x·W1", 40, 64, 9, false, false),
    ("layer 2 forward, h1·W2", 40, 64, 64, false, false),
    ("layer 3 forward, h2·W3", 40, 2, 64, false, false),
    ("dW2 = h1ᵀ·dz2", 64, 64, 40, true, false),
    ("dh1 = dz2·W2ᵀ", 40, 64, 64, false, true),
    ("dW3 = h2ᵀ·dy", 64, 2, 40, true, false),
    ("layer 2 forward, 400 rows", 400, 64, 64, false, false),
];

#[derive(serde::Serialize)]
struct Row {
    what: &'static str,
    m: usize,
    n: usize,
    k: usize,
    path: &'static str,
    canonical_us: f64,
    gemm_us: f64,
    /// `canonical_us / gemm_us`: above 1, the canonical order costs that factor.
    ratio: f64,
    canonical_gflops: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median seconds of one call of `f`, over `reps` timings of `inner` calls each.
fn time(reps: usize, inner: usize, mut f: impl FnMut()) -> f64 {
    f();
    median(
        (0..reps)
            .map(|_| {
                let t = Instant::now();
                for _ in 0..inner {
                    f();
                }
                t.elapsed().as_secs_f64() / inner as f64
            })
            .collect(),
    )
}

fn main() {
    let args = Args::parse();
    let (reps, inner) = if args.quick { (5, 200) } else { (15, 1000) };
    let mut rows = Vec::new();
    for (what, m, n, k, ta, tb) in SHAPES {
        let a: Vec<f32> = (0..m * k).map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.01).collect();
        let b: Vec<f32> = (0..k * n).map(|i| ((i * 53 % 97) as f32 - 48.0) * 0.01).collect();
        let mut d = vec![0f32; m * n];
        let (a_rs, a_cs) = if ta { (1, m) } else { (k, 1) };
        // The canonical kernel wants the rhs's rows contiguous: a transposed rhs is
        // transposed once per step in the learner, so its cost is counted here too.
        let mut bt = vec![0f32; k * n];
        for path in KernelPath::available() {
            let canonical = time(reps, inner, || {
                if tb {
                    for r in 0..n {
                        for c in 0..k {
                            bt[c * n + r] = b[r * k + c];
                        }
                    }
                }
                let rhs = if tb { &bt } else { &b };
                let p = kernel::Mm { m, n, k, d_rs: n, a: &a, a_rs, a_cs, b: rhs, b_rs: n, accumulate: false };
                kernel::matmul_on(path, &p, &mut d);
                std::hint::black_box(&d);
            });
            let (b_rs, b_cs) = if tb { (1, k) } else { (n, 1) };
            let g = time(reps, inner, || {
                // SAFETY: every index gemm touches is inside the three buffers (shapes above).
                unsafe {
                    gemm::gemm(
                        m,
                        n,
                        k,
                        d.as_mut_ptr(),
                        1,
                        n as isize,
                        false,
                        a.as_ptr(),
                        a_cs as isize,
                        a_rs as isize,
                        b.as_ptr(),
                        b_cs as isize,
                        b_rs as isize,
                        1.0,
                        1.0,
                        false,
                        false,
                        false,
                        gemm::Parallelism::None,
                    );
                }
                std::hint::black_box(&d);
            });
            rows.push(Row {
                what,
                m,
                n,
                k,
                path: path.name(),
                canonical_us: canonical * 1e6,
                gemm_us: g * 1e6,
                ratio: canonical / g,
                canonical_gflops: 2.0 * (m * n * k) as f64 / canonical / 1e9,
            });
        }
    }
    match serde_json::to_string_pretty(&rows) {
        Ok(json) => println!("{json}"),
        Err(e) => eprintln!("kernel_bench: could not serialise the results: {e}"),
    }
}
