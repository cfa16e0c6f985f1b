//! Empty: its presence makes cargo resolve the host features in `[build-dependencies]`.
fn main() {}
