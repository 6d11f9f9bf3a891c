//! Umbrella package for cross-crate tests and benchmarks.
