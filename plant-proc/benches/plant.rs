//! Cost of the plant: one state derivative (mass matrix, nonlinear effects, 3x3 Cholesky), one
//! RK4 substep (four derivatives), and one whole control period of a session, i.e.
//! `PlantSession::advance` with its trace row and fine-grid figures, at 1 kHz (100 substeps of
//! h = 1e-5 s) and 10 kHz (10 substeps).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use plant_proc::plant::{join, Plant, State};
use plant_proc::session::{AppliedCommand, PlantSession};
use shared_types::{DesiredTrajectory, NominalModel, SessionConfig, JOINTS, PAPER_MOTOR};
use std::time::{Duration, Instant};

/// Mid-move on the default cosine trajectory (t = 2.5 s, the speed peak of 0.63 rad/s on
/// every joint), with the currents that hold the arm against gravity there and the voltages
/// that drive those currents at that speed.
fn moving_state(plant: &Plant, cfg: &SessionConfig) -> (State, Vector3<f64>) {
    let traj = DesiredTrajectory::from_config(cfg);
    let q = Vector3::from_fn(|j, _| traj.desired(j, 2.5).0);
    let qd = Vector3::from_fn(|j, _| traj.desired(j, 2.5).1);
    let m = &PAPER_MOTOR;
    let g = plant.arm.gravity(&q);
    let ia = g * (m.gear_ratio / m.torque_constant_n_m_per_a);
    let v = ia * m.resistance_ohm + qd * (m.back_emf_v_s_per_rad / m.gear_ratio);
    (join(&q, &qd, &ia), v)
}

fn plant_steps(c: &mut Criterion) {
    let cfg = SessionConfig::default();
    let plant = Plant::from_config(&cfg);
    let (z, v) = moving_state(&plant, &cfg);
    let phi = Vector3::zeros();
    c.bench_function("rk4_substep", |b| {
        b.iter(|| black_box(plant.rk4_step(black_box(&z), black_box(&v), black_box(&phi))))
    });
    c.bench_function("derivative", |b| {
        b.iter(|| black_box(plant.derivative(black_box(&z), black_box(&v), black_box(&phi))))
    });
}

/// The commands of a whole closed-loop session with the nominal voltage law alone (the `none`
/// controller, stable on this plant), so that replaying them from rest moves the arm along
/// the default trajectory exactly as that run did.
fn recorded_commands(cfg: &SessionConfig) -> Vec<AppliedCommand> {
    let law = NominalModel::new(&PAPER_MOTOR, cfg.controller.estimate_ratio);
    let kp = cfg.controller.kp;
    let mut session = PlantSession::new(cfg);
    let mut commands = Vec::with_capacity(session.cycles() as usize);
    while !session.is_done() {
        let s = session.sample();
        let mut cmd = AppliedCommand::default();
        for j in 0..JOINTS {
            let (q_d, qd_d) = session.trajectory.desired(j, s.t_s);
            let u = law.resistance_ohm * s.ia_a[j]
                + law.back_emf_over_gear_v_s_per_rad * (qd_d + kp * (q_d - s.q_rad[j]));
            cmd.voltage_v[j] = u.clamp(-law.max_voltage_v, law.max_voltage_v);
            cmd.saturated[j] = u.abs() >= law.max_voltage_v;
        }
        session.advance(&cmd).expect("the nominal loop is stable");
        commands.push(cmd);
    }
    commands
}

/// One `PlantSession::advance` per iteration. A session holds only N cycles (its trace is
/// preallocated), so the benchmark replays the recorded 5 s run and starts a fresh session,
/// outside the timed region, whenever the current one has run all of them; criterion's
/// iteration counts can therefore be anything.
fn control_period(c: &mut Criterion) {
    let mut group = c.benchmark_group("control_period");
    for (name, rate_hz) in [("1kHz", 1000.0), ("10kHz", 10_000.0)] {
        let cfg = SessionConfig {
            rate_hz,
            ..SessionConfig::default()
        };
        cfg.validate().expect("valid session");
        let commands = recorded_commands(&cfg);
        let mut session = PlantSession::new(&cfg);
        group.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut elapsed = Duration::ZERO;
                let mut left = iters;
                while left > 0 {
                    if session.is_done() {
                        session = PlantSession::new(&cfg);
                    }
                    let k0 = session.cycle() as usize;
                    let n = left.min(session.cycles() - session.cycle()) as usize;
                    let start = Instant::now();
                    for cmd in &commands[k0..k0 + n] {
                        session
                            .advance(black_box(cmd))
                            .expect("replayed run stays finite");
                    }
                    elapsed += start.elapsed();
                    black_box(session.sample());
                    left -= n as u64;
                }
                elapsed
            })
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    // Short enough that the whole file runs in about a minute on a 2-core machine.
    config = Criterion::default()
        .measurement_time(Duration::from_secs(3))
        .warm_up_time(Duration::from_secs(1))
        .sample_size(50);
    targets = plant_steps, control_period
}
criterion_main!(benches);
