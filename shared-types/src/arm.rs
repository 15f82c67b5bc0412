//! The arm's nameplate (SPEC.md Tables 2 and 3): DH geometry and mass properties of each link,
//! as plain numbers, so the session's defaults and the plant's model are the same table.

/// One link of Tables 2 and 3: standard DH `T_i = Rz(q_i) Tz(d_i) Tx(a_i) Rx(alpha_i)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkParams {
    /// DH offset along z_{i-1} (m).
    pub d_m: f64,
    /// DH length along x_i (m).
    pub a_m: f64,
    /// DH twist about x_i (rad).
    pub alpha_rad: f64,
    /// Link mass (kg).
    pub mass_kg: f64,
    /// Centre of mass in frame i (m).
    pub com_m: [f64; 3],
    /// Principal moments of inertia about the COM, along frame i's axes (kg m^2).
    pub inertia_kg_m2: [f64; 3],
}

/// The paper's three links, base outwards.
pub const PAPER_LINKS: [LinkParams; 3] = [
    LinkParams {
        d_m: 0.28,
        a_m: 0.0,
        alpha_rad: std::f64::consts::FRAC_PI_2,
        mass_kg: 19.0,
        com_m: [0.0, -0.22, 0.0],
        inertia_kg_m2: [0.34, 0.36, 0.31],
    },
    LinkParams {
        d_m: 0.0,
        a_m: 0.76,
        alpha_rad: 0.0,
        mass_kg: 18.18,
        com_m: [-0.51, 0.0, 0.0],
        inertia_kg_m2: [0.18, 1.32, 1.31],
    },
    LinkParams {
        d_m: 0.0,
        a_m: 0.93,
        alpha_rad: 0.0,
        mass_kg: 10.99,
        com_m: [-0.67, 0.0, 0.0],
        inertia_kg_m2: [0.07, 0.92, 0.93],
    },
];

/// Gravitational acceleration along -z0 (m/s^2).
pub const GRAVITY_M_S2: f64 = 9.81;
