//! Deterministic parallel loops: results must not depend on the thread count.
//!
//! Reductions cut their work into chunks of a fixed size (not a size that depends on the
//! number of threads) and add the chunk results in chunk order, so 1 and 2 threads give the
//! same bits. Loops whose rows do not interact use a smaller task size, tuned for balance.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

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

/// Columns of the same rows, cut together at a row: what [`map_reduce_parts`] hands out.
pub trait Rows: Sized + Send {
    /// Rows in every column (of columns of different lengths, the shortest's, as a zip of
    /// them would give).
    fn rows(&self) -> usize;
    /// Rows `..mid` and `mid..` of every column.
    fn split_rows(self, mid: usize) -> (Self, Self);
}

impl<T: Send> Rows for &mut [T] {
    fn rows(&self) -> usize {
        self.len()
    }
    fn split_rows(self, mid: usize) -> (Self, Self) {
        self.split_at_mut(mid)
    }
}

impl<T: Sync> Rows for &[T] {
    fn rows(&self) -> usize {
        self.len()
    }
    fn split_rows(self, mid: usize) -> (Self, Self) {
        self.split_at(mid)
    }
}

macro_rules! rows_tuple {
    ($($name:ident),+) => {
        impl<$($name: Rows),+> Rows for ($($name,)+) {
            fn rows(&self) -> usize {
                #[allow(non_snake_case)]
                let ($($name,)+) = self;
                [$($name.rows()),+].into_iter().min().unwrap_or(0)
            }
            fn split_rows(self, mid: usize) -> (Self, Self) {
                #[allow(non_snake_case)]
                let ($($name,)+) = self;
                #[allow(non_snake_case)]
                let ($($name,)+) = ($($name.split_rows(mid),)+);
                (($($name.0,)+), ($($name.1,)+))
            }
        }
    };
}
rows_tuple!(A, B);
rows_tuple!(A, B, C);
rows_tuple!(A, B, C, D);
rows_tuple!(A, B, C, D, E);

/// `f(first, rows)` over tasks of at most [`ROWS_PER_TASK`] rows, the results joined with
/// `reduce`, where `parts` cut the rows (part `k` starts at row `part_start(k)`, part 0 at
/// row 0; the balls' runs of the force kernel): the parts are halved as the kernel halves
/// its runs, each part its own tree of tasks.
///
/// Why: with `rayon::join`, the thread that starts a step takes the first half of each
/// split and the other thread the second, so a part goes to the thread that computes its
/// run's forces. A ball's sums, position and speed then stay in that core's cache from one
/// system to the next; cut anywhere else, a share of them comes from the other core's cache
/// each time. Only the schedule depends on the parts, so `reduce` must not depend on the
/// grouping (a max, the earliest of two rows) for results to keep their bits.
pub fn map_reduce_parts<R: Rows, T: Send>(
    parts: usize,
    part_start: &(impl Fn(usize) -> usize + Sync),
    rows: R,
    f: &(impl Fn(usize, R) -> T + Sync),
    reduce: &(impl Fn(T, T) -> T + Sync),
) -> T {
    let tree = Parts {
        start: part_start,
        f,
        reduce,
    };
    tree.from(0..parts.max(1), 0, rows)
}

/// What [`map_reduce_parts`] hands down its tree of tasks.
struct Parts<'a, S, F, G> {
    start: &'a S,
    f: &'a F,
    reduce: &'a G,
}

