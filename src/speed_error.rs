//! `csbdem study speed-error`: what each numerical shortcut of a uniaxial scenario costs in
//! accuracy. One knob at a time moves away from the scenario's settings (platen speed,
//! time-step safety factor, local damping, density scaling, ball scale); every run's
//! elastic modulus, yield strength and stress-strain curve are compared with a reference run,
//! and the wall time against the error is drawn with its Pareto front.
//!
//! # What is compared with what
//!
//! - The speed, safety, damping and density axes run on one packed, bonded sample at the
//!   study scale ([`split_run`]), so only the knob differs. Their reference is the slowest
//!   platen with the smallest safety factor on that sample.
//! - Ball scale changes the sample itself, so each scale packs its own; those runs keep the
//!   scenario's other settings and are compared with the finest scale's run (the resolution
//!   reference), a different question from the numerical error of the other axes.
//!
//! The error of a run is the largest of its relative errors in E, in yield strength and in
//! the RMS stress difference over the common strain range (relative to the reference yield
//! strength). Cost is counted after bonding (release and loading): wall time, and ball-steps,
//! which the Pareto front is drawn on because they do not depend on how busy the machine
//! is; packing is reported apart. Two checks of the reference come with it: a repeat with a
//! 2% smaller step (its error is the trajectory noise: two equally valid runs differ by that
//! much, so smaller differences mean nothing) and a run at half the reference's speed
//! (whether the reference itself has converged).

use std::path::Path;
use std::time::Instant;

use crate::analysis::curve::{self, CurvePoint};
use crate::analysis::uniaxial;
use crate::calibrate::{find_bond_stage, pack_scale};
use crate::sample::SampleState;
use crate::scenario::{self, LoadedScenario, Scenario};
use crate::split_run;
use crate::systems::output::atomic;
use crate::systems::output::plot::{Guide, GuideKind, LineChart, Marker, Series, SeriesStyle};
use crate::systems::output::recorders::csv_field;

/// Why a study could not run.
#[derive(Clone, Debug, PartialEq)]
pub struct StudyError {
    /// What went wrong, naming the file, key or option.
    pub message: String,
    /// Whether the input was at fault (the scenario, or a value of the study's options),
    /// found before any run started: the command exits with status 2 for it.
    pub bad_input: bool,
}

impl StudyError {
    /// A failure of a run or of writing.
    pub fn run(message: String) -> Self {
        Self {
            message,
            bad_input: false,
        }
    }

    /// The same error, blamed on the input.
    pub fn input(self) -> Self {
        Self {
            bad_input: true,
            ..self
        }
    }
}

impl std::fmt::Display for StudyError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for StudyError {}

/// The knob a run moves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Axis {
    /// The scenario's own settings at the study scale.
    Default,
    /// The reference: slowest platen, smallest safety factor.
    Reference,
    /// The reference with a 2% smaller step: how far two equally valid runs differ (the
    /// trajectory noise of the error figures).
    Repeat,
    /// The reference at half its platen speed: whether the reference has converged.
    HalfSpeed,
    /// Top platen speed.
    PlatenSpeed,
    /// Safety factor of the automatic time step.
    Safety,
    /// Local damping coefficient.
    LocalDamping,
    /// Density scaling factor.
    DensityScaling,
    /// Ball radius scale (a different sample).
    Scale,
}

impl Axis {
    /// The name in `speed_error.csv`.
    pub fn name(self) -> &'static str {
        match self {
            Axis::Default => "default",
            Axis::Reference => "reference",
            Axis::Repeat => "reference_repeat",
            Axis::HalfSpeed => "reference_half_speed",
            Axis::PlatenSpeed => "platen_speed",
            Axis::Safety => "safety",
            Axis::LocalDamping => "local_damping",
            Axis::DensityScaling => "density_scaling",
            Axis::Scale => "scale",
        }
    }
}

/// The numerical settings of one run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Knobs {
    /// Top platen speed, m/s.
    pub platen_speed: f64,
    /// Time-step safety factor.
    pub safety: f64,
    /// Local damping coefficient.
    pub local_damping: f64,
    /// Density scaling factor.
    pub density_scaling: f64,
    /// Ball radius scale.
    pub scale: f64,
}

