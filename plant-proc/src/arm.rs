//! Rigid-body dynamics of a serial chain of revolute links with standard DH parameters.
//!
//! All spatial quantities are in base-frame Plücker coordinates (about the base origin). A force
//! passed through a joint then keeps its coordinates, so the composite-rigid-body algorithm needs
//! no frame-to-frame spatial transforms, and it shares one forward-kinematics pass and one set of
//! body inertias with recursive Newton-Euler. Everything lives on the stack (const generics),
//! because the plant calls this four times per RK4 step.

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use shared_types::arm::{GRAVITY_M_S2, PAPER_LINKS};
use shared_types::config::LinksConfig;

/// One revolute link, standard DH: `T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`; lengths in m,
/// angle in rad, mass in kg, COM in frame i (m), inertia about the COM in frame-i axes (kg m^2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhLink {
    /// DH offset along z_{i-1} (m).
    pub d_m: f64,
    /// DH length along x_i (m).
    pub a_m: f64,
    /// DH twist about x_i (rad).
    pub alpha_rad: f64,
    /// Link mass (kg).
    pub mass_kg: f64,
    /// Centre of mass in frame i (m).
    pub com_m: Vector3<f64>,
    /// Symmetric inertia tensor about the COM, frame-i axes (kg m^2).
    pub inertia_kg_m2: Matrix3<f64>,
}

/// Serial chain of `N` revolute DH links; joint i rotates about z_{i-1}, gravity in base axes (m/s^2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhChain<const N: usize> {
    /// Links from the base outwards.
    pub links: [DhLink; N],
    /// Gravitational acceleration in base-frame axes (m/s^2), e.g. (0, 0, -9.81).
    pub gravity_m_s2: Vector3<f64>,
}

/// Spatial motion vector: angular velocity and the velocity of the body point at the base origin.
#[derive(Debug, Clone, Copy)]
struct Motion {
    ang: Vector3<f64>,
    lin: Vector3<f64>,
}

/// Spatial force vector: moment about the base origin and force.
#[derive(Debug, Clone, Copy)]
struct Force {
    ang: Vector3<f64>,
    lin: Vector3<f64>,
}

/// Spatial inertia about the base origin: mass, first moment `m c`, rotational inertia about the
/// origin. Sums of these are composite inertias, which is what the CRBA needs.
#[derive(Debug, Clone, Copy)]
struct Inertia {
    m: f64,
    h: Vector3<f64>,
    io: Matrix3<f64>,
}

/// Pose-dependent quantities shared by every algorithm below.
struct Frames<const N: usize> {
    /// Motion subspace of joint i: (z_{i-1}, p_{i-1} x z_{i-1}).
    joint: [Motion; N],
    /// Orientation of frame i in the base.
    rot: [Matrix3<f64>; N],
    /// COM of link i in the base (m).
    com: [Vector3<f64>; N],
}

impl Motion {
    const ZERO: Self = Self {
        ang: Vector3::new(0.0, 0.0, 0.0),
        lin: Vector3::new(0.0, 0.0, 0.0),
    };

    #[inline(always)]
    fn scale(&self, k: f64) -> Self {
        Self {
            ang: self.ang * k,
            lin: self.lin * k,
        }
    }

    #[inline(always)]
    fn add(&self, o: &Self) -> Self {
        Self {
            ang: self.ang + o.ang,
            lin: self.lin + o.lin,
        }
    }

    /// Motion cross product `self x m` (rate of change of a motion vector carried by `self`).
    #[inline(always)]
    fn cross_motion(&self, m: &Motion) -> Motion {
        Motion {
            ang: self.ang.cross(&m.ang),
            lin: self.ang.cross(&m.lin) + self.lin.cross(&m.ang),
        }
    }

    /// Force cross product `self x* f`.
    #[inline(always)]
    fn cross_force(&self, f: &Force) -> Force {
        Force {
            ang: self.ang.cross(&f.ang) + self.lin.cross(&f.lin),
            lin: self.ang.cross(&f.lin),
        }
    }

    /// Power pairing: the joint torque a force produces along this motion subspace.
    #[inline(always)]
    fn dot(&self, f: &Force) -> f64 {
        self.ang.dot(&f.ang) + self.lin.dot(&f.lin)
    }
}

