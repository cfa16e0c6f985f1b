//! The matrix kernels of the real-time predictor, Y = X W^T over a layer's value and
//! Jacobian rows, for the CPU they run on: a portable register-tiled loop (the f32 path,
//! compiled for AVX2 and FMA where the CPU has them) and f64 kernels on AVX2 and AVX-512
//! registers, generated from one macro. The CPU's features are detected here once, for
//! these kernels and for the fused layer ops ([`has_avx2_fma`]).
// Index loops over several equally long arrays read more plainly than zipped iterators here.
#![allow(clippy::needless_range_loop)]

use crate::cpu::real::Real;

/// Output columns are padded to a multiple of this, so the kernel has no column tail.
pub(crate) const LANES: usize = 8;

/// `n` rounded up to a multiple of [`LANES`].
pub(crate) fn padded(n: usize) -> usize {
    n.div_ceil(LANES) * LANES
}

/// Whether the CPU has AVX2 and FMA, detected once.
#[cfg(target_arch = "x86_64")]
pub(crate) fn has_avx2_fma() -> bool {
    static DETECTED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *DETECTED.get_or_init(|| {
        std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    })
}

/// The instruction-set level of the real-time predictor's kernels (its matrix products
/// Y = X W^T and SoftPlus). The predictor takes the highest level the CPU and the build
/// run ([`KernelLevel::best`]); [`crate::predictor::Predictor::set_kernel_level`] forces a
/// lower one, so a benchmark can time each level and a test compare them on one machine.
/// The levels agree to round-off: they sum each output in the same order and differ only
/// in fused multiply-adds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum KernelLevel {
    /// Portable Rust for the build's target (baseline x86-64: SSE2, no FMA), the compiler's
    /// vectorisation of a register-tiled loop.
    Portable,
    /// AVX2 and FMA (x86-64-v3): 4-wide f64 registers, 16 of them.
    Avx2,
    /// AVX-512F (x86-64-v4): 8-wide f64 registers, 32 of them; f32 keeps the AVX2 kernel.
    Avx512,
}

impl KernelLevel {
    /// Every level, lowest first.
    pub const ALL: [KernelLevel; 3] = [
        KernelLevel::Portable,
        KernelLevel::Avx2,
        KernelLevel::Avx512,
    ];

    /// The levels this CPU and this build can run, lowest first (always `Portable`).
    pub fn available() -> Vec<KernelLevel> {
        Self::ALL
            .into_iter()
            .filter(|l| Kernel::at(*l).is_some())
            .collect()
    }

    /// The highest available level: what a predictor runs unless told otherwise.
    pub fn best() -> KernelLevel {
        Kernel::detect().level()
    }

    /// This core's peak rate at this level, in flops per second, measured now: a loop of
    /// independent register multiply-adds for about `seconds`. For AVX2 and AVX-512 these
    /// are FMAs, the core's physical limit: a kernel's time is at least its flops over this
    /// rate. The portable level has no FMA and gives its own loop's rate (the compiler's
    /// SSE2), not a bound. A level the CPU lacks gives `None`.
    pub fn peak_flops(self, seconds: f64) -> Option<f64> {
        let kernel = Kernel::at(self)?;
        let (m, a) = (
            std::hint::black_box(0.999_999_9),
            std::hint::black_box(1e-9),
        );
        // Flops of one round (two per lane of each accumulator), and `iters` rounds of the
        // level's loop.
        let per_round = 2.0
            * match kernel {
                Kernel::Portable => 24.0,
                #[cfg(target_arch = "x86_64")]
                Kernel::Avx2 => 12.0 * 4.0,
                #[cfg(target_arch = "x86_64")]
                Kernel::Avx512 => 12.0 * 8.0,
            };
        let run = |iters: usize| -> f64 {
            match kernel {
                Kernel::Portable => {
                    let mut acc = [1.0f64; 24];
                    for _ in 0..iters {
                        for v in acc.iter_mut() {
                            *v = *v * m + a;
                        }
                    }
                    acc.iter().sum()
                }
                // SAFETY: `Kernel::at` gave these levels only after detecting their features.
                #[cfg(target_arch = "x86_64")]
                Kernel::Avx2 => unsafe { avx2::fma_rounds(iters, m, a) },
                #[cfg(target_arch = "x86_64")]
                Kernel::Avx512 => unsafe { avx512::fma_rounds(iters, m, a) },
            }
        };
        // Grow the run until it takes a tenth of the budget, then keep the best of ten.
        let mut iters = 1_000usize;
        loop {
            let t = std::time::Instant::now();
            std::hint::black_box(run(iters));
            if t.elapsed().as_secs_f64() > seconds / 10.0 || iters > 1 << 34 {
                break;
            }
            iters *= 2;
        }
        let best = (0..10)
            .map(|_| {
                let t = std::time::Instant::now();
                std::hint::black_box(run(iters));
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min);
        Some(per_round * iters as f64 / best)
    }

    /// The level's name as [`std::str::FromStr`] reads it: `portable`, `avx2`, `avx512`.
    pub fn name(self) -> &'static str {
        match self {
            KernelLevel::Portable => "portable",
            KernelLevel::Avx2 => "avx2",
            KernelLevel::Avx512 => "avx512",
        }
    }
}