/// The values each axis takes.
#[derive(Clone, Debug, PartialEq)]
pub struct StudySettings {
    /// Ball scale of the speed, safety, damping and density axes.
    pub study_scale: f64,
    /// Platen speeds, m/s (the slowest of these and the scenario's own is the reference's).
    pub platen_speeds: Vec<f64>,
    /// Safety factors (the smallest of these and the scenario's own is the reference's).
    pub safeties: Vec<f64>,
    /// Local damping coefficients.
    pub local_dampings: Vec<f64>,
    /// Density scaling factors (1 is off).
    pub density_scalings: Vec<f64>,
    /// Ball scales of the resolution axis (empty: no such axis).
    pub scales: Vec<f64>,
    /// Also run the reference at half its speed and with a 2% smaller step (noise and
    /// convergence of the reference; about three references' cost).
    pub check_reference: bool,
    /// Runs at once.
    pub jobs: usize,
    /// Overrides applied to every run.
    pub overrides: Vec<String>,
    /// No progress lines.
    pub quiet: bool,
}

impl Default for StudySettings {
    fn default() -> Self {
        Self {
            study_scale: 3.0,
            platen_speeds: vec![0.125, 0.25, 0.5, 1.0, 2.0, 4.0],
            safeties: vec![0.3, 0.5, 0.65, 0.8, 0.95],
            local_dampings: vec![0.3, 0.5, 0.7, 0.9],
            density_scalings: vec![1.0, 4.0, 16.0],
            scales: vec![3.0, 2.0, 1.5],
            check_reference: true,
            jobs: 2,
            overrides: Vec::new(),
            quiet: false,
        }
    }
}

/// One run of the study and what it measured.
#[derive(Clone, Debug)]
pub struct StudyRun {
    /// The axis it belongs to (the first, if several share the run).
    pub axis: Axis,
    /// Its settings.
    pub knobs: Knobs,
    /// Balls in its sample.
    pub balls: usize,
    /// Steps after bonding.
    pub steps: u64,
    /// Wall seconds after bonding.
    pub wall_seconds: f64,
    /// Wall seconds of its own packing (scale axis only).
    pub pack_seconds: Option<f64>,
    /// Elastic modulus, Pa.
    pub elastic_modulus_pa: Option<f64>,
    /// Yield strength, Pa.
    pub yield_strength_pa: Option<f64>,
    /// The stress-strain curve.
    pub curve: Vec<CurvePoint>,
    /// Why it failed, if it did.
    pub failure: Option<String>,
    /// Index of the run it is compared with.
    pub reference: usize,
    /// Relative errors: E, yield strength, RMS curve difference / reference yield strength.
    pub errors: Option<[f64; 3]>,
    /// On the Pareto front of cost (ball-steps) against error among the runs with the same
    /// reference: no run is at most as costly and at most as wrong, and better in one.
    pub pareto: bool,
    /// On the front when a run must be better by more than the noise (the repeat run's
    /// error) to dominate another; the numerical runs only, and `None` where there is no
    /// noise figure (`--no-reference-check`, or a scale's own reference).
    pub pareto_within_noise: Option<bool>,
}

impl StudyRun {
    /// The deterministic cost the front is drawn on: balls x steps after bonding (wall time
    /// follows it on one machine, but two runs of equal cost differ by timing noise).
    pub fn ball_steps(&self) -> f64 {
        self.balls as f64 * self.steps as f64
    }

    /// The largest of the three relative errors.
    pub fn error(&self) -> Option<f64> {
        self.errors.map(|e| e[0].max(e[1]).max(e[2]))
    }

    /// A short name, e.g. `platen_speed=1`.
    pub fn label(&self) -> String {
        let k = &self.knobs;
        match self.axis {
            Axis::Default | Axis::Reference | Axis::Repeat | Axis::HalfSpeed => {
                self.axis.name().to_string()
            }
            Axis::PlatenSpeed => format!("platen_speed={}", k.platen_speed),
            Axis::Safety => format!("safety={}", k.safety),
            Axis::LocalDamping => format!("local_damping={}", k.local_damping),
            Axis::DensityScaling => format!("density_scaling={}", k.density_scaling),
            Axis::Scale => format!("scale={}", k.scale),
        }
    }
}

/// The finished study.
#[derive(Clone, Debug)]
pub struct Study {
    /// Every run, the reference first and the default second.
    pub runs: Vec<StudyRun>,
    /// Wall seconds of packing the study-scale sample.
    pub pack_seconds: f64,
    /// The repeat run's error: below it, errors are trajectory noise (None without it).
    pub noise: Option<f64>,
    /// Wall seconds of the whole study.
    pub wall_seconds: f64,
}