impl Force {
    const ZERO: Self = Self {
        ang: Vector3::new(0.0, 0.0, 0.0),
        lin: Vector3::new(0.0, 0.0, 0.0),
    };

    #[inline(always)]
    fn add(&self, o: &Self) -> Self {
        Self {
            ang: self.ang + o.ang,
            lin: self.lin + o.lin,
        }
    }
}

impl Inertia {
    const ZERO: Self = Self {
        m: 0.0,
        h: Vector3::new(0.0, 0.0, 0.0),
        io: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// Momentum (or inertial force) of a motion: `(Io w + h x v, m v - h x w)`.
    #[inline(always)]
    fn apply(&self, v: &Motion) -> Force {
        Force {
            ang: self.io * v.ang + self.h.cross(&v.lin),
            lin: v.lin * self.m - self.h.cross(&v.ang),
        }
    }

    #[inline(always)]
    fn add(&self, o: &Self) -> Self {
        Self {
            m: self.m + o.m,
            h: self.h + o.h,
            io: self.io + o.io,
        }
    }
}

/// `FRAC_PI_2.cos()`: the f64 nearest pi/2 is not pi/2, so this is not 0 (checked in tests).
const COS_FRAC_PI_2: f64 = 6.123233995736766e-17;

/// `sin_cos` of a DH twist. Twists of 0 and +-pi/2 are nearly universal, and returning libm's
/// own values for them saves a call on every evaluation without changing any result.
#[inline(always)]
fn twist_sin_cos(alpha: f64) -> (f64, f64) {
    if alpha == 0.0 {
        (0.0, 1.0)
    } else if alpha == std::f64::consts::FRAC_PI_2 {
        (1.0, COS_FRAC_PI_2)
    } else if alpha == -std::f64::consts::FRAC_PI_2 {
        (-1.0, COS_FRAC_PI_2)
    } else {
        alpha.sin_cos()
    }
}

impl<const N: usize> DhChain<N> {
    /// Inverse dynamics `tau = D(q) qdd + C(q,qd) qd + g(q)` by recursive Newton-Euler (N m);
    /// q in rad, qd in rad/s, qdd in rad/s^2.
    pub fn inverse_dynamics(
        &self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
        qdd: &SVector<f64, N>,
    ) -> SVector<f64, N> {
        let frames = self.frames(q);
        let inertias = self.inertias(&frames);
        self.rnea(&frames, &inertias, qd, Some(qdd), &self.gravity_m_s2)
    }