impl std::fmt::Display for KernelLevel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for KernelLevel {
    type Err = crate::error::Error;

    fn from_str(s: &str) -> crate::error::Result<Self> {
        Self::ALL
            .into_iter()
            .find(|l| l.name() == s)
            .ok_or_else(|| crate::error::Error::UnknownName {
                what: "kernel level",
                name: s.to_string(),
                known: Self::ALL.map(|l| l.name()).join(", "),
            })
    }
}

/// The matrix kernel, chosen once at construction for the CPU it runs on.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Kernel {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AVX-512F (f64 products in 8-wide registers, 32 of them); only where the compiler
    /// has the AVX-512 intrinsics ([`avx512::available`]).
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Kernel {
    /// The kernel of `level`, if this CPU and build run it.
    pub(crate) fn at(level: KernelLevel) -> Option<Kernel> {
        match level {
            KernelLevel::Portable => Some(Kernel::Portable),
            #[cfg(target_arch = "x86_64")]
            KernelLevel::Avx2 => has_avx2_fma().then_some(Kernel::Avx2),
            #[cfg(target_arch = "x86_64")]
            KernelLevel::Avx512 => avx512::available().then_some(Kernel::Avx512),
            #[cfg(not(target_arch = "x86_64"))]
            _ => None,
        }
    }

    /// This kernel's level.
    pub(crate) fn level(self) -> KernelLevel {
        match self {
            Kernel::Portable => KernelLevel::Portable,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => KernelLevel::Avx2,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => KernelLevel::Avx512,
        }
    }

    /// SoftPlus and its derivative over a slice (see [`crate::cpu::fastmath::softplus_slice`]).
    #[inline(always)]
    pub(crate) fn softplus(self, beta: f64, x: &mut [f64], d: &mut [f64]) {
        match self {
            Kernel::Portable => crate::cpu::fastmath::softplus_slice::<false>(beta, x, d),
            // SAFETY: Avx2 is only chosen after the features were detected.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe { avx2::softplus(beta, x, d) },
            // SAFETY: Avx512 is only chosen after avx512::available().
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => unsafe { avx512::softplus(beta, x, d) },
        }
    }

    /// tanh and its derivative over a slice (see [`crate::cpu::fastmath::tanh_slice`]).
    #[inline(always)]
    pub(crate) fn tanh(self, x: &mut [f64], d: &mut [f64]) {
        match self {
            Kernel::Portable => crate::cpu::fastmath::tanh_slice::<false>(x, d),
            // SAFETY: Avx2 is only chosen after the features were detected.
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => unsafe { avx2::tanh(x, d) },
            // SAFETY: Avx512 is only chosen after avx512::available().
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => unsafe { avx512::tanh(x, d) },
        }
    }

    pub(crate) fn detect() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if avx512::available() {
                return Kernel::Avx512;
            }
            if has_avx2_fma() {
                return Kernel::Avx2;
            }
        }
        Kernel::Portable
    }

    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn affine_rows<T: Real>(
        self,
        x: &[T],
        x_stride: usize,
        rows: usize,
        inp: usize,
        wt: &[T],
        stride: usize,
        y: &mut [T],
    ) {
        match self {
            Kernel::Portable => affine_rows::<T, false>(x, x_stride, rows, inp, wt, stride, y),
            // SAFETY: Avx2 is only chosen after is_x86_feature_detected!("avx2").
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => match (T::as_f64(x), T::as_f64(wt), T::as_f64_mut(y)) {
                // SAFETY: Avx2 is only chosen after the features were detected.
                (Some(x), Some(wt), Some(y)) => unsafe {
                    avx2::affine_rows(x, x_stride, rows, inp, wt, stride, y)
                },
                // SAFETY: as above.
                _ => unsafe { affine_rows_avx2(x, x_stride, rows, inp, wt, stride, y) },
            },
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => match (T::as_f64(x), T::as_f64(wt), T::as_f64_mut(y)) {
                // SAFETY: Avx512 is only chosen after avx512::available().
                (Some(x), Some(wt), Some(y)) => unsafe {
                    avx512::affine_rows(x, x_stride, rows, inp, wt, stride, y)
                },
                // f32 keeps the AVX2 kernel (AVX-512 implies AVX2 and FMA).
                _ => unsafe { affine_rows_avx2(x, x_stride, rows, inp, wt, stride, y) },
            },
        }
    }
}

