//! Per-thread work buffers that keep their memory from one call to the next.
//!
//! A Winograd layer's transformed tiles are megabytes per chunk that each call overwrites
//! before it reads them. Allocated per call, they are zeroed first (`calloc`'s memset: 3.8% of
//! the batch-1 encoder's profile). A [`Scratch`] takes a buffer this thread gave back earlier,
//! so only growth beyond the largest length it ever held is zeroed.

use std::cell::RefCell;
use std::ops::{Deref, DerefMut};

/// Buffers one thread keeps (a Winograd chunk holds two; a nested job on the same thread two
/// more).
const KEPT: usize = 4;

thread_local! {
    static FREE: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
}

/// Bytes the first value is aligned to: one cache line, so that a 16-lane vector at a multiple
/// of 16 values neither spans two lines nor shares one with a vector another thread writes.
const ALIGN: usize = 64;

/// `len` values that hold whatever an earlier user left (zero where none wrote): a caller
/// reads only what it wrote. The first value starts a cache line. Dropping it
/// gives the buffer back to the thread it drops on.
pub struct Scratch {
    values: Vec<f32>,
    start: usize,
    len: usize,
}

impl Scratch {
    /// A buffer of `len` values, taken from this thread's free ones where it has one.
    pub fn new(len: usize) -> Self {
        let mut values = FREE.with(|free| free.borrow_mut().pop()).unwrap_or_default();
        let spare = ALIGN / std::mem::size_of::<f32>() - 1;
        if values.len() < len + spare {
            values.resize(len + spare, 0.0);
        }
        let start = values.as_ptr().align_offset(ALIGN).min(spare);
        Self { values, start, len }
    }
}

impl Deref for Scratch {
    type Target = [f32];

    fn deref(&self) -> &[f32] {
        &self.values[self.start..][..self.len]
    }
}

impl DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.values[self.start..][..self.len]
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let values = std::mem::take(&mut self.values);
        // `try_with`: a thread that is exiting has no free list left to keep it in.
        let _ = FREE.try_with(|free| {
            let mut free = free.borrow_mut();
            if free.len() < KEPT {
                free.push(values);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_buffer_comes_back_with_its_values_and_new_memory_is_zero() {
        let ptr = {
            let mut a = Scratch::new(6);
            assert!(a.iter().all(|&v| v == 0.0), "fresh memory is zero");
            a.copy_from_slice(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
            a.as_ptr()
        };
        let b = Scratch::new(4);
        assert_eq!(b.len(), 4);
        assert_eq!(b.as_ptr(), ptr, "the same thread gets its buffer back");
        assert_eq!(&b[..], &[1.0, 2.0, 3.0, 4.0], "without zeroing what it held");
        drop(b);
        // Longer than it ever was, and aligned to a cache line however the memory moved.
        let c = Scratch::new(1000);
        assert_eq!(c.len(), 1000);
        for s in [&c, &Scratch::new(3)] {
            assert_eq!(s.as_ptr() as usize % ALIGN, 0, "the first value starts a cache line");
        }
        // Two at once: the second is a new buffer.
        let d = Scratch::new(3);
        assert_ne!(d.as_ptr(), c.as_ptr());
    }
}
