//! The fixed trajectory sets the experiments train, choose and test on, named once: each
//! experiment runs with its constants here, and the report's "Data splits" section prints
//! the same constants, so the two cannot drift apart. A set that a profile chooses (the
//! online test characters, the velocity scales) is the profile's, not here.

/// offline-validation: the thesis' held-out characters of 4.2.1.
pub(crate) const OFFLINE_VALIDATION_TEST: [&str; 3] = ["a", "d", "e"];

/// The validation cosines: held out of training (cos_0, cos_1) and of every test; `--tune`
/// chooses the learning rates on them.
pub const TUNE_VALIDATION: [&str; 2] = ["cos_2", "cos_3"];

/// noise: the held-out test cosines.
pub const NOISE_TEST: [&str; 2] = ["cos_4", "cos_5"];

/// long-term: trained on; the one at [`LONG_TERM_VALIDATION`] validates (early stopping).
pub(crate) const LONG_TERM_TRAIN: [&str; 3] = ["cos_0", "cos_1", "cos_2"];
/// long-term: the index in [`LONG_TERM_TRAIN`] of the validation cosine.
pub(crate) const LONG_TERM_VALIDATION: usize = 2;
/// long-term: cos_4, a test cosine, not cos_3 (a tuning cosine, which this set held until
/// 2026-12-24).
pub(crate) const LONG_TERM_TEST: [&str; 3] = ["cos_4", "cos_0@2", "cos_1@2"];