    /// `C(q,qd) qd + g(q)` (N m): RNEA with `qdd = 0`.
    pub fn nonlinear_effects(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> SVector<f64, N> {
        let frames = self.frames(q);
        let inertias = self.inertias(&frames);
        self.rnea(&frames, &inertias, qd, None, &self.gravity_m_s2)
    }

    /// Gravity torque `g(q)` (N m): RNEA with `qd = qdd = 0`, which reduces to composite
    /// masses and first moments, so no rotational inertia is formed.
    pub fn gravity(&self, q: &SVector<f64, N>) -> SVector<f64, N> {
        let frames = self.frames(q);
        let minus_g = -self.gravity_m_s2;
        let mut tau = SVector::<f64, N>::zeros();
        let mut m = 0.0;
        let mut h = Vector3::zeros();
        for i in (0..N).rev() {
            let mass = self.links[i].mass_kg;
            m += mass;
            h += frames.com[i] * mass;
            // Static load of everything outboard of joint i: base acceleration -g on the composite.
            let f = Force {
                ang: h.cross(&minus_g),
                lin: minus_g * m,
            };
            tau[i] = frames.joint[i].dot(&f);
        }
        tau
    }

    /// Velocity-product torque `C(q,qd) qd` alone (N m): RNEA with zero gravity and `qdd = 0`.
    pub fn coriolis_times_qd(&self, q: &SVector<f64, N>, qd: &SVector<f64, N>) -> SVector<f64, N> {
        let frames = self.frames(q);
        let inertias = self.inertias(&frames);
        self.rnea(&frames, &inertias, qd, None, &Vector3::zeros())
    }

    /// Joint-space mass matrix `D(q)` (kg m^2) by the composite-rigid-body algorithm.
    pub fn mass_matrix(&self, q: &SVector<f64, N>) -> SMatrix<f64, N, N> {
        let frames = self.frames(q);
        let inertias = self.inertias(&frames);
        Self::crba(&frames, &inertias)
    }

    /// `(D(q), C(q,qd) qd + g(q))` in one call (kg m^2, N m): the plant needs both at every
    /// derivative evaluation, and they share forward kinematics and body inertias.
    pub fn mass_matrix_and_nonlinear_effects(
        &self,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SMatrix<f64, N, N>, SVector<f64, N>) {
        let frames = self.frames(q);
        let inertias = self.inertias(&frames);
        let d = Self::crba(&frames, &inertias);
        let h = self.rnea(&frames, &inertias, qd, None, &self.gravity_m_s2);
        (d, h)
    }

    /// Forward kinematics, one `sin_cos` per joint. Frame axes are propagated column by column
    /// (`Rz(q) Rx(alpha)` applied to the previous axes) instead of by 3x3 products.
    #[inline(always)]
    fn frames(&self, q: &SVector<f64, N>) -> Frames<N> {
        let mut joint = [Motion::ZERO; N];
        let mut rot = [Matrix3::zeros(); N];
        let mut com = [Vector3::zeros(); N];
        let mut x = Vector3::x();
        let mut y = Vector3::y();
        let mut z = Vector3::z();
        let mut p = Vector3::zeros();
        // All libm calls first: every xmm register is caller-saved, so calling inside the
        // propagation loop would spill the live frame state around each call.
        let q_sc: [(f64, f64); N] = std::array::from_fn(|i| q[i].sin_cos());
        let alpha_sc: [(f64, f64); N] =
            std::array::from_fn(|i| twist_sin_cos(self.links[i].alpha_rad));
        for i in 0..N {
            let link = &self.links[i];
            joint[i] = Motion {
                ang: z,
                lin: p.cross(&z),
            };
            let (s, c) = q_sc[i];
            let (sa, ca) = alpha_sc[i];
            let x_new = x * c + y * s;
            let y_rot = y * c - x * s;
            let y_new = y_rot * ca + z * sa;
            let z_new = z * ca - y_rot * sa;
            p += z * link.d_m + x_new * link.a_m;
            x = x_new;
            y = y_new;
            z = z_new;
            rot[i] = Matrix3::from_columns(&[x, y, z]);
            com[i] = p + rot[i] * link.com_m;
        }
        Frames { joint, rot, com }
    }

    /// Body spatial inertias about the base origin (parallel-axis shift from each COM).
    #[inline(always)]
    fn inertias(&self, frames: &Frames<N>) -> [Inertia; N] {
        // A plain loop, not `array::from_fn`: the latter's closure was left un-inlined.
        let mut out = [Inertia::ZERO; N];
        for (i, (body, link)) in out.iter_mut().zip(&self.links).enumerate() {
            let r = &frames.rot[i];
            let c = &frames.com[i];
            let m = link.mass_kg;
            let ic = r * link.inertia_kg_m2 * r.transpose();
            let shift = Matrix3::from_diagonal_element(c.norm_squared()) - c * c.transpose();
            *body = Inertia {
                m,
                h: c * m,
                io: ic + shift * m,
            };
        }
        out
    }

    /// Composite-rigid-body algorithm; `D_ij = S_i . (I^c_j S_j)` for `i <= j` holds without
    /// transforms because every spatial vector is already in base coordinates.
    #[inline(always)]
    fn crba(frames: &Frames<N>, inertias: &[Inertia; N]) -> SMatrix<f64, N, N> {
        let mut d = SMatrix::<f64, N, N>::zeros();
        let mut composite = Inertia::ZERO;
        for j in (0..N).rev() {
            composite = composite.add(&inertias[j]);
            let f = composite.apply(&frames.joint[j]);
            for i in 0..=j {
                let dij = frames.joint[i].dot(&f);
                d[(i, j)] = dij;
                d[(j, i)] = dij;
            }
        }
        d
    }

    /// Recursive Newton-Euler; gravity enters as a base acceleration of `-g`, which is exact
    /// because the equations are linear in the accelerations.
    #[inline(always)]
    fn rnea(
        &self,
        frames: &Frames<N>,
        inertias: &[Inertia; N],
        qd: &SVector<f64, N>,
        qdd: Option<&SVector<f64, N>>,
        gravity: &Vector3<f64>,
    ) -> SVector<f64, N> {
        let mut v = Motion::ZERO;
        let mut a = Motion {
            ang: Vector3::zeros(),
            lin: -gravity,
        };
        let mut forces = [Force::ZERO; N];
        for i in 0..N {
            let s = &frames.joint[i];
            let vj = s.scale(qd[i]);
            // S_i is fixed in link i-1, so its rate is v_{i-1} x S_i.
            a = a.add(&v.cross_motion(&vj));
            if let Some(qdd) = qdd {
                a = a.add(&s.scale(qdd[i]));
            }
            v = v.add(&vj);
            let momentum = inertias[i].apply(&v);
            forces[i] = inertias[i].apply(&a).add(&v.cross_force(&momentum));
        }
        let mut tau = SVector::<f64, N>::zeros();
        let mut transmitted = Force::ZERO;
        for i in (0..N).rev() {
            transmitted = transmitted.add(&forces[i]);
            tau[i] = frames.joint[i].dot(&transmitted);
        }
        tau
    }
}

/// The 3-DOF articulated arm of SPEC.md Tables 2 and 3 (SI units), gravity along -z0.
pub fn paper_arm() -> DhChain<3> {
    configured_arm(&LinksConfig::default())
}

/// The paper's DH geometry with the session's mass properties (`[plant.links]`).
pub fn configured_arm(links: &LinksConfig) -> DhChain<3> {
    DhChain {
        links: std::array::from_fn(|i| {
            let l = &PAPER_LINKS[i];
            DhLink {
                d_m: l.d_m,
                a_m: l.a_m,
                alpha_rad: l.alpha_rad,
                mass_kg: links.mass_kg(i),
                com_m: Vector3::from(links.com_m(i)),
                inertia_kg_m2: Matrix3::from_diagonal(&Vector3::from(links.inertia_kg_m2(i))),
            }
        }),
        gravity_m_s2: Vector3::new(0.0, 0.0, -GRAVITY_M_S2),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix4, Vector4};

    /// Deterministic LCG (Knuth MMIX constants) so the property tests need no new dependency.
    struct Lcg(u64);

    impl Lcg {
        fn next_unit(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }

        fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.next_unit()
        }

        fn vector<const N: usize>(&mut self, lo: f64, hi: f64) -> SVector<f64, N> {
            SVector::from_fn(|_, _| self.uniform(lo, hi))
        }
    }

