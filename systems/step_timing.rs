//! Wall-clock time of each step set inside the running step, as YADE's `timing.stats()`
//! gives it per engine.
//!
//! `csbdem bench` also times each hot system alone, over and over on the same state. Inside
//! a step the systems take turns with the caches, so a system can cost more there than
//! alone: at 113,000 balls and one thread the integration cost 1.5-2 times its figure alone
//! (docs/performance.md, "Seventh session"). Probes at the [`StepBoundary`]s read the
//! clock between sets; they touch no component, so a timed run keeps its bits.
//!
//! [`StepBoundary`]: crate::simulation::StepBoundary

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use bevy_ecs::prelude::*;

use crate::simulation::{Plugin, Simulation, StepSystems};

/// Seconds spent in each step set since the last [`StepTiming::reset`].
#[derive(Resource, Clone, Debug, Default)]
pub struct StepTiming {
    /// Seconds in each set, in [`StepSystems::ORDER`].
    pub seconds: [f64; StepSystems::ORDER.len()],
    /// Whole steps timed.
    pub steps: u64,
    /// When the last probe ran in the current step (`None` between steps).
    mark: Option<Instant>,
}

impl StepTiming {
    /// Starts over, for example after warm-up steps.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Each set's time in ns per ball per step, named by [`StepSystems::key`]; empty when no
    /// step or ball was timed.
    pub fn ns_per_ball_step(&self, balls: usize) -> Vec<(&'static str, f64)> {
        if self.steps == 0 || balls == 0 {
            return Vec::new();
        }
        let per = 1e9 / (self.steps as f64 * balls as f64);
        StepSystems::ORDER
            .iter()
            .zip(self.seconds)
            .map(|(set, s)| (set.key(), s * per))
            .collect()
    }

    /// The probe at boundary `i`: charges the time since the last probe to set `i - 1`.
    fn lap(&mut self, boundary: usize) {
        let now = Instant::now();
        if let (Some(set), Some(mark)) = (boundary.checked_sub(1), self.mark) {
            self.seconds[set] += (now - mark).as_secs_f64();
        }
        if boundary == StepSystems::ORDER.len() {
            self.steps += u64::from(self.mark.is_some());
            self.mark = None;
        } else {
            self.mark = Some(now);
        }
    }
}

/// Runs of balls whose kernel task [`RunTiming`] times; later runs are not timed (a run is a
/// worker thread's share of the step).
pub const TIMED_RUNS: usize = 64;

/// Wall-clock time of each run of balls' task in the force kernel (the index is the run's
/// place in `ContactAdjacency::runs`), since the last [`RunTiming::reset`], and how long
/// each run's thread then waited in the step for the last run to end. The sums show how
/// evenly the cut shares the kernel between threads; the waits also count what varies from
/// step to step (docs/performance.md, "Twenty-ninth session"). The kernel reads the clock
/// only while this resource exists.
#[derive(Resource, Debug)]
pub struct RunTiming {
    /// What the ends are counted from.
    epoch: Instant,
    /// Each run's task time, ns.
    nanos: [AtomicU64; TIMED_RUNS],
    /// Each run's end in the current step, ns from `epoch`.
    ends: [AtomicU64; TIMED_RUNS],
    /// Each run's wait for the last end, ns.
    waited: [AtomicU64; TIMED_RUNS],
}

impl Default for RunTiming {
    fn default() -> Self {
        Self {
            epoch: Instant::now(),
            nanos: [const { AtomicU64::new(0) }; TIMED_RUNS],
            ends: [const { AtomicU64::new(0) }; TIMED_RUNS],
            waited: [const { AtomicU64::new(0) }; TIMED_RUNS],
        }
    }
}

/// Nanoseconds of a duration, saturating.
fn nanos(d: std::time::Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

impl RunTiming {
    /// Adds a task of run `run` that began at `start` and ends now (beyond [`TIMED_RUNS`]:
    /// not kept).
    pub fn record(&self, run: usize, start: Instant) {
        let end = Instant::now();
        if let (Some(n), Some(e)) = (self.nanos.get(run), self.ends.get(run)) {
            n.fetch_add(nanos(end - start), Ordering::Relaxed);
            e.store(nanos(end - self.epoch), Ordering::Relaxed);
        }
    }

    /// After a step's pass over `runs` runs: adds each run's wait from its end to the last.
    pub fn close_step(&self, runs: usize) {
        // two passes over the ends, so that a timed step allocates nothing
        let ends = &self.ends[..runs.min(TIMED_RUNS)];
        let last = ends
            .iter()
            .map(|e| e.load(Ordering::Relaxed))
            .max()
            .unwrap_or(0);
        for (w, e) in self.waited.iter().zip(ends) {
            let end = e.swap(0, Ordering::Relaxed);
            w.fetch_add(last.saturating_sub(end), Ordering::Relaxed);
        }
    }

    /// Starts over, for example after warm-up steps.
    pub fn reset(&mut self) {
        *self = Self::default();
    }

    /// Each run's seconds, up to the last run timed.
    pub fn totals(&self) -> RunSeconds {
        let runs = self
            .nanos
            .iter()
            .rposition(|n| n.load(Ordering::Relaxed) > 0)
            .map_or(0, |i| i + 1);
        let seconds = |ns: &[AtomicU64]| -> Vec<f64> {
            ns[..runs]
                .iter()
                .map(|n| n.load(Ordering::Relaxed) as f64 * 1e-9)
                .collect()
        };
        RunSeconds {
            busy: seconds(&self.nanos),
            waited: seconds(&self.waited),
        }
    }
}

/// [`RunTiming`]'s sums in seconds, one entry a run (empty without runs).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunSeconds {
    /// Each run's task time.
    pub busy: Vec<f64>,
    /// Each run's thread's wait, after its task, for the last run of its step.
    pub waited: Vec<f64>,
}

/// Adds the probes and the [`StepTiming`] and [`RunTiming`] resources.
pub struct StepTimingPlugin;

impl Plugin for StepTimingPlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.world.init_resource::<StepTiming>();
        sim.world.init_resource::<RunTiming>();
        for boundary in 0..=StepSystems::ORDER.len() {
            sim.add_boundary_systems(boundary, move |mut t: ResMut<StepTiming>| t.lap(boundary));
        }
    }
    fn name(&self) -> &'static str {
        "step_timing"
    }
}
