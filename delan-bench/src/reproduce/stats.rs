//! Order statistics, rank correlation and the paired seed bootstrap for the experiments'
//! summaries and claims.
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The p-quantile (0..=1) of `values` by linear interpolation between order statistics
/// (NumPy's default). NaN for an empty slice; +inf values (diverged runs) sort last.
pub fn quantile(values: &[f64], p: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let h = p.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (i, f) = (h.floor() as usize, h - h.floor());
    // Between equal values (two infinities: diverged runs) the quantile is that value, not
    // inf - inf = NaN.
    if i + 1 < v.len() && f > 0.0 && v[i + 1] != v[i] {
        v[i] + f * (v[i + 1] - v[i])
    } else {
        v[i]
    }
}

/// The 0.5-quantile.
pub fn median(values: &[f64]) -> f64 {
    quantile(values, 0.5)
}

/// (x, median, 5th percentile, 95th percentile) of `values`: one point of a curve with a
/// 5-95 % band over runs.
pub fn band_point(x: f64, values: &[f64]) -> (f64, f64, f64, f64) {
    (
        x,
        median(values),
        quantile(values, 0.05),
        quantile(values, 0.95),
    )
}

/// One value per seed 0..seeds, in seed order, for [`paired_bootstrap`] to pair rows by
/// seed: `value(seed)`, NaN for a seed without one (a missing run).
pub fn by_seed(seeds: usize, value: impl Fn(u64) -> Option<f64>) -> Vec<f64> {
    (0..seeds as u64)
        .map(|seed| value(seed).unwrap_or(f64::NAN))
        .collect()
}

/// The median of `values` at the seed indices `pick` (a bootstrap resample).
pub fn median_at(values: &[f64], pick: &[usize]) -> f64 {
    median(&pick.iter().map(|&i| values[i]).collect::<Vec<_>>())
}

/// The mean of `values` at the seed indices `pick`.
pub fn mean_at(values: &[f64], pick: &[usize]) -> f64 {
    mean(&pick.iter().map(|&i| values[i]).collect::<Vec<_>>())
}

/// The trend of `y` over `x` as a factor: the least-squares line of ln y on ln x, read as
/// y(max x) / y(min x) = exp(slope (ln x_max - ln x_min)). Every point counts, so one
/// noisy end cannot decide a trend; with two points it is their ratio. NaN when a value is
/// not positive and finite or the x are fewer than two distinct values.
pub fn fitted_growth(x: &[f64], y: &[f64]) -> f64 {
    let ok = |v: &f64| v.is_finite() && *v > 0.0;
    if x.len() != y.len() || !x.iter().all(ok) || !y.iter().all(ok) {
        return f64::NAN;
    }
    let lx: Vec<f64> = x.iter().map(|v| v.ln()).collect();
    let ly: Vec<f64> = y.iter().map(|v| v.ln()).collect();
    let (mx, my) = (mean(&lx), mean(&ly));
    let sxx: f64 = lx.iter().map(|a| (a - mx) * (a - mx)).sum();
    if sxx.is_nan() || sxx <= 0.0 {
        return f64::NAN;
    }
    let sxy: f64 = lx.iter().zip(&ly).map(|(a, b)| (a - mx) * (b - my)).sum();
    let span = lx.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        - lx.iter().cloned().fold(f64::INFINITY, f64::min);
    (sxy / sxx * span).exp()
}

/// The arithmetic mean (NaN for an empty slice).
pub fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.iter().sum::<f64>() / values.len() as f64
}

/// Fractional ranks (ties get their mean rank), 1-based.
fn ranks(x: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..x.len()).collect();
    idx.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && x[idx[j + 1]] == x[idx[i]] {
            j += 1;
        }
        let rank = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = rank;
        }
        i = j + 1;
    }
    r
}

/// Pearson correlation of two equally long samples (NaN if either is constant).
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let (mx, my) = (mean(x), mean(y));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    sxy / (sxx * syy).sqrt()
}

/// Spearman's rank correlation rho = Pearson correlation of the ranks.
pub fn spearman(x: &[f64], y: &[f64]) -> f64 {
    pearson(&ranks(x), &ranks(y))
}

/// Three significant digits, plain or in exponent form: `sig(0.01234)` is `0.0123`,
/// `sig(3.2e-5)` is `3.20e-5`.
pub fn sig(x: f64) -> String {
    let a = x.abs();
    if !x.is_finite() {
        format!("{x}")
    } else if a == 0.0 {
        "0".into()
    } else if (1e-3..1e5).contains(&a) {
        let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
        format!("{x:.decimals$}")
    } else {
        format!("{x:.2e}")
    }
}

