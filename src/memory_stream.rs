//! What the machine can stream: the STREAM triad (`a = b + s c`) over working sets from
//! inside the caches to far beyond them. A contact table larger than what the machine keeps
//! in cache is streamed from memory every step, so a scene's working set (the paper bench's
//! `kernel_working_set_mb`) is set against where this curve falls (`csbdem bench --scene
//! memory`; docs/performance.md, "Eleventh session").

use std::time::Instant;

use rayon::prelude::*;

/// Working sets timed by `csbdem bench --scene memory`, MB (all three arrays together):
/// from well inside a core's cache to far beyond the paper scene's contact table.
pub const TRIAD_WORKING_SETS_MB: [usize; 9] = [1, 4, 16, 32, 48, 64, 96, 128, 256];

/// Bytes the triad counts per element, as STREAM does: two 8-byte reads and one write (the
/// read for ownership of the written line is not counted).
pub const TRIAD_BYTES_PER_ELEMENT: usize = 24;

/// One triad timing.
#[derive(Clone, Copy, Debug)]
pub struct TriadFigure {
    /// Working set, MB (the three arrays).
    pub megabytes: usize,
    /// Threads of the pool it ran in.
    pub threads: usize,
    /// Counted bytes per second of the fastest pass, GB/s ([`TRIAD_BYTES_PER_ELEMENT`]).
    pub gb_per_s: f64,
}

/// The triad over `megabytes` MB (2^20 bytes, the three arrays together) in the current
/// rayon pool, the arrays cut into one contiguous share per thread (rayon decides which
/// thread takes which); the fastest of `passes` passes after a first one that touches the
/// memory. At 1 MB a pass lasts microseconds, so the fork and join weigh on that figure. Returns the figure and the last element of `a`, so that a test can check that
/// the work was done.
pub fn triad(megabytes: usize, passes: usize) -> (TriadFigure, f64) {
    let n = (megabytes * 1024 * 1024 / TRIAD_BYTES_PER_ELEMENT).max(1);
    let b: Vec<f64> = (0..n).map(|i| i as f64).collect();
    let c: Vec<f64> = (0..n).map(|i| (n - i) as f64).collect();
    let mut a = vec![0.0; n];
    let threads = rayon::current_num_threads().max(1);
    let share = n.div_ceil(threads);
    let scalar = 3.0;
    let pass = |a: &mut [f64]| {
        a.par_chunks_mut(share)
            .zip(b.par_chunks(share))
            .zip(c.par_chunks(share))
            .for_each(|((a, b), c)| {
                for ((a, b), c) in a.iter_mut().zip(b).zip(c) {
                    *a = b + scalar * c;
                }
            });
    };
    pass(&mut a);
    let mut best = f64::INFINITY;
    for _ in 0..passes.max(1) {
        let t = Instant::now();
        pass(&mut a);
        best = best.min(t.elapsed().as_secs_f64());
    }
    let bytes = (n * TRIAD_BYTES_PER_ELEMENT) as f64;
    let figure = TriadFigure {
        megabytes,
        threads,
        gb_per_s: bytes / best.max(1e-12) / 1e9,
    };
    (figure, a[n - 1])
}

/// Passes for a working set: enough that each size streams about 4 GB, at least 5.
pub fn passes_for(megabytes: usize) -> usize {
    (4096 / megabytes.max(1)).max(5)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_triad_computes_a_equals_b_plus_three_c_and_times_it() {
        // the last element: b = n - 1, c = 1, so a = n - 1 + 3
        let n = 1024 * 1024 / TRIAD_BYTES_PER_ELEMENT;
        let (figure, last) = triad(1, 2);
        assert_eq!(last, (n - 1) as f64 + 3.0);
        assert!(figure.gb_per_s.is_finite() && figure.gb_per_s > 0.0);
        assert_eq!(figure.megabytes, 1);
        assert_eq!(figure.threads, rayon::current_num_threads());
    }

    #[test]
    fn every_size_streams_at_least_five_passes() {
        assert_eq!(passes_for(1), 4096);
        assert_eq!(passes_for(256), 16);
        assert_eq!(passes_for(4096), 5);
    }
}
