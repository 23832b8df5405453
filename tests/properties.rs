//! Invariants of the core.
