//! Deep Lagrangian Networks on candle.
