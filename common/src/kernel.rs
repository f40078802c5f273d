//! The canonical arithmetic of both networks: one summation order for every matrix product
//! and one formula for every elementwise step, whatever SIMD the CPU has, so that a seeded
//! run gives the same bits on every machine that [`bits_comparable`] accepts.
//!
//! The order ([`ORDER`]): each output element of a product starts from the destination's
//! value (or 0) and adds `a[i, k] · b[k, j]` for `k = 0, 1, …, K − 1` in turn, each step one
//! fused multiply-add rounded once (IEEE `fmaf`). SIMD runs across output *columns* only, so
//! the register width decides how many columns are done at once, never which numbers are
//! added in which order. Elementwise steps ([`tanh_in_place`], [`tanh_backward`]) and
//! [`col_sums`] (rows added in order) are independent of the width by construction.
//!
//! Three paths compute it ([`KernelPath`]): AVX-512, AVX2 + FMA, and a portable one (plain
//! Rust, `f32::mul_add`, which is `fmaf` in software where the CPU has no FMA). The process
//! uses the best one the CPU has unless `DTPPO_KERNEL` names another; the tests run one
//! training run through each and compare bits.
//!
//! Why our own: the `gemm` crate chose its kernel (and with it the order of the sums) from
//! the CPU at run time, so the committed figures of AVX-512 machines did not reproduce on
//! AVX2 ones. The products here are small (minibatches of tens of rows against 64 × 64
//! weights), where a register-blocked loop is as fast as a packing GEMM.

use std::fmt;
use std::sync::OnceLock;

/// Name of the summation order; recorded with every result. Change it with any change to
/// the arithmetic here (and rerun what it invalidates).
pub const ORDER: &str = "fma-sequential-k/v1";

/// The environment variable that forces a path: `auto` (default), `avx512`, `avx2`, `portable`.
pub const KERNEL_ENV: &str = "DTPPO_KERNEL";

/// Lanes of one column chunk.
const W: usize = 16;

/// One way of computing the canonical arithmetic; all give the same bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum KernelPath {
    /// x86-64 AVX-512 (F, BW, CD, DQ, VL) with AVX2 and FMA.
    Avx512,
    /// x86-64 AVX2 with FMA.
    Avx2,
    /// Plain Rust; `f32::mul_add` is a hardware FMA where the CPU has one, `fmaf` otherwise.
    Portable,
}

impl KernelPath {
    /// Every path, fastest first.
    pub const ALL: [Self; 3] = [Self::Avx512, Self::Avx2, Self::Portable];

    /// The name `DTPPO_KERNEL` and `meta.json` use.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Avx512 => "avx512",
            Self::Avx2 => "avx2",
            Self::Portable => "portable",
        }
    }

    /// Whether this CPU can run the path.
    pub fn is_available(self) -> bool {
        match self {
            Self::Avx512 => has_avx512(),
            Self::Avx2 => has_avx2_fma(),
            Self::Portable => true,
        }
    }

    /// The paths this CPU can run, fastest first.
    pub fn available() -> Vec<Self> {
        Self::ALL.into_iter().filter(|p| p.is_available()).collect()
    }

    /// The fastest path this CPU can run.
    pub fn best() -> Self {
        Self::ALL.into_iter().find(|p| p.is_available()).unwrap_or(Self::Portable)
    }
}

impl fmt::Display for KernelPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// `DTPPO_KERNEL` names a path this build or CPU cannot run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{KERNEL_ENV}={value:?}: {why}; allowed: auto, {allowed}")]
pub struct KernelError {
    value: String,
    why: &'static str,
    allowed: String,
}

/// The path `value` of `DTPPO_KERNEL` asks for (`None` or `auto`: the best available).
pub fn parse_path(value: Option<&str>) -> Result<KernelPath, KernelError> {
    let err = |why| KernelError {
        value: value.unwrap_or_default().to_owned(),
        why,
        allowed: KernelPath::available().iter().map(|p| p.name()).collect::<Vec<_>>().join(", "),
    };
    match value.map(str::trim) {
        None | Some("" | "auto") => Ok(KernelPath::best()),
        Some(v) => match KernelPath::ALL.into_iter().find(|p| p.name() == v) {
            Some(p) if p.is_available() => Ok(p),
            Some(_) => Err(err("this CPU does not have that instruction set")),
            None => Err(err("not a kernel path")),
        },
    }
}