    /// A chain with arbitrary twists, offsets and full (non-diagonal) positive-definite inertias.
    fn random_chain<const N: usize>(rng: &mut Lcg) -> DhChain<N> {
        let links = std::array::from_fn(|_| {
            let l = Matrix3::from_fn(|_, _| rng.uniform(-0.5, 0.5));
            DhLink {
                d_m: rng.uniform(-0.5, 0.5),
                a_m: rng.uniform(0.0, 1.0),
                alpha_rad: rng.uniform(-std::f64::consts::PI, std::f64::consts::PI),
                mass_kg: rng.uniform(0.5, 5.0),
                com_m: Vector3::new(
                    rng.uniform(-0.3, 0.3),
                    rng.uniform(-0.3, 0.3),
                    rng.uniform(-0.3, 0.3),
                ),
                inertia_kg_m2: l * l.transpose() + Matrix3::identity() * 0.01,
            }
        });
        DhChain {
            links,
            gravity_m_s2: Vector3::new(
                rng.uniform(-3.0, 3.0),
                rng.uniform(-3.0, 3.0),
                rng.uniform(-10.0, -5.0),
            ),
        }
    }

    /// Homogeneous transforms built from the four elementary DH factors, independent of the
    /// column-propagation forward kinematics under test. Returns T_0 .. T_N (T_0 = identity).
    fn transforms<const N: usize>(chain: &DhChain<N>, q: &SVector<f64, N>) -> Vec<Matrix4<f64>> {
        let mut out = vec![Matrix4::identity()];
        for (i, link) in chain.links.iter().enumerate() {
            let rz = Matrix4::new_rotation(Vector3::z() * q[i]);
            let tz = Matrix4::new_translation(&Vector3::new(0.0, 0.0, link.d_m));
            let tx = Matrix4::new_translation(&Vector3::new(link.a_m, 0.0, 0.0));
            let rx = Matrix4::new_rotation(Vector3::x() * link.alpha_rad);
            let prev = out[i];
            out.push(prev * rz * tz * tx * rx);
        }
        out
    }

