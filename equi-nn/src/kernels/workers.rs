//! Running a whole forward on the thread pool's workers.
//!
//! Each parallel step that a thread outside rayon's pool starts is handed to the pool, and that
//! thread sleeps until the step ends: two thread switches per step, dozens of steps per
//! forward. Called from inside the pool, the steps run on the calling worker and the others
//! join in, with no hand-over.

/// `f()` on one of rayon's worker threads (on this thread where it is one already).
pub fn on_workers<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    match rayon::current_thread_index() {
        Some(_) => f(),
        None => rayon::scope(|_| f()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_on_a_worker_and_returns_its_value() {
        assert!(rayon::current_thread_index().is_none(), "tests run outside the pool");
        let (on_worker, value) = on_workers(|| (rayon::current_thread_index().is_some(), 7));
        assert!(on_worker);
        assert_eq!(value, 7);
        // Nested: stays on the same worker.
        let nested = on_workers(|| {
            let outer = rayon::current_thread_index();
            on_workers(|| rayon::current_thread_index() == outer)
        });
        assert!(nested);
    }
}