/// Register-tiled Y = X W^T for f64 over one SIMD width: `$lanes` f64 per register of type
/// `$v`. An R x ($lanes C) tile of Y stays in registers over the whole input dimension:
/// acc[r][c] += x[r0 + r][j] * wt[j][col + $lanes c ..]; each lane's sum runs over j in
/// order, as the portable kernel's (the same values up to FMA rounding). Raw pointers, so
/// the inner loop has no bounds checks; the caller asserts the bounds once.
#[cfg(target_arch = "x86_64")]
macro_rules! register_tiles {
    ($v:ty, $lanes:literal, $zero:ident, $load:ident, $set1:ident,
     $fmadd:ident, $store:ident, features = $features:literal,
     rows = $rows:literal, block = $block:literal,
     groups = [$($g:literal => $c:literal),*], single = $c1:literal) => {
        #[inline(always)]
        unsafe fn tile<const R: usize, const C: usize>(
            x: *const f64,
            x_stride: usize,
            inp: usize,
            wt: *const f64,
            stride: usize,
            y: *mut f64,
        ) {
            let mut acc: [[$v; C]; R] = [[$zero(); C]; R];
            for j in 0..inp {
                let mut w: [$v; C] = [$zero(); C];
                for (c, wc) in w.iter_mut().enumerate() {
                    *wc = $load(wt.add(j * stride + $lanes * c));
                }
                for (r, ar) in acc.iter_mut().enumerate() {
                    let xv = $set1(*x.add(r * x_stride + j));
                    for c in 0..C {
                        ar[c] = $fmadd(xv, w[c], ar[c]);
                    }
                }
            }
            for (r, ar) in acc.iter().enumerate() {
                for (c, a) in ar.iter().enumerate() {
                    $store(y.add(r * stride + $lanes * c), *a);
                }
            }
        }

        /// One group of R rows over one panel of `$block` registers' columns: tiles of C
        /// registers (C divides `$block`).
        #[inline(always)]
        unsafe fn panel<const R: usize, const C: usize>(
            x: *const f64,
            x_stride: usize,
            inp: usize,
            wt: *const f64,
            stride: usize,
            y: *mut f64,
        ) {
            for k in 0..$block / C {
                let col = $lanes * C * k;
                tile::<R, C>(x, x_stride, inp, wt.add(col), stride, y.add(col));
            }
        }

        /// Checks that every read and write of the tiles stays inside the slices.
        #[inline(always)]
        fn check_bounds(
            x: &[f64],
            x_stride: usize,
            rows: usize,
            inp: usize,
            wt: &[f64],
            stride: usize,
            y: &[f64],
        ) {
            assert!(stride % $lanes == 0);
            assert!(rows == 0 || (rows - 1) * x_stride + inp <= x.len());
            assert!(inp * stride <= wt.len() && rows * stride <= y.len());
        }

        /// Y = X W^T (see [`super::affine_rows`]) over column panels of `$block` registers,
        /// each panel through every group of up to `$rows` rows in turn (a group's tiles
        /// from its entry in `groups`; one row: `single`), then the last columns one
        /// register at a time. Panels outside, rows inside, so a panel of W^T (inp x $block
        /// $lanes values, 12 KiB at inp = 128) is read from L2 by the first row group and
        /// from L1 by the others, where rows outside stream all of W^T (128 KiB at width
        /// 128) once per group. This order alone did not undo issue 33's regression (with
        /// 4 x 12 tiles it measured 18.8-23 us at 7 dof, as before); the tile sizes did.
        #[target_feature(enable = $features)]
        pub unsafe fn affine_rows(
            x: &[f64],
            x_stride: usize,
            rows: usize,
            inp: usize,
            wt: &[f64],
            stride: usize,
            y: &mut [f64],
        ) {
            check_bounds(x, x_stride, rows, inp, wt, stride, y);
            let (xp, wp, yp) = (x.as_ptr(), wt.as_ptr(), y.as_mut_ptr());
            let mut col = 0;
            while col + $lanes * $block <= stride {
                let mut r = 0;
                while r < rows {
                    let (x0, y0) = (xp.add(r * x_stride), yp.add(r * stride + col));
                    let w0 = wp.add(col);
                    let g = (rows - r).min($rows);
                    match g {
                        $($g => panel::<$g, $c>(x0, x_stride, inp, w0, stride, y0),)*
                        _ => panel::<1, $c1>(x0, x_stride, inp, w0, stride, y0),
                    }
                    r += g;
                }
                col += $lanes * $block;
            }
            while col < stride {
                let mut r = 0;
                while r < rows {
                    let (x0, y0) = (xp.add(r * x_stride), yp.add(r * stride + col));
                    let g = (rows - r).min($rows);
                    match g {
                        $($g => tile::<$g, 1>(x0, x_stride, inp, wp.add(col), stride, y0),)*
                        _ => tile::<1, 1>(x0, x_stride, inp, wp.add(col), stride, y0),
                    }
                    r += g;
                }
                col += $lanes;
            }
        }

        /// SoftPlus and its derivative over a slice, compiled for these features.
        #[target_feature(enable = $features)]
        pub unsafe fn softplus(beta: f64, x: &mut [f64], d: &mut [f64]) {
            crate::cpu::fastmath::softplus_slice::<true>(beta, x, d)
        }

        /// tanh and its derivative over a slice, compiled for these features.
        #[target_feature(enable = $features)]
        pub unsafe fn tanh(x: &mut [f64], d: &mut [f64]) {
            crate::cpu::fastmath::tanh_slice::<true>(x, d)
        }

        /// `iters` rounds of 12 independent register FMAs (enough in flight to cover the
        /// latency of two FMA pipes): the flops this level can reach, 24 $lanes per round.
        #[target_feature(enable = $features)]
        pub unsafe fn fma_rounds(iters: usize, m: f64, a: f64) -> f64 {
            let (mv, av) = ($set1(m), $set1(a));
            let mut acc = [$set1(1.0); 12];
            for _ in 0..iters {
                for v in acc.iter_mut() {
                    *v = $fmadd(*v, mv, av);
                }
            }
            let mut out = [0.0f64; $lanes];
            let mut sum = 0.0;
            for v in acc {
                $store(out.as_mut_ptr(), v);
                sum += out.iter().sum::<f64>();
            }
            sum
        }
    };
}

