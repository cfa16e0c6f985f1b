//! Branch-free exp and log1p in plain arithmetic, so loops over them vectorise: the
//! predictor's SoftPlus layers spend most of their time in libm's scalar exp and log
//! otherwise. Accurate to a few ulp on the ranges used here (checked against libm in tests).

const LOG2E: f64 = std::f64::consts::LOG2_E;
/// ln 2 split so that k * LN2_HI is exact for |k| < 2^11 (Cody-Waite reduction).
const LN2_HI: f64 = 6.931_471_803_691_238e-1;
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// 1.5 * 2^52: adding it rounds to an integer held in the low mantissa bits.
const SHIFTER: f64 = 6_755_399_441_055_744.0;

/// p * x + c, fused where the caller's code is compiled with FMA (`FMA = true`); a fused
/// multiply-add without hardware support would be a slow libm call.
#[inline(always)]
fn madd<const FMA: bool>(p: f64, x: f64, c: f64) -> f64 {
    if FMA {
        p.mul_add(x, c)
    } else {
        p * x + c
    }
}

/// p(x) = sum_i c[i] x^i by Estrin's scheme: neighbouring coefficients joined with x, those
/// pairs with x^2, then x^4, ... The multiply-adds are as many as Horner's (plus the powers),
/// but the longest chain is ceil(log2 N) of them instead of N - 1, so a vector loop over it
/// is bound by the FMA pipes, not by one chain's latency (Horner's 13-deep exp series kept
/// a SoftPlus element at about 38 cycles on a Zen 1 core, issue 33). N <= 32; every index is
/// a constant once N is, so the arrays live in registers.
#[inline(always)]
fn estrin<const FMA: bool, const N: usize>(x: f64, c: [f64; N]) -> f64 {
    let mut v = [0.0; 32];
    v[..N].copy_from_slice(&c);
    let mut n = N;
    let mut power = x;
    for _ in 0..5 {
        // One level: v[i] = v[2i] + v[2i + 1] x^(2^level); an odd last term moves down.
        for i in 0..16 {
            if 2 * i + 1 < n {
                v[i] = madd::<FMA>(v[2 * i + 1], power, v[2 * i]);
            } else if 2 * i < n {
                v[i] = v[2 * i];
            }
        }
        n = n.div_ceil(2);
        power *= power;
    }
    v[0]
}

/// 1/2!, 1/3!, ..., 1/13!: the coefficients of expm1's series after its leading r (each
/// factorial is exact in f64, so each quotient is the correctly rounded literal).
const INVERSE_FACTORIALS: [f64; 12] = {
    let (mut c, mut fact, mut i) = ([0.0; 12], 1.0, 0);
    while i < 12 {
        fact *= (i + 2) as f64;
        c[i] = 1.0 / fact;
        i += 1;
    }
    c
};

/// For -708 <= y <= 0 (the callers clamp y), 2^k and expm1(r) of the Cody-Waite reduction
/// y = k ln2 + r, |r| <= ln2/2: expm1(r) = r + r^2 (1/2! + r/3! + ...), the degree-13 Taylor
/// series (remainder r^14/14! below 1.3e-17 relative), or for `SINGLE` (results rounded to
/// f32) the degree-7 one (remainder r^8/8! below 5.3e-9). exp(y) = 2^k + 2^k expm1(r).
#[inline(always)]
fn reduced_expm1<const FMA: bool, const SINGLE: bool>(y: f64) -> (f64, f64) {
    let t = madd::<FMA>(y, LOG2E, SHIFTER);
    let k = t - SHIFTER;
    let r = (y - k * LN2_HI) - k * LN2_LO;
    let rest = if SINGLE {
        let c: &[f64; 6] = INVERSE_FACTORIALS.first_chunk().expect("12 >= 6");
        estrin::<FMA, 6>(r, *c)
    } else {
        estrin::<FMA, 12>(r, INVERSE_FACTORIALS)
    };
    let p = madd::<FMA>(r * r, rest, r);
    let ki = (t.to_bits() as i64).wrapping_sub(SHIFTER.to_bits() as i64);
    (p, f64::from_bits((ki.wrapping_add(1023) as u64) << 52))
}

