//! End-to-end tests across the densepcr crates live in `tests/`; this library is empty.
#![forbid(unsafe_code)]
