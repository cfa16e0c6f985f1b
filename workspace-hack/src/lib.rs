//! No code: this crate only asks cargo for one feature set of delan's shared dependencies,
//! so that every build of the workspace (the tests, the lean selection, an outside crate,
//! the Python extension) compiles each of them once. Its `Cargo.toml` says which and why.