/// Resamples of [`paired_bootstrap`]: enough that the 2.5 % and 97.5 % quantiles move by
/// well under the width of the interval between runs (50 resamples in each tail).
pub const RESAMPLES: usize = 2000;

/// Coverage of the claims' intervals.
pub const LEVEL: f64 = 0.95;

/// A statistic's point value and its percentile bootstrap interval over seeds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The statistic on every seed.
    #[serde(with = "extended")]
    pub estimate: f64,
    /// The (1 - level) / 2 and (1 + level) / 2 quantiles of the statistic over resamples.
    /// Infinite where a run diverged (a ratio over an infinite error) or where the statistic
    /// is too often undefined; JSON has no infinity, so these are written "inf", "-inf" and
    /// "nan" (serde_json would write null, which reads back as nothing).
    #[serde(with = "extended")]
    pub low: f64,
    #[serde(with = "extended")]
    pub high: f64,
    pub level: f64,
    /// Seeds resampled (each resample draws this many, with replacement).
    pub seeds: usize,
    pub resamples: usize,
}

/// f64 in JSON with its non-finite values as the strings "inf", "-inf" and "nan".
mod extended {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
        if x.is_finite() {
            s.serialize_f64(*x)
        } else if x.is_nan() {
            s.serialize_str("nan")
        } else if *x > 0.0 {
            s.serialize_str("inf")
        } else {
            s.serialize_str("-inf")
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Written {
        Number(f64),
        Text(String),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        match Written::deserialize(d)? {
            Written::Number(x) => Ok(x),
            Written::Text(t) => match t.as_str() {
                "inf" => Ok(f64::INFINITY),
                "-inf" => Ok(f64::NEG_INFINITY),
                "nan" => Ok(f64::NAN),
                other => Err(serde::de::Error::custom(format!(
                    "'{other}' is not a number (nor inf, -inf, nan)"
                ))),
            },
        }
    }
}

/// The paired seed bootstrap of `statistic`: draws `seeds` seed indices with replacement
/// (the same indices for every row the statistic compares, so rows trained on the same
/// seed stay paired), evaluates `statistic` on them, and takes the percentile interval
/// [q((1 - level)/2), q((1 + level)/2)] over [`RESAMPLES`] draws. Resamples whose statistic
/// is undefined (NaN) are dropped while they are fewer than one tail's share; more, and the
/// interval is (-inf, inf), so an often undefined statistic cannot decide a claim. With one
/// seed there is nothing to resample: the interval is the point.
pub fn paired_bootstrap(seeds: usize, statistic: impl Fn(&[usize]) -> f64) -> Interval {
    let all: Vec<usize> = (0..seeds).collect();
    let estimate = statistic(&all);
    if seeds <= 1 {
        return Interval {
            estimate,
            low: estimate,
            high: estimate,
            level: LEVEL,
            seeds,
            resamples: 0,
        };
    }
    // Fixed: the interval of a result is a property of its runs, not of a draw.
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_b007);
    let mut pick = vec![0; seeds];
    let mut values: Vec<f64> = (0..RESAMPLES)
        .map(|_| {
            for p in pick.iter_mut() {
                *p = rng.gen_range(0..seeds);
            }
            statistic(&pick)
        })
        .collect();
    let undefined = values.iter().filter(|v| v.is_nan()).count();
    let tail = (1.0 - LEVEL) / 2.0;
    let (low, high) = if undefined as f64 > tail * RESAMPLES as f64 {
        (f64::NEG_INFINITY, f64::INFINITY)
    } else {
        values.retain(|v| !v.is_nan());
        (quantile(&values, tail), quantile(&values, 1.0 - tail))
    };
    Interval {
        estimate,
        low,
        high,
        level: LEVEL,
        seeds,
        resamples: RESAMPLES,
    }
}

/// What a claim's statistic must do to hold: stay below or above a threshold.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Criterion {
    /// Holds when the statistic is below the threshold.
    Below(f64),
    /// Holds when the statistic is above the threshold.
    Above(f64),
    /// Holds when the statistic is at most the threshold (a tie holds).
    AtMost(f64),
    /// Holds when the statistic is at least the threshold (a tie holds).
    AtLeast(f64),
}

