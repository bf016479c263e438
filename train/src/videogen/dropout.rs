//! Condition dropout of the authors' trainer: per batch (as released) or per sample (option),
//! `all = u₀ < p_all`, depth dropped if `all or u₁ < p_depth`, Canny if `all or u₂ < p_canny`;
//! trajectory and ray maps are kept unless configured. A dropped condition is zeros in [−1, 1]
//! space (mid-grey, not −1). Expected rates with the released 0.5/0.5/0.1: depth kept 0.45, both
//! kept 0.225, neither 0.325.

use rand::Rng;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DropoutRates {
    pub depth: f64,
    pub canny: f64,
    pub all: f64,
    pub traj: f64,
    pub rays: f64,
}

impl DropoutRates {
    /// The released probabilities.
    pub fn released() -> Self {
        DropoutRates { depth: 0.5, canny: 0.5, all: 0.1, traj: 0.0, rays: 0.0 }
    }
}

/// Which conditions are kept for one sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Kept {
    pub depth: bool,
    pub canny: bool,
    pub traj: bool,
    pub rays: bool,
}

/// One draw, in the released order (all, depth, canny, then traj and rays).
pub fn draw(r: &DropoutRates, rng: &mut impl Rng) -> Kept {
    let all = rng.gen_bool(r.all.clamp(0.0, 1.0));
    let depth = !(all || rng.gen_bool(r.depth.clamp(0.0, 1.0)));
    let canny = !(all || rng.gen_bool(r.canny.clamp(0.0, 1.0)));
    let traj = !rng.gen_bool(r.traj.clamp(0.0, 1.0));
    let rays = !rng.gen_bool(r.rays.clamp(0.0, 1.0));
    Kept { depth, canny, traj, rays }
}

/// The kept conditions of a batch of `n`: one draw shared by the batch (released) or one per
/// sample.
pub fn draw_batch(r: &DropoutRates, n: usize, per_sample: bool, rng: &mut impl Rng) -> Vec<Kept> {
    if per_sample { (0..n).map(|_| draw(r, rng)).collect() } else { vec![draw(r, rng); n] }
}

/// Zero the channels of dropped conditions in place; `channels` lists each condition's channel
/// range within a sample's `c` channels and `plane` the elements per channel.
pub fn apply(x: &mut [f32], kept: &Kept, channels: &[(std::ops::Range<usize>, fn(&Kept) -> bool)], plane: usize) {
    for (range, keep) in channels {
        if !keep(kept) {
            x[range.start * plane..range.end * plane].fill(0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn empirical_rates_match_the_released_probabilities() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
        let r = DropoutRates::released();
        let n = 200_000;
        let draws: Vec<Kept> = (0..n).map(|_| draw(&r, &mut rng)).collect();
        let rate = |f: &dyn Fn(&Kept) -> bool| draws.iter().filter(|k| f(k)).count() as f64 / n as f64;
        // 4σ of a binomial at n = 2e5 is ≤ 0.0045.
        for (name, got, want) in [
            ("depth kept", rate(&|k| k.depth), 0.45),
            ("canny kept", rate(&|k| k.canny), 0.45),
            ("both kept", rate(&|k| k.depth && k.canny), 0.225),
            ("neither", rate(&|k| !k.depth && !k.canny), 0.325),
        ] {
            assert!((got - want).abs() < 0.0045, "{name}: {got} vs {want}");
        }
        assert!(draws.iter().all(|k| k.traj && k.rays), "trajectory and rays are never dropped by default");
        // Per batch: every sample of a batch shares the draw; per sample: they differ.
        let b = draw_batch(&r, 8, false, &mut rng);
        assert!(b.iter().all(|k| *k == b[0]));
        let differ = (0..200).any(|_| {
            let s = draw_batch(&r, 8, true, &mut rng);
            s.iter().any(|k| *k != s[0])
        });
        assert!(differ);
        // Zeroing: depth channels 0..3 of a 6-channel sample with 4 elements per channel.
        let mut x = vec![1.0f32; 24];
        apply(
            &mut x,
            &Kept { depth: false, canny: true, traj: true, rays: true },
            &[(0..3, |k| k.depth), (3..6, |k| k.canny)],
            4,
        );
        assert!(x[..12].iter().all(|v| *v == 0.0) && x[12..].iter().all(|v| *v == 1.0));
    }
}