/// exp(y) for y <= 0 (clamped below at -708, where exp is ~3e-308), 2^k (1 + expm1(r)) from
/// [`reduced_expm1`]. `SINGLE`: for results rounded to f32, the series cut where its
/// remainder falls below 1e-8 relative (f32's resolution is 6e-8), at half the multiply-adds.
#[inline(always)]
pub fn exp_nonpositive<const FMA: bool, const SINGLE: bool>(y: f64) -> f64 {
    let (p, s) = reduced_expm1::<FMA, SINGLE>(y.max(-708.0));
    madd::<FMA>(s, p, s)
}

/// log(1 + e) for 0 <= e <= 1 by log(1 + e) = 2 atanh(s), s = e / (2 + e) <= 1/3:
/// the odd series to s^35 leaves a remainder below 2e-18 relative.
// Only the accuracy tests call the series on its own: the kernels form s themselves, sharing
// one division with the sigmoid.
/// log(1 + e) to about one ulp through `ln`, several times faster than libm's `log1p`:
/// with u = 1 + e rounded, log(1 + e) = ln(u) - ((u - 1) - e) / u corrects the rounding.
#[inline(always)]
pub(crate) fn log1p(e: f64) -> f64 {
    let u = 1.0 + e;
    if u == 1.0 {
        e
    } else {
        u.ln() - ((u - 1.0) - e) / u
    }
}

#[cfg(test)]
fn log1p_unit<const FMA: bool>(e: f64) -> f64 {
    log1p_series::<FMA, false>(e / (2.0 + e))
}

/// SoftPlus(beta) and its derivative over a slice: on entry `x` holds pre-activations, on
/// exit softplus(x) = log(1 + exp(beta x)) / beta; `d` receives sigmoid(beta x).
/// One division serves both quotients: with w = 1 / ((2 + e)(1 + e)), e / (2 + e) =
/// e (1 + e) w and 1 / (1 + e) = (2 + e) w.
#[inline(always)]
pub fn softplus_slice<const FMA: bool>(beta: f64, x: &mut [f64], d: &mut [f64]) {
    let inv_beta = 1.0 / beta;
    for (xi, di) in x.iter_mut().zip(d.iter_mut()) {
        let bx = beta * *xi;
        let e = exp_nonpositive::<FMA, false>(-bx.abs());
        let (u1, u2) = (1.0 + e, 2.0 + e);
        let w = 1.0 / (u1 * u2);
        let sp = bx.max(0.0) + log1p_series::<FMA, false>(e * u1 * w);
        let r = u2 * w;
        *di = if bx >= 0.0 { r } else { e * r };
        *xi = sp * inv_beta;
    }
}

/// tanh(x) and its derivative 1 - tanh(x)^2, branch-free: tanh|x| = (1 - t) / (1 + t) with
/// t = exp(-2|x|), and x - x^3/3 + 2x^5/15 below |x| = 1e-4, where 1 - t would cancel.
/// Relative error about 1e-16 / |x| for 1e-4 <= |x| < 1 (1 - t cancels), so below 1e-12:
/// meant for f32 (resolution 6e-8); tested against libm.
#[inline(always)]
pub fn tanh_and_derivative<const FMA: bool, const SINGLE: bool>(x: f64) -> (f64, f64) {
    let ax = x.abs();
    let t = exp_nonpositive::<FMA, SINGLE>(-2.0 * ax);
    let big = (1.0 - t) / (1.0 + t);
    let z = ax * ax;
    let small = ax * (1.0 - z * (1.0 / 3.0 - z * (2.0 / 15.0)));
    let th = if ax < 1e-4 { small } else { big };
    let th = th.copysign(x);
    (th, 1.0 - th * th)
}

