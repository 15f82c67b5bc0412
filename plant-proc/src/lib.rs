pub mod arm;
pub mod dynamics_cli;
pub mod faults;
pub mod motor;
pub mod plant;
pub mod session;