impl Criterion {
    /// Whether `x` meets the criterion.
    pub fn met(self, x: f64) -> bool {
        match self {
            Self::Below(t) => x < t,
            Self::Above(t) => x > t,
            Self::AtMost(t) => x <= t,
            Self::AtLeast(t) => x >= t,
        }
    }
}

impl std::fmt::Display for Criterion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Below(t) => write!(f, "< {}", sig(*t)),
            Self::Above(t) => write!(f, "> {}", sig(*t)),
            Self::AtMost(t) => write!(f, "<= {}", sig(*t)),
            Self::AtLeast(t) => write!(f, ">= {}", sig(*t)),
        }
    }
}

/// Three-way reading of an interval against a criterion: `Some(true)` when the whole
/// interval meets it, `Some(false)` when no point of it does, `None` when it straddles the
/// threshold (the seeds cannot tell). An interval starting at the threshold of `Below`
/// has no point below it: not met.
pub fn decide(interval: &Interval, criterion: Criterion) -> Option<bool> {
    // A criterion is a half-line, so the ends decide: both in, all in; both out, all out.
    match (criterion.met(interval.low), criterion.met(interval.high)) {
        (true, true) => Some(true),
        (false, false) => Some(false),
        _ => None,
    }
}

#[cfg(test)]
mod tests {

    /// A diverged run's infinite interval ends survive the claims file (they were null,
    /// which the report could not read back).
    #[test]
    fn infinite_interval_ends_round_trip_through_json() {
        let i = Interval {
            estimate: 0.5,
            low: f64::NEG_INFINITY,
            high: f64::INFINITY,
            level: LEVEL,
            seeds: 3,
            resamples: RESAMPLES,
        };
        let text = serde_json::to_string(&i).unwrap();
        assert!(
            text.contains("\"low\":\"-inf\"") && text.contains("\"high\":\"inf\""),
            "{text}"
        );
        assert_eq!(serde_json::from_str::<Interval>(&text).unwrap(), i);
        let nan = Interval {
            estimate: f64::NAN,
            ..i
        };
        let back: Interval = serde_json::from_str(&serde_json::to_string(&nan).unwrap()).unwrap();
        assert!(back.estimate.is_nan());
        assert!(serde_json::from_str::<Interval>(&text.replace("\"inf\"", "\"big\"")).is_err());
    }

    use super::*;

    #[test]
    fn quantiles_match_numpy() {
        // numpy.quantile([3, 1, 4, 1, 5], [0, .25, .5, .9, 1]) = 1, 1, 3, 4.6, 5
        let v = [3.0, 1.0, 4.0, 1.0, 5.0];
        let got: Vec<f64> = [0.0, 0.25, 0.5, 0.9, 1.0]
            .iter()
            .map(|&p| quantile(&v, p))
            .collect();
        for (g, w) in got.iter().zip([1.0, 1.0, 3.0, 4.6, 5.0]) {
            assert!((g - w).abs() < 1e-12, "{got:?}");
        }
        assert!(quantile(&[], 0.5).is_nan());
        // Diverged runs (+inf) rank last; the median of three of them is inf, not NaN.
        let inf = f64::INFINITY;
        assert_eq!(median(&[inf, inf, inf]), inf);
        assert_eq!(median(&[1.0, inf, 2.0]), 2.0);
        assert_eq!(median(&[1.0, inf]), inf);
    }

    #[test]
    fn three_significant_digits() {
        assert_eq!(sig(0.012345), "0.0123");
        assert_eq!(sig(316.1), "316");
        assert_eq!(sig(1.2345), "1.23");
        assert_eq!(sig(3.2e-5), "3.20e-5");
        assert_eq!(sig(0.0), "0");
    }