static PATH: OnceLock<KernelPath> = OnceLock::new();

/// Reads `DTPPO_KERNEL` and fixes the process's path; call it first thing in `main` so a
/// bad value is an error rather than a panic at the first product. Later calls return the
/// path already fixed.
pub fn init_from_env() -> Result<KernelPath, KernelError> {
    if let Some(p) = PATH.get() {
        return Ok(*p);
    }
    let p = parse_path(std::env::var(KERNEL_ENV).ok().as_deref())?;
    Ok(*PATH.get_or_init(|| p))
}

/// The process's path (fixed by the first call of this or [`init_from_env`]).
///
/// # Panics
/// If `DTPPO_KERNEL` is invalid and [`init_from_env`] was not called first.
pub fn path() -> KernelPath {
    *PATH.get_or_init(|| parse_path(std::env::var(KERNEL_ENV).ok().as_deref()).unwrap_or_else(|e| panic!("{e}")))
}

#[cfg(target_arch = "x86_64")]
fn has_avx2_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}
#[cfg(not(target_arch = "x86_64"))]
fn has_avx2_fma() -> bool {
    false
}

#[cfg(target_arch = "x86_64")]
fn has_avx512() -> bool {
    use std::arch::is_x86_feature_detected as d;
    has_avx2_fma() && d!("avx512f") && d!("avx512bw") && d!("avx512cd") && d!("avx512dq") && d!("avx512vl")
}
#[cfg(not(target_arch = "x86_64"))]
fn has_avx512() -> bool {
    false
}

/// Whether this machine's results are bit-comparable with the committed ones: x86-64 with
/// AVX2 and FMA. The products here are the same on every machine (see [`ORDER`]), but
/// `exp`, `sin` and `cos` come from the C library, whose x86-64 glibc picks FMA variants on
/// such CPUs; other machines (no FMA, another architecture) run the same code and record
/// that their bits are not comparable.
pub fn bits_comparable() -> bool {
    cfg!(target_arch = "x86_64") && has_avx2_fma()
}

/// What `meta.json` records about the arithmetic of a run.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct KernelInfo {
    /// The path the process used.
    pub path: KernelPath,
    /// [`ORDER`].
    pub order: String,
    /// Every path this CPU has (each gives the same bits).
    pub available: Vec<KernelPath>,
    /// [`bits_comparable`].
    pub bits_comparable: bool,
    /// The CPU's model name (`/proc/cpuinfo`), or `unknown`.
    pub cpu: String,
}

impl KernelInfo {
    /// This process's.
    pub fn current() -> Self {
        Self {
            path: path(),
            order: ORDER.to_owned(),
            available: KernelPath::available(),
            bits_comparable: bits_comparable(),
            cpu: cpu_model(),
        }
    }
}

fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split_once(':'))
                .map(|(_, v)| v.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown".to_owned())
}

/// Runs `$avx512`, `$avx2` or `$portable` for `path` (each checked available).
macro_rules! on_path {
    ($path:expr, $avx512:expr, $avx2:expr, $portable:expr) => {
        match $path {
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx512 => {
                assert!(has_avx512(), "this CPU has no AVX-512");
                // SAFETY: the CPU has the features the function is compiled for.
                unsafe { $avx512 }
            }
            #[cfg(target_arch = "x86_64")]
            KernelPath::Avx2 => {
                assert!(has_avx2_fma(), "this CPU has no AVX2 + FMA");
                // SAFETY: as above.
                unsafe { $avx2 }
            }
            #[cfg(not(target_arch = "x86_64"))]
            KernelPath::Avx512 | KernelPath::Avx2 => panic!("{} needs an x86-64 CPU", $path),
            KernelPath::Portable => $portable,
        }
    };
}

