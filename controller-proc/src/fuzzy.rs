//! The fuzzy system of Sect. 4: nine rules over two inputs, product inference and the
//! centre-average defuzzifier (eqs. 22-24), in factorised form.
//!
//! With three Gaussian sets at -1, 0, 1 per input and the full 3x3 rule grid, the fuzzy basis
//! of eq. (24) factorises into per-input normalised memberships, `zeta_ab = mhat_a(x1) mhat_b(x2)`.
//! Each input then needs one `exp`, taken relative to the outer set on its side, so nothing
//! underflows to 0/0 however large |x| grows (SPEC §2), and one division normalises both
//! inputs at once (two for sets so narrow that the shared one could overflow).

/// Number of fuzzy rules (3 sets on each of 2 inputs).
pub const RULES: usize = 3 * 3;

// Each rule has its adaptive parameter p^_l, and every command carries them all.
const _: () = assert!(RULES == shared_types::messages::ADAPTIVE_PARAMETERS);

/// Largest exp(1/sigma^2) for which both inputs share one normalising division: unnormalised
/// products stay below 9e200 times p^, far from overflow (sigma >= 0.066).
const SHARED_SCALE_LIMIT: f64 = 1e100;

/// Fuzzy basis zeta (eq. 24) of the NAFC's uncertainty estimator, indexed `l = 3a + b`
/// with a over x1's sets and b over x2's, each in the order N, Z, P.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FuzzyEstimator {
    /// Input scale of x1 = k1 e (1/rad).
    pub k1: f64,
    /// Input scale of x2 = k2 edot (s/rad).
    pub k2: f64,
    inv_sigma2: f64,
    exp_inv_sigma2: f64,
}

impl FuzzyEstimator {
    /// Sets of width `sigma` (must keep exp(1/sigma^2) finite, which config validation ensures).
    pub fn new(k1: f64, k2: f64, sigma: f64) -> Self {
        let inv_sigma2 = 1.0 / (sigma * sigma);
        Self {
            k1,
            k2,
            inv_sigma2,
            exp_inv_sigma2: inv_sigma2.exp(),
        }
    }

    /// Memberships (N, Z, P) of one input relative to the outer set on x's side, and their
    /// sum: mu_Z/mu_outer = exp((1 - 2|x|)/sigma^2) and mu_far/mu_outer = exp(-4|x|/sigma^2),
    /// both from one exp(-2|x|/sigma^2). The outer one is 1, the far one at most 1, the Z one
    /// at most exp(1/sigma^2) (below 1 once |x| > 1/2).
    #[inline]
    fn relative_memberships(&self, x: f64) -> ([f64; 3], f64) {
        let w = (-2.0 * x.abs() * self.inv_sigma2).exp();
        let zero = w * self.exp_inv_sigma2;
        let far = w * w;
        let sum = 1.0 + zero + far;
        if x >= 0.0 {
            ([far, zero, 1.0], sum)
        } else {
            ([1.0, zero, far], sum)
        }
    }

    /// Normalised memberships (N, Z, P) of one input: mu_c(x) / sum_c mu_c(x).
    #[inline]
    pub fn normalised_memberships(&self, x: f64) -> [f64; 3] {
        let (m, sum) = self.relative_memberships(x);
        let inv = 1.0 / sum;
        m.map(|v| v * inv)
    }

    /// Both inputs' relative memberships and the one factor that normalises their products.
    #[inline]
    pub fn memberships(&self, e: f64, edot: f64) -> Memberships {
        let (x1, sum1) = self.relative_memberships(self.k1 * e);
        let (x2, sum2) = self.relative_memberships(self.k2 * edot);
        if self.exp_inv_sigma2 > SHARED_SCALE_LIMIT {
            // Narrow sets: products of unnormalised memberships could overflow, so each input
            // is normalised on its own (one more division).
            let (i1, i2) = (1.0 / sum1, 1.0 / sum2);
            return Memberships {
                x1: x1.map(|v| v * i1),
                x2: x2.map(|v| v * i2),
                scale: 1.0,
            };
        }
        Memberships {
            x1,
            x2,
            scale: 1.0 / (sum1 * sum2),
        }
    }