impl<S, F, G> Parts<'_, S, F, G>
where
    S: Fn(usize) -> usize + Sync,
{
    /// Parts `range` (the first at row `first`) of `rows`.
    fn from<R: Rows, T: Send>(&self, range: std::ops::Range<usize>, first: usize, rows: R) -> T
    where
        F: Fn(usize, R) -> T + Sync,
        G: Fn(T, T) -> T + Sync,
    {
        if range.len() < 2 {
            return self.tasks(first, rows);
        }
        let half = range.start + range.len() / 2;
        let mid = (self.start)(half).saturating_sub(first).min(rows.rows());
        let (low, high) = rows.split_rows(mid);
        let (a, b) = rayon::join(
            || self.from(range.start..half, first, low),
            || self.from(half..range.end, first + mid, high),
        );
        (self.reduce)(a, b)
    }

    /// One part's rows (the first at `first`) in tasks of at most [`ROWS_PER_TASK`], halved.
    fn tasks<R: Rows, T: Send>(&self, first: usize, rows: R) -> T
    where
        F: Fn(usize, R) -> T + Sync,
        G: Fn(T, T) -> T + Sync,
    {
        let n = rows.rows();
        if n <= ROWS_PER_TASK {
            return (self.f)(first, rows);
        }
        let mid = n.div_ceil(ROWS_PER_TASK) / 2 * ROWS_PER_TASK;
        let (low, high) = rows.split_rows(mid);
        let (a, b) = rayon::join(|| self.tasks(first, low), || self.tasks(first + mid, high));
        (self.reduce)(a, b)
    }
}

/// How long a worker kept awake by [`with_workers_awake`] looks for work without finding
/// any before it stops looking and may fall asleep: longer than the serial gaps between the
/// systems of a step (tens of microseconds), shorter than a rebuild.
pub const AWAKE_IDLE_LIMIT: Duration = Duration::from_micros(500);

/// Runs `f` (a step: a sequence of parallel systems) on this thread while the pool's other
/// worker keeps looking for its parallel work instead of falling asleep between systems.
///
/// Why: a rayon worker that finds no work sleeps after a few tens of microseconds, and the
/// next parallel loop must wake it. Between the systems of a step that happens most times:
/// in the peer scene at two threads, accumulation's second run started 39 us late on
/// average (docs/performance.md, "Eighth session"). OpenMP runtimes spin between parallel
/// regions for the same reason. The worker looks with `rayon::yield_now`, so it takes the
/// step's tasks as soon as they are queued; it stops when `f` returns, or after
/// [`AWAKE_IDLE_LIMIT`] without work. Only the schedule of the tasks changes, never which
/// task computes what, so results keep their bits. With one thread, or outside a pool, `f`
/// just runs.
pub fn with_workers_awake<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_none() || rayon::current_num_threads() < 2 {
        return f();
    }
    let done = AtomicBool::new(false);
    let (result, ()) = rayon::join(
        || {
            // set even if `f` panics, so the looking worker stops
            let _done = SetOnDrop(&done);
            f()
        },
        || keep_looking(&done),
    );
    result
}

/// Sets its flag when dropped.
struct SetOnDrop<'a>(&'a AtomicBool);

impl Drop for SetOnDrop<'_> {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Release);
    }
}