/// exp(y) - 1 and exp(y) for y <= 0 (clamped below at -708, where both are exact to f64:
/// -1 and ~3e-308), both to about one ulp and branch-free. With y = k ln2 + r, |r| <= ln2/2,
/// and p = expm1(r) from its Taylor series (r + r^2/2 + ..., no cancellation for small r):
///
/// ```text
/// expm1(y) = 2^k p + (2^k - 1),   exp(y) = 2^k p + 2^k
/// ```
///
/// where 2^k - 1 is exact for the k this range reaches, so the only rounding beyond p's is
/// the final sum (a single one where `FMA`). NaN in gives NaN out.
#[inline(always)]
pub fn expm1_exp_nonpositive<const FMA: bool>(y: f64) -> (f64, f64) {
    // Not `max`: it would turn NaN into the bound.
    let y = if y < -708.0 { -708.0 } else { y };
    let (p, s) = reduced_expm1::<FMA, false>(y);
    (madd::<FMA>(s, p, s - 1.0), madd::<FMA>(s, p, s))
}

/// tanh(x) and its derivative 1 - tanh(x)^2 to a few ulp over all of f64, branch-free (so
/// a loop over it vectorises), from e = expm1(-2|x|) as fdlibm's tanh:
///
/// ```text
/// tanh|x| = -e / (2 + e),   1 - tanh^2 x = (1 - tanh|x|)(1 + tanh|x|) = 4 exp(-2|x|) / (2 + e)^2
/// ```
///
/// expm1 keeps the small |x| exact in relative terms (1 - exp(-2|x|) would cancel), and the
/// derivative from exp(-2|x|) keeps its relative accuracy where 1 - tanh^2 would cancel
/// (large |x|). The sign of x (-0.0 included) carries over;
/// tanh(+-inf) = +-1 with derivative 0 (below 1e-307); NaN gives NaN.
#[inline(always)]
pub fn tanh_accurate<const FMA: bool>(x: f64) -> (f64, f64) {
    let (em, e) = expm1_exp_nonpositive::<FMA>(-2.0 * x.abs());
    let den = 2.0 + em;
    // A true division for tanh (its reciprocal times -e was up to 4 ulp off libm, this 3);
    // the derivative's relative error is not visible through the rows it scales.
    let w = 1.0 / den;
    let th = (-em / den).copysign(x);
    (th, 4.0 * e * w * w)
}

/// tanh and its derivative over a slice ([`tanh_accurate`]): on entry `x` holds
/// pre-activations, on exit tanh(x); `d` receives 1 - tanh(x)^2.
#[inline(always)]
pub fn tanh_slice<const FMA: bool>(x: &mut [f64], d: &mut [f64]) {
    for (xi, di) in x.iter_mut().zip(d.iter_mut()) {
        (*xi, *di) = tanh_accurate::<FMA>(*xi);
    }
}

/// SoftPlus log(1 + exp(beta x)) / beta and its derivative sigmoid(beta x) for one x,
/// branch-free (the per-element formula of [`softplus_slice`]).
#[inline(always)]
pub fn softplus_and_sigmoid<const FMA: bool, const SINGLE: bool>(beta: f64, x: f64) -> (f64, f64) {
    let bx = beta * x;
    let e = exp_nonpositive::<FMA, SINGLE>(-bx.abs());
    let (u1, u2) = (1.0 + e, 2.0 + e);
    let w = 1.0 / (u1 * u2);
    let sp = bx.max(0.0) + log1p_series::<FMA, SINGLE>(e * u1 * w);
    let r = u2 * w;
    let s = if bx >= 0.0 { r } else { e * r };
    (if beta == 1.0 { sp } else { sp / beta }, s)
}

/// 1/3, 1/5, ..., 1/35: the coefficients of the atanh series after its leading term.
const ODD_RECIPROCALS: [f64; 17] = {
    let mut c = [0.0; 17];
    let mut i = 0;
    while i < 17 {
        c[i] = 1.0 / (2 * i + 3) as f64;
        i += 1;
    }
    c
};

