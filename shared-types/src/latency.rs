//! Latency histograms as every process records them: HdrHistogram in nanoseconds, summarised
//! as the percentiles of summary.json and written in HdrHistogram's own `.hgrm` text format.

use hdrhistogram::serialization::{Deserializer, Serializer, V2Serializer};
use hdrhistogram::Histogram;
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// Longest latency a histogram holds without saturating (ns): 60 s.
pub const MAX_TRACKABLE_NS: u64 = 60_000_000_000;

/// A histogram of nanoseconds, 1 ns to 60 s at three significant digits, allocated once up
/// front so that recording on a control loop never allocates.
pub fn new_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, MAX_TRACKABLE_NS, 3).expect("constant bounds are valid")
}

/// Percentiles of one latency (ns), the `latency_ns.*` objects of summary.json.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LatencySummary {
    /// Recorded values.
    pub count: u64,
    /// Median (ns).
    pub p50: u64,
    /// 90th percentile (ns).
    pub p90: u64,
    /// 99th percentile (ns).
    pub p99: u64,
    /// 99.9th percentile (ns).
    pub p99_9: u64,
    /// 99.99th percentile (ns).
    pub p99_99: u64,
    /// Largest value (ns).
    pub max: u64,
}

impl LatencySummary {
    /// The percentiles of `h` (all zero when empty).
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Self::default();
        }
        Self {
            count: h.len(),
            p50: h.value_at_quantile(0.50),
            p90: h.value_at_quantile(0.90),
            p99: h.value_at_quantile(0.99),
            p99_9: h.value_at_quantile(0.999),
            p99_99: h.value_at_quantile(0.9999),
            max: h.max(),
        }
    }
}

/// One step of a histogram's percentile distribution, as HdrHistogram's Java
/// `outputPercentileDistribution` lists it with 5 ticks per half distance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PercentileStep {
    /// The highest value equivalent to the step's (ns).
    pub value_ns: u64,
    /// The quantile reached, 0..=1.
    pub quantile: f64,
    /// Values recorded up to here.
    pub total: u64,
}

/// The percentile distribution of `h` (empty for an empty histogram), what both the `.hgrm`
/// text and the latency plot show.
pub fn percentile_steps(h: &Histogram<u64>) -> Vec<PercentileStep> {
    if h.is_empty() {
        return Vec::new();
    }
    let mut total = 0u64;
    h.iter_quantiles(5)
        .map(|v| {
            total += v.count_since_last_iteration();
            PercentileStep {
                value_ns: h.highest_equivalent(v.value_iterated_to()),
                quantile: v.quantile_iterated_to(),
                total,
            }
        })
        .collect()
}

/// HdrHistogram's percentile distribution text (`.hgrm`), values in microseconds, as its
/// Java `outputPercentileDistribution(out, 5, 1000.0)` writes it, so its plotter reads it.
pub fn to_hgrm(h: &Histogram<u64>) -> String {
    let scale = 1000.0;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:>12} {:>14} {:>10} {:>14}\n",
        "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
    );
    for step in percentile_steps(h) {
        let (q, total) = (step.quantile, step.total);
        let value = step.value_ns as f64 / scale;
        if q < 1.0 {
            let _ = writeln!(
                out,
                "{value:12.3} {q:2.12} {total:10} {:14.2}",
                1.0 / (1.0 - q)
            );
        } else {
            let _ = writeln!(out, "{value:12.3} {q:2.12} {total:10}");
        }
    }
    let (mean, sd, max) = if h.is_empty() {
        (0.0, 0.0, 0.0)
    } else {
        (h.mean() / scale, h.stdev() / scale, h.max() as f64 / scale)
    };
    let _ = writeln!(out, "#[Mean    = {mean:12.3}, StdDeviation   = {sd:12.3}]");
    let _ = writeln!(
        out,
        "#[Max     = {max:12.3}, Total count    = {:12}]",
        h.len()
    );
    let _ = writeln!(
        out,
        "#[Buckets = {:12}, SubBuckets     = {:12}]",
        h.buckets(),
        h.distinct_values()
    );
    out
}

/// A histogram in HdrHistogram's V2 binary format, so another process can merge it.
pub fn serialize(h: &Histogram<u64>) -> Vec<u8> {
    let mut buf = Vec::new();
    // Writing into a Vec cannot fail for I/O reasons; an encoding failure leaves it empty,
    // which deserialize reports.
    let _ = V2Serializer::new().serialize(h, &mut buf);
    buf
}

/// Why bytes are not a serialized histogram.
pub type HistogramError = hdrhistogram::serialization::DeserializeError;

/// The inverse of [`serialize`].
pub fn deserialize(bytes: &[u8]) -> Result<Histogram<u64>, HistogramError> {
    Deserializer::new().deserialize(&mut &bytes[..])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_hgrm_and_round_trip() {
        let mut h = new_histogram();
        for v in 1..=10_000u64 {
            h.saturating_record(v * 1000);
        }
        let s = LatencySummary::of(&h);
        assert_eq!(s.count, 10_000);
        assert!((s.p50 as f64 - 5_000_000.0).abs() < 5_000.0, "{s:?}");
        assert!(s.max >= 10_000_000 && s.max < 10_010_000);
        let text = to_hgrm(&h);
        assert!(text.starts_with("       Value     Percentile TotalCount 1/(1-Percentile)"));
        assert!(text.contains("Total count    =        10000"));
        let last = text
            .lines()
            .rfind(|l| !l.starts_with('#') && !l.trim().is_empty())
            .expect("rows");
        assert!(last.contains("1.000000000000"), "{last}");
        let back = deserialize(&serialize(&h)).expect("round trip");
        assert_eq!(LatencySummary::of(&back), s);
    }
}