/// One product's operands: `dst[m, n] (+)= A[m, k] · B[k, n]`, as [`matmul`] takes them.
#[derive(Clone, Copy)]
pub struct Mm<'a> {
    /// Rows of `dst` and of A.
    pub m: usize,
    /// Columns of `dst` and of B.
    pub n: usize,
    /// The summed dimension.
    pub k: usize,
    /// `dst`'s row stride.
    pub d_rs: usize,
    /// A, with `A(i, k) = a[i·a_rs + k·a_cs]`.
    pub a: &'a [f32],
    /// A's row stride.
    pub a_rs: usize,
    /// A's column stride.
    pub a_cs: usize,
    /// B, with `B(k, j) = b[k·b_rs + j]`.
    pub b: &'a [f32],
    /// B's row stride.
    pub b_rs: usize,
    /// Add to `dst` (else overwrite it).
    pub accumulate: bool,
}

/// `dst[i, j] = (accumulate ? dst[i, j] : 0) + Σ_k A(i, k) · B(k, j)` in the canonical order,
/// on the process's path. `A(i, k) = a[i·a_rs + k·a_cs]` (any strides), `B(k, j) =
/// b[k·b_rs + j]` (rows contiguous), `dst` row-major with row stride `d_rs`. Without
/// `accumulate`, `dst` is only written.
///
/// # Panics
/// If an index the product needs lies outside its slice.
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    m: usize,
    n: usize,
    k: usize,
    dst: &mut [f32],
    d_rs: usize,
    a: &[f32],
    a_rs: usize,
    a_cs: usize,
    b: &[f32],
    b_rs: usize,
    accumulate: bool,
) {
    matmul_on(path(), &Mm { m, n, k, d_rs, a, a_rs, a_cs, b, b_rs, accumulate }, dst);
}

/// [`matmul`] on a given path (the tests compare paths).
///
/// # Panics
/// As [`matmul`]; also if `path` is not available on this CPU.
pub fn matmul_on(path: KernelPath, p: &Mm<'_>, dst: &mut [f32]) {
    let Mm { m, n, k, d_rs, a, a_rs, a_cs, b, b_rs, .. } = *p;
    if m == 0 || n == 0 {
        return;
    }
    assert!(n <= d_rs && (m - 1) * d_rs + n <= dst.len(), "matmul: dst of {} floats too small", dst.len());
    if k > 0 {
        assert!((m - 1) * a_rs + (k - 1) * a_cs < a.len(), "matmul: lhs of {} floats too small", a.len());
        assert!((k - 1) * b_rs + n <= b.len(), "matmul: rhs of {} floats too small", b.len());
    }
    on_path!(path, x86::matmul_avx512(p, dst), x86::matmul_avx2(p, dst), product::<1, 1>(p, dst));
}

/// The product with `R` rows × `C` column chunks of accumulators at a time; the tails use
/// fewer. Products narrower than a chunk (the 1- and 2-wide output layers) go across rows
/// instead ([`narrow`]). The order of every element's sum is the same for any blocking.
#[inline(always)]
fn product<const R: usize, const C: usize>(p: &Mm<'_>, dst: &mut [f32]) {
    match p.n {
        1 => return narrow::<1>(p, dst),
        2 => return narrow::<2>(p, dst),
        _ => {}
    }
    let mut i = 0;
    while i + R <= p.m {
        columns::<R, C>(p, i, dst);
        i += R;
    }
    while i < p.m {
        columns::<1, C>(p, i, dst);
        i += 1;
    }
}

#[inline(always)]
fn columns<const R: usize, const C: usize>(p: &Mm<'_>, i0: usize, dst: &mut [f32]) {
    let mut j = 0;
    while j + C * W <= p.n {
        block::<R, C>(p, i0, j, W, dst);
        j += C * W;
    }
    while j + W <= p.n {
        block::<R, 1>(p, i0, j, W, dst);
        j += W;
    }
    if j < p.n {
        block::<R, 1>(p, i0, j, p.n - j, dst);
    }
}