/// The AVX2/FMA f64 kernel (16 registers), over panels of 24 columns: groups of 4 rows by
/// 8 columns (8 accumulators, 2 weight registers and a broadcast: 11 registers) and of 3 or
/// 2 rows by 12 (at most 13). The 4 x 12 tiles it replaced needed all 16 registers with
/// their weights and broadcast, and at 7 dof (8 rows, width 128) ran 1.24x slower than the
/// generic 4 x 8 loop compiled for AVX2 before them (issue 33). Medians of eight alternating
/// runs on one core of an AMD EPYC (AVX2), 7 dof 128x2: 4 x 12 tiles 19.9 us, these 15.2,
/// 5e6901c's loop 17.7 (6-row groups, tried too, were no faster).
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;
    register_tiles!(
        __m256d,
        4,
        _mm256_setzero_pd,
        _mm256_loadu_pd,
        _mm256_set1_pd,
        _mm256_fmadd_pd,
        _mm256_storeu_pd,
        features = "avx2,fma",
        rows = 4,
        block = 6,
        groups = [4 => 2, 3 => 3, 2 => 3],
        single = 6
    );
}

/// The AVX-512F kernels (32 registers). Their intrinsics and target feature are stable
/// from Rust 1.89; an older compiler (the workspace's MSRV is 1.85) builds the stub below,
/// which reports the kernel unavailable, so the AVX2 kernel runs.
#[cfg(target_arch = "x86_64")]
#[rustversion::since(1.89)]
mod avx512 {
    use std::arch::x86_64::*;
    // 8 rows by 16 columns are 16 accumulators, so each weight load serves 8 rows and each
    // broadcast of x two products; groups of up to 4 rows take 32 columns at a time.
    register_tiles!(
        __m512d,
        8,
        _mm512_setzero_pd,
        _mm512_loadu_pd,
        _mm512_set1_pd,
        _mm512_fmadd_pd,
        _mm512_storeu_pd,
        features = "avx512f,avx2,fma",
        rows = 8,
        block = 4,
        groups = [8 => 2, 7 => 2, 6 => 2, 5 => 2, 4 => 4, 3 => 4, 2 => 4],
        single = 4
    );

