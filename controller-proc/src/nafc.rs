//! The nonlinear adaptive fuzzy controller (Sects. 3-4): F^ = p^ . zeta(e, edot), with p^
//! adapted by eqs. (41)-(43) and frozen while the voltage saturates.

use crate::fuzzy::{FuzzyEstimator, Memberships, RULES};
use crate::voltage_law::TrackingError;

/// NAFC estimator state of one joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nafc {
    /// The fuzzy basis.
    pub fuzzy: FuzzyEstimator,
    /// Adaptive consequents p^ (V), one per rule; p^(0) = 0. Changed from outside only
    /// through [`Nafc::params_mut`].
    params: [f64; RULES],
    /// The robust law's headroom (V): how far every rule row's odd and even parts may still
    /// move before one could reach the projection's layer; negative when unknown.
    headroom_v: f64,
    /// Adaptation rate Ts * alpha, with alpha = gamma kp r^ / kb^ (eq. 43).
    step_gain: f64,
    /// The robust modifications of eq. (41); `None` adapts as the paper does.
    pub robust: Option<RobustLaw>,
}

/// The robust-adaptive modifications of eq. (41) (Ioannou and Sun, ch. 8; docs/model.md):
/// a dead zone on s, and each rule row's odd and even parts over edot (the derivative action
/// F^ learns, which eq. (41) grows by about the integral of edot^2 whenever the joint
/// oscillates) kept within a bound by a smooth projection. The rows' levels, which carry the
/// load and the disturbance, adapt as in eq. (41).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustLaw {
    /// No adaptation while |s| is below this (rad/s).
    pub dead_zone_rad_s: f64,
    /// Bound on each row's odd and even parts (V).
    pub shape_bound_v: f64,
    /// Boundary layer epsilon of the projection (a share of the bound).
    pub projection_boundary: f64,
    /// The layer's inner edge, bound / sqrt(1 + eps) (V): inside it the projection passes
    /// every update.
    inner_edge_v: f64,
}

impl RobustLaw {
    /// The modifications with dead zone `dead_zone_rad_s`, bound `shape_bound_v` and boundary
    /// layer `projection_boundary`.
    pub fn new(dead_zone_rad_s: f64, shape_bound_v: f64, projection_boundary: f64) -> Self {
        Self {
            dead_zone_rad_s,
            shape_bound_v,
            projection_boundary,
            inner_edge_v: shape_bound_v / (1.0 + projection_boundary).sqrt(),
        }
    }
}

/// The smooth projection of a scalar parameter `theta` bounded by `bound` (Lavretsky and
/// Wise's operator): the update `y` is bent toward zero as theta crosses the boundary layer
/// 1/sqrt(1 + eps) to 1 of the bound while it points outward, and passes unchanged inward.
#[inline]
fn project(theta: f64, y: f64, bound: f64, eps: f64) -> f64 {
    let b2 = bound * bound;
    let outside = (1.0 + eps) * theta * theta - b2;
    // Inside the layer's inner edge (the common case) nothing is divided.
    if outside > 0.0 && theta * y > 0.0 {
        y * (1.0 - (outside / (eps * b2)).min(1.0))
    } else {
        y
    }
}

impl Nafc {
    /// A fresh estimator; `alpha` = gamma kp r^/kb^, `period_s` the control period Ts.
    pub fn new(fuzzy: FuzzyEstimator, alpha: f64, period_s: f64) -> Self {
        Self {
            fuzzy,
            params: [0.0; RULES],
            headroom_v: -1.0,
            step_gain: period_s * alpha,
            robust: None,
        }
    }

    /// The adaptive consequents p^ (V).
    #[inline]
    pub fn params(&self) -> &[f64; RULES] {
        &self.params
    }

    /// p^ to change from outside (a restart's handover, the shape guard, the limit-cycle
    /// breaker); the robust law then measures its headroom again.
    #[inline]
    pub fn params_mut(&mut self) -> &mut [f64; RULES] {
        self.headroom_v = -1.0;
        &mut self.params
    }