/// Where the scenario's knobs live.
struct Layout {
    pack_stage: usize,
    bond_stage: usize,
    load_stage: usize,
    /// The load stage's wall velocities (all scaled together, so the strain rate scales).
    walls: Vec<[f64; 3]>,
    /// The fastest of them, m/s: the platen speed of the study.
    platen_speed: f64,
}

fn layout(s: &Scenario, file: &str) -> Result<Layout, StudyError> {
    let e = |m: String| StudyError::run(format!("{file}: {m}"));
    let (pack_stage, _) = pack_scale(s).ok_or_else(|| {
        e("no stage packs a sample (`pack`); the study varies the ball scale and reuses one packed sample".into())
    })?;
    let bond_stage = find_bond_stage(s).ok_or_else(|| {
        e("no stage sets `contact.ball_ball.model = \"csb\"`; the study reuses the sample as bonded there".into())
    })?;
    if s.stages[bond_stage].until.is_some() {
        return Err(e(format!(
            "stage `{}` bonds and also runs steps (`until`); the study restores the sample as that stage starts its steps, so move the steps to a following stage",
            s.stages[bond_stage].name
        )));
    }
    let load_stage = s
        .stages
        .iter()
        .enumerate()
        .skip(bond_stage + 1)
        .find(|(_, st)| {
            st.until.as_ref().is_some_and(|u| u.strain.is_some()) && !st.wall_velocity.is_empty()
        })
        .map(|(i, _)| i)
        .ok_or_else(|| {
            e("no stage after bonding moves a platen (`wall_velocity`) until a strain (`until.strain`); the study varies that platen's speed".into())
        })?;
    let walls: Vec<[f64; 3]> = s.stages[load_stage]
        .wall_velocity
        .iter()
        .map(|a| a.velocity)
        .collect();
    let platen_speed = walls.iter().map(|v| norm(*v)).fold(0.0, f64::max);
    if platen_speed <= 0.0 {
        return Err(e(format!(
            "stage `{}`: the platen does not move (velocity 0)",
            s.stages[load_stage].name
        )));
    }
    Ok(Layout {
        pack_stage,
        bond_stage,
        load_stage,
        walls,
        platen_speed,
    })
}

fn norm(v: [f64; 3]) -> f64 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// The `--set` assignments that give a run its knobs.
fn assignments(s: &Scenario, l: &Layout, k: &Knobs) -> Vec<String> {
    let f = k.platen_speed / l.platen_speed;
    let mut o = vec![format!("stage.{}.pack.scale={:?}", l.pack_stage, k.scale)];
    for (j, v) in l.walls.iter().enumerate() {
        o.push(format!(
            "stage.{}.wall_velocity.{j}.velocity=[{:?},{:?},{:?}]",
            l.load_stage,
            v[0] * f,
            v[1] * f,
            v[2] * f
        ));
    }
    o.extend([
        format!("motion.safety={:?}", k.safety),
        format!("motion.density_scaling={:?}", k.density_scaling),
    ]);
    // the damping knob acts from the first stage after bonding on (stage actions), so the
    // packing keeps its own damping; a later stage's own value would win, so it is set too
    for (i, st) in s.stages.iter().enumerate().skip(l.bond_stage + 1) {
        if i == l.bond_stage + 1 || st.local_damping.is_some() {
            o.push(format!("stage.{i}.local_damping={:?}", k.local_damping));
        }
    }
    o
}

/// A planned run.
struct Plan {
    axis: Axis,
    knobs: Knobs,
    /// Packs its own sample (scale axis).
    own_sample: bool,
    /// Shares the result of this earlier run instead of running.
    same_as: Option<usize>,
    reference: usize,
}