    fn world_coms<const N: usize>(chain: &DhChain<N>, t: &[Matrix4<f64>]) -> Vec<Vector3<f64>> {
        (0..N)
            .map(|i| {
                let c = chain.links[i].com_m;
                (t[i + 1] * Vector4::new(c.x, c.y, c.z, 1.0)).xyz()
            })
            .collect()
    }

    /// Textbook `sum m Jv^T Jv + Jw^T R I R^T Jw`, as an independent check of the CRBA.
    fn jacobian_mass_matrix<const N: usize>(
        chain: &DhChain<N>,
        q: &SVector<f64, N>,
    ) -> SMatrix<f64, N, N> {
        let t = transforms(chain, q);
        let coms = world_coms(chain, &t);
        let mut d = SMatrix::<f64, N, N>::zeros();
        for i in 0..N {
            let mut jv = SMatrix::<f64, 3, N>::zeros();
            let mut jw = SMatrix::<f64, 3, N>::zeros();
            for (j, tj) in t.iter().enumerate().take(i + 1) {
                let z = tj.fixed_view::<3, 1>(0, 2).into_owned();
                let o = tj.fixed_view::<3, 1>(0, 3).into_owned();
                jv.set_column(j, &z.cross(&(coms[i] - o)));
                jw.set_column(j, &z);
            }
            let r = t[i + 1].fixed_view::<3, 3>(0, 0).into_owned();
            let link = &chain.links[i];
            d += jv.transpose() * jv * link.mass_kg
                + jw.transpose() * r * link.inertia_kg_m2 * r.transpose() * jw;
        }
        d
    }

    fn potential_energy<const N: usize>(chain: &DhChain<N>, q: &SVector<f64, N>) -> f64 {
        let t = transforms(chain, q);
        world_coms(chain, &t)
            .iter()
            .zip(chain.links.iter())
            .map(|(c, l)| -l.mass_kg * chain.gravity_m_s2.dot(c))
            .sum()
    }

    /// `C qd` from Christoffel symbols of finite-differenced `D`, and `g = dP/dq`, both from the
    /// Jacobian model: an independent check of the RNEA velocity and gravity terms.
    fn lagrangian_terms<const N: usize>(
        chain: &DhChain<N>,
        q: &SVector<f64, N>,
        qd: &SVector<f64, N>,
    ) -> (SVector<f64, N>, SVector<f64, N>) {
        let h = 1e-6;
        let mut dd = Vec::with_capacity(N);
        let mut g = SVector::<f64, N>::zeros();
        for k in 0..N {
            let mut e = SVector::<f64, N>::zeros();
            e[k] = h;
            let (qp, qm) = (q + e, q - e);
            dd.push(
                (jacobian_mass_matrix(chain, &qp) - jacobian_mass_matrix(chain, &qm)) / (2.0 * h),
            );
            g[k] = (potential_energy(chain, &qp) - potential_energy(chain, &qm)) / (2.0 * h);
        }
        let mut cqd = SVector::<f64, N>::zeros();
        for k in 0..N {
            for i in 0..N {
                for j in 0..N {
                    cqd[k] += (dd[i][(k, j)] - 0.5 * dd[k][(i, j)]) * qd[i] * qd[j];
                }
            }
        }
        (cqd, g)
    }

    fn max_abs<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> f64 {
        m.iter().fold(0.0, |acc, x| acc.max(x.abs()))
    }

