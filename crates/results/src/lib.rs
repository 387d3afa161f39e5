//! Stored trials and what they say: the supervisor writes every trial into the [`store`], and
//! the command line, the dashboard and the analyses read it back as the paper's Table I
//! ([`table`]: per model, pooled over a variant's seeds, with intervals and the claims' tests).
//! No bus: the supervisor serves the same store over `supervisor/results/**`.

pub mod store;
pub mod table;