/// A product `N` columns wide. Where the lhs's rows are contiguous for a fixed k (`a_rs ==
/// 1`: the transposed lhs of a weight gradient) the lanes run across `W` rows; otherwise
/// 8 rows at a time in scalar FMAs (independent chains, so the CPU overlaps them).
#[inline(always)]
fn narrow<const N: usize>(p: &Mm<'_>, dst: &mut [f32]) {
    let mut i = 0;
    if p.a_rs == 1 {
        while i + W <= p.m {
            let mut acc = [[0f32; W]; N];
            if p.accumulate {
                for (j, a) in acc.iter_mut().enumerate() {
                    for (l, v) in a.iter_mut().enumerate() {
                        *v = dst[(i + l) * p.d_rs + j];
                    }
                }
            }
            for kk in 0..p.k {
                let at = kk * p.a_cs + i;
                let x: &[f32; W] = p.a[at..at + W].try_into().expect("a chunk is W floats");
                let brow = &p.b[kk * p.b_rs..kk * p.b_rs + N];
                for (a, &y) in acc.iter_mut().zip(brow) {
                    for (v, &xl) in a.iter_mut().zip(x) {
                        *v = xl.mul_add(y, *v);
                    }
                }
            }
            for (j, a) in acc.iter().enumerate() {
                for (l, &v) in a.iter().enumerate() {
                    dst[(i + l) * p.d_rs + j] = v;
                }
            }
            i += W;
        }
    }
    while i + 8 <= p.m {
        narrow_rows::<8, N>(p, i, dst);
        i += 8;
    }
    while i < p.m {
        narrow_rows::<1, N>(p, i, dst);
        i += 1;
    }
}

#[inline(always)]
fn narrow_rows<const R: usize, const N: usize>(p: &Mm<'_>, i0: usize, dst: &mut [f32]) {
    let mut acc = [[0f32; N]; R];
    if p.accumulate {
        for (r, a) in acc.iter_mut().enumerate() {
            let at = (i0 + r) * p.d_rs;
            a.copy_from_slice(&dst[at..at + N]);
        }
    }
    for kk in 0..p.k {
        let brow: &[f32; N] = p.b[kk * p.b_rs..kk * p.b_rs + N].try_into().expect("a row is N floats");
        for (r, a) in acc.iter_mut().enumerate() {
            let x = p.a[(i0 + r) * p.a_rs + kk * p.a_cs];
            for (v, &y) in a.iter_mut().zip(brow) {
                *v = x.mul_add(y, *v);
            }
        }
    }
    for (r, a) in acc.iter().enumerate() {
        let at = (i0 + r) * p.d_rs;
        dst[at..at + N].copy_from_slice(a);
    }
}

