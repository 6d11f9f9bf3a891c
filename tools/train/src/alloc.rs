//! The allocator's settings for training.
//!
//! A training step allocates and frees the same few hundred tensors every iteration. By default
//! mimalloc returns freed pages to the OS after 10 ms, so the next step gets fresh pages that
//! the kernel must zero: 9.7 % of the lemniscate step's time was `clear_page_erms` (perf, see
//! docs/RESULTS.md, "One training step"). Keeping them costs nothing but the peak footprint,
//! which a trainer holds anyway.

/// `mi_option_purge_delay` in mimalloc's `mi_option_t` (v2 and v3 headers agree; the Rust
/// bindings do not name it).
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Tells mimalloc never to return freed pages to the OS (purge delay −1). Call it first thing
/// in `main`, in binaries whose global allocator is mimalloc; elsewhere it changes nothing.
pub fn keep_freed_pages() {
    // SAFETY: mi_option_set only stores the option's value (an atomic in mimalloc); it has no
    // preconditions and is sound to call at any time from any thread.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) };
}

/// The purge delay in force (ms; −1: never).
pub fn purge_delay_ms() -> i64 {
    // SAFETY: as above, a read of the option's value.
    unsafe { libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) as i64 }
}

#[cfg(test)]
mod tests {
    #[test]
    fn freed_pages_are_kept_after_the_call() {
        super::keep_freed_pages();
        assert_eq!(super::purge_delay_ms(), -1);
    }
}
