//! `sin_cos` for joint angles, inlined.
//!
//! Every algorithm starts with one `sin_cos` per revolute joint, and the libm call is a fifth
//! of a 7-dof CRBA. Joint angles are small, so a two-constant Cody-Waite reduction by `pi/2`
//! and the fdlibm minimax kernels (`k_sin.c`, `k_cos.c`, error < 1 ulp on `[-pi/4, pi/4]`)
//! give the same accuracy inline. Large or non-finite arguments go to the standard library.
// The constants are fdlibm's decimal strings, kept digit for digit so they can be checked.
#![allow(clippy::excessive_precision)]

/// `pi/2` to 33 bits, so `n * PIO2_HI` is exact for `|n| < 2^20`.
const PIO2_HI: f64 = 1.570_796_326_734_125_614_17e+00;
/// `pi/2 - PIO2_HI`.
const PIO2_LO: f64 = 6.077_100_506_506_192_249_32e-11;

const S1: f64 = -1.666_666_666_666_663_243_48e-01;
const S2: f64 = 8.333_333_333_322_489_461_24e-03;
const S3: f64 = -1.984_126_982_985_794_931_34e-04;
const S4: f64 = 2.755_731_370_707_006_767_89e-06;
const S5: f64 = -2.505_076_025_340_686_341_95e-08;
const S6: f64 = 1.589_690_995_211_550_102_21e-10;

const C1: f64 = 4.166_666_666_666_660_190_37e-02;
const C2: f64 = -1.388_888_888_887_410_957_49e-03;
const C3: f64 = 2.480_158_728_947_672_941_78e-05;
const C4: f64 = -2.755_731_435_139_066_330_35e-07;
const C5: f64 = 2.087_572_321_298_174_827_90e-09;
const C6: f64 = -1.135_964_755_778_819_482_65e-11;

/// `(sin x, cos x)`.
#[inline(always)]
pub(crate) fn sin_cos(x: f64) -> (f64, f64) {
    // Beyond 1e5 the two-constant reduction loses bits; joint angles never get near it.
    if x.is_nan() || x.abs() >= 1.0e5 {
        return x.sin_cos();
    }
    let n = (x * std::f64::consts::FRAC_2_PI).round();
    let r = (x - n * PIO2_HI) - n * PIO2_LO;
    let z = r * r;
    let s = r + r * z * (S1 + z * (S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)))));
    let p = z * z * (C1 + z * (C2 + z * (C3 + z * (C4 + z * (C5 + z * C6)))));
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    let c = w + (((1.0 - w) - hz) + p);
    match (n as i64) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

#[cfg(test)]
mod tests {
    use super::sin_cos;

    fn ulps(a: f64, b: f64) -> f64 {
        let scale = f64::EPSILON * a.abs().max(b.abs()).max(f64::MIN_POSITIVE);
        (a - b).abs() / scale
    }

    #[test]
    fn matches_libm_to_an_ulp_or_two() {
        let mut worst = 0.0f64;
        let mut worst_abs = 0.0f64;
        let mut check = |x: f64| {
            let (s, c) = sin_cos(x);
            let (s0, c0) = x.sin_cos();
            worst_abs = worst_abs.max((s - s0).abs()).max((c - c0).abs());
            if s0.abs() > 1e-3 {
                worst = worst.max(ulps(s, s0));
            }
            if c0.abs() > 1e-3 {
                worst = worst.max(ulps(c, c0));
            }
        };
        for i in -200_000..=200_000 {
            check(i as f64 * 1.0e-4);
        }
        // Around the quadrant boundaries, where the reduction matters.
        for k in -40..=40 {
            let b = k as f64 * std::f64::consts::FRAC_PI_2;
            for d in [-1e-9, -1e-15, 0.0, 1e-15, 1e-9] {
                check(b + d);
            }
        }
        for x in [1e-300, -1e-300, 0.0, -0.0, 99_999.0, 1.0e5, 3.0e7] {
            check(x);
        }
        eprintln!("sin_cos: worst {worst} ulp, {worst_abs:e} absolute");
        assert!(worst <= 2.0, "worst {worst} ulp");
        assert!(worst_abs <= 2.3e-16, "worst absolute error {worst_abs:e}");
        assert!(sin_cos(f64::NAN).0.is_nan());
        assert!(sin_cos(f64::INFINITY).1.is_nan());
    }
}
