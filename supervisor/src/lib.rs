//! The supervisor: validates a session, launches and watches the plant and controller
//! processes, and reports what they did.

pub mod bench;
pub mod campaign;
pub mod cli;
pub mod compare;
pub mod events;
pub mod export;
pub mod inprocess;
pub mod join;
pub mod launch;
pub mod link;
pub mod mcap_export;
pub mod placement;
pub mod plots;
pub mod recovery;
pub mod replay;
pub mod report;
pub mod run;
pub mod soak;
pub mod stats;
mod table;
pub mod trace;
pub mod watch;