    /// The CPU has AVX-512F (and AVX2 and FMA, which the f32 path and the shared
    /// SoftPlus loop use).
    pub fn available() -> bool {
        std::is_x86_feature_detected!("avx512f") && super::has_avx2_fma()
    }
}

/// The stub of [`avx512`] for compilers before Rust 1.89.
#[cfg(target_arch = "x86_64")]
#[rustversion::before(1.89)]
mod avx512 {
    /// Never: this compiler has no AVX-512 intrinsics.
    pub fn available() -> bool {
        false
    }

    /// Unreachable ([`available`] is false).
    pub unsafe fn fma_rounds(_: usize, _: f64, _: f64) -> f64 {
        unreachable!("no AVX-512 kernel in this build")
    }

    /// Unreachable ([`available`] is false).
    pub unsafe fn softplus(_: f64, _: &mut [f64], _: &mut [f64]) {
        unreachable!("no AVX-512 kernel in this build")
    }

    /// Unreachable ([`available`] is false).
    pub unsafe fn tanh(_: &mut [f64], _: &mut [f64]) {
        unreachable!("no AVX-512 kernel in this build")
    }

    /// Unreachable ([`available`] is false).
    #[allow(clippy::too_many_arguments)]
    pub unsafe fn affine_rows(
        _: &[f64],
        _: usize,
        _: usize,
        _: usize,
        _: &[f64],
        _: usize,
        _: &mut [f64],
    ) {
        unreachable!("no AVX-512 kernel in this build")
    }
}

/// The generic kernel compiled for AVX2 and FMA (the f32 path).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
unsafe fn affine_rows_avx2<T: Real>(
    x: &[T],
    x_stride: usize,
    rows: usize,
    inp: usize,
    wt: &[T],
    stride: usize,
    y: &mut [T],
) {
    affine_rows::<T, true>(x, x_stride, rows, inp, wt, stride, y)
}

/// An R x LANES tile of Y kept in registers over the whole input dimension:
/// acc[r][l] += x[r][j] * wt[j][c + l]. Each weight load serves R rows; each lane sum is
/// independent, so the compiler vectorises across lanes without reassociating sums.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn tile<T: Real, const R: usize, const FMA: bool>(
    x: &[T],
    x_stride: usize,
    r0: usize,
    inp: usize,
    wt: &[T],
    stride: usize,
    c: usize,
    y: &mut [T],
) {
    let mut acc = [[T::ZERO; LANES]; R];
    for j in 0..inp {
        let w: &[T; LANES] = wt[j * stride + c..j * stride + c + LANES]
            .try_into()
            .expect("padded stride");
        for (r, a) in acc.iter_mut().enumerate() {
            let xv = x[(r0 + r) * x_stride + j];
            for l in 0..LANES {
                a[l] = if FMA {
                    xv.mul_add(w[l], a[l])
                } else {
                    a[l] + xv * w[l]
                };
            }
        }
    }
    for (r, a) in acc.iter().enumerate() {
        y[(r0 + r) * stride + c..(r0 + r) * stride + c + LANES].copy_from_slice(a);
    }
}

