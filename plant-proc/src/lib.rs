pub mod arm;
pub mod dynamics_cli;
pub mod faults;
pub mod motor;
pub mod output;
pub mod plant;
pub mod run_loop;
pub mod session;
