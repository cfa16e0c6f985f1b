//! Progress and cancellation of a long fit (a GP's hyperparameter search and O(N^3)
//! factorisation, an SVR grid, LWPR's passes), shared between the thread that fits and one
//! that watches it: Python's Ctrl-C poller, a progress display.
use crate::error::{Error, Result};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// The fit counts its steps (`done` of `total`, in the kind's own units: see each kind's
/// `fit_with`) and asks [`FitControl::check`] between them, and between the blocks of any
/// step long enough to matter (a factorisation polls once per 64-column block), so that a
/// cancel is honoured within a fraction of a second; the watcher reads
/// [`FitControl::progress`] and may [`FitControl::cancel`].
#[derive(Debug, Default)]
pub struct FitControl {
    cancel: AtomicBool,
    done: AtomicUsize,
    total: AtomicUsize,
}

impl FitControl {
    /// Not cancelled, no steps yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// Asks the fit to stop; it returns [`Error::Cancelled`] at its next check.
    pub fn cancel(&self) {
        self.cancel.store(true, Ordering::Relaxed);
    }

    /// Whether [`FitControl::cancel`] was called.
    pub fn is_cancelled(&self) -> bool {
        self.cancel.load(Ordering::Relaxed)
    }

    /// `Err(Error::Cancelled)` once cancelled: the `?` a fit puts between its steps.
    pub fn check(&self) -> Result<()> {
        if self.is_cancelled() {
            Err(Error::Cancelled)
        } else {
            Ok(())
        }
    }

    /// Adds `steps` to the steps the fit will take (kinds that call others, as
    /// `rne-residual` calls the GP, add their own).
    pub fn add_total(&self, steps: usize) {
        self.total.fetch_add(steps, Ordering::Relaxed);
    }

    /// One step done, then [`FitControl::check`].
    pub fn step(&self) -> Result<()> {
        self.done.fetch_add(1, Ordering::Relaxed);
        self.check()
    }

    /// Sets the count of steps done, for loops that know it (a training's epoch).
    pub fn set_done(&self, done: usize) {
        self.done.store(done, Ordering::Relaxed);
    }

    /// (steps done, steps in all) as the fit has announced them.
    pub fn progress(&self) -> (usize, usize) {
        (
            self.done.load(Ordering::Relaxed),
            self.total.load(Ordering::Relaxed),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_steps_and_refuses_after_cancel() {
        let c = FitControl::new();
        c.add_total(3);
        c.step().unwrap();
        c.step().unwrap();
        assert_eq!(c.progress(), (2, 3));
        c.cancel();
        assert!(matches!(c.step(), Err(Error::Cancelled)));
        assert!(matches!(c.check(), Err(Error::Cancelled)));
        assert_eq!(c.progress(), (3, 3));
    }
}