    /// The fuzzy basis zeta(e, edot) of eq. (24); its entries are non-negative and sum to 1.
    #[inline]
    pub fn basis(&self, e: f64, edot: f64) -> [f64; RULES] {
        self.memberships(e, edot).basis()
    }
}

/// The fuzzy basis in factorised form: zeta_ab = x1[a] x2[b] scale (eq. 24), `l = 3a + b`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Memberships {
    /// x1's memberships (N, Z, P), relative to its outer set on x1's side (normalised already
    /// for very narrow sets).
    pub x1: [f64; 3],
    /// x2's, likewise.
    pub x2: [f64; 3],
    /// What normalises x1[a] x2[b]: 1 / (sum of x1's * sum of x2's), or 1.
    pub scale: f64,
}

impl Memberships {
    /// The nine basis functions.
    #[inline]
    pub fn basis(&self) -> [f64; RULES] {
        let a = self.x1.map(|v| v * self.scale);
        let b = self.x2;
        [
            a[0] * b[0],
            a[0] * b[1],
            a[0] * b[2],
            a[1] * b[0],
            a[1] * b[1],
            a[1] * b[2],
            a[2] * b[0],
            a[2] * b[1],
            a[2] * b[2],
        ]
    }

    /// p . zeta (eq. 22) without forming zeta: sum_a x1[a] (sum_b p_ab x2[b]), scaled once,
    /// so the sums run while the normalising division is still in flight.
    #[inline]
    pub fn weighted_sum(&self, p: &[f64; RULES]) -> f64 {
        let b = &self.x2;
        let row = |a: usize| p[3 * a] * b[0] + p[3 * a + 1] * b[1] + p[3 * a + 2] * b[2];
        let a = &self.x1;
        (a[0] * row(0) + a[1] * row(1) + a[2] * row(2)) * self.scale
    }

