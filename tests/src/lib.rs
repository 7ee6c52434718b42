//! Shared helpers of the cross-crate scenario tests.
