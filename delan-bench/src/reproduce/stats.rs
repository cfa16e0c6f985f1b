//! Order statistics and rank correlation for the experiments' summaries.

/// The p-quantile (0..=1) of `values` by linear interpolation between order statistics
/// (NumPy's default). NaN for an empty slice.
pub fn quantile(values: &[f64], p: f64) -> f64 {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| !x.is_nan()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let h = p.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (i, f) = (h.floor() as usize, h - h.floor());
    if i + 1 < v.len() {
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

#[cfg(test)]
mod tests {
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
}