/// Builds the list of runs: reference, default, then each axis; a run whose knobs equal an
/// earlier one's is not repeated.
fn plan(base: &Knobs, st: &StudySettings) -> Vec<Plan> {
    let slowest = st
        .platen_speeds
        .iter()
        .copied()
        .fold(base.platen_speed, f64::min);
    let safest = st.safeties.iter().copied().fold(base.safety, f64::min);
    let study = Knobs {
        scale: st.study_scale,
        ..*base
    };
    let mut plans = vec![Plan {
        axis: Axis::Reference,
        knobs: Knobs {
            platen_speed: slowest,
            safety: safest,
            ..study
        },
        own_sample: false,
        same_as: None,
        reference: 0,
    }];
    let same = (plans[0].knobs == study).then_some(0);
    plans.push(Plan {
        axis: Axis::Default,
        knobs: study,
        own_sample: false,
        same_as: same,
        reference: 0,
    });
    if st.check_reference {
        let r = plans[0].knobs;
        for (axis, knobs) in [
            (
                Axis::Repeat,
                Knobs {
                    safety: r.safety * 0.98,
                    ..r
                },
            ),
            (
                Axis::HalfSpeed,
                Knobs {
                    platen_speed: r.platen_speed * 0.5,
                    ..r
                },
            ),
        ] {
            plans.push(Plan {
                axis,
                knobs,
                own_sample: false,
                same_as: None,
                reference: 0,
            });
        }
    }
    let push = |plans: &mut Vec<Plan>, axis: Axis, knobs: Knobs| {
        if !plans.iter().any(|p| p.knobs == knobs) {
            plans.push(Plan {
                axis,
                knobs,
                own_sample: false,
                same_as: None,
                reference: 0,
            });
        }
    };
    for &v in &st.platen_speeds {
        let k = Knobs {
            platen_speed: v,
            ..study
        };
        push(&mut plans, Axis::PlatenSpeed, k);
    }
    for &v in &st.safeties {
        push(&mut plans, Axis::Safety, Knobs { safety: v, ..study });
    }
    for &v in &st.local_dampings {
        let k = Knobs {
            local_damping: v,
            ..study
        };
        push(&mut plans, Axis::LocalDamping, k);
    }
    for &v in &st.density_scalings {
        let k = Knobs {
            density_scaling: v,
            ..study
        };
        push(&mut plans, Axis::DensityScaling, k);
    }
    // the resolution axis: compared with the finest scale's run at the scenario's settings
    let mut scales = st.scales.clone();
    scales.sort_by(|a, b| a.total_cmp(b));
    scales.dedup();
    let finest = plans.len();
    for &sc in &scales {
        let knobs = Knobs { scale: sc, ..*base };
        // at the study scale this is the default run, on the study sample
        let same_as = plans.iter().position(|p| p.knobs == knobs);
        plans.push(Plan {
            axis: Axis::Scale,
            knobs,
            own_sample: same_as.is_none(),
            same_as,
            reference: finest,
        });
    }
    plans
}

/// Relative errors of `run` against `reference`: E, yield strength, RMS curve difference
/// over the common strain range relative to the reference yield strength.
pub fn relative_errors(
    run: (f64, f64, &[CurvePoint]),
    reference: (f64, f64, &[CurvePoint]),
) -> Option<[f64; 3]> {
    let (e, y, c) = run;
    let (e0, y0, c0) = reference;
    let rms = curve::rms_over_common_range(c, c0, 400)?;
    Some([((e - e0) / e0).abs(), ((y - y0) / y0).abs(), rms / y0.abs()])
}

/// Marks the runs on the Pareto front of (ball-steps, error) within each group of runs
/// sharing a reference (see [`StudyRun::pareto`]); with `noise`, also the front on which a
/// run of reference 0 must be better by more than `noise` to dominate another.
pub fn mark_pareto(runs: &mut [StudyRun], noise: Option<f64>) {
    let points: Vec<(usize, f64, Option<f64>)> = runs
        .iter()
        .map(|r| (r.reference, r.ball_steps(), r.error()))
        .collect();
    let front = |i: usize, margin: f64| {
        let (g, c, e) = points[i];
        let Some(e) = e else { return false };
        !points.iter().enumerate().any(|(j, &(g2, c2, e2))| {
            j != i
                && g2 == g
                && e2.is_some_and(|e2| c2 <= c && e2 + margin <= e && (c2 < c || e2 + margin < e))
        })
    };
    for i in 0..runs.len() {
        runs[i].pareto = front(i, 0.0);
        runs[i].pareto_within_noise = match noise {
            Some(n) if points[i].0 == 0 => Some(front(i, n)),
            _ => None,
        };
    }
}