    #[test]
    fn twist_shortcuts_are_bit_identical_to_libm() {
        use std::f64::consts::FRAC_PI_2;
        for alpha in [0.0, FRAC_PI_2, -FRAC_PI_2, 0.3, -2.0] {
            assert_eq!(twist_sin_cos(alpha), alpha.sin_cos(), "alpha = {alpha}");
        }
    }

    #[test]
    fn tool_reach_of_the_session_rules_is_the_arms() {
        let arm = paper_arm();
        let reach = arm.links[1].a_m + arm.links[2].a_m;
        assert!((reach - shared_types::config::TOOL_REACH_M).abs() < 1e-12);
        assert_eq!(
            arm.gravity_m_s2,
            Vector3::new(0.0, 0.0, -shared_types::config::GRAVITY_M_S2)
        );
    }

    #[test]
    fn paper_arm_sanity_at_zero() {
        let arm = paper_arm();
        let q = SVector::<f64, 3>::zeros();
        let d = arm.mass_matrix(&q);
        let d_expected = Matrix3::new(
            15.170246, 0.0, 0.0, 0.0, 14.810246, 3.844548, 0.0, 3.844548, 1.672924,
        );
        assert!(max_abs(&(d - d_expected)) < 1e-6, "D(0) = {d}");
        let g = arm.gravity(&q);
        let g_expected = Vector3::new(0.0, 154.554588, 28.031094);
        assert!(max_abs(&(g - g_expected)) < 1e-6, "g(0) = {g}");
    }

    // The reference file has the shape `dynamics --states` prints.
    use crate::dynamics_cli::Output as Reference;