/// Y = X W^T: y[r * stride + i] = sum_j x[r * x_stride + j] wt[j * stride + i].
#[inline(always)]
fn affine_rows<T: Real, const FMA: bool>(
    x: &[T],
    x_stride: usize,
    rows: usize,
    inp: usize,
    wt: &[T],
    stride: usize,
    y: &mut [T],
) {
    for c in (0..stride).step_by(LANES) {
        let mut r = 0;
        while r + 4 <= rows {
            tile::<T, 4, FMA>(x, x_stride, r, inp, wt, stride, c, y);
            r += 4;
        }
        match rows - r {
            3 => tile::<T, 3, FMA>(x, x_stride, r, inp, wt, stride, c, y),
            2 => tile::<T, 2, FMA>(x, x_stride, r, inp, wt, stride, c, y),
            1 => tile::<T, 1, FMA>(x, x_stride, r, inp, wt, stride, c, y),
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every kernel level's tanh loop is the scalar formula: bit for bit at the portable
    /// level, within a few ulp at the others (their FMAs round the series and the sums
    /// once instead of twice; both are within 3 ulp of libm, see fastmath's tests), NaN
    /// and the signs kept.
    #[test]
    fn kernel_tanh_is_the_scalar_formula() {
        let xs: Vec<f64> = (-3000..3000)
            .map(|i| (i as f64 * 1e-2).powi(3) / 100.0)
            .chain([f64::NAN, f64::INFINITY, f64::NEG_INFINITY, -0.0, 1e-310])
            .collect();
        for level in KernelLevel::available() {
            let k = Kernel::at(level).unwrap();
            // An odd length: the vector loops' tails too.
            let mut x = xs[1..].to_vec();
            let mut d = vec![0.0; x.len()];
            k.tanh(&mut x, &mut d);
            for (i, &a) in xs[1..].iter().enumerate() {
                let (t, dt) = crate::cpu::fastmath::tanh_accurate::<false>(a);
                if a.is_nan() {
                    assert!(x[i].is_nan() && d[i].is_nan(), "{level}");
                    continue;
                }
                let close = |u: f64, v: f64| u == v || (u - v).abs() <= 1.5e-15 * v.abs();
                assert!(close(x[i], t) && close(d[i], dt), "{level} at {a}");
                assert_eq!(
                    x[i].is_sign_negative(),
                    a.is_sign_negative(),
                    "{level} at {a}"
                );
                if level == KernelLevel::Portable {
                    assert_eq!(
                        (x[i].to_bits(), d[i].to_bits()),
                        (t.to_bits(), dt.to_bits())
                    );
                }
            }
        }
    }

    /// Every kernel this CPU runs (portable, AVX2, AVX-512) gives the naive X W^T to
    /// round-off, for row counts across the tile groups and column counts across the
    /// block tails.
    #[test]
    fn kernels_equal_the_naive_product() {
        let mut kernels = vec![Kernel::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if has_avx2_fma() {
                kernels.push(Kernel::Avx2);
            }
            if avx512::available() {
                kernels.push(Kernel::Avx512);
            }
        }
        let val = |i: usize, k: f64| ((i as f64 * 0.37 + k) * 1.7).sin();
        for rows in [1, 2, 3, 4, 5, 7, 8, 9, 13, 17] {
            for (inp, stride) in [(3, 8), (7, 24), (10, 40), (13, 64), (6, 136)] {
                let x_stride = inp + 2;
                let x: Vec<f64> = (0..rows * x_stride).map(|i| val(i, 0.1)).collect();
                let wt: Vec<f64> = (0..inp * stride).map(|i| val(i, 0.9)).collect();
                for &k in &kernels {
                    let mut y = vec![f64::NAN; rows * stride];
                    k.affine_rows(&x, x_stride, rows, inp, &wt, stride, &mut y);
                    for r in 0..rows {
                        for c in 0..stride {
                            let want: f64 = (0..inp)
                                .map(|j| x[r * x_stride + j] * wt[j * stride + c])
                                .sum();
                            let got = y[r * stride + c];
                            assert!(
                                (got - want).abs() <= 1e-14 * (1.0 + want.abs()),
                                "{k:?} rows {rows} inp {inp} stride {stride} ({r}, {c}): {got} vs {want}"
                            );
                        }
                    }
                }
            }
        }
    }
}
