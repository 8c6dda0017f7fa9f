//! Descriptive statistics on `&[f64]`, the few the Monte Carlo report needs.
//!
//! Inputs are assumed NaN-free (the callers filter failed trials out first);
//! a NaN in the input gives an unspecified but non-panicking result.
//! Every function returns `None` for an empty slice (and [`std_dev`] and
//! [`pearson`] also where the statistic is undefined), so an empty group of
//! trials can never pass for a zero error.

/// Arithmetic mean; `None` for an empty slice.
///
/// # Examples
/// ```
/// use quadmark_tools::stats::mean;
/// assert_eq!(mean(&[1.0, 2.0, 6.0]), Some(3.0));
/// assert_eq!(mean(&[]), None);
/// ```
pub fn mean(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        None
    } else {
        Some(v.iter().sum::<f64>() / v.len() as f64)
    }
}

/// Sample standard deviation (divisor `n - 1`); `None` for fewer than 2 values.
pub fn std_dev(v: &[f64]) -> Option<f64> {
    if v.len() < 2 {
        return None;
    }
    let m = mean(v)?;
    let ss: f64 = v.iter().map(|x| (x - m).powi(2)).sum();
    Some((ss / (v.len() - 1) as f64).sqrt())
}

/// Root mean square; `None` for an empty slice.
pub fn rms(v: &[f64]) -> Option<f64> {
    mean(&v.iter().map(|x| x * x).collect::<Vec<_>>()).map(f64::sqrt)
}

/// Largest value; `None` for an empty slice.
pub fn max(v: &[f64]) -> Option<f64> {
    v.iter().copied().reduce(f64::max)
}

/// Smallest value; `None` for an empty slice.
pub fn min(v: &[f64]) -> Option<f64> {
    v.iter().copied().reduce(f64::min)
}

/// The values sorted ascending (total order, so NaN cannot panic the sort).
pub fn sorted(v: &[f64]) -> Vec<f64> {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s
}

/// The `p`-th percentile, `p` in `[0, 100]` (clamped), by linear interpolation
/// between the closest ranks (numpy's default, R type 7): the value at
/// fractional rank `(n - 1) p / 100` of the sorted data. `None` for an empty slice.
///
/// # Examples
/// ```
/// use quadmark_tools::stats::percentile;
/// assert_eq!(percentile(&[4.0, 1.0, 3.0, 2.0], 50.0), Some(2.5));
/// let p95 = percentile(&[1.0, 2.0, 3.0, 4.0, 5.0], 95.0).unwrap();
/// assert!((p95 - 4.8).abs() < 1e-12);
/// ```
pub fn percentile(v: &[f64], p: f64) -> Option<f64> {
    percentile_sorted(&sorted(v), p)
}

/// [`percentile`] of data already sorted ascending (no copy, no sort).
pub fn percentile_sorted(s: &[f64], p: f64) -> Option<f64> {
    if s.is_empty() {
        return None;
    }
    let rank = (s.len() - 1) as f64 * p.clamp(0.0, 100.0) / 100.0;
    let lo = rank.floor() as usize;
    let hi = (lo + 1).min(s.len() - 1);
    let t = rank - lo as f64;
    Some(s[lo] + t * (s[hi] - s[lo]))
}

/// Median (the 50th [`percentile`]: the mean of the middle two for even length).
pub fn median(v: &[f64]) -> Option<f64> {
    percentile(v, 50.0)
}

/// Pearson correlation coefficient of paired samples.
///
/// `None` when the slices differ in length, hold fewer than 2 pairs, or
/// either has zero variance (the coefficient is undefined there).
///
/// # Examples
/// ```
/// use quadmark_tools::stats::pearson;
/// let r = pearson(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.5]).unwrap();
/// assert!(r > 0.99);
/// assert_eq!(pearson(&[1.0, 1.0], &[1.0, 2.0]), None);
/// ```
pub fn pearson(a: &[f64], b: &[f64]) -> Option<f64> {
    if a.len() != b.len() || a.len() < 2 {
        return None;
    }
    let (ma, mb) = (mean(a)?, mean(b)?);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        let (dx, dy) = (x - ma, y - mb);
        sab += dx * dy;
        saa += dx * dx;
        sbb += dy * dy;
    }
    if saa <= 0.0 || sbb <= 0.0 {
        return None;
    }
    Some((sab / (saa * sbb).sqrt()).clamp(-1.0, 1.0))
}

/// Share of the values for which `pred` holds; `None` for an empty slice.
pub fn fraction(v: &[f64], pred: impl Fn(f64) -> bool) -> Option<f64> {
    if v.is_empty() {
        None
    } else {
        Some(v.iter().filter(|&&x| pred(x)).count() as f64 / v.len() as f64)
    }
}

/// The usual one-line summary of a sample.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Summary {
    /// Number of values.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// 95th percentile.
    pub p95: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest value.
    pub max: f64,
}