/// Runs the study on the scenario at `path`.
pub fn run(path: &Path, st: &StudySettings) -> Result<Study, StudyError> {
    let started = Instant::now();
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| StudyError::run(format!("{file}: cannot read the file: {e}")).input())?;
    let plain = scenario::parse(&text, &file, &st.overrides)
        .map_err(|e| StudyError::run(e.to_string()).input())?;
    let l = layout(&plain, &file).map_err(StudyError::input)?;
    let m = &plain.motion;
    let base = Knobs {
        platen_speed: l.platen_speed,
        safety: m.safety,
        local_damping: split_run::damping_in_force(&plain, l.bond_stage + 1),
        density_scaling: m.density_scaling,
        scale: pack_scale(&plain).map(|(_, s)| s).unwrap_or(1.0),
    };
    if matches!(m.time_step, scenario::TimeStepEntry::Fixed(_)) {
        return Err(StudyError::run(format!(
            "{file}: motion.time_step: the study varies the safety factor of the automatic step; set `time_step = \"auto\"`"
        ))
        .input());
    }
    let plans = plan(&base, st);
    // validate every run's scenario before anything runs
    let mut loaded = Vec::new();
    for p in &plans {
        let mut o = st.overrides.clone();
        o.extend(assignments(&plain, &l, &p.knobs));
        let s = scenario::parse(&text, &file, &o).map_err(|e| {
            StudyError::run(format!("run `{}`: {e}", describe(p.axis, &p.knobs))).input()
        })?;
        loaded.push(LoadedScenario {
            scenario: s,
            path: path.to_path_buf(),
        });
    }
    if !st.quiet {
        eprintln!(
            "study: packing the sample at scale {} ({} runs to follow)",
            st.study_scale,
            plans.len()
        );
    }
    let t0 = Instant::now();
    let sample = split_run::run_head(&loaded[1], l.bond_stage)
        .map_err(|e| StudyError::run(format!("packing the study sample: {e}")))?;
    let pack_seconds = t0.elapsed().as_secs_f64();
    let sample_density = base.density_scaling;

    // longest first, so the jobs finish together
    let cost = |p: &Plan| {
        let k = &p.knobs;
        let tail = k.scale.powi(-4) / (k.platen_speed * k.safety * k.density_scaling.sqrt());
        if p.own_sample { tail * 2.0 } else { tail }
    };
    let mut order: Vec<usize> = (0..plans.len())
        .filter(|&i| plans[i].same_as.is_none())
        .collect();
    order.sort_by(|&a, &b| cost(&plans[b]).total_cmp(&cost(&plans[a])));
    let outcomes = crate::parallel::run_jobs(plans.len(), st.jobs, &order, |i| {
        let p = &plans[i];
        if crate::runner::interrupt_requested() {
            return (Err(format!("not run: {}", split_run::INTERRUPTED)), None);
        }
        if !st.quiet {
            eprintln!("study: run {i} {}", describe(p.axis, &p.knobs));
        }
        let (own, pack_s) = if p.own_sample {
            let t = Instant::now();
            match split_run::run_head(&loaded[i], l.bond_stage) {
                Ok(s) => (Some(s), Some(t.elapsed().as_secs_f64())),
                Err(e) => return (Err(format!("packing: {e}")), None),
            }
        } else {
            (None, None)
        };
        let from: &SampleState = own.as_ref().unwrap_or(&sample);
        (
            split_run::run_tail(&loaded[i], l.bond_stage, from, sample_density),
            pack_s,
        )
    });
    let mut runs: Vec<StudyRun> = plans
        .iter()
        .zip(outcomes)
        .map(|(p, o)| {
            let (result, pack_seconds) = o.unwrap_or((Err("shared".into()), None));
            let mut r = StudyRun {
                axis: p.axis,
                knobs: p.knobs,
                balls: 0,
                steps: 0,
                wall_seconds: 0.0,
                pack_seconds,
                elastic_modulus_pa: None,
                yield_strength_pa: None,
                curve: Vec::new(),
                failure: None,
                reference: p.reference,
                errors: None,
                pareto: false,
                pareto_within_noise: None,
            };
            match result {
                Ok(t) => {
                    r.balls = t.balls;
                    r.steps = t.steps;
                    r.wall_seconds = t.wall_seconds;
                    match uniaxial::measure(&t.curve) {
                        Some(m) => {
                            r.elastic_modulus_pa = Some(m.elastic_modulus_pa);
                            r.yield_strength_pa = Some(m.yield_strength_pa);
                        }
                        None => {
                            r.failure = Some("the curve has no linear stage and plateau".into())
                        }
                    }
                    r.curve = t.curve;
                }
                Err(e) => r.failure = Some(e),
            }
            r
        })
        .collect();
    // a run that shares an earlier one's result takes it, keeping its own axis and reference
    for (i, p) in plans.iter().enumerate() {
        if let Some(j) = p.same_as {
            let keep = (runs[i].axis, runs[i].reference);
            runs[i] = runs[j].clone();
            (runs[i].axis, runs[i].reference) = keep;
            if p.axis == Axis::Scale {
                // its sample is the study sample
                runs[i].pack_seconds = Some(pack_seconds);
            }
        }
    }
    for i in 0..runs.len() {
        let j = runs[i].reference;
        let (Some(a), Some(b)) = (measured(&runs[i]), runs.get(j).and_then(measured)) else {
            continue;
        };
        runs[i].errors = relative_errors(a, b);
    }
    let noise = runs
        .iter()
        .find(|r| r.axis == Axis::Repeat)
        .and_then(StudyRun::error);
    mark_pareto(&mut runs, noise);
    Ok(Study {
        runs,
        pack_seconds,
        noise,
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}

fn measured(r: &StudyRun) -> Option<(f64, f64, &[CurvePoint])> {
    Some((
        r.elastic_modulus_pa?,
        r.yield_strength_pa?,
        r.curve.as_slice(),
    ))
}

fn describe(axis: Axis, k: &Knobs) -> String {
    format!(
        "{:15} v={} m/s safety={} damping={} density_scaling={} scale={}",
        axis.name(),
        k.platen_speed,
        k.safety,
        k.local_damping,
        k.density_scaling,
        k.scale
    )
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x:?}")).unwrap_or_default()
}

