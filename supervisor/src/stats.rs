//! Order statistics the reports quote.

/// The median of `xs` (the mean of the middle two for an even count); NaN when empty.
pub fn median(xs: &[f64]) -> f64 {
    let mut v: Vec<f64> = xs.to_vec();
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
    }
}

/// The mean of `xs`; NaN when empty. Over rounds of equal length it is the rate of all their
/// cycles pooled, which, unlike the median, counts a round's few misses however they fall.
pub fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

#[cfg(test)]
mod tests {
    #[test]
    fn mean_of_some_and_empty() {
        assert_eq!(super::mean(&[0.0, 3.0, 0.0, 1.0]), 1.0);
        assert!(super::mean(&[]).is_nan());
    }

    #[test]
    fn median_of_odd_even_and_empty() {
        assert_eq!(super::median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(super::median(&[4.0, 1.0, 3.0, 2.0]), 2.5);
        assert!(super::median(&[]).is_nan());
    }
}
