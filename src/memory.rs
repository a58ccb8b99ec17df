//! The process's memory allocator settings: glibc's `malloc` keeps the large buffers a take's
//! fit or ingest frees for the next take instead of handing them back to the kernel.

/// Allocations up to this size come from the heap rather than a fresh `mmap` of their own, bytes.
/// (glibc's default starts at 128 KiB and rises with the sizes freed; every fresh mapping is
/// zero-filled by the kernel page by page on first touch.)
pub const MMAP_THRESHOLD_BYTES: i32 = 32 << 20;

/// Free memory at the top of a heap that is kept rather than returned to the kernel, bytes
/// (glibc's default: 128 KiB, rising with the mmap threshold; setting the mmap threshold alone
/// fixes it there, and the fit then took twice the page faults of the defaults).
pub const TRIM_THRESHOLD_BYTES: i32 = 32 << 20;

/// Set glibc's mmap and trim thresholds ([`MMAP_THRESHOLD_BYTES`], [`TRIM_THRESHOLD_BYTES`]),
/// where the process runs on glibc (elsewhere nothing): a take's series, spectra and simulated
/// forces are buffers of 0.1-30 MB, allocated and freed take after take, and with glibc's
/// defaults most of them were fresh mappings. A fit of the thesis campaign took 510,000-650,000
/// page faults and 1.1-1.4 s of system time (of 17.5-18 s CPU); with these settings 24,000-26,000
/// and 0.1 s, for a peak of 97 MB instead of 73 MB (the fits are the same). Returns whether both
/// settings were accepted.
pub fn tune_allocator() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: `mallopt` sets the allocator's parameters under the allocator's own lock, and
        // both values are within glibc's accepted ranges; `main` calls it before it starts any
        // thread.
        unsafe {
            libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES) == 1
                && libc::mallopt(libc::M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    #[test]
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    fn glibc_accepts_both_settings() {
        assert!(super::tune_allocator());
    }
}
