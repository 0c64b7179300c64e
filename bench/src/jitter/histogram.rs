//! Latency histograms: per-µs buckets on cyclictest's scale (both sides'
//! percentiles), and HDR histograms of ns values (the controller's exact
//! wake-up latency, compute time and round trip).

use hdrhistogram::Histogram;
use serde::Serialize;

/// Latencies in whole µs (truncated, as cyclictest truncates), one bucket per
/// µs below the limit, and the count of latencies at or beyond the limit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UsHistogram {
    pub(super) buckets: Vec<u64>,
    pub(super) overflows: u64,
    pub(super) max_us: u64,
}

impl UsHistogram {
    pub fn new(limit_us: u64) -> Self {
        Self { buckets: vec![0; limit_us as usize], overflows: 0, max_us: 0 }
    }

    /// The limit: buckets cover 0 .. limit_us - 1.
    pub fn limit_us(&self) -> u64 {
        self.buckets.len() as u64
    }

    /// Records one latency in ns (negative values count as 0).
    pub fn record_ns(&mut self, ns: i64) {
        self.record_us(ns.max(0) as u64 / 1000);
    }

    /// Records one latency in whole µs.
    pub fn record_us(&mut self, us: u64) {
        match self.buckets.get_mut(us as usize) {
            Some(c) => *c += 1,
            None => self.overflows += 1,
        }
        self.max_us = self.max_us.max(us);
    }

    pub fn buckets(&self) -> &[u64] {
        &self.buckets
    }
    pub fn overflows(&self) -> u64 {
        self.overflows
    }
    /// Largest latency seen, whole µs (overflows included).
    pub fn max_us(&self) -> u64 {
        self.max_us
    }
    /// Latencies below the limit.
    pub fn in_range(&self) -> u64 {
        self.buckets.iter().sum()
    }
    /// All latencies: in range plus overflows.
    pub fn samples(&self) -> u64 {
        self.in_range() + self.overflows
    }

    /// Adds `other` (same limit) into `self`.
    pub fn merge(&mut self, other: &UsHistogram) {
        assert_eq!(self.buckets.len(), other.buckets.len(), "histograms of different limits");
        for (a, b) in self.buckets.iter_mut().zip(&other.buckets) {
            *a += b;
        }
        self.overflows += other.overflows;
        self.max_us = self.max_us.max(other.max_us);
    }

    /// The q-quantile (0 < q <= 1), µs: the rank q·n located in its bucket k
    /// and interpolated linearly within [k, k + 1), capped at the maximum; a
    /// rank among the overflows gives the limit (a lower bound). 0 when empty.
    pub fn quantile_us(&self, q: f64) -> f64 {
        let n = self.samples();
        if n == 0 {
            return 0.0;
        }
        let rank = (q.clamp(0.0, 1.0) * n as f64).max(f64::MIN_POSITIVE);
        let mut below = 0u64;
        for (k, &c) in self.buckets.iter().enumerate() {
            if c == 0 {
                continue;
            }
            if (below + c) as f64 >= rank {
                let v = k as f64 + (rank - below as f64) / c as f64;
                return v.min(self.max_us as f64);
            }
            below += c;
        }
        self.limit_us() as f64
    }

    pub fn percentiles(&self) -> Percentiles {
        Percentiles {
            p50_us: self.quantile_us(0.50),
            p90_us: self.quantile_us(0.90),
            p99_us: self.quantile_us(0.99),
            p999_us: self.quantile_us(0.999),
            max_us: self.max_us as f64,
            samples: self.samples(),
        }
    }
}

/// Latency percentiles of one run or of a case, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    pub p50_us: f64,
    pub p90_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
    pub samples: u64,
}

/// HDR histogram of ns values, 3 significant digits, up to 60 s.
pub(super) fn ns_histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("valid histogram bounds")
}

/// p50 / p99 / p99.9 / max of an HDR histogram of ns values, µs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HdrSummary {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

pub(super) fn hdr_summary(h: &Histogram<u64>) -> HdrSummary {
    if h.is_empty() {
        return HdrSummary { p50: 0.0, p99: 0.0, p999: 0.0, max: 0.0 };
    }
    let us = |v: u64| v as f64 / 1000.0;
    HdrSummary {
        p50: us(h.value_at_quantile(0.5)),
        p99: us(h.value_at_quantile(0.99)),
        p999: us(h.value_at_quantile(0.999)),
        max: us(h.max()),
    }
}

