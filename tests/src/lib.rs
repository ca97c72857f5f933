//! Workspace-level integration tests live in `tests/tests/`: they drive the crates together
//! the way the product's pipeline does (simulate, read back through the user-facing data
//! path, and later train, export and compare float with integer results).
