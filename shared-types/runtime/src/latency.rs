//! Latency histograms (HdrHistogram, 3 significant digits, 1 ns to 60 s): recording
//! without allocation, the percentile summary every report carries, and HdrHistogram's
//! percentile-distribution text format (`.hgrm`) that the usual plotting tools read.

use hdrhistogram::Histogram;
pub use shared_types::reports::LatencySummary;
use std::fmt::Write;

/// Largest value a histogram holds (ns); larger ones are clamped to it.
pub const MAX_NS: u64 = 60_000_000_000;

/// A latency histogram in nanoseconds.
#[derive(Debug, Clone)]
pub struct LatencyHistogram {
    hist: Histogram<u64>,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

impl LatencyHistogram {
    /// An empty histogram; all memory is allocated here, none when recording.
    pub fn new() -> Self {
        Self {
            hist: Histogram::new_with_bounds(1, MAX_NS, 3).expect("static bounds are valid"),
        }
    }

    /// Records one value (ns), clamped to [1 ns, 60 s].
    pub fn record(&mut self, ns: u64) {
        self.hist.saturating_record(ns.clamp(1, MAX_NS));
    }

    /// Forgets every value (keeps its memory).
    pub fn reset(&mut self) {
        self.hist.reset();
    }

    /// Values recorded.
    pub fn count(&self) -> u64 {
        self.hist.len()
    }

    /// The summary: count and the percentiles the reports use.
    pub fn summary(&self) -> LatencySummary {
        let h = &self.hist;
        if h.is_empty() {
            return LatencySummary::default();
        }
        LatencySummary {
            count: h.len(),
            p50: h.value_at_quantile(0.5),
            p90: h.value_at_quantile(0.9),
            p99: h.value_at_quantile(0.99),
            p999: h.value_at_quantile(0.999),
            p9999: h.value_at_quantile(0.9999),
            max: h.max(),
        }
    }

    /// The histogram in HdrHistogram's percentile-distribution text format, values in
    /// microseconds (5 ticks per half distance, as HdrHistogram's own tools print it).
    pub fn to_hgrm(&self) -> String {
        let h = &self.hist;
        let scale = 1000.0;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "{:>12} {:>14} {:>10} {:>14}\n",
            "Value", "Percentile", "TotalCount", "1/(1-Percentile)"
        );
        let mut total = 0u64;
        if !h.is_empty() {
            for v in h.iter_quantiles(5) {
                total += v.count_since_last_iteration();
                let value = h.highest_equivalent(v.value_iterated_to()) as f64 / scale;
                let q = v.quantile_iterated_to();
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
        }
        let (mean, std) = if h.is_empty() {
            (0.0, 0.0)
        } else {
            (h.mean() / scale, h.stdev() / scale)
        };
        let _ = writeln!(out, "#[Mean    = {mean:12.3}, StdDeviation   = {std:12.3}]");
        let _ = writeln!(
            out,
            "#[Max     = {:12.3}, Total count    = {:12}]",
            h.max() as f64 / scale,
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
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_of_known_values() {
        let mut h = LatencyHistogram::new();
        for v in 1..=1000u64 {
            h.record(v * 1000);
        }
        let s = h.summary();
        assert_eq!(s.count, 1000);
        assert!((499_000..=501_000).contains(&s.p50), "{s:?}");
        assert!((989_000..=991_000).contains(&s.p99), "{s:?}");
        assert!((999_000..=1_001_000).contains(&s.max), "{s:?}");
        assert_eq!(LatencyHistogram::new().summary(), LatencySummary::default());
    }

    #[test]
    fn hgrm_has_the_percentile_distribution_layout() {
        let mut h = LatencyHistogram::new();
        for v in [10_000u64, 20_000, 30_000, 40_000] {
            h.record(v);
        }
        let text = h.to_hgrm();
        let lines: Vec<&str> = text.lines().collect();
        assert!(lines[0].contains("Value") && lines[0].contains("Percentile"));
        let data: Vec<Vec<f64>> = lines
            .iter()
            .filter(|l| !l.starts_with('#') && !l.contains("Value") && !l.trim().is_empty())
            .map(|l| l.split_whitespace().map(|x| x.parse().unwrap()).collect())
            .collect();
        assert!(!data.is_empty());
        assert!((data[0][0] - 10.0).abs() < 0.02, "{text}");
        let last = data.last().unwrap();
        assert_eq!(last[1], 1.0);
        assert_eq!(last[2], 4.0);
        assert!(text.contains("#[Max     =       40.0"), "{text}");
    }

    #[test]
    fn out_of_range_values_are_clamped_not_lost() {
        let mut h = LatencyHistogram::new();
        h.record(0);
        h.record(u64::MAX);
        assert_eq!(h.count(), 2);
        h.reset();
        assert_eq!(h.count(), 0);
        assert_eq!(h.summary(), LatencySummary::default());
    }
}
