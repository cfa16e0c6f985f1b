//! Subnormal floats flushed to zero while training.
//!
//! A number below the smallest normal float (1.2e-38 in f32, 2.2e-308 in f64) is
//! *subnormal*; x86 cores compute with one through a microcode assist, dozens to a hundred
//! times slower than with a normal number. Training produces them: a SoftPlus diagonal of
//! L pushed towards zero has sigma(l_d) below 1e-38, and a dead unit's weights decay
//! through that range ([`crate::train::optim`] sets those to zero). Long DeLaN runs spent most
//! of their time in gemm on them (2-dof, 20,000 steps: 3.5 ms per step instead of 1.3).
//! [`FlushDenormals`] sets the CPU to read subnormal inputs as zero and to write zero
//! for a subnormal result (x86's MXCSR FTZ and DAZ bits, Arm's FPCR FZ bit) for the
//! thread that holds it, as XLA's and TensorFlow's CPU runtimes do for their
//! computations. Their contributions are below 1e-38 of the sums they enter, so only
//! results that hinge on them move.

/// While alive, this thread's floating-point unit treats subnormal inputs and results as
/// zero; dropping it restores the previous mode. Elsewhere than x86-64 and aarch64 it
/// does nothing. (Its use, as a test since the module is crate-private:
/// `the_documented_use_flushes_inside_the_guard_only`.)
#[must_use = "the mode is restored when the guard is dropped"]
pub struct FlushDenormals {
    #[cfg_attr(
        not(any(target_arch = "x86_64", target_arch = "aarch64")),
        allow(dead_code)
    )]
    saved: u64,
}

impl FlushDenormals {
    /// Sets flush-to-zero (and, on x86, denormals-are-zero) for this thread.
    pub fn new() -> Self {
        let saved = read_mode();
        write_mode(saved | FLUSH_BITS);
        Self { saved }
    }
}

impl Default for FlushDenormals {
    fn default() -> Self {
        Self::new()
    }
}

impl Drop for FlushDenormals {
    fn drop(&mut self) {
        write_mode(self.saved);
    }
}

/// MXCSR: FTZ (bit 15) writes zero for a subnormal result, DAZ (bit 6) reads a subnormal
/// input as zero.
#[cfg(target_arch = "x86_64")]
const FLUSH_BITS: u64 = (1 << 15) | (1 << 6);
/// FPCR: FZ (bit 24) does both for single and double precision.
#[cfg(target_arch = "aarch64")]
const FLUSH_BITS: u64 = 1 << 24;
#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
const FLUSH_BITS: u64 = 0;

#[cfg(target_arch = "x86_64")]
fn read_mode() -> u64 {
    let mut csr: u32 = 0;
    // SAFETY: stmxcsr stores the 32-bit MXCSR to the given address, a local u32.
    unsafe {
        std::arch::asm!("stmxcsr [{}]", in(reg) &mut csr, options(nostack, preserves_flags));
    }
    u64::from(csr)
}

#[cfg(target_arch = "x86_64")]
fn write_mode(mode: u64) {
    let csr = mode as u32;
    // SAFETY: ldmxcsr loads MXCSR from a local u32; the value is one read from MXCSR with
    // at most the FTZ and DAZ bits added, so no reserved bit is set (which would fault).
    unsafe {
        std::arch::asm!("ldmxcsr [{}]", in(reg) &csr, options(nostack, preserves_flags, readonly));
    }
}

#[cfg(target_arch = "aarch64")]
fn read_mode() -> u64 {
    let fpcr: u64;
    // SAFETY: reading FPCR has no side effect.
    unsafe {
        std::arch::asm!("mrs {}, fpcr", out(reg) fpcr, options(nomem, nostack, preserves_flags));
    }
    fpcr
}

#[cfg(target_arch = "aarch64")]
fn write_mode(mode: u64) {
    // SAFETY: the value is one read from FPCR with at most the FZ bit added.
    unsafe {
        std::arch::asm!("msr fpcr, {}", in(reg) mode, options(nomem, nostack, preserves_flags));
    }
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn read_mode() -> u64 {
    0
}

#[cfg(not(any(target_arch = "x86_64", target_arch = "aarch64")))]
fn write_mode(_: u64) {}

#[cfg(all(test, any(target_arch = "x86_64", target_arch = "aarch64")))]
mod tests {
    use super::*;
    use std::hint::black_box;

    /// The guard's documented use (its doc example before the module became crate-private):
    /// a product that is subnormal in f32 is zero inside the guard, and not after it. Each
    /// product passes its operands through `black_box`: the compiler assumes one floating-point
    /// mode and would otherwise compute the product once, inside the guard, for both.
    #[test]
    fn the_documented_use_flushes_inside_the_guard_only() {
        let tiny = black_box(1e-20f32);
        {
            let _flush = FlushDenormals::new();
            #[cfg(any(target_arch = "x86_64", target_arch = "aarch64"))]
            assert_eq!(black_box(tiny) * black_box(tiny), 0.0); // 1e-40 is subnormal in f32
        }
        assert!(black_box(tiny) * black_box(tiny) > 0.0);
    }

    /// Inside the guard a subnormal result is zero and a subnormal input reads as zero, in
    /// f32 and f64; nested guards restore in order; after the last the products are
    /// subnormal again, exactly as without it.
    #[test]
    fn the_guard_flushes_subnormals_and_restores_the_mode() {
        let (a32, a64) = (black_box(1e-20f32), black_box(1e-160f64));
        let (sub32, sub64) = (black_box(1e-40f32), black_box(1e-310f64));
        let before = (a32 * a32, a64 * a64, sub32 * 1.0, sub64 * 1.0);
        assert!(before.0 > 0.0 && before.0 < f32::MIN_POSITIVE);
        assert!(before.1 > 0.0 && before.1 < f64::MIN_POSITIVE);
        {
            let _outer = FlushDenormals::new();
            {
                let _inner = FlushDenormals::new();
                assert_eq!(black_box(a32) * black_box(a32), 0.0);
            }
            assert_eq!(black_box(a32) * black_box(a32), 0.0);
            assert_eq!(black_box(a64) * black_box(a64), 0.0);
            assert_eq!(black_box(sub64) * black_box(1.0f64), 0.0);
            #[cfg(target_arch = "x86_64")]
            assert_eq!(black_box(sub32) + black_box(0.0f32), 0.0, "DAZ");
            // Normal numbers are untouched.
            assert_eq!(black_box(1.5f32) * black_box(2.0f32), 3.0);
        }
        let after = (
            black_box(a32) * black_box(a32),
            black_box(a64) * black_box(a64),
            black_box(sub32) * 1.0,
            black_box(sub64) * 1.0,
        );
        assert_eq!(before, after);
    }
}

/// `x`, or 0 where |x| is below the smallest normal f64 (2.2e-308).
#[inline(always)]
pub(crate) fn flush_subnormal(x: f64) -> f64 {
    if x.abs() < f64::MIN_POSITIVE {
        0.0
    } else {
        x
    }
}

/// `x` rounded to f32, or 0 where that is subnormal (|x| below 1.2e-38): a weight stored
/// subnormal slows every gemm it enters by an order of magnitude (the optimiser's update, [`crate::train::optim`]), and
/// its product with any activation rounds away in the sums it enters anyway.
#[inline(always)]
pub(crate) fn to_f32_flushed(x: f64) -> f32 {
    let y = x as f32;
    if y.abs() < f32::MIN_POSITIVE {
        0.0
    } else {
        y
    }
}