    /// F^ = p^ . zeta (eq. 22) at this sample's errors (V), with zeta (factorised) for
    /// [`Nafc::adapt`]; handed back rather than kept, so it stays in registers.
    #[inline]
    pub fn estimate(&self, err: &TrackingError) -> (f64, Memberships) {
        let zeta = self.fuzzy.memberships(err.e, err.edot);
        (zeta.weighted_sum(&self.params), zeta)
    }

    /// p^ += Ts alpha zeta s (eq. 41, Euler), applied after v is computed, used from the next
    /// sample; `zeta` is this sample's, from [`Nafc::estimate`].
    #[inline]
    pub fn adapt(&mut self, zeta: &Memberships, err: &TrackingError) {
        match self.robust {
            None => zeta.add_scaled_basis(self.step_gain * err.s, &mut self.params),
            Some(r) => self.adapt_robustly(&r, zeta, err.s),
        }
    }

    /// Eq. (41) with [`RobustLaw`]'s dead zone and projection; each row's (level, odd,
    /// even) update is eq. (41)'s, the odd and even parts' projected.
    #[inline]
    fn adapt_robustly(&mut self, r: &RobustLaw, zeta: &Memberships, s: f64) {
        let s = s - s.clamp(-r.dead_zone_rad_s, r.dead_zone_rad_s);
        // The normalised basis sums to 1, so no row's odd or even part moves by more than
        // |Ts alpha s| (counted twice, a margin for rounding). While the moves add up to less
        // than the headroom, every part stays inside the layer's inner edge, where the
        // projection passes the update unchanged: eq. (41)'s step, at eq. (41)'s cost.
        let g = self.step_gain * s;
        let most = 2.0 * g.abs();
        if most < self.headroom_v {
            self.headroom_v -= most;
            zeta.add_scaled_basis(g, &mut self.params);
            return;
        }
        let gs = g * zeta.scale;
        let (bound, eps) = (r.shape_bound_v, r.projection_boundary);
        let mut largest = 0.0f64;
        for row in 0..3 {
            let ga = gs * zeta.x1[row];
            let y = zeta.x2.map(|b| ga * b);
            let (odd, even) = shape(&self.params, row);
            let (y_odd, y_even) = parts(y);
            let d_odd = project(odd, y_odd, bound, eps);
            let d_even = project(even, y_even, bound, eps);
            // A step may overshoot the layer's outer edge; the bound itself holds.
            let odd = (odd + d_odd).clamp(-bound, bound);
            let even = (even + d_even).clamp(-bound, bound);
            let level = self.params[3 * row + 1] + y[1];
            self.params[3 * row..3 * row + 3].copy_from_slice(&row_of(level, odd, even));
            largest = largest.max(odd.abs()).max(even.abs());
        }
        self.headroom_v = r.inner_edge_v - largest;
    }
}

/// Settled: each row's odd part moved by at most this (V) plus [`SETTLED_RELATIVE`] of itself
/// since the previous mark.
const SETTLED_ODD_V: f64 = 0.005;
/// See [`SETTLED_ODD_V`].
const SETTLED_RELATIVE: f64 = 0.02;
/// Half-width of the box around the settled shape: this share of the settled odd part...
const BOX_RELATIVE: f64 = 0.5;
/// ...plus this (V).
const BOX_FLOOR_V: f64 = 0.02;

/// Keeps the shape of F^ over edot that the NAFC learned while it tracked, while the plant
/// flags an outage and its aftermath.
///
/// Each row of p^ (one set of e) holds F^ at edot negative, zero and positive: a level (the Z
/// rule), an odd part (P - N)/2 and an even part (P + N)/2 - Z. Since s = edot + kp e, eq.
/// (41) grows the odd part by about the integral of edot^2 whenever the joint oscillates, and
/// nothing brings it back: it is the derivative gain the start transient taught, and once it
/// passes the joint's sampled-data limit (at 1 kHz, joint 3 tracked at twice its learned
/// value and oscillated at three times) the oscillation feeds the growth until the voltage
/// saturates. An outage's return excites exactly that, in the joint that stalled and through
/// the arm's coupling in the others. So while the plant flags recovery, each row's odd and
/// even parts are projected back into a box of half the settled odd part (plus 0.02 V)
/// around the shape at the last settled mark (no saturation, no projection, the odd parts
/// still); the levels adapt freely. Outside recovery the guard only takes its marks, so a
/// run without an outage is the paper's law to the bit.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ShapeGuard {
    /// p^ at the last settled mark.
    settled: Option<[f64; RULES]>,
    /// Each row's odd part at the previous mark (V).
    odd_at_mark: [f64; 3],
    /// Whether the guard moved p^ since the previous mark.
    projected_since_mark: bool,
    /// Samples on which the guard moved p^.
    pub projections: u64,
}

