//! The supervisor: validates a session, launches and watches the plant and controller
//! processes, and reports what they did.

pub mod inprocess;
