//! Deterministic parallel loops: results must not depend on the thread count.
//!
//! Reductions cut their work into chunks of a fixed size (not a size that depends on the
//! number of threads) and add the chunk results in chunk order, so 1 and 2 threads give the
//! same bits. Loops whose rows do not interact use a smaller task size, tuned for balance.

use rayon::prelude::*;

/// Rows per partial sum in reductions; fixed so that sums are thread-count independent
/// (changing it changes their rounding, and so results).
pub const CHUNK: usize = 2048;

/// Rows per parallel task in loops whose rows are independent of each other (contact
/// forces, accumulation onto balls, integration). No sum crosses rows there, so this size
/// does not change results and is tuned for balance alone: with 512, two threads share a
/// 4,167-ball scene in nine tasks instead of three (docs/performance.md).
pub const ROWS_PER_TASK: usize = 512;

/// Sum of `f(i)` for `i` in `0..n`, added in a fixed order whatever the thread count.
pub fn sum_by_index(n: usize, f: impl Fn(usize) -> f64 + Sync) -> f64 {
    let partial: Vec<f64> = (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let lo = c * CHUNK;
            let hi = (lo + CHUNK).min(n);
            (lo..hi).map(&f).sum::<f64>()
        })
        .collect();
    partial.into_iter().sum()
}

/// Maximum of `f(i)` for `i` in `0..n` (0 when empty); max is order-independent.
pub fn max_by_index(n: usize, f: impl Fn(usize) -> f64 + Sync) -> f64 {
    extreme_by_index(n, 0.0, f64::max, f)
}

/// Minimum of `f(i)` for `i` in `0..n` (infinity when empty); min is order-independent.
pub fn min_by_index(n: usize, f: impl Fn(usize) -> f64 + Sync) -> f64 {
    extreme_by_index(n, f64::INFINITY, f64::min, f)
}

/// `f64::max` or `f64::min` over `f(i)`: exact, so the grouping cannot change the result.
fn extreme_by_index(
    n: usize,
    identity: f64,
    pick: fn(f64, f64) -> f64,
    f: impl Fn(usize) -> f64 + Sync,
) -> f64 {
    (0..n.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let lo = c * CHUNK;
            let hi = (lo + CHUNK).min(n);
            (lo..hi).map(&f).fold(identity, pick)
        })
        .reduce(|| identity, pick)
}

/// Runs `f(0..n)` as `jobs` independent jobs at a time (studies and calibrations run
/// whole simulations side by side), each inside its own rayon pool of `cores / jobs`
/// threads; results come back in index order. Every simulation is deterministic whatever
/// its thread count, so the schedule does not change the results, only the wall time.
pub fn run_jobs<R: Send>(
    n: usize,
    jobs: usize,
    order: &[usize],
    f: impl Fn(usize) -> R + Sync,
) -> Vec<Option<R>> {
    use std::sync::Mutex;
    use std::sync::atomic::{AtomicUsize, Ordering};
    let jobs = jobs.max(1).min(n.max(1));
    let threads = (std::thread::available_parallelism()
        .map(|c| c.get())
        .unwrap_or(1)
        / jobs)
        .max(1);
    let queue: Vec<usize> = if order.is_empty() {
        (0..n).collect()
    } else {
        order.to_vec()
    };
    let next = AtomicUsize::new(0);
    let out: Mutex<Vec<Option<R>>> = Mutex::new((0..n).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build();
                loop {
                    let k = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&i) = queue.get(k) else { break };
                    let r = match &pool {
                        Ok(pool) => pool.install(|| f(i)),
                        Err(_) => f(i),
                    };
                    if let Ok(mut o) = out.lock() {
                        o[i] = Some(r);
                    }
                }
            });
        }
    });
    out.into_inner().unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sum_is_identical_for_one_and_two_threads() {
        let f = |i: usize| ((i as f64) * 0.37).sin() * 1e-3 + 1.0 / (i as f64 + 1.0);
        let n = 100_000;
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let a = one.install(|| sum_by_index(n, f));
        let b = two.install(|| sum_by_index(n, f));
        assert_eq!(a.to_bits(), b.to_bits());
        assert_eq!(max_by_index(3, |i| i as f64), 2.0);
        assert_eq!(max_by_index(0, |i| i as f64), 0.0);
    }

    #[test]
    fn jobs_come_back_in_index_order_whatever_the_schedule() {
        let r = run_jobs(5, 2, &[4, 2, 0, 1, 3], |i| i * 10);
        assert_eq!(r, vec![Some(0), Some(10), Some(20), Some(30), Some(40)]);
        assert_eq!(run_jobs(0, 3, &[], |i| i), Vec::<Option<usize>>::new());
    }
}
