//! Feature statistics as LeRobot's `meta/stats.json` holds them (`min`, `max`, `mean`, `std`,
//! `count`, and for vectors the quantiles `q01` … `q99`), kept as sums so that the statistics of
//! several datasets merge exactly (sums and counts add; averages of averages are never taken).

use serde_json::{Value, json};

/// Running moments of a vector feature: per component count, sum, sum of squares, min, max.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Moments {
    pub count: u64,
    pub sum: Vec<f64>,
    pub sum_sq: Vec<f64>,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
}

impl Moments {
    pub fn new(dim: usize) -> Self {
        Moments {
            count: 0,
            sum: vec![0.0; dim],
            sum_sq: vec![0.0; dim],
            min: vec![f64::INFINITY; dim],
            max: vec![f64::NEG_INFINITY; dim],
        }
    }
    pub fn push(&mut self, v: &[f64]) {
        debug_assert_eq!(v.len(), self.sum.len(), "one value per component");
        self.count += 1;
        for (k, &x) in v.iter().enumerate() {
            self.sum[k] += x;
            self.sum_sq[k] += x * x;
            self.min[k] = self.min[k].min(x);
            self.max[k] = self.max[k].max(x);
        }
    }
    /// One frame of an image feature: per channel, the sum, sum of squares, min and max of its
    /// pixels (`count` counts frames; `mean`/`std` take the pixels per frame).
    pub fn push_frame(&mut self, channels: &[[f64; 4]]) {
        self.count += 1;
        for (k, &[sum, sum_sq, min, max]) in channels.iter().enumerate() {
            self.sum[k] += sum;
            self.sum_sq[k] += sum_sq;
            self.min[k] = self.min[k].min(min);
            self.max[k] = self.max[k].max(max);
        }
    }
    pub fn merge(&mut self, o: &Moments) {
        self.count += o.count;
        for k in 0..self.sum.len() {
            self.sum[k] += o.sum[k];
            self.sum_sq[k] += o.sum_sq[k];
            self.min[k] = self.min[k].min(o.min[k]);
            self.max[k] = self.max[k].max(o.max[k]);
        }
    }
    /// Samples per component behind the sums (`count` frames × `per_frame` values each).
    fn n(&self, per_frame: u64) -> f64 {
        (self.count * per_frame).max(1) as f64
    }
    pub fn mean(&self, per_frame: u64) -> Vec<f64> {
        self.sum.iter().map(|s| s / self.n(per_frame)).collect()
    }
    /// Population standard deviation (NumPy's `std`, as LeRobot computes it).
    pub fn std(&self, per_frame: u64) -> Vec<f64> {
        let n = self.n(per_frame);
        self.sum.iter().zip(&self.sum_sq).map(|(s, q)| (q / n - (s / n).powi(2)).max(0.0).sqrt()).collect()
    }
}

/// The quantile `q` (0–1) of sorted values, linearly interpolated (NumPy's default).
pub fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

pub const QUANTILES: [(&str, f64); 5] = [("q01", 0.01), ("q10", 0.10), ("q50", 0.50), ("q90", 0.90), ("q99", 0.99)];

/// `stats.json` entry of a vector feature; `values` (per component, all samples) give the
/// quantiles when present.
pub fn vector_json(m: &Moments, values: Option<&[Vec<f64>]>) -> Value {
    let mut o = json!({
        "min": m.min,
        "max": m.max,
        "mean": m.mean(1),
        "std": m.std(1),
        "count": [m.count],
    });
    if let Some(vals) = values {
        for (name, q) in QUANTILES {
            o[name] = json!(vals.iter().map(|v| quantile(v, q)).collect::<Vec<_>>());
        }
    }
    o
}

/// `stats.json` entry of a video feature: per channel, shape `[3, 1, 1]`, values in [0, 1];
/// `count` is the number of frames; the moments are over `pixels` values per frame.
pub fn image_json(m: &Moments, pixels: u64) -> Value {
    let c = |v: Vec<f64>| json!(v.into_iter().map(|x| vec![vec![x]]).collect::<Vec<_>>());
    json!({
        "min": c(m.min.clone()),
        "max": c(m.max.clone()),
        "mean": c(m.mean(pixels)),
        "std": c(m.std(pixels)),
        "count": [m.count],
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merged_moments_equal_those_of_all_samples_and_quantiles_follow_numpy() {
        let xs: Vec<[f64; 2]> = (0..10).map(|i| [i as f64, (i * i) as f64 - 3.0]).collect();
        let (mut a, mut b, mut all) = (Moments::new(2), Moments::new(2), Moments::new(2));
        for (i, x) in xs.iter().enumerate() {
            if i < 4 {
                a.push(x)
            } else {
                b.push(x)
            }
            all.push(x);
        }
        a.merge(&b);
        assert_eq!(a, all);
        // NumPy: np.mean, np.std (population) of 0..9 = 4.5, 2.8722813232690143.
        assert!((all.mean(1)[0] - 4.5).abs() < 1e-12 && (all.std(1)[0] - 2.872_281_323_269_014_3).abs() < 1e-12);
        // np.quantile([0..9], [0.01, 0.5, 0.99]) = 0.09, 4.5, 8.91.
        let s: Vec<f64> = (0..10).map(|i| i as f64).collect();
        for (q, want) in [(0.01, 0.09), (0.5, 4.5), (0.99, 8.91)] {
            assert!((quantile(&s, q) - want).abs() < 1e-12, "q{q}");
        }
    }
}
