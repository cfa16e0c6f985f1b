//! One float trait for the CPU code: the real-time predictor's buffers and the fused
//! layer kernels read and write f64 or f32 through it, and compute in f64.

/// Floating-point types the predictor and the fused kernels run in (f64 and f32).
pub trait Real:
    Copy
    + Send
    + Sync
    + PartialOrd
    + std::fmt::Debug
    + std::ops::Add<Output = Self>
    + std::ops::Sub<Output = Self>
    + std::ops::Mul<Output = Self>
    + std::ops::Div<Output = Self>
    + std::ops::AddAssign
    + std::ops::SubAssign
    + Default
    + 'static
{
    const ZERO: Self;
    /// Whether the fused kernels take the branch-free polynomial SoftPlus and tanh (the
    /// crate's own exp and log series), cut for single precision: f32 only, whose
    /// resolution hides their error; f64 uses libm.
    const FAST: bool;
    /// The type's machine epsilon, in f64 (2^-52 or 2^-23): the resolution an iterative
    /// solve inside the predictor can reach in this precision.
    const EPSILON: f64;
    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
    fn sqrt(self) -> Self;
    fn is_finite(self) -> bool;
    /// `v` in this type, or 0 where |v| is below its smallest normal (f64 2.2e-308, f32
    /// 1.2e-38): the optimiser's flush (`optim`), which the predictor applies to weights.
    fn from_f64_flushed(v: f64) -> Self;
    /// self * a + b; a single instruction only where FMA is enabled (the AVX2 kernel).
    fn mul_add(self, a: Self, b: Self) -> Self;
    /// The slice as f64, where `Self` is f64 (no copy on the f64 path).
    fn as_f64(s: &[Self]) -> Option<&[f64]>;
    /// The mutable slice as f64, where `Self` is f64.
    fn as_f64_mut(s: &mut [Self]) -> Option<&mut [f64]>;
}

/// `Real` for a primitive float; the conversions are `as` casts. `$fast`: see [`Real::FAST`]. `$f64` is the slice `$s`
/// as f64 (the identity for f64, `None` otherwise); `$flushed` the optimiser's flush into `$t`.
macro_rules! impl_real {
    ($t:ty, $fast:literal, $flushed:path, $s:ident => $f64:expr) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            const FAST: bool = $fast;
            const EPSILON: f64 = <$t>::EPSILON as f64;
            #[inline(always)]
            fn from_f64(v: f64) -> Self {
                v as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline(always)]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline(always)]
            fn from_f64_flushed(v: f64) -> Self {
                $flushed(v)
            }
            #[inline(always)]
            fn mul_add(self, a: Self, b: Self) -> Self {
                <$t>::mul_add(self, a, b)
            }
            #[inline(always)]
            fn as_f64($s: &[Self]) -> Option<&[f64]> {
                $f64
            }
            #[inline(always)]
            fn as_f64_mut($s: &mut [Self]) -> Option<&mut [f64]> {
                $f64
            }
        }
    };
}

impl_real!(f64, false, crate::cpu::denormals::flush_subnormal, s => Some(s));
impl_real!(f32, true, crate::cpu::denormals::to_f32_flushed, _s => None);