/// 2 atanh(s) = log((1 + s) / (1 - s)) for 0 <= s <= 1/3 (the series of [`log1p_unit`]);
/// `SINGLE` stops at s^15, whose remainder is below 1.4e-9 relative (see
/// [`exp_nonpositive`]).
#[inline(always)]
fn log1p_series<const FMA: bool, const SINGLE: bool>(s: f64) -> f64 {
    let z = s * s;
    // 2 s (1 + z R(z)), R = 1/3 + z/5 + ... (to 1/35; SINGLE to 1/15) by Estrin's scheme;
    // the leading 2 s is added last, so R's rounding touches only the correction.
    let r = if SINGLE {
        let c: &[f64; 7] = ODD_RECIPROCALS.first_chunk().expect("17 >= 7");
        estrin::<FMA, 7>(z, *c)
    } else {
        estrin::<FMA, 17>(z, ODD_RECIPROCALS)
    };
    let t = 2.0 * s;
    madd::<FMA>(t * z, r, t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_and_log1p_match_libm() {
        let mut worst_exp: f64 = 0.0;
        let mut worst_log: f64 = 0.0;
        for i in 0..200_000 {
            let y = -(i as f64) * 3.5e-3;
            let want = y.exp();
            worst_exp = worst_exp.max(((exp_nonpositive::<false, false>(y) - want) / want).abs());
            worst_exp = worst_exp.max(((exp_nonpositive::<true, false>(y) - want) / want).abs());
            let e = i as f64 / 200_000.0;
            let want = e.ln_1p();
            if want > 0.0 {
                worst_log = worst_log.max(((log1p_unit::<false>(e) - want) / want).abs());
                worst_log = worst_log.max(((log1p_unit::<true>(e) - want) / want).abs());
            }
        }
        assert!(worst_exp < 1e-15, "exp relative error {worst_exp}");
        assert!(worst_log < 1e-15, "log1p relative error {worst_log}");
        assert_eq!(exp_nonpositive::<false, false>(0.0), 1.0);
        assert_eq!(log1p_unit::<false>(0.0), 0.0);
    }

    #[test]
    fn tanh_and_softplus_match_libm() {
        let mut worst: f64 = 0.0;
        for i in -200_000..200_000 {
            // Dense near zero (the switch at 1e-4) and out to +-40.
            let x = (i as f64 * 1e-5).powi(3) * 5.0;
            let (t, d) = tanh_and_derivative::<false, false>(x);
            let want = x.tanh();
            if want != 0.0 {
                worst = worst.max(((t - want) / want).abs());
            }
            assert!((d - (1.0 - want * want)).abs() < 1e-15, "tanh' at {x}");
            for beta in [1.0, 2.5] {
                let (sp, s) = softplus_and_sigmoid::<false, false>(beta, x);
                let bx: f64 = beta * x;
                let sp_want = (bx.max(0.0) + (-bx.abs()).exp().ln_1p()) / beta;
                let s_want = 1.0 / (1.0 + (-bx).exp());
                assert!(
                    (sp - sp_want).abs() <= 2e-15 * sp_want.max(1e-300),
                    "softplus at {x}: {sp} vs {sp_want}"
                );
                assert!(
                    (s - s_want).abs() <= 2e-15 * s_want.max(1e-300),
                    "sigmoid at {x}: {s} vs {s_want}"
                );
            }
        }
        // 1 - t loses log10(1 / 2|x|) digits above the series switch: < 1e-11 relative.
        assert!(worst < 1e-11, "tanh relative error {worst}");
        assert_eq!(tanh_and_derivative::<false, false>(0.0), (0.0, 1.0));
        assert_eq!(tanh_and_derivative::<false, false>(-30.0).0, -1.0);
    }

    /// Distance in ulps between two finite f64 of the same sign (0 for equal values).
    fn ulps(a: f64, b: f64) -> u64 {
        if a == b {
            return 0; // +0.0 and -0.0 too
        }
        assert_eq!(a.is_sign_negative(), b.is_sign_negative(), "{a} vs {b}");
        (a.abs().to_bits() as i64 - b.abs().to_bits() as i64).unsigned_abs()
    }

    /// The x of the accuracy grids: dense near zero (subnormals included), across the
    /// reduction's boundaries (k ln2 / 2), out to the clamp (|x| = 354) and far beyond.
    fn tanh_grid() -> Vec<f64> {
        let mut xs = vec![0.0, f64::MIN_POSITIVE, 5e-324, 1e-310, 1e-300, 1e-20, 1e-8];
        for i in 1..=400_000 {
            xs.push((i as f64 * 1e-5).powi(3) * 6.0); // to 384
        }
        for e in -320..=308 {
            xs.push(10f64.powi(e) * 1.234_567);
        }
        for k in 1..=60 {
            let b = k as f64 * std::f64::consts::LN_2 / 4.0;
            for u in -3i64..=3 {
                xs.push(f64::from_bits((b.to_bits() as i64 + u) as u64));
            }
        }
        let neg: Vec<f64> = xs.iter().map(|x| -x).collect();
        xs.extend(neg);
        xs.extend([f64::MAX, f64::MIN, -0.0]);
        xs
    }

    /// tanh within 3 ulp of libm's (itself within an ulp of the truth) everywhere, with
    /// and without FMA; the derivative within 1.5e-15 relative of 1 / cosh^2 (libm's cosh,
    /// accurate where 1 - tanh^2 cancels) up to the clamp (|x| = 354), and below 1e-306
    /// beyond it.
    #[test]
    fn accurate_tanh_matches_libm_over_all_of_f64() {
        let (mut worst_t, mut worst_d) = (0u64, 0.0f64);
        for x in tanh_grid() {
            for (t, d) in [tanh_accurate::<false>(x), tanh_accurate::<true>(x)] {
                let want = x.tanh();
                worst_t = worst_t.max(ulps(t, want));
                assert_eq!(t.to_bits() == 0, want.to_bits() == 0, "tanh({x:e}) = {t:e}");
                let sech = 1.0 / x.cosh();
                let dw = sech * sech;
                if x.abs() < 354.0 {
                    worst_d = worst_d.max((d - dw).abs() / dw);
                } else {
                    assert!((0.0..1e-306).contains(&d), "tanh'({x:e}) = {d:e}");
                }
            }
        }
        assert!(worst_t <= 3, "tanh: {worst_t} ulp");
        assert!(worst_d < 1.5e-15, "tanh': relative error {worst_d:e}");
    }

    /// The special values: -0.0 keeps its sign, +-inf go to +-1 with derivative 0, NaN stays
    /// NaN (in both outputs), in the slice form too.
    #[test]
    fn accurate_tanh_special_values() {
        for fma in [false, true] {
            let f = |x: f64| {
                if fma {
                    tanh_accurate::<true>(x)
                } else {
                    tanh_accurate::<false>(x)
                }
            };
            let (t, d) = f(-0.0);
            assert!(t == 0.0 && t.is_sign_negative() && d == 1.0, "{t} {d}");
            let (t, d) = f(0.0);
            assert!(t == 0.0 && t.is_sign_positive() && d == 1.0, "{t} {d}");
            assert_eq!(f(f64::INFINITY).0, 1.0);
            assert_eq!(f(f64::NEG_INFINITY).0, -1.0);
            assert!(f(f64::INFINITY).1 < 1e-306 && f(f64::NEG_INFINITY).1 < 1e-306);
            for nan in [f64::NAN, -f64::NAN] {
                let (t, d) = f(nan);
                assert!(t.is_nan() && d.is_nan(), "tanh(NaN) = ({t}, {d})");
            }
            assert!(ulps(f(1.0).0, 1f64.tanh()) <= 3);
        }
        let mut x = vec![-0.0, f64::INFINITY, f64::NAN, 0.5, f64::NEG_INFINITY];
        let mut d = vec![0.0; 5];
        tanh_slice::<false>(&mut x, &mut d);
        assert!(x[0] == 0.0 && x[0].is_sign_negative());
        assert_eq!((x[1], x[4]), (1.0, -1.0));
        assert!(x[2].is_nan() && d[2].is_nan());
        assert!(ulps(x[3], 0.5f64.tanh()) <= 3);
    }

    /// expm1 and exp over y <= 0 within 2 ulp of libm's.
    #[test]
    fn expm1_and_exp_match_libm() {
        let mut worst = 0u64;
        for x in tanh_grid().into_iter().filter(|x| *x >= 0.0) {
            let y = -2.0 * x;
            for (em, e) in [
                expm1_exp_nonpositive::<false>(y),
                expm1_exp_nonpositive::<true>(y),
            ] {
                if y >= -700.0 {
                    worst = worst.max(ulps(em, y.exp_m1())).max(ulps(e, y.exp()));
                } else {
                    assert_eq!(em, -1.0);
                }
            }
        }
        assert!(worst <= 2, "{worst} ulp");
    }

    /// The single-precision series (the f32 training kernels') against libm: relative
    /// errors below 3e-8, under f32's resolution of 6e-8, over the same grid.
    #[test]
    fn single_precision_series_are_below_f32_resolution() {
        let (mut tanh_worst, mut sp_worst, mut s_worst): (f64, f64, f64) = (0.0, 0.0, 0.0);
        for i in -200_000..200_000 {
            let x = (i as f64 * 1e-5).powi(3) * 5.0;
            for fma in [false, true] {
                let (t, d) = if fma {
                    tanh_and_derivative::<true, true>(x)
                } else {
                    tanh_and_derivative::<false, true>(x)
                };
                let want = x.tanh();
                if want != 0.0 {
                    tanh_worst = tanh_worst.max(((t - want) / want).abs());
                }
                assert!((d - (1.0 - want * want)).abs() < 3e-8, "tanh' at {x}");
                for beta in [1.0, 2.5] {
                    let (sp, s) = if fma {
                        softplus_and_sigmoid::<true, true>(beta, x)
                    } else {
                        softplus_and_sigmoid::<false, true>(beta, x)
                    };
                    let bx: f64 = beta * x;
                    let sp_want = (bx.max(0.0) + (-bx.abs()).exp().ln_1p()) / beta;
                    let s_want = 1.0 / (1.0 + (-bx).exp());
                    sp_worst = sp_worst.max((sp - sp_want).abs() / sp_want.max(1e-300));
                    s_worst = s_worst.max((s - s_want).abs() / s_want.max(1e-300));
                }
            }
        }
        assert!(tanh_worst < 3e-8, "tanh relative error {tanh_worst}");
        assert!(sp_worst < 3e-8, "softplus relative error {sp_worst}");
        assert!(s_worst < 3e-8, "sigmoid relative error {s_worst}");
        // The cut is real: the single series are not the double ones.
        assert_ne!(
            exp_nonpositive::<false, true>(-0.3),
            exp_nonpositive::<false, false>(-0.3)
        );
    }

    #[test]
    fn softplus_slice_matches_scalar_formula() {
        let xs: Vec<f64> = (-400..400).map(|i| i as f64 * 0.11).collect();
        for beta in [1.0, 2.5] {
            let mut x = xs.clone();
            let mut d = vec![0.0; x.len()];
            softplus_slice::<false>(beta, &mut x, &mut d);
            for (i, &a) in xs.iter().enumerate() {
                let bx: f64 = beta * a;
                let sp = (bx.max(0.0) + (-bx.abs()).exp().ln_1p()) / beta;
                let sg = 1.0 / (1.0 + (-bx).exp());
                assert!(
                    (x[i] - sp).abs() <= 1e-15 * sp.abs().max(1e-300),
                    "{a}: {} vs {sp}",
                    x[i]
                );
                assert!(
                    (d[i] - sg).abs() <= 1e-15 * sg.max(1e-300),
                    "{a}: {} vs {sg}",
                    d[i]
                );
            }
        }
    }
}