/// Runs the pool's queued tasks until `done`, or until none came for [`AWAKE_IDLE_LIMIT`].
fn keep_looking(done: &AtomicBool) {
    let mut idle_since: Option<Instant> = None;
    while !done.load(Ordering::Acquire) {
        match rayon::yield_now() {
            Some(rayon::Yield::Executed) => idle_since = None,
            Some(rayon::Yield::Idle) => {
                let since = *idle_since.get_or_insert_with(Instant::now);
                if since.elapsed() > AWAKE_IDLE_LIMIT {
                    return;
                }
                // as rayon's own idle loop: on a shared machine the core goes to whoever
                // needs it, here it comes straight back
                std::thread::yield_now();
            }
            None => return,
        }
    }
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

    /// Every row goes to one task, once, with its own row number; no task is longer than
    /// `ROWS_PER_TASK` or crosses a part's start; the result is the same at 1 and 2 threads
    /// and whatever the parts; starts past the rows, or out of order, only make parts empty.
    #[test]
    fn parts_give_each_row_once_and_tasks_stay_inside_their_part() {
        let n = 5_000;
        let check = |parts: usize, starts: &[usize]| {
            let mut seen = vec![0u32; n];
            let mut first_row = vec![usize::MAX; n];
            let start = |k: usize| starts[k];
            let tasks = map_reduce_parts(
                parts,
                &start,
                (&mut seen[..], &mut first_row[..]),
                &|first, (seen, firsts): (&mut [u32], &mut [usize])| {
                    assert!(seen.len() <= ROWS_PER_TASK, "a task of {} rows", seen.len());
                    for (k, (s, f)) in seen.iter_mut().zip(firsts.iter_mut()).enumerate() {
                        *s += 1;
                        *f = first + k;
                    }
                    vec![(first, first + seen.len())]
                },
                &|mut a: Vec<(usize, usize)>, b| {
                    a.extend(b);
                    a
                },
            );
            assert!(seen.iter().all(|&s| s == 1), "each row once");
            assert!(
                first_row.iter().enumerate().all(|(i, &f)| f == i),
                "row numbers"
            );
            // out of order, a start below an earlier one makes an empty part instead
            let in_order = starts.windows(2).all(|w| w[0] <= w[1]);
            for &(lo, hi) in tasks.iter().filter(|_| in_order) {
                for &s in &starts[..parts.min(starts.len())] {
                    assert!(
                        !(lo < s && s < hi),
                        "task {lo}..{hi} crosses part start {s}"
                    );
                }
            }
            let rows: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).sin()).collect();
            let largest = map_reduce_parts(
                parts,
                &start,
                &rows[..],
                &|_, r: &[f64]| r.iter().copied().fold(f64::MIN, f64::max),
                &|a: f64, b: f64| a.max(b),
            );
            assert_eq!(largest, rows.iter().copied().fold(f64::MIN, f64::max));
            tasks.len()
        };
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        for starts in [
            vec![0],
            vec![0, 1_700],
            vec![0, 1_000, 1_001, 4_999],
            vec![0, 4_000, 2_000],
            vec![0, 7_000],
        ] {
            let one_thread = check(starts.len(), &starts);
            assert_eq!(two.install(|| check(starts.len(), &starts)), one_thread);
        }
        // one part: tasks of `ROWS_PER_TASK`, halved
        assert_eq!(check(1, &[0]), n.div_ceil(ROWS_PER_TASK));
        assert_eq!(check(0, &[0]), n.div_ceil(ROWS_PER_TASK));
        // a part that starts at 1,700: its tasks start there
        assert_eq!(
            check(2, &[0, 1_700]),
            1_700_usize.div_ceil(ROWS_PER_TASK) + (n - 1_700).div_ceil(ROWS_PER_TASK)
        );
    }

    /// A step kept awake gives its result, and its panic, as if it ran alone, and leaves
    /// the pool working.
    #[test]
    fn a_step_kept_awake_returns_its_result_and_its_panic() {
        let f = |i: usize| ((i as f64) * 0.37).sin();
        let two = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let (awake, alone) = two.install(|| {
            (
                with_workers_awake(|| sum_by_index(100_000, f)),
                sum_by_index(100_000, f),
            )
        });
        assert_eq!(awake.to_bits(), alone.to_bits());
        let caught = two.install(|| {
            std::panic::catch_unwind(|| with_workers_awake(|| panic!("a failing step")))
        });
        assert!(caught.is_err());
        assert_eq!(two.install(|| with_workers_awake(|| 7)), 7);
        assert_eq!(with_workers_awake(|| 8), 8, "outside a pool");
    }

    #[test]
    fn jobs_come_back_in_index_order_whatever_the_schedule() {
        let r = run_jobs(5, 2, &[4, 2, 0, 1, 3], |i| i * 10);
        assert_eq!(r, vec![Some(0), Some(10), Some(20), Some(30), Some(40)]);
        assert_eq!(run_jobs(0, 3, &[], |i| i), Vec::<Option<usize>>::new());
    }
}
