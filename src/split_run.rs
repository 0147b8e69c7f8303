//! A scenario split at a stage: the stages up to the split run once into a sample, the
//! rest run from that sample as often as needed. Calibration and the speed-error study
//! both compare loading runs on one packed, bonded sample, so the comparison is not
//! blurred by packing noise and the packing is paid once.
//!
//! A tail run behaves like a run of the whole scenario with the tail's settings: the split
//! stage's contact models are applied again (they may be the quantity under study), and the
//! tail scenario's motion settings (time-step safety, local damping, density scaling) replace
//! those the sample was packed with; a local damping set by a stage up to the split stays in
//! force, as it would in a whole run.

use std::time::Instant;

use crate::analysis::curve::CurvePoint;
use crate::resources::{LocalDamping, SimClock};
use crate::runner::{RunError, RunPosition, interrupt_requested, run_protocol_from};
use crate::sample;
use crate::sample::SampleState;
use crate::scenario::{LoadedScenario, Scenario, TableKind, build};
use crate::systems::contact::model::ContactModels;
use crate::systems::output::recorders::Recorders;

/// Runs the stages `0..=split` of `loaded` (no snapshots, no sample files) and returns the
/// sample as that last stage leaves it.
pub fn run_head(loaded: &LoadedScenario, split: usize) -> Result<SampleState, String> {
    let mut s = loaded.scenario.clone();
    s.stages.truncate(split + 1);
    for st in &mut s.stages {
        st.snapshots = None;
        st.save_sample = None;
    }
    let mut sim = build::simulation_for(loaded).map_err(|e| e.to_string())?;
    let file = loaded.path.display().to_string();
    run_interruptible(&mut sim, &s, &file)?;
    Ok(SampleState::from_simulation(&mut sim))
}

/// What a tail run gave.
#[derive(Clone, Debug)]
pub struct TailRun {
    /// The `stress_strain` table's `(strain, stress)` rows (empty if the tail records none).
    pub curve: Vec<CurvePoint>,
    /// Steps taken by the tail.
    pub steps: u64,
    /// Wall-clock seconds of the tail.
    pub wall_seconds: f64,
    /// Balls in the sample.
    pub balls: usize,
}

/// Restores `sample` (packed with density scaling `sample_density_scaling`), applies the
/// split stage's contact models and `loaded`'s motion settings, runs the stages after
/// `split` (no snapshots, no sample files) and returns the recorded curve.
pub fn run_tail(
    loaded: &LoadedScenario,
    split: usize,
    sample: &SampleState,
    sample_density_scaling: f64,
) -> Result<TailRun, String> {
    let t0 = Instant::now();
    let full = &loaded.scenario;
    let mut shell = full.clone();
    shell.bodies.balls.clear();
    shell.bodies.walls.clear();
    shell.bodies.sample = None;
    shell.bodies.xyzr = None;
    // the plugins of the whole protocol (e.g. rotation, which the bond stage's friction
    // switches on), and the state of the bonded sample
    let mut sim = build::simulation(&shell);
    sample::restore(&mut sim, sample);
    if let Some(c) = full.stages.get(split).and_then(|st| st.contact.as_ref()) {
        let mut models = *sim.world.resource::<ContactModels>();
        build::apply_contact_section(c, &mut models);
        sim.world.insert_resource(models);
        sim.world
            .insert_resource(build::features(&models, full.motion.rotation));
        crate::systems::contact::refresh_stiffness(&mut sim.world);
        // new stiffnesses: the first step re-lists the pairs and re-derives the time step
        crate::systems::broadphase::request_rebuild(&mut sim.world);
    }
    build::apply_motion(&mut sim, &full.motion, sample_density_scaling);
    // the sample's gravity acted on its own masses; these now carry the full run's scaling
    sim.world.insert_resource(full.motion.body_force());
    // a damping set by a stage up to the split stays in force, as in a whole run
    sim.world
        .insert_resource(LocalDamping(damping_in_force(full, split)));
    let start_step = sim.world.resource::<SimClock>().step;
    let mut tail = full.clone();
    tail.stages
        .drain(..=split.min(tail.stages.len().saturating_sub(1)));
    for st in &mut tail.stages {
        st.snapshots = None;
        st.save_sample = None;
    }
    let file = loaded.path.display().to_string();
    run_interruptible(&mut sim, &tail, &file)?;
    let steps = sim.world.resource::<SimClock>().step - start_step;
    let curve = sim
        .world
        .resource::<Recorders>()
        .tables
        .get(&TableKind::StressStrain)
        .and_then(|t| t.curve())
        .unwrap_or_default();
    Ok(TailRun {
        curve,
        steps,
        wall_seconds: t0.elapsed().as_secs_f64(),
        balls: sim.ball_count(),
    })
}

/// What a run stopped by Ctrl-C or SIGTERM reports: the batch commands list it as the
/// run's failure.
pub const INTERRUPTED: &str = "interrupted (Ctrl-C or SIGTERM)";

/// The stages of `s`, stopped after the step in which Ctrl-C or SIGTERM arrives
/// ([`crate::runner::request_interrupt`]), so that a study or a calibration stops within a
/// step and keeps the runs it finished.
fn run_interruptible(sim: &mut crate::Simulation, s: &Scenario, file: &str) -> Result<(), String> {
    let stop = |_: &mut crate::Simulation, _: RunPosition, _: &[crate::runner::StageRecord]| {
        if interrupt_requested() {
            Err(RunError::Io(INTERRUPTED.into()))
        } else {
            Ok(())
        }
    };
    let (_, failure) = run_protocol_from(
        sim,
        s,
        file,
        true,
        RunPosition::default(),
        &[],
        stop,
        |_, _| Ok(()),
    );
    failure.map_or(Ok(()), |f| Err(f.to_string()))
}

/// The local damping in force once stage `stage` has started: the last stage up to it that
/// sets one, else the motion section's.
pub fn damping_in_force(s: &Scenario, stage: usize) -> f64 {
    s.stages
        .iter()
        .take(stage + 1)
        .rev()
        .find_map(|st| st.local_damping)
        .unwrap_or(s.motion.local_damping)
}
