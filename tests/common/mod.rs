//! Helpers shared by the workspace-level tests.
#![allow(dead_code)]
pub mod simlog;