/// A rule row's (odd, even) parts over the edot sets N, Z, P (V).
#[inline]
fn parts([n, z, pos]: [f64; 3]) -> (f64, f64) {
    ((pos - n) / 2.0, (pos + n) / 2.0 - z)
}

/// The row (N, Z, P) of level Z with these odd and even parts: [`parts`] undone.
#[inline]
fn row_of(level: f64, odd: f64, even: f64) -> [f64; 3] {
    [level + even - odd, level, level + even + odd]
}

/// Each row's (odd, even) parts of p^ over the edot sets (V).
#[inline]
fn shape(p: &[f64; RULES], row: usize) -> (f64, f64) {
    parts([p[3 * row], p[3 * row + 1], p[3 * row + 2]])
}

impl ShapeGuard {
    /// Takes a mark (call every [`crate::MARK_SAMPLES`] samples): p^ is the settled shape
    /// when the commands since the previous mark were unsaturated (`tracked`), the guard did
    /// not move it, the arm is not recovering, and no row's odd part moved since that mark.
    #[inline]
    pub fn mark(&mut self, p: &[f64; RULES], tracked: bool, recovering: bool) {
        let odd = [0, 1, 2].map(|row| shape(p, row).0);
        let still = (0..3).all(|r| {
            (odd[r] - self.odd_at_mark[r]).abs() <= SETTLED_ODD_V + SETTLED_RELATIVE * odd[r].abs()
        });
        if tracked && still && !self.projected_since_mark && !recovering {
            self.settled = Some(*p);
        }
        self.odd_at_mark = odd;
        self.projected_since_mark = false;
    }

