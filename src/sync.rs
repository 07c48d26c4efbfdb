//! Locking shared state that a panicking holder may have poisoned.

use std::sync::{Mutex, MutexGuard};

/// Locks `m`, taking over a lock poisoned by a holder that panicked: every structure shared this
/// way is left consistent between statements, so the panic (reported where it happened) must not
/// spread to every later user.
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}