    #[test]
    fn spearman_is_rank_based() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        let y: Vec<f64> = x.iter().map(|v: &f64| v.exp()).collect();
        assert!((spearman(&x, &y) - 1.0).abs() < 1e-12);
        let rev: Vec<f64> = y.iter().rev().copied().collect();
        assert!((spearman(&x, &rev) + 1.0).abs() < 1e-12);
        // scipy.stats.spearmanr([1, 2, 2, 3], [1, 3, 2, 4]).statistic = 0.9486832980505138
        let r = spearman(&[1.0, 2.0, 2.0, 3.0], &[1.0, 3.0, 2.0, 4.0]);
        assert!((r - 0.9486832980505138).abs() < 1e-12, "{r}");
    }
    #[test]
    fn bootstrap_of_a_constant_is_a_point_and_of_spread_seeds_is_wide() {
        let same = paired_bootstrap(5, |_| 2.0);
        assert_eq!((same.low, same.estimate, same.high), (2.0, 2.0, 2.0));
        // The mean of 0, 1, ..., 9: the estimate is 4.5 and the 95 % interval of a mean of
        // ten draws from a uniform of variance 8.25 is about 4.5 +- 1.96 * 0.91.
        let v: Vec<f64> = (0..10).map(f64::from).collect();
        let iv = paired_bootstrap(10, |pick| {
            mean(&pick.iter().map(|&i| v[i]).collect::<Vec<_>>())
        });
        assert_eq!(iv.estimate, 4.5);
        assert!(
            (2.6..3.2).contains(&iv.low) && (5.8..6.4).contains(&iv.high),
            "{iv:?}"
        );
        let one = paired_bootstrap(1, |_| 7.0);
        assert_eq!((one.low, one.high, one.resamples), (7.0, 7.0, 0));
    }

    #[test]
    fn by_seed_keeps_seed_order_and_marks_a_missing_run() {
        let v = by_seed(3, |s| (s != 1).then_some(10.0 * s as f64));
        assert_eq!((v[0], v[2]), (0.0, 20.0));
        assert!(v[1].is_nan());
    }

    #[test]
    fn pairing_cancels_what_the_seeds_share() {
        // Two rows whose seeds differ wildly but whose ratio is 2 on every seed: paired,
        // the ratio's interval is the point 2; unpaired it would be wide.
        let a: Vec<f64> = [1.0, 10.0, 100.0, 1000.0].to_vec();
        let b: Vec<f64> = a.iter().map(|x| 2.0 * x).collect();
        let iv = paired_bootstrap(4, |pick| {
            let m = |v: &[f64]| median(&pick.iter().map(|&i| v[i]).collect::<Vec<_>>());
            m(&b) / m(&a)
        });
        assert!(
            (iv.low - 2.0).abs() < 1e-12 && (iv.high - 2.0).abs() < 1e-12,
            "{iv:?}"
        );
    }

    #[test]
    fn an_often_undefined_statistic_gets_an_unbounded_interval() {
        let iv = paired_bootstrap(3, |pick| if pick.contains(&0) { f64::NAN } else { 1.0 });
        assert_eq!((iv.low, iv.high), (f64::NEG_INFINITY, f64::INFINITY));
    }

    #[test]
    fn fitted_growth_is_the_line_through_every_point() {
        // Two points: their ratio.
        assert!((fitted_growth(&[1.0, 3.0], &[2.0, 18.0]) - 9.0).abs() < 1e-12);
        // y = 5 x^2 exactly: the factor from x = 1 to x = 12 is 144, whatever lies between.
        let x = [1.0, 3.0, 6.0, 12.0];
        let y: Vec<f64> = x.iter().map(|v| 5.0 * v * v).collect();
        assert!((fitted_growth(&x, &y) - 144.0).abs() < 1e-9);
        // One noisy end point moves the fit less than it moves the endpoint ratio.
        let mut noisy = y.clone();
        noisy[3] *= 4.0;
        let g = fitted_growth(&x, &noisy);
        assert!(g > 144.0 && g < 4.0 * 144.0, "{g}");
        assert!(fitted_growth(&[1.0, 1.0], &[1.0, 2.0]).is_nan());
        assert!(fitted_growth(&[1.0, 2.0], &[1.0, -2.0]).is_nan());
    }

    #[test]
    fn decide_reads_three_ways() {
        let iv = |low, high| Interval {
            estimate: (low + high) / 2.0,
            low,
            high,
            level: LEVEL,
            seeds: 3,
            resamples: RESAMPLES,
        };
        assert_eq!(decide(&iv(0.5, 0.9), Criterion::Below(1.0)), Some(true));
        assert_eq!(decide(&iv(1.5, 3.0), Criterion::Below(1.0)), Some(false));
        assert_eq!(decide(&iv(0.5, 3.0), Criterion::Below(1.0)), None);
        assert_eq!(decide(&iv(1.0, 3.0), Criterion::Below(1.0)), Some(false));
        assert_eq!(decide(&iv(1.5, 3.0), Criterion::Above(1.0)), Some(true));
        assert_eq!(decide(&iv(0.1, 0.9), Criterion::Above(1.0)), Some(false));
        assert_eq!(
            decide(&iv(f64::NEG_INFINITY, f64::INFINITY), Criterion::Above(1.0)),
            None
        );
    }
}