/// `speed_error.csv`: one row a run.
pub fn csv(study: &Study) -> String {
    let mut s = String::from(
        "run,axis,label,platen_speed_m_per_s,safety,local_damping,density_scaling,scale,balls,steps,ball_steps,wall_seconds,pack_seconds,elastic_modulus_pa,yield_strength_pa,error_elastic_modulus,error_yield_strength,error_curve_rms,error,reference_run,pareto,pareto_within_noise,failure\n",
    );
    for (i, r) in study.runs.iter().enumerate() {
        let k = &r.knobs;
        let e = r.errors;
        s.push_str(&format!(
            "{i},{},{},{:?},{:?},{:?},{:?},{:?},{},{},{},{:.3},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.axis.name(),
            r.label(),
            k.platen_speed,
            k.safety,
            k.local_damping,
            k.density_scaling,
            k.scale,
            r.balls,
            r.steps,
            r.ball_steps(),
            r.wall_seconds,
            r.pack_seconds
                .map(|p| format!("{p:.3}"))
                .unwrap_or_default(),
            opt(r.elastic_modulus_pa),
            opt(r.yield_strength_pa),
            opt(e.map(|e| e[0])),
            opt(e.map(|e| e[1])),
            opt(e.map(|e| e[2])),
            opt(r.error()),
            r.reference,
            r.pareto,
            r.pareto_within_noise
                .map(|p| p.to_string())
                .unwrap_or_default(),
            csv_field(r.failure.as_deref().unwrap_or(""))
        ));
    }
    s
}

/// The Pareto chart of the numerical axes (log wall time against log error, %): the front
/// (drawn on ball-steps, see [`StudyRun::pareto`]) as a line, the repeat run's noise level as
/// a dashed line, the default run marked.
pub fn pareto_chart(study: &Study) -> LineChart {
    let mut chart = LineChart::new(
        "Speed against error (reference: error 0, not drawn)",
        "wall time after bonding (s, log scale)",
        "largest relative error in E, yield strength, curve (%, log scale)",
    );
    chart.log_x = true;
    chart.log_y = true;
    let numeric = |r: &StudyRun| r.axis != Axis::Scale;
    for axis in [
        Axis::PlatenSpeed,
        Axis::Safety,
        Axis::LocalDamping,
        Axis::DensityScaling,
        Axis::HalfSpeed,
    ] {
        let pts: Vec<(f64, f64)> = study
            .runs
            .iter()
            .filter(|r| r.axis == axis)
            .filter_map(|r| Some((r.wall_seconds, 100.0 * r.error()?)))
            .collect();
        chart
            .series
            .push(Series::new(axis.name(), pts, SeriesStyle::Points));
    }
    let mut front: Vec<(f64, f64)> = study
        .runs
        .iter()
        .filter(|r| numeric(r) && r.pareto)
        .filter_map(|r| Some((r.wall_seconds, 100.0 * r.error()?)))
        .filter(|p| p.1 > 0.0)
        .collect();
    front.sort_by(|a, b| a.0.total_cmp(&b.0));
    chart
        .series
        .push(Series::new("Pareto front", front, SeriesStyle::Line));
    if let Some(n) = study.noise {
        chart.guides.push(Guide {
            label: "noise: reference repeated with a 2% smaller step".into(),
            kind: GuideKind::Horizontal(100.0 * n),
        });
    }
    if let Some(e) = study
        .runs
        .iter()
        .find(|r| r.axis == Axis::Default)
        .and_then(|d| Some((d.wall_seconds, d.error()?)))
    {
        chart.markers.push(Marker {
            label: "default".into(),
            x: e.0,
            y: 100.0 * e.1,
        });
    }
    chart
}