    #[test]
    fn paper_arm_matches_pinocchio_reference() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../tests/fixtures/dynamics.json"
        );
        let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let reference: Reference = serde_json::from_str(&text).expect("dynamics.json schema");
        assert_eq!(reference.states.len(), 20);
        let arm = paper_arm();
        let tol = 1e-9;
        for (n, s) in reference.states.iter().enumerate() {
            let q = Vector3::from(s.q);
            let qd = Vector3::from(s.qd);
            let qdd = Vector3::from(s.qdd);
            let d_ref = Matrix3::from_fn(|r, c| s.mass_matrix[r][c]);
            let err_d = max_abs(&(arm.mass_matrix(&q) - d_ref));
            let err_c =
                max_abs(&(arm.coriolis_times_qd(&q, &qd) - Vector3::from(s.coriolis_times_qd)));
            let err_g = max_abs(&(arm.gravity(&q) - Vector3::from(s.gravity)));
            let err_t = max_abs(&(arm.inverse_dynamics(&q, &qd, &qdd) - Vector3::from(s.tau)));
            assert!(
                err_d < tol && err_c < tol && err_g < tol && err_t < tol,
                "state {n}: |dD| {err_d:e} |dCqd| {err_c:e} |dg| {err_g:e} |dtau| {err_t:e}"
            );
            let (d2, h2) = arm.mass_matrix_and_nonlinear_effects(&q, &qd);
            assert!(max_abs(&(d2 - d_ref)) < tol, "state {n}: combined D");
            let h_ref = Vector3::from(s.coriolis_times_qd) + Vector3::from(s.gravity);
            assert!(max_abs(&(h2 - h_ref)) < tol, "state {n}: combined C qd + g");
        }
    }

    fn check_general_properties<const N: usize>(seed: u64) {
        let mut rng = Lcg(seed);
        for _ in 0..5 {
            let chain: DhChain<N> = random_chain(&mut rng);
            for _ in 0..10 {
                let q = rng.vector::<N>(-std::f64::consts::PI, std::f64::consts::PI);
                let qd = rng.vector::<N>(-3.0, 3.0);
                let qdd = rng.vector::<N>(-5.0, 5.0);

                let d = chain.mass_matrix(&q);
                assert_eq!(d, d.transpose(), "D must be symmetric");
                assert!(d.cholesky().is_some(), "D must be positive definite: {d}");
                let d_jac = jacobian_mass_matrix(&chain, &q);
                assert!(
                    max_abs(&(d - d_jac)) < 1e-12,
                    "CRBA vs Jacobian sum: {d} {d_jac}"
                );

                let h = chain.nonlinear_effects(&q, &qd);
                let tau = chain.inverse_dynamics(&q, &qd, &qdd);
                assert!(max_abs(&(tau - (d * qdd + h))) < 1e-11, "tau != D qdd + h");

                let c = chain.coriolis_times_qd(&q, &qd);
                let g = chain.gravity(&q);
                assert!(max_abs(&(h - (c + g))) < 1e-11, "h != C qd + g");
                let g_rnea = chain.inverse_dynamics(&q, &SVector::zeros(), &SVector::zeros());
                assert!(max_abs(&(g - g_rnea)) < 1e-11, "gravity shortcut != RNEA");

                let (d2, h2) = chain.mass_matrix_and_nonlinear_effects(&q, &qd);
                assert_eq!(
                    (d2, h2),
                    (d, h),
                    "combined call must equal the separate ones"
                );

                let (c_lag, g_lag) = lagrangian_terms(&chain, &q, &qd);
                assert!(
                    max_abs(&(c - c_lag)) < 1e-6,
                    "C qd vs Christoffel: {c} {c_lag}"
                );
                assert!(max_abs(&(g - g_lag)) < 1e-6, "g vs dP/dq: {g} {g_lag}");
            }
        }
    }

    #[test]
    fn general_chain_properties() {
        check_general_properties::<1>(1);
        check_general_properties::<2>(2);
        check_general_properties::<3>(3);
        check_general_properties::<4>(4);
        check_general_properties::<6>(6);
    }

    #[test]
    fn planar_two_link_matches_closed_form() {
        let (l1, l2, lc1, lc2) = (0.9, 0.7, 0.4, 0.3);
        let (m1, m2, i1, i2) = (3.0, 2.0, 0.25, 0.15);
        let grav = 9.81;
        // Off-axis inertia entries (including products xz, yz) must not reach planar torques.
        let inertia = |izz: f64| Matrix3::new(0.4, 0.02, 0.05, 0.02, 0.3, -0.04, 0.05, -0.04, izz);
        let link = |l: f64, lc: f64, m: f64, izz: f64| DhLink {
            d_m: 0.0,
            a_m: l,
            alpha_rad: 0.0,
            mass_kg: m,
            com_m: Vector3::new(lc - l, 0.0, 0.0),
            inertia_kg_m2: inertia(izz),
        };
        let chain = DhChain {
            links: [link(l1, lc1, m1, i1), link(l2, lc2, m2, i2)],
            gravity_m_s2: Vector3::new(0.0, -grav, 0.0),
        };
        let mut rng = Lcg(42);
        for _ in 0..20 {
            let q = rng.vector::<2>(-3.0, 3.0);
            let qd = rng.vector::<2>(-3.0, 3.0);
            let qdd = rng.vector::<2>(-5.0, 5.0);
            let (c2, s2) = (q[1].cos(), q[1].sin());
            let d11 = m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + i1 + i2;
            let d12 = m2 * (lc2 * lc2 + l1 * lc2 * c2) + i2;
            let d22 = m2 * lc2 * lc2 + i2;
            let d_ref = SMatrix::<f64, 2, 2>::new(d11, d12, d12, d22);
            let h = -m2 * l1 * lc2 * s2;
            let c_ref = SVector::<f64, 2>::new(
                2.0 * h * qd[0] * qd[1] + h * qd[1] * qd[1],
                -h * qd[0] * qd[0],
            );
            let c12 = (q[0] + q[1]).cos();
            let g_ref = SVector::<f64, 2>::new(
                (m1 * lc1 + m2 * l1) * grav * q[0].cos() + m2 * lc2 * grav * c12,
                m2 * lc2 * grav * c12,
            );
            assert!(max_abs(&(chain.mass_matrix(&q) - d_ref)) < 1e-12);
            assert!(max_abs(&(chain.coriolis_times_qd(&q, &qd) - c_ref)) < 1e-12);
            assert!(max_abs(&(chain.gravity(&q) - g_ref)) < 1e-12);
            let tau_ref = d_ref * qdd + c_ref + g_ref;
            assert!(max_abs(&(chain.inverse_dynamics(&q, &qd, &qdd) - tau_ref)) < 1e-12);
        }
    }
}
