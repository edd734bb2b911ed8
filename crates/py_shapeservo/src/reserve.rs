//! The extension's allocator: the system's, with a reserve against running out of memory mid-call.
//!
//! The core allocates its large buffers fallibly (`pbd_core::error::try_reserved`): where one does
//! not fit, the call returns `OutOfMemoryError` and changes nothing. Its many small allocations
//! (a pattern's per-column lists, a sort's scratch, a rayon worker's first use of a malloc arena)
//! cannot fail that way: in stable Rust a failed allocation aborts the process, and at an address
//! space limit (`ulimit -v`, a container's memory limit) the small one after a large one that just
//! fitted took the Python process down ("memory allocation of 2048 bytes failed") at 3 of 13 limits
//! tried on a 10,000-particle refinement (`tests/test_core_limits.py` sweeps them).
//!
//! So the allocator holds a reserve of [`RESERVE_BYTES`] of address space (allocated, never
//! touched: no resident memory). An allocation of at most [`RESERVE_FOR`] that fails releases it
//! and is tried once more; a larger one fails as it would (the core's large buffers are the
//! fallible ones, which then return `OutOfMemoryError`). Every call into the core re-arms the
//! reserve before it starts ([`arm`]), and is refused with `OutOfMemoryError` where it cannot: a
//! call then ends with an error or a result, not an abort, unless its small allocations beyond
//! the limit add up to more than the reserve.

use std::alloc::{GlobalAlloc, Layout, System};
use std::ptr::null_mut;
use std::sync::atomic::{AtomicPtr, Ordering};

/// Address space held back for the small allocations of a call that reaches its limit.
pub const RESERVE_BYTES: usize = 64 << 20;

/// The largest allocation that may release the reserve.
const RESERVE_FOR: usize = 8 << 20;

const RESERVE_LAYOUT: Layout = match Layout::from_size_align(RESERVE_BYTES, 4096) {
    Ok(layout) => layout,
    Err(_) => panic!("the reserve's layout"),
};

/// The reserve, or null once released.
static RESERVE: AtomicPtr<u8> = AtomicPtr::new(null_mut());

/// The system allocator with the reserve (see the module docs).
pub struct Reserved;

/// Frees the reserve; false where it was not held.
fn release() -> bool {
    let reserve = RESERVE.swap(null_mut(), Ordering::AcqRel);
    if reserve.is_null() {
        return false;
    }
    // SAFETY: `reserve` came from `System.alloc(RESERVE_LAYOUT)` in `arm` and the swap took it out of
    // RESERVE, so it is freed once.
    unsafe { System.dealloc(reserve, RESERVE_LAYOUT) };
    true
}

/// Holds the reserve (allocating it where it was released); false where it does not fit.
pub fn arm() -> bool {
    if !RESERVE.load(Ordering::Acquire).is_null() {
        return true;
    }
    // SAFETY: RESERVE_LAYOUT has a non-zero size.
    let reserve = unsafe { System.alloc(RESERVE_LAYOUT) };
    if reserve.is_null() {
        return false;
    }
    if RESERVE.compare_exchange(null_mut(), reserve, Ordering::AcqRel, Ordering::Acquire).is_err() {
        // Another thread armed it meanwhile.
        // SAFETY: allocated just above with RESERVE_LAYOUT, never shared.
        unsafe { System.dealloc(reserve, RESERVE_LAYOUT) };
    }
    true
}

/// `allocate()`, and once more after releasing the reserve where it failed (null) for at most
/// [`RESERVE_FOR`] bytes.
fn retrying(size: usize, allocate: impl Fn() -> *mut u8) -> *mut u8 {
    let block = allocate();
    if block.is_null() && size <= RESERVE_FOR && release() {
        return allocate();
    }
    block
}

// SAFETY: every method forwards to `System` with the caller's arguments (once more after freeing
// the reserve, which is memory this allocator never handed out).
unsafe impl GlobalAlloc for Reserved {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract, forwarded.
        retrying(layout.size(), || unsafe { System.alloc(layout) })
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller's contract, forwarded.
        retrying(layout.size(), || unsafe { System.alloc_zeroed(layout) })
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: the caller's contract, forwarded; a failed realloc leaves `ptr` as it was, so it may be
        // tried again.
        retrying(new_size, || unsafe { System.realloc(ptr, layout, new_size) })
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: the caller's contract, forwarded.
        unsafe { System.dealloc(ptr, layout) };
    }
}