impl Summary {
    /// Summarise `v`; `None` for an empty slice.
    pub fn of(v: &[f64]) -> Option<Summary> {
        let s = sorted(v);
        Some(Summary {
            n: s.len(),
            mean: mean(&s)?,
            median: percentile_sorted(&s, 50.0)?,
            p95: percentile_sorted(&s, 95.0)?,
            p99: percentile_sorted(&s, 99.0)?,
            max: *s.last()?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-12)
    }

    #[test]
    fn empty_slices_give_none() {
        assert_eq!(mean(&[]), None);
        assert_eq!(median(&[]), None);
        assert_eq!(percentile(&[], 95.0), None);
        assert_eq!(std_dev(&[]), None);
        assert_eq!(rms(&[]), None);
        assert_eq!(max(&[]), None);
        assert_eq!(min(&[]), None);
        assert_eq!(pearson(&[], &[]), None);
        assert_eq!(fraction(&[], |_| true), None);
        assert_eq!(Summary::of(&[]), None);
    }

    #[test]
    fn single_value() {
        assert_eq!(mean(&[7.5]), Some(7.5));
        assert_eq!(median(&[7.5]), Some(7.5));
        assert_eq!(percentile(&[7.5], 0.0), Some(7.5));
        assert_eq!(percentile(&[7.5], 99.0), Some(7.5));
        assert_eq!(percentile(&[7.5], 100.0), Some(7.5));
        assert_eq!(std_dev(&[7.5]), None);
        assert_eq!(pearson(&[1.0], &[2.0]), None);
        let s = Summary::of(&[7.5]).unwrap();
        assert_eq!(
            (s.n, s.mean, s.median, s.p95, s.p99, s.max),
            (1, 7.5, 7.5, 7.5, 7.5, 7.5)
        );
    }

    #[test]
    fn mean_median_odd_and_even() {
        assert!(close(mean(&[1.0, 2.0, 3.0, 10.0]), 4.0));
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[10.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&[-1.0, -1.0]), Some(-1.0));
    }

    #[test]
    fn percentiles_interpolate_linearly() {
        // numpy.percentile([1..=10], 95) = 9.55, 99 -> 9.91, 0 -> 1, 100 -> 10.
        let v: Vec<f64> = (1..=10).rev().map(f64::from).collect();
        assert!(close(percentile(&v, 95.0), 9.55));
        assert!(close(percentile(&v, 99.0), 9.91));
        assert!(close(percentile(&v, 0.0), 1.0));
        assert!(close(percentile(&v, 100.0), 10.0));
        assert!(close(percentile(&v, 25.0), 3.25));
        // Out-of-range p is clamped, not a panic.
        assert!(close(percentile(&v, 250.0), 10.0));
        assert!(close(percentile(&v, -5.0), 1.0));
        let s = Summary::of(&v).unwrap();
        assert!((s.p95 - 9.55).abs() < 1e-12 && (s.p99 - 9.91).abs() < 1e-12);
        assert_eq!((s.n, s.max, s.median), (10, 10.0, 5.5));
    }

    #[test]
    fn spread() {
        // Sample std of 2,4,4,4,5,5,7,9: population 2, sample sqrt(32/7).
        let v = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0];
        assert!(close(std_dev(&v), (32.0f64 / 7.0).sqrt()));
        assert!(close(rms(&[3.0, 4.0]), 12.5f64.sqrt()));
        assert_eq!(max(&v), Some(9.0));
        assert_eq!(min(&v), Some(2.0));
        assert_eq!(std_dev(&[5.0, 5.0, 5.0]), Some(0.0));
    }

    #[test]
    fn pearson_known_values() {
        assert!(close(pearson(&[1.0, 2.0, 3.0], &[1.0, 2.0, 3.0]), 1.0));
        assert!(close(pearson(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]), -1.0));
        // Invariant to affine maps of either variable.
        assert!(close(
            pearson(&[1.0, 2.0, 3.0, 4.0], &[-5.0, -3.0, -1.0, 1.0]),
            1.0
        ));
        // x = 1..5, y = 2,1,4,3,5: r = 0.8 exactly.
        assert!(close(
            pearson(&[1.0, 2.0, 3.0, 4.0, 5.0], &[2.0, 1.0, 4.0, 3.0, 5.0]),
            0.8
        ));
        // Uncorrelated: symmetric pattern.
        assert!(close(pearson(&[-1.0, 0.0, 1.0], &[1.0, 0.0, 1.0]), 0.0));
        // Undefined cases.
        assert_eq!(pearson(&[1.0, 2.0], &[1.0]), None);
        assert_eq!(pearson(&[2.0, 2.0, 2.0], &[1.0, 2.0, 3.0]), None);
    }

    #[test]
    fn fractions() {
        assert_eq!(
            fraction(&[0.5, -0.5, 2.0, -3.0], |z| z.abs() < 1.0),
            Some(0.5)
        );
        assert_eq!(fraction(&[1.0], |z| z > 5.0), Some(0.0));
    }
}