    /// p += g zeta, again without forming zeta.
    #[inline]
    pub fn add_scaled_basis(&self, g: f64, p: &mut [f64; RULES]) {
        let gs = g * self.scale;
        for a in 0..3 {
            let ga = gs * self.x1[a];
            for b in 0..3 {
                p[3 * a + b] += ga * self.x2[b];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Eq. (24) as printed: nine rule firing strengths, each a product of two Gaussians,
    /// normalised; `None` where the firing strengths leave f64's normal range, so that eq. (24)
    /// is no longer representable to full precision.
    fn literal_basis(k1: f64, k2: f64, sigma: f64, e: f64, edot: f64) -> Option<[f64; RULES]> {
        let centres = [-1.0, 0.0, 1.0];
        let mu = |x: f64, c: f64| (-((x - c) / sigma).powi(2)).exp();
        let (x1, x2) = (k1 * e, k2 * edot);
        let mut w = [0.0; RULES];
        for a in 0..3 {
            for b in 0..3 {
                w[3 * a + b] = mu(x1, centres[a]) * mu(x2, centres[b]);
            }
        }
        let sum: f64 = w.iter().sum();
        (sum >= 1e-290).then(|| w.map(|wl| wl / sum))
    }

    /// A deterministic generator, so a failure can be replayed.
    struct Lcg(u64);
    impl Lcg {
        fn uniform(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn factorised_basis_equals_literal_eq_24_over_random_inputs() {
        let mut rng = Lcg(7);
        let mut checked = 0;
        for &(k1, k2, sigma) in &[
            (1.0, 1000.0, 3.0),
            (1.0, 1.0, 1.0),
            (2.5, 40.0, 0.5),
            (1.0, 1.0, 10.0),
        ] {
            let f = FuzzyEstimator::new(k1, k2, sigma);
            for i in 0..20_000 {
                // Spread inputs over small and large magnitudes, up to where eq. (24) still has a
                // representable denominator (|x| < 1 + sigma sqrt(745)).
                let scale = [1e-6, 1e-3, 0.1, 1.0, 10.0, 80.0][i % 6] * sigma / 3.0;
                let x1 = (2.0 * rng.uniform() - 1.0) * scale;
                let x2 = (2.0 * rng.uniform() - 1.0) * scale;
                let Some(lit) = literal_basis(k1, k2, sigma, x1 / k1, x2 / k2) else {
                    continue;
                };
                let fac = f.basis(x1 / k1, x2 / k2);
                for l in 0..RULES {
                    assert!(
                        (fac[l] - lit[l]).abs() <= 1e-12,
                        "rule {l} at x1={x1} x2={x2} sigma={sigma}: {} vs {}",
                        fac[l],
                        lit[l]
                    );
                }
                checked += 1;
            }
        }
        assert!(checked > 60_000, "only {checked} inputs were representable");
    }

    #[test]
    fn factorised_basis_stays_a_partition_of_unity_where_eq_24_is_0_over_0() {
        let f = FuzzyEstimator::new(1.0, 1000.0, 3.0);
        // x2 = k2 edot = 400 happens in saturating runs; eq. (24) is NaN there.
        assert!(literal_basis(1.0, 1000.0, 3.0, 0.0, 0.4).is_none());
        for &(e, edot) in &[
            (0.0, 0.4),
            (-500.0, 0.0),
            (1e6, -1e3),
            (f64::MAX / 4.0, 0.0),
        ] {
            let z = f.basis(e, edot);
            assert!(z.iter().all(|v| v.is_finite() && *v >= 0.0), "{z:?}");
            assert!((z.iter().sum::<f64>() - 1.0).abs() < 1e-15, "{z:?}");
        }
        // Far on the positive side of x2, all weight is on x2's P set.
        let z = f.basis(0.0, 0.4);
        assert!((z[2] + z[5] + z[8] - 1.0).abs() < 1e-15);
        let z = f.basis(-1000.0, 0.0);
        assert!((z[0] + z[1] + z[2] - 1.0).abs() < 1e-15);
    }

    #[test]
    fn factorised_sums_equal_sums_over_the_basis() {
        let f = FuzzyEstimator::new(1.0, 1000.0, 3.0);
        let mut rng = Lcg(11);
        for _ in 0..10_000 {
            let (e, edot) = (
                (2.0 * rng.uniform() - 1.0) * 1e-3,
                (2.0 * rng.uniform() - 1.0) * 1e-2,
            );
            let p: [f64; RULES] = std::array::from_fn(|_| (2.0 * rng.uniform() - 1.0) * 5.0);
            let m = f.memberships(e, edot);
            let z = m.basis();
            let direct: f64 = z.iter().zip(&p).map(|(z, p)| z * p).sum();
            let scale = p.iter().map(|v| v.abs()).sum::<f64>();
            assert!((m.weighted_sum(&p) - direct).abs() <= 1e-14 * scale);
            let g = 2.0 * rng.uniform() - 1.0;
            let mut q = p;
            m.add_scaled_basis(g, &mut q);
            for l in 0..RULES {
                assert!((q[l] - (p[l] + g * z[l])).abs() <= 1e-15 * (p[l].abs() + 1.0));
            }
        }
    }

    /// At the narrowest sets validation allows, the basis is still a partition of unity and
    /// p . zeta finite where both errors are zero (unnormalised products would overflow).
    #[test]
    fn narrowest_sets_stay_finite_at_zero_error() {
        for sigma in [0.04, 0.05, 0.066, 0.07, 0.1] {
            let f = FuzzyEstimator::new(1.0, 1000.0, sigma);
            let p: [f64; RULES] = std::array::from_fn(|l| 1.0 + l as f64);
            for (e, edot) in [(0.0, 0.0), (1e-3, -2e-4), (0.3, 0.0), (-0.6, 1e-3)] {
                let m = f.memberships(e, edot);
                let z = m.basis();
                assert!(
                    z.iter().all(|v| v.is_finite() && *v >= 0.0),
                    "{sigma} {z:?}"
                );
                assert!((z.iter().sum::<f64>() - 1.0).abs() < 1e-15, "{sigma} {z:?}");
                let direct: f64 = z.iter().zip(&p).map(|(z, p)| z * p).sum();
                let fhat = m.weighted_sum(&p);
                assert!(
                    (fhat - direct).abs() <= 1e-13,
                    "{sigma}: {fhat} vs {direct}"
                );
            }
        }
    }
}