    /// Projects p^ into the box around the settled shape, keeping each row's level; true
    /// when it moved p^. Nothing before the first settled mark.
    #[inline]
    pub fn project(&mut self, p: &mut [f64; RULES]) -> bool {
        let Some(good) = self.settled else {
            return false;
        };
        let mut moved = false;
        for row in 0..3 {
            let (odd_s, even_s) = shape(&good, row);
            let (odd, even) = shape(p, row);
            let half_width = BOX_RELATIVE * odd_s.abs() + BOX_FLOOR_V;
            let odd_c = odd.clamp(odd_s - half_width, odd_s + half_width);
            let even_c = even.clamp(even_s - half_width, even_s + half_width);
            if odd_c != odd || even_c != even {
                let z = p[3 * row + 1];
                p[3 * row..3 * row + 3].copy_from_slice(&row_of(z, odd_c, even_c));
                moved = true;
            }
        }
        if moved {
            self.projections += 1;
            self.projected_since_mark = true;
        }
        moved
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A p^ whose three rows all have level `z`, odd part `odd` and even part `even`.
    fn params(z: f64, odd: f64, even: f64) -> [f64; RULES] {
        let row = [z + even - odd, z, z + even + odd];
        [row, row, row].concat().try_into().expect("nine")
    }

    #[test]
    fn the_projection_bends_outward_updates_in_its_layer_and_holds_the_bound() {
        // Inside the layer's inner edge, and inward anywhere: unchanged.
        assert_eq!(project(0.5, 0.3, 1.0, 0.1), 0.3);
        assert_eq!(project(0.99, -0.3, 1.0, 0.1), -0.3);
        // At the bound an outward update is stopped; halfway through the layer, halved.
        assert_eq!(project(1.0, 0.3, 1.0, 0.1), 0.0);
        let mid = (1.05f64 / 1.1).sqrt();
        assert!((project(mid, 0.3, 1.0, 0.1) - 0.15).abs() < 1e-12);
        // A robust NAFC driven on and on by a positive s keeps each row's odd and even parts
        // within the bound, while its levels move freely.
        let f = FuzzyEstimator::new(1.0, 1000.0, 3.0);
        let mut n = Nafc::new(f, 1e5, 1e-3);
        n.robust = Some(RobustLaw::new(0.0, 2.0, 0.1));
        for k in 0..10_000 {
            let edot = if k % 2 == 0 { 3e-3 } else { -3e-3 };
            let err = TrackingError {
                e: 1e-4,
                edot,
                s: edot.abs() + 1e-2,
            };
            let (_, z) = n.estimate(&err);
            n.adapt(&z, &err);
        }
        for row in 0..3 {
            let (odd, even) = shape(&n.params, row);
            assert!(
                odd.abs() <= 2.0 && even.abs() <= 2.0,
                "row {row}: {odd} {even}"
            );
        }
        assert!(n.params[4] > 100.0, "the level adapts: {:?}", n.params);
    }

    #[test]
    fn inside_the_headroom_the_robust_step_is_the_projected_one() {
        let f = FuzzyEstimator::new(1.0, 1000.0, 3.0);
        let mut fast = Nafc::new(f, 1e5, 1e-4);
        fast.robust = Some(RobustLaw::new(0.0, 0.5, 0.1));
        let mut full = fast;
        let mut took_fast = 0;
        for k in 0..20_000 {
            let t = k as f64 * 1e-4;
            let err = TrackingError {
                e: 1e-4 * (3.0 * t).sin(),
                edot: 3e-3 * (40.0 * t).sin(),
                s: 1e-3 * (40.0 * t).sin() + 2e-4,
            };
            let (_, z) = fast.estimate(&err);
            took_fast += u32::from(fast.headroom_v > 0.0);
            fast.adapt(&z, &err);
            // The full path every time: headroom unknown.
            full.params_mut();
            full.adapt(&z, &err);
        }
        assert!(took_fast > 1000, "{took_fast}");
        for (a, b) in fast.params.iter().zip(&full.params) {
            assert!((a - b).abs() <= 1e-9 * (1.0 + b.abs()), "{a} vs {b}");
        }
        for row in 0..3 {
            let (odd, even) = shape(&fast.params, row);
            assert!(odd.abs() <= 0.5 && even.abs() <= 0.5);
        }
    }

    #[test]
    fn the_guard_does_nothing_before_a_settled_mark() {
        let mut g = ShapeGuard::default();
        let mut p = params(-2.0, 5.0, 1.0);
        assert!(!g.project(&mut p));
        // A mark while the odd part still moves (from 0 at the start) is not settled.
        g.mark(&params(-1.0, 0.3, 0.0), true, false);
        assert!(!g.project(&mut p));
    }

    #[test]
    fn the_shape_is_kept_within_half_of_the_settled_odd_part_and_the_level_is_free() {
        let mut g = ShapeGuard::default();
        let good = params(-1.0, 0.3, 0.0);
        g.mark(&good, true, false);
        g.mark(&good, true, false);
        // Inside the box: untouched, whatever the level.
        let mut p = params(-4.0, 0.4, -0.1);
        assert!(!g.project(&mut p));
        assert_eq!(p, params(-4.0, 0.4, -0.1));
        // The odd part pumped to 3 V and the even part to 2 V: both back to the box's edge
        // (0.3 +/- 0.17), the level (-4 V) kept.
        let mut p = params(-4.0, 3.0, 2.0);
        assert!(g.project(&mut p));
        for row in 0..3 {
            let (odd, even) = shape(&p, row);
            assert!((odd - 0.47).abs() < 1e-12 && (even - 0.17).abs() < 1e-12);
            assert_eq!(p[3 * row + 1], -4.0);
        }
        assert_eq!(g.projections, 1);
    }

    #[test]
    fn no_mark_settles_while_recovering_or_after_a_projection() {
        let mut g = ShapeGuard::default();
        g.mark(&params(-1.0, 0.3, 0.0), true, false);
        g.mark(&params(-1.0, 0.3, 0.0), true, false);
        // A shape pinned at the box's edge must not become the new centre (a ratchet).
        let mut p = params(-1.0, 0.9, 0.0);
        g.project(&mut p);
        g.mark(&p, true, false);
        g.mark(&p, true, true);
        let mut q = params(-1.0, 0.9, 0.0);
        assert!(g.project(&mut q));
        assert!((shape(&q, 0).0 - 0.47).abs() < 1e-12);
    }
}