/// Writes `speed_error.csv`, `speed_error.png` (the Pareto chart) and
/// `speed_error_curves.png` (every curve).
pub fn write_outputs(study: &Study, out: &Path) -> std::io::Result<()> {
    std::fs::create_dir_all(out)?;
    atomic::write(&out.join("speed_error.csv"), csv(study).as_bytes())?;
    pareto_chart(study)
        .render_png(&out.join("speed_error.png"))
        .map_err(|e| std::io::Error::other(e.to_string()))?;
    let mut curves = LineChart::new(
        "Speed-error study: stress-strain curves",
        "axial strain",
        "axial stress (MPa)",
    );
    for r in &study.runs {
        curves.series.push(Series::new(
            r.label(),
            r.curve
                .iter()
                .map(|p| (p.strain, p.stress * 1e-6))
                .collect(),
            SeriesStyle::Line,
        ));
    }
    curves
        .render_png(&out.join("speed_error_curves.png"))
        .map_err(|e| std::io::Error::other(e.to_string()))
}

/// The table printed at the end.
pub fn report(study: &Study) -> String {
    let mut s = format!(
        "{:22} {:>7} {:>8} {:>9} {:>9} {:>8} {:>8} {:>8} {:>8}  front / within noise\n",
        "run", "balls", "steps", "wall s", "E MPa", "yield", "err E%", "err y%", "err c%"
    );
    for r in &study.runs {
        let pct = |k: usize| {
            r.errors
                .map(|e| format!("{:.3}", 100.0 * e[k]))
                .unwrap_or_else(|| "-".into())
        };
        let mpa = |v: Option<f64>| {
            v.map(|x| format!("{:.3}", x * 1e-6))
                .unwrap_or_else(|| "-".into())
        };
        s.push_str(&format!(
            "{:22} {:>7} {:>8} {:>9.1} {:>9} {:>8} {:>8} {:>8} {:>8}  {} / {}{}\n",
            r.label(),
            r.balls,
            r.steps,
            r.wall_seconds,
            mpa(r.elastic_modulus_pa),
            mpa(r.yield_strength_pa),
            pct(0),
            pct(1),
            pct(2),
            if r.pareto { "yes" } else { "no" },
            match r.pareto_within_noise {
                Some(true) => "yes",
                Some(false) => "no",
                None => "-",
            },
            r.failure
                .as_ref()
                .map(|f| format!(" (failed: {f})"))
                .unwrap_or_default()
        ));
    }
    if let Some(n) = study.noise {
        s.push_str(&format!(
            "noise (the reference repeated with a 2% smaller step): {:.3}%\n",
            100.0 * n
        ));
    }
    s.push_str(&format!(
        "packing the study sample: {:.1} s; whole study: {:.1} s\n",
        study.pack_seconds, study.wall_seconds
    ));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_at(reference: usize, cost: u64, e: f64) -> StudyRun {
        StudyRun {
            axis: Axis::PlatenSpeed,
            knobs: Knobs {
                platen_speed: 1.0,
                safety: 0.8,
                local_damping: 0.7,
                density_scaling: 1.0,
                scale: 3.0,
            },
            balls: 2,
            steps: cost,
            // wall time does not decide the front
            wall_seconds: 1.0 / cost as f64,
            pack_seconds: None,
            elastic_modulus_pa: Some(1.0),
            yield_strength_pa: Some(1.0),
            curve: Vec::new(),
            failure: None,
            reference,
            errors: Some([e, 0.0, 0.0]),
            pareto: false,
            pareto_within_noise: None,
        }
    }

    #[test]
    fn pareto_front_drops_dominated_runs_within_a_reference_group() {
        let mut runs = vec![
            run_at(0, 10, 0.0),  // reference: slow, exact
            run_at(0, 2, 0.01),  // front
            run_at(0, 3, 0.02),  // dominated by the one above
            run_at(0, 1, 0.05),  // front: cheapest
            run_at(1, 50, 0.5),  // other group: alone, so on its front
            run_at(0, 2, 0.01),  // a tie is not dominated
            run_at(0, 4, 0.045), // dominated, but only by less than the noise
        ];
        runs[2].axis = Axis::Safety;
        mark_pareto(&mut runs, Some(0.015));
        let front: Vec<bool> = runs.iter().map(|r| r.pareto).collect();
        assert_eq!(front, vec![true, true, false, true, true, true, false]);
        // within the noise of 0.015: 0.02 is not beaten by 0.01 by more than the noise, but
        // 0.045 is; the other group has no noise figure
        let noisy: Vec<Option<bool>> = runs.iter().map(|r| r.pareto_within_noise).collect();
        let (y, n) = (Some(true), Some(false));
        assert_eq!(noisy, vec![y, y, y, y, None, y, n]);
    }

    #[test]
    fn plan_has_the_reference_first_and_no_repeated_run() {
        let base = Knobs {
            platen_speed: 0.5,
            safety: 0.8,
            local_damping: 0.7,
            density_scaling: 1.0,
            scale: 1.5,
        };
        let st = StudySettings::default();
        let plans = plan(&base, &st);
        assert_eq!(plans[0].axis, Axis::Reference);
        assert_eq!(plans[0].knobs.platen_speed, 0.125);
        assert_eq!(plans[0].knobs.safety, 0.3);
        assert_eq!(plans[0].knobs.scale, 3.0);
        assert_eq!(plans[1].knobs, Knobs { scale: 3.0, ..base });
        // reference, default, the two reference checks, then 6 speeds, 5 safeties, 4
        // dampings and 3 densities less the default's value on each axis
        let numeric = plans.iter().filter(|p| p.axis != Axis::Scale).count();
        assert_eq!(numeric, 4 + 5 + 4 + 3 + 2);
        assert_eq!(plans[2].axis, Axis::Repeat);
        assert_eq!(plans[2].knobs.safety, 0.3 * 0.98);
        assert_eq!(plans[3].axis, Axis::HalfSpeed);
        assert_eq!(plans[3].knobs.platen_speed, 0.0625);
        // a scenario already at the reference's settings runs it once
        let at_reference = Knobs {
            platen_speed: 0.125,
            safety: 0.3,
            ..base
        };
        let p = plan(&at_reference, &st);
        assert_eq!((p[1].axis, p[1].same_as), (Axis::Default, Some(0)));
        let scales: Vec<(f64, bool, Option<usize>, usize)> = plans
            .iter()
            .filter(|p| p.axis == Axis::Scale)
            .map(|p| (p.knobs.scale, p.own_sample, p.same_as, p.reference))
            .collect();
        let first = numeric;
        assert_eq!(
            scales,
            vec![
                (1.5, true, None, first),
                (2.0, true, None, first),
                (3.0, false, Some(1), first)
            ]
        );
        for (i, a) in plans.iter().enumerate() {
            for b in &plans[i + 1..] {
                assert!(a.knobs != b.knobs || b.same_as.is_some());
            }
        }
    }

    #[test]
    fn errors_are_relative_to_the_reference() {
        let c0: Vec<CurvePoint> = (0..=20)
            .map(|i| CurvePoint {
                strain: i as f64 * 0.01,
                stress: 1e6 * i as f64,
            })
            .collect();
        let c1: Vec<CurvePoint> = c0
            .iter()
            .map(|p| CurvePoint {
                strain: p.strain,
                stress: p.stress + 2e5,
            })
            .collect();
        let e = relative_errors((110.0, 4.0e6, &c1), (100.0, 5.0e6, &c0)).unwrap();
        assert!((e[0] - 0.1).abs() < 1e-12);
        assert!((e[1] - 0.2).abs() < 1e-12);
        assert!((e[2] - 0.04).abs() < 1e-9);
    }
}