/// Rows `i0..i0 + R`, columns `j0..j0 + C·W` (or, with `C = 1`, `j0..j0 + w`, `w ≤ W`: the
/// lanes past `w` compute on zeros and are not stored).
#[inline(always)]
fn block<const R: usize, const C: usize>(p: &Mm<'_>, i0: usize, j0: usize, w: usize, dst: &mut [f32]) {
    let full = w == W;
    let mut acc = [[[0f32; W]; C]; R];
    if p.accumulate {
        for (r, acc_r) in acc.iter_mut().enumerate() {
            let row = (i0 + r) * p.d_rs + j0;
            for (c, a) in acc_r.iter_mut().enumerate() {
                let at = row + c * W;
                a[..w].copy_from_slice(&dst[at..at + w]);
            }
        }
    }
    let mut part = [0f32; W];
    for kk in 0..p.k {
        let at = kk * p.b_rs + j0;
        let mut av = [0f32; R];
        for (r, v) in av.iter_mut().enumerate() {
            *v = p.a[(i0 + r) * p.a_rs + kk * p.a_cs];
        }
        if full {
            let brow = &p.b[at..at + C * W];
            for c in 0..C {
                let bc: &[f32; W] = brow[c * W..(c + 1) * W].try_into().expect("a chunk is W floats");
                for (acc_r, &x) in acc.iter_mut().zip(&av) {
                    for (s, &y) in acc_r[c].iter_mut().zip(bc) {
                        *s = x.mul_add(y, *s);
                    }
                }
            }
        } else {
            part[..w].copy_from_slice(&p.b[at..at + w]);
            for (acc_r, &x) in acc.iter_mut().zip(&av) {
                for (s, &y) in acc_r[0].iter_mut().zip(&part) {
                    *s = x.mul_add(y, *s);
                }
            }
        }
    }
    for (r, acc_r) in acc.iter().enumerate() {
        let row = (i0 + r) * p.d_rs + j0;
        for (c, a) in acc_r.iter().enumerate() {
            let at = row + c * W;
            dst[at..at + w].copy_from_slice(&a[..w]);
        }
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::{Mm, product};

    /// 4 rows × 4 chunks (64 columns): 16 zmm accumulators.
    #[target_feature(enable = "avx512f,avx512bw,avx512cd,avx512dq,avx512vl,avx2,fma")]
    pub(super) unsafe fn matmul_avx512(p: &Mm<'_>, dst: &mut [f32]) {
        product::<4, 4>(p, dst);
    }

    /// 2 rows × 2 chunks (32 columns): 8 ymm accumulators.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn matmul_avx2(p: &Mm<'_>, dst: &mut [f32]) {
        product::<2, 2>(p, dst);
    }

    #[target_feature(enable = "avx512f,avx512bw,avx512cd,avx512dq,avx512vl,avx2,fma")]
    pub(super) unsafe fn tanh_avx512(x: &mut [f32]) {
        super::tanh_body(x);
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn tanh_avx2(x: &mut [f32]) {
        super::tanh_body(x);
    }

    #[target_feature(enable = "avx512f,avx512bw,avx512cd,avx512dq,avx512vl,avx2,fma")]
    pub(super) unsafe fn tanh_backward_avx512(h: &mut [f32], dh: &[f32]) {
        super::tanh_backward_body(h, dh);
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn tanh_backward_avx2(h: &mut [f32], dh: &[f32]) {
        super::tanh_backward_body(h, dh);
    }

    #[target_feature(enable = "avx512f,avx512bw,avx512cd,avx512dq,avx512vl,avx2,fma")]
    pub(super) unsafe fn col_sums_avx512(x: &[f32], out: &mut [f32]) {
        super::col_sums_body(x, out);
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn col_sums_avx2(x: &[f32], out: &mut [f32]) {
        super::col_sums_body(x, out);
    }
}

/// tanh for f32, as Eigen's `generic_fast_tanh_float`: a [13/6] rational approximation on
/// the clamped input (error under 6e-7 absolute, tested). Plain multiplies and adds, each
/// rounded (Rust never contracts them into FMAs), so every path gives the same bits.
/// NaN stays NaN (the NaN-skip of an update relies on non-finite values propagating).
#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_6e-3;
    const B4: f32 = 1.185_347e-4;
    const B6: f32 = 1.198_258_4e-6;
    let c = x.clamp(-CLAMP, CLAMP); // NaN stays NaN
    let x2 = c * c;
    let mut p = A13;
    p = p * x2 + A11;
    p = p * x2 + A9;
    p = p * x2 + A7;
    p = p * x2 + A5;
    p = p * x2 + A3;
    p = p * x2 + A1;
    p *= c;
    let mut q = B6;
    q = q * x2 + B4;
    q = q * x2 + B2;
    q = q * x2 + B0;
    if c.abs() < 4e-4 { c } else { p / q }
}

#[inline(always)]
fn tanh_body(x: &mut [f32]) {
    for v in x {
        *v = tanh_f32(*v);
    }
}

#[inline(always)]
fn tanh_backward_body(h: &mut [f32], dh: &[f32]) {
    for (h, &d) in h.iter_mut().zip(dh) {
        *h = d * (1.0 - *h * *h);
    }
}

#[inline(always)]
fn col_sums_body(x: &[f32], out: &mut [f32]) {
    out.fill(0.0);
    for row in x.chunks_exact(out.len()) {
        for (o, &v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

/// `x ← tanh(x)` elementwise ([`tanh_f32`]), on the process's path.
pub fn tanh_in_place(x: &mut [f32]) {
    tanh_in_place_on(path(), x);
}

/// [`tanh_in_place`] on a given path.
pub fn tanh_in_place_on(path: KernelPath, x: &mut [f32]) {
    on_path!(path, x86::tanh_avx512(x), x86::tanh_avx2(x), tanh_body(x));
}

/// `h ← dh ⊙ (1 − h²)`: the gradient through tanh given its output `h`.
///
/// # Panics
/// If the two differ in length.
pub fn tanh_backward(h: &mut [f32], dh: &[f32]) {
    tanh_backward_on(path(), h, dh);
}

/// [`tanh_backward`] on a given path.
///
/// # Panics
/// As [`tanh_backward`].
pub fn tanh_backward_on(path: KernelPath, h: &mut [f32], dh: &[f32]) {
    assert_eq!(h.len(), dh.len(), "tanh_backward: {} outputs, {} gradients", h.len(), dh.len());
    on_path!(path, x86::tanh_backward_avx512(h, dh), x86::tanh_backward_avx2(h, dh), tanh_backward_body(h, dh));
}

/// `out[j] = Σ_i x[i, j]` over the rows of `x` (row length `out.len()`), rows in order.
///
/// # Panics
/// If `x` is not a whole number of rows.
pub fn col_sums(x: &[f32], out: &mut [f32]) {
    col_sums_on(path(), x, out);
}

/// [`col_sums`] on a given path.
///
/// # Panics
/// As [`col_sums`].
pub fn col_sums_on(path: KernelPath, x: &[f32], out: &mut [f32]) {
    assert!(
        !out.is_empty() && x.len().is_multiple_of(out.len()),
        "col_sums: {} floats are not rows of {}",
        x.len(),
        out.len()
    );
    on_path!(path, x86::col_sums_avx512(x, out), x86::col_sums_avx2(x, out), col_sums_body(x, out));
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A deterministic spread of magnitudes and signs (so that the order of sums matters).
    fn data(len: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2_654_435_761).wrapping_add(1);
        (0..len)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                let u = (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5;
                u * 10f32.powi((s % 7) as i32 - 3)
            })
            .collect()
    }

    /// The order written out plainly: one `mul_add` per k, in order.
    #[allow(clippy::too_many_arguments)]
    fn reference(
        m: usize,
        n: usize,
        k: usize,
        dst: &mut [f32],
        d_rs: usize,
        a: &[f32],
        a_rs: usize,
        a_cs: usize,
        b: &[f32],
        b_rs: usize,
        accumulate: bool,
    ) {
        for i in 0..m {
            for j in 0..n {
                let mut s = if accumulate { dst[i * d_rs + j] } else { 0.0 };
                for kk in 0..k {
                    s = a[i * a_rs + kk * a_cs].mul_add(b[kk * b_rs + j], s);
                }
                dst[i * d_rs + j] = s;
            }
        }
    }

    #[test]
    fn every_path_gives_the_reference_bits() {
        // The shapes of the networks (9 and 11 inputs, 64 hidden, 1, 2 and 6 outputs,
        // minibatches of 1 to 401 rows), transposed lhs among them, and odd tails.
        let shapes = [
            (40, 64, 9),
            (40, 64, 64),
            (40, 2, 64),
            (40, 1, 64),
            (64, 64, 40),
            (11, 64, 401),
            (1, 64, 11),
            (1, 6, 64),
            (3, 17, 5),
            (7, 33, 1),
            (5, 80, 3),
        ];
        let paths = KernelPath::available();
        assert!(paths.contains(&KernelPath::Portable));
        for (t, &(m, n, k)) in shapes.iter().enumerate() {
            for transposed in [false, true] {
                for accumulate in [false, true] {
                    let (a_rs, a_cs) = if transposed { (1, m) } else { (k, 1) };
                    let a = data(m * k, t as u32);
                    let b_rs = n + 3; // rows with padding between them
                    let b = data(k * b_rs, 100 + t as u32);
                    let d_rs = n + 1;
                    let init = data(m * d_rs, 200 + t as u32);
                    let mut want = init.clone();
                    reference(m, n, k, &mut want, d_rs, &a, a_rs, a_cs, &b, b_rs, accumulate);
                    for &path in &paths {
                        let mut got = init.clone();
                        matmul_on(path, &Mm { m, n, k, d_rs, a: &a, a_rs, a_cs, b: &b, b_rs, accumulate }, &mut got);
                        let same = got.iter().zip(&want).all(|(x, y)| x.to_bits() == y.to_bits());
                        assert!(same, "{path}: {m}x{n}x{k} transposed {transposed} accumulate {accumulate} differs");
                    }
                }
            }
        }
    }

    #[test]
    fn the_order_is_the_one_named() {
        // On these values the order of the sums decides the result.
        let a = [1.0e8f32, 1.0, -1.0e8, 1.0];
        let b = [1.0f32; 4];
        let mut d = [0f32];
        let p = Mm { m: 1, n: 1, k: 4, d_rs: 1, a: &a, a_rs: 4, a_cs: 1, b: &b, b_rs: 1, accumulate: false };
        matmul_on(KernelPath::best(), &p, &mut d);
        // In order: 1e8, 1e8 + 1 = 1e8 (f32), 0, 1. From the end it would be 0.
        assert_eq!(d[0], 1.0);
    }

    #[test]
    fn elementwise_paths_agree() {
        let x = data(1000, 7);
        let dh = data(1000, 8);
        for path in KernelPath::available() {
            let (mut t, mut want) = (x.clone(), x.clone());
            tanh_in_place_on(path, &mut t);
            tanh_body(&mut want);
            assert!(t.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()), "{path} tanh");
            let (mut h, mut want) = (t.clone(), t.clone());
            tanh_backward_on(path, &mut h, &dh);
            tanh_backward_body(&mut want, &dh);
            assert!(h.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()), "{path} tanh_backward");
            let (mut s, mut want) = ([0f32; 8], [0f32; 8]);
            col_sums_on(path, &x, &mut s);
            col_sums_body(&x, &mut want);
            assert_eq!(s.map(f32::to_bits), want.map(f32::to_bits), "{path} col_sums");
        }
    }

    #[test]
    fn tanh_is_accurate() {
        let mut worst = 0f64;
        let mut x = -12.0f32;
        while x < 12.0 {
            let d = (f64::from(tanh_f32(x)) - f64::from(x).tanh()).abs();
            worst = worst.max(d);
            x += 1.0e-4;
        }
        assert!(worst < 6e-7, "worst abs error {worst}");
        assert!(tanh_f32(f32::NAN).is_nan());
        assert_eq!(tanh_f32(100.0), 1.0);
    }

    #[test]
    fn a_bad_path_is_refused_by_name() {
        let e = parse_path(Some("sse9")).expect_err("not a path").to_string();
        assert!(
            e.contains("DTPPO_KERNEL=\"sse9\"") && e.contains("not a kernel path") && e.contains("portable"),
            "{e}"
        );
        assert_eq!(parse_path(Some("portable")), Ok(KernelPath::Portable));
        assert_eq!(parse_path(None), Ok(KernelPath::best()));
        if !KernelPath::Avx512.is_available() {
            let e = parse_path(Some("avx512")).expect_err("no AVX-512").to_string();
            assert!(e.contains("does not have"), "{e}");
        }
    }
}

#[cfg(test)]
mod speed {
    use super::*;

    #[test]
    #[ignore = "timing, not a check: cargo test --release -p dtppo-common kernel_speed -- --ignored --nocapture"]
    fn kernel_speed() {
        for &(m, n, k, tr) in &[
            (40usize, 64usize, 64usize, false),
            (40, 64, 9, false),
            (40, 2, 64, false),
            (64, 64, 40, true),
            (64, 2, 40, true),
            (9, 64, 40, true),
        ] {
            let a = vec![0.01f32; m * k];
            let b = vec![0.02f32; k * n];
            let mut d = vec![0f32; m * n];
            let (a_rs, a_cs) = if tr { (1, m) } else { (k, 1) };
            for path in KernelPath::available() {
                let reps = 20000;
                let t = std::time::Instant::now();
                for _ in 0..reps {
                    matmul_on(
                        path,
                        &Mm { m, n, k, d_rs: n, a: &a, a_rs, a_cs, b: &b, b_rs: n, accumulate: true },
                        &mut d,
                    );
                }
                let s = t.elapsed().as_secs_f64() / reps as f64;
                println!(
                    "{m}x{n}x{k} tr {tr} {path}: {:.2} µs, {:.1} GFLOP/s",
                    s * 1e6,
                    2.0 * (m * n * k) as f64 / s / 1e9
                );
            }
        }
    }
}
