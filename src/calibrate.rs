//! `csbdem calibrate`: fits the CSB parameters of a uniaxial scenario (`emod`, `eps_ysc`,
//! `rsc`) so that the simulated elastic modulus, yield strength and plateau slope match
//! targets (the paper's Fig. 13 step).
//!
//! # Method
//!
//! Gauss-Newton on `x = (ln emod, eps_ysc, rsc)` (the free ones) against the residuals
//! `ln(E / E*)`, `ln(sigma_y / sigma_y*)` and `(slope - slope*) / E*`, with a Jacobian that
//! uses the model's structure:
//!
//! - the emod column is the scaling law: every stiffness scales with emod while yield
//!   overlaps are geometric, so E, yield strength and plateau slope are all proportional to
//!   emod (`d ln E / d ln emod = d ln sigma_y / d ln emod = 1`) and take no evaluation;
//! - the `eps_ysc` and `rsc` columns are forward differences from probe points
//!   (`eps_ysc x 1.08`, `rsc + 0.1`), run in parallel with the centre point of each round.
//!
//! Steps are limited (emod by at most a factor 2, `eps_ysc` by a factor 2, `rsc` by 0.25);
//! a centre worse than the best so far is replaced by the midpoint back toward the best. The
//! calibration stops when every relative error is within the tolerance or the evaluation
//! budget is spent; the result is the evaluation with the smallest largest error.
//!
//! # Cost
//!
//! The scenario's stages up to the bonding stage (the one whose `contact.ball_ball.model`
//! is `csb`) run once; every evaluation restores that packed and bonded sample, applies the
//! trial parameters to the bond stage's contact models (and refreshes the contact
//! stiffness), and runs the remaining stages, exactly as a run of the scenario with those
//! parameters would. Evaluations run at a cheap pack scale first (`scale_first`, by default
//! 3.0 when the scenario's sample is finer); one confirmation run at the scenario's own
//! scale follows unless switched off.

use std::path::{Path, PathBuf};
use std::time::Instant;

use crate::analysis::curve::{self, CurvePoint};
use crate::analysis::uniaxial;
use crate::sample::SampleState;
use crate::scenario::{self, LoadedScenario, ModelKind, Scenario};
use crate::split_run;
use crate::systems::output::atomic;
use crate::systems::output::recorders::csv_field;

/// Why a calibration could not run.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrateError {
    /// What went wrong, naming the file, key or option.
    pub message: String,
    /// Whether the input was at fault (a setting, target or scenario), found before any
    /// evaluation ran: the command exits with status 2 for it, as for any bad input.
    pub bad_input: bool,
}

impl std::fmt::Display for CalibrateError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for CalibrateError {}

fn err(msg: impl Into<String>) -> CalibrateError {
    CalibrateError {
        message: msg.into(),
        bad_input: false,
    }
}

/// The same error, blamed on the input.
fn bad_input(e: CalibrateError) -> CalibrateError {
    CalibrateError {
        bad_input: true,
        ..e
    }
}

/// A parameter the calibration may change.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FreeParam {
    /// The bond stage's effective modulus (ball-ball; its ball-wall emod scales with it).
    Emod,
    /// The bond stage's yield strain coefficient (`eps_ysc`, or `eps_y` if the stage
    /// states that instead).
    EpsYsc,
    /// The bond stage's residual stress coefficient.
    Rsc,
}

impl FreeParam {
    /// Index in the parameter vector `(ln emod, eps, rsc)`.
    fn index(self) -> usize {
        match self {
            FreeParam::Emod => 0,
            FreeParam::EpsYsc => 1,
            FreeParam::Rsc => 2,
        }
    }

    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            FreeParam::Emod => "emod",
            FreeParam::EpsYsc => "eps_ysc",
            FreeParam::Rsc => "rsc",
        }
    }
}

/// Parses `--free emod,eps_ysc[,rsc]` (also accepts `eps_y` for `eps_ysc`).
pub fn parse_free(text: &str) -> Result<Vec<FreeParam>, String> {
    let mut out = Vec::new();
    for name in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let p = match name {
            "emod" => FreeParam::Emod,
            "eps_ysc" | "eps_y" => FreeParam::EpsYsc,
            "rsc" => FreeParam::Rsc,
            other => {
                return Err(format!(
                    "--free: unknown parameter `{other}`; allowed: emod, eps_ysc, rsc"
                ));
            }
        };
        if !out.contains(&p) {
            out.push(p);
        }
    }
    if out.is_empty() {
        return Err("--free: name at least one of emod, eps_ysc, rsc".into());
    }
    out.sort_by_key(|p| p.index());
    Ok(out)
}

/// A measured quantity a target can be set on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TargetKind {
    /// Elastic modulus, Pa (the uniaxial rule: `analysis::uniaxial::elastic_fit`).
    ElasticModulus,
    /// Yield strength, Pa (tangent intersection).
    YieldStrength,
    /// Slope of the plateau tangent (least squares over the plateau window of the yield
    /// rule), Pa.
    PlateauSlope,
}

impl TargetKind {
    /// The key on the command line and in `calibration.csv`.
    pub fn key(self) -> &'static str {
        match self {
            TargetKind::ElasticModulus => "elastic_modulus_pa",
            TargetKind::YieldStrength => "yield_strength_pa",
            TargetKind::PlateauSlope => "plateau_slope_pa",
        }
    }

    const ALL: [TargetKind; 3] = [
        TargetKind::ElasticModulus,
        TargetKind::YieldStrength,
        TargetKind::PlateauSlope,
    ];
}

/// Parses `--target key=value`.
pub fn parse_target(text: &str) -> Result<(TargetKind, f64), String> {
    let (key, value) = text
        .split_once('=')
        .ok_or_else(|| format!("--target `{text}`: expected key=value"))?;
    let kind = TargetKind::ALL
        .into_iter()
        .find(|k| k.key() == key.trim())
        .ok_or_else(|| {
            format!(
                "--target `{text}`: unknown key `{}`; allowed: elastic_modulus_pa, yield_strength_pa, plateau_slope_pa",
                key.trim()
            )
        })?;
    let v: f64 = value
        .trim()
        .parse()
        .map_err(|_| format!("--target `{text}`: `{}` is not a number", value.trim()))?;
    if !v.is_finite() || (kind != TargetKind::PlateauSlope && v <= 0.0) {
        return Err(format!(
            "--target `{text}`: {} must be a finite{} number",
            kind.key(),
            if kind == TargetKind::PlateauSlope {
                ""
            } else {
                " positive"
            }
        ));
    }
    Ok((kind, v))
}

/// Reads an experimental curve: `strain,stress_pa` rows, an optional header line naming
/// the columns (`strain` and `stress_pa`, in any order, other columns ignored), `#` comments.
/// Only the first line can be the header, and an empty field (a value that does not apply,
/// as in the `stress_strain.csv` of a run) does not make one.
pub fn read_curve_file(path: &Path) -> Result<Vec<CurvePoint>, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("--target-curve {}: cannot read: {e}", path.display()))?;
    let mut cols = (0usize, 1usize);
    let mut out = Vec::new();
    let mut first = true;
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        let named = |f: &&str| !f.is_empty() && f.parse::<f64>().is_err();
        if std::mem::take(&mut first) && fields.iter().any(named) {
            let find = |name: &str| fields.iter().position(|f| *f == name);
            match (find("strain"), find("stress_pa")) {
                (Some(a), Some(b)) => cols = (a, b),
                _ => {
                    return Err(format!(
                        "--target-curve {}: line {}: expected a header with `strain` and `stress_pa` or numbers",
                        path.display(),
                        n + 1
                    ));
                }
            }
            continue;
        }
        let get = |i: usize| -> Result<f64, String> {
            fields
                .get(i)
                .and_then(|f| f.parse::<f64>().ok())
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    format!(
                        "--target-curve {}: line {}: expected numbers `strain,stress_pa`",
                        path.display(),
                        n + 1
                    )
                })
        };
        out.push(CurvePoint {
            strain: get(cols.0)?,
            stress: get(cols.1)?,
        });
    }
    if out.len() < 3 {
        return Err(format!(
            "--target-curve {}: fewer than 3 points",
            path.display()
        ));
    }
    Ok(out)
}

/// The values of the CSB parameters (`eps` in the stage's own key, `eps_ysc` or `eps_y`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params {
    /// Ball-ball effective modulus, Pa.
    pub emod: f64,
    /// Yield strain coefficient.
    pub eps: f64,
    /// Residual stress coefficient.
    pub rsc: f64,
}

impl Params {
    fn to_x(self) -> [f64; 3] {
        [self.emod.ln(), self.eps, self.rsc]
    }

    /// The point of `x`, each value rounded to 6 significant digits (so the values
    /// written to `calibrated.toml` are the values evaluated, and read well).
    fn from_x(x: [f64; 3]) -> Self {
        Self {
            emod: round6(x[0].exp()),
            eps: round6(x[1]),
            rsc: round6(x[2]),
        }
    }
}

/// `v` rounded to 6 significant digits (through its decimal text, so it prints short).
fn round6(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    format!("{v:.5e}").parse().unwrap_or(v)
}

/// What one run measured.
#[derive(Clone, Debug, PartialEq)]
pub struct Measured {
    /// Elastic modulus, Pa.
    pub elastic_modulus_pa: f64,
    /// Yield strength, Pa.
    pub yield_strength_pa: f64,
    /// Yield strain.
    pub yield_strain: f64,
    /// Plateau slope, Pa.
    pub plateau_slope_pa: f64,
    /// The stress-strain curve.
    pub curve: Vec<CurvePoint>,
}

/// E, yield and plateau slope of a curve (`None` if it has no linear stage and plateau).
pub fn measure_curve(c: &[CurvePoint]) -> Option<Measured> {
    let r = uniaxial::measure(c)?;
    let (lo, hi) = r.plateau_window;
    let xy: Vec<(f64, f64)> = c
        .iter()
        .filter(|p| lo <= p.strain && p.strain <= hi)
        .map(|p| (p.strain, p.stress))
        .collect();
    Some(Measured {
        elastic_modulus_pa: r.elastic_modulus_pa,
        yield_strength_pa: r.yield_strength_pa,
        yield_strain: r.yield_strain,
        plateau_slope_pa: least_squares_slope(&xy)?,
        curve: c.to_vec(),
    })
}

fn least_squares_slope(xy: &[(f64, f64)]) -> Option<f64> {
    if xy.len() < 2 {
        return None;
    }
    let n = xy.len() as f64;
    let mx = xy.iter().map(|p| p.0).sum::<f64>() / n;
    let my = xy.iter().map(|p| p.1).sum::<f64>() / n;
    let sxx: f64 = xy.iter().map(|p| (p.0 - mx).powi(2)).sum();
    let sxy: f64 = xy.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    (sxx > 0.0).then(|| sxy / sxx)
}

/// An evaluation's outcome and its wall-clock seconds.
pub type Timed = (Result<Measured, String>, f64);

/// A scenario prepared for calibration: its text, the bond stage and the parameter keys.
#[derive(Clone, Debug)]
pub struct Problem {
    path: PathBuf,
    text: String,
    /// The user's overrides (kept in `calibrated.toml`).
    user_overrides: Vec<String>,
    /// Overrides of the run scale (not kept).
    scale_overrides: Vec<String>,
    /// Index of the bond stage.
    pub bond_stage: usize,
    /// Name of the bond stage.
    pub bond_stage_name: String,
    /// `eps_ysc` or `eps_y`.
    pub eps_key: &'static str,
    /// The bond stage's ball-wall emod over its ball-ball emod (None: the stage sets no
    /// ball-wall emod, so the ball-wall contacts keep theirs).
    wall_emod_ratio: Option<f64>,
    /// The parameters as the scenario states them.
    pub start: Params,
    /// The pack scale of the runs (None: the scenario has no pack stage).
    pub scale: Option<f64>,
}

/// The first stage whose `contact.ball_ball.model` is `csb`.
pub fn find_bond_stage(s: &Scenario) -> Option<usize> {
    s.stages.iter().position(|st| {
        st.contact
            .as_ref()
            .and_then(|c| c.ball_ball.as_ref())
            .is_some_and(|m| m.model == ModelKind::Csb)
    })
}

/// The pack stage's index and scale, if the scenario packs.
pub fn pack_scale(s: &Scenario) -> Option<(usize, f64)> {
    s.stages
        .iter()
        .enumerate()
        .find_map(|(i, st)| st.pack.as_ref().map(|p| (i, p.scale)))
}

impl Problem {
    /// Reads the scenario with the user's overrides and, if `scale` is given, the pack
    /// stage's scale set to it; finds the bond stage and the parameter keys.
    pub fn new(
        path: &Path,
        user_overrides: &[String],
        scale: Option<f64>,
    ) -> Result<Self, CalibrateError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| err(format!("{file}: cannot read the file: {e}")))?;
        let plain =
            scenario::parse(&text, &file, user_overrides).map_err(|e| err(e.to_string()))?;
        let mut scale_overrides = Vec::new();
        let packs = pack_scale(&plain);
        if let Some(sc) = scale {
            let Some((i, _)) = packs else {
                return Err(err(format!(
                    "{file}: no stage packs a sample (`pack`), so there is no scale to set"
                )));
            };
            scale_overrides.push(format!("stage.{i}.pack.scale={sc:?}"));
        }
        let mut all = user_overrides.to_vec();
        all.extend(scale_overrides.iter().cloned());
        let s = scenario::parse(&text, &file, &all).map_err(|e| err(e.to_string()))?;
        let bond = find_bond_stage(&s).ok_or_else(|| {
            err(format!(
                "{file}: no stage sets `contact.ball_ball.model = \"csb\"`; calibration fits the CSB parameters of that (bonding) stage"
            ))
        })?;
        let st = &s.stages[bond];
        if st.until.is_some() {
            return Err(err(format!(
                "{file}: stage `{}` sets the CSB model and also runs steps (`until`); calibration reuses the sample as it is when that stage starts, so the stage must only apply actions (move its steps to a following stage)",
                st.name
            )));
        }
        let contact = st.contact.as_ref();
        let bb = contact
            .and_then(|c| c.ball_ball.as_ref())
            .ok_or_else(|| err("internal: bond stage without ball_ball"))?;
        let key = |k: &str| format!("stage[{bond}].contact.ball_ball.{k}");
        let emod = bb.emod.ok_or_else(|| {
            err(format!(
                "{file}: {}: the CSB stiffness is given as `kn`; calibration fits `emod` (deformability method), so state `emod` and `kratio`",
                key("emod")
            ))
        })?;
        let (eps_key, eps) = match (bb.eps_ysc, bb.eps_y) {
            (Some(e), _) => ("eps_ysc", e),
            (None, Some(e)) => ("eps_y", e),
            _ => return Err(err(format!("{file}: {}: missing", key("eps_ysc")))),
        };
        let wall_emod_ratio = contact
            .and_then(|c| c.ball_wall.as_ref())
            .and_then(|w| w.emod)
            .map(|w| w / emod);
        Ok(Self {
            path: path.to_path_buf(),
            text,
            user_overrides: user_overrides.to_vec(),
            scale_overrides,
            bond_stage: bond,
            bond_stage_name: st.name.clone(),
            eps_key,
            wall_emod_ratio,
            start: Params {
                emod,
                eps,
                rsc: bb.rsc.unwrap_or(0.0),
            },
            scale: pack_scale(&s).map(|(_, sc)| sc),
        })
    }

    /// The `--set` assignments that put `p` into the bond stage.
    pub fn assignments(&self, p: &Params) -> Vec<String> {
        let k = format!("stage.{}.contact", self.bond_stage);
        let mut v = vec![
            format!("{k}.ball_ball.emod={:?}", p.emod),
            format!("{k}.ball_ball.{}={:?}", self.eps_key, p.eps),
            format!("{k}.ball_ball.rsc={:?}", p.rsc),
        ];
        if let Some(r) = self.wall_emod_ratio {
            v.push(format!("{k}.ball_wall.emod={:?}", p.emod * r));
        }
        v
    }

    /// The scenario at the run scale with `p` set (validated like a file).
    pub fn scenario(&self, p: &Params) -> Result<LoadedScenario, CalibrateError> {
        let mut o = self.user_overrides.clone();
        o.extend(self.scale_overrides.iter().cloned());
        o.extend(self.assignments(p));
        let file = self.path.display().to_string();
        let s = scenario::parse(&self.text, &file, &o).map_err(|e| err(e.to_string()))?;
        Ok(LoadedScenario {
            scenario: s,
            path: self.path.clone(),
        })
    }

    /// Runs the stages up to and including the bond stage once (single-threaded unless
    /// called inside a rayon pool) and returns the packed, bonded sample.
    pub fn pack(&self) -> Result<SampleState, CalibrateError> {
        let loaded = self.scenario(&self.start)?;
        split_run::run_head(&loaded, self.bond_stage)
            .map_err(|f| err(format!("packing the calibration sample: {f}")))
    }

    /// One evaluation: restores `sample`, applies `p` to the bond stage's models, runs the
    /// remaining stages and measures the curve.
    pub fn evaluate(&self, sample: &SampleState, p: &Params) -> Result<Measured, String> {
        let loaded = self.scenario(p).map_err(|e| e.message)?;
        let density = loaded.scenario.motion.density_scaling;
        let run = split_run::run_tail(&loaded, self.bond_stage, sample, density)?;
        if run.curve.is_empty() {
            return Err("no stress_strain table was recorded after the bond stage".into());
        }
        measure_curve(&run.curve).ok_or_else(|| {
            "the curve has no linear stage and plateau to measure (load further?)".to_string()
        })
    }

    /// Evaluates the points `jobs` at a time (each on `cores / jobs` threads; results do
    /// not depend on it), in input order.
    pub fn evaluate_all(&self, sample: &SampleState, points: &[Params], jobs: usize) -> Vec<Timed> {
        crate::parallel::run_jobs(points.len(), jobs, &[], |i| {
            if crate::runner::interrupt_requested() {
                return (Err(format!("not run: {}", split_run::INTERRUPTED)), 0.0);
            }
            let t0 = Instant::now();
            let r = self.evaluate(sample, &points[i]);
            (r, t0.elapsed().as_secs_f64())
        })
        .into_iter()
        .map(|r| r.unwrap_or_else(|| (Err("not evaluated".into()), 0.0)))
        .collect()
    }

    /// The scenario file text with the user's overrides and `p` set, as TOML (comments of
    /// the original are not kept), headed by `header` comment lines.
    pub fn calibrated_toml(&self, p: &Params, header: &[String]) -> Result<String, CalibrateError> {
        let file = self.path.display().to_string();
        let mut table: toml::Table = self
            .text
            .parse()
            .map_err(|e: toml::de::Error| err(format!("{file}: not valid TOML: {e}")))?;
        for o in self.user_overrides.iter().chain(&self.assignments(p)) {
            scenario::overrides::apply(&mut table, o)
                .map_err(|(k, m)| err(format!("{file}: {k}: {m}")))?;
        }
        let body = toml::to_string(&table).map_err(|e| err(format!("cannot write TOML: {e}")))?;
        let mut text: String = header.iter().map(|l| format!("# {l}\n")).collect();
        text.push_str(&body);
        scenario::parse(&text, "calibrated.toml", &[]).map_err(|e| err(e.to_string()))?;
        Ok(text)
    }
}

/// The targets of a calibration.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Targets {
    /// Elastic modulus, Pa.
    pub elastic_modulus_pa: Option<f64>,
    /// Yield strength, Pa.
    pub yield_strength_pa: Option<f64>,
    /// Plateau slope, Pa.
    pub plateau_slope_pa: Option<f64>,
    /// An experimental curve: reported as an RMS distance, and the source of any of the
    /// three figures not given explicitly.
    pub curve: Option<Vec<CurvePoint>>,
}

impl Targets {
    /// Sets one target.
    pub fn set(&mut self, kind: TargetKind, value: f64) {
        match kind {
            TargetKind::ElasticModulus => self.elastic_modulus_pa = Some(value),
            TargetKind::YieldStrength => self.yield_strength_pa = Some(value),
            TargetKind::PlateauSlope => self.plateau_slope_pa = Some(value),
        }
    }

    /// A target's value.
    pub fn get(&self, kind: TargetKind) -> Option<f64> {
        match kind {
            TargetKind::ElasticModulus => self.elastic_modulus_pa,
            TargetKind::YieldStrength => self.yield_strength_pa,
            TargetKind::PlateauSlope => self.plateau_slope_pa,
        }
    }

    /// Fills the figures not given from the curve (measured by the same rules as a run).
    pub fn complete_from_curve(&mut self) -> Result<(), String> {
        let Some(c) = &self.curve else {
            return Ok(());
        };
        let m = measure_curve(c).ok_or_else(|| {
            "--target-curve: the curve has no linear stage and plateau to measure".to_string()
        })?;
        self.elastic_modulus_pa.get_or_insert(m.elastic_modulus_pa);
        self.yield_strength_pa.get_or_insert(m.yield_strength_pa);
        self.plateau_slope_pa.get_or_insert(m.plateau_slope_pa);
        Ok(())
    }

    /// The targeted kinds, in fixed order.
    fn kinds(&self) -> Vec<TargetKind> {
        TargetKind::ALL
            .into_iter()
            .filter(|k| self.get(*k).is_some())
            .collect()
    }
}

/// How to calibrate.
#[derive(Clone, Debug)]
pub struct Settings {
    /// The free parameters.
    pub free: Vec<FreeParam>,
    /// The targets.
    pub targets: Targets,
    /// Evaluations allowed in the small-sample phase.
    pub budget: usize,
    /// Largest relative error accepted on every target.
    pub tolerance: f64,
    /// Pack scale of the small-sample phase (None: 3.0 if the scenario's is finer, else the
    /// scenario's own).
    pub scale_first: Option<f64>,
    /// Run the confirmation at the scenario's scale (when it differs from the first).
    pub confirm: bool,
    /// Evaluations at once.
    pub jobs: usize,
    /// The user's `--set` overrides.
    pub overrides: Vec<String>,
    /// Start values instead of the scenario's (None: the scenario's).
    pub start: Option<Params>,
    /// Progress lines on stderr.
    pub verbose: bool,
}

/// Which phase an evaluation belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// The cheap small-sample phase.
    Small,
    /// The confirmation at the scenario's scale.
    Confirm,
}

/// One evaluation.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// Phase.
    pub phase: Phase,
    /// Round of the iteration (0 for the confirmation).
    pub round: usize,
    /// `centre` or the probed parameter.
    pub role: &'static str,
    /// Pack scale of the run.
    pub scale: Option<f64>,
    /// Parameters.
    pub params: Params,
    /// What it measured, or why it failed.
    pub outcome: Result<Measured, String>,
    /// Relative error per target kind (`(sim - target) / target`; the slope's over E*).
    pub errors: Vec<(TargetKind, f64)>,
    /// RMS stress distance to the target curve, Pa.
    pub rms_pa: Option<f64>,
    /// Wall-clock seconds.
    pub wall_seconds: f64,
}

impl Evaluation {
    /// The largest absolute relative error (infinite for a failed run).
    pub fn max_error(&self) -> f64 {
        if self.outcome.is_err() {
            return f64::INFINITY;
        }
        self.errors.iter().map(|(_, e)| e.abs()).fold(0.0, f64::max)
    }
}

/// The outcome of a calibration.
#[derive(Clone, Debug)]
pub struct Calibration {
    /// The problem calibrated.
    pub problem: Problem,
    /// The targets used (completed from the curve).
    pub targets: Targets,
    /// Every evaluation, in order.
    pub evaluations: Vec<Evaluation>,
    /// Index of the chosen small-phase evaluation.
    pub best: usize,
    /// Index of the confirmation evaluation.
    pub confirmation: Option<usize>,
    /// Whether every error reached the tolerance.
    pub converged: bool,
    /// The tolerance.
    pub tolerance: f64,
    /// The scenario's own pack scale.
    pub scenario_scale: Option<f64>,
    /// Wall-clock seconds of the whole calibration.
    pub wall_seconds: f64,
}

impl Calibration {
    /// The calibrated parameters.
    pub fn params(&self) -> Params {
        self.evaluations[self.best].params
    }
}

/// Residual vector (scaled as the Jacobian expects) and the reported relative errors.
fn residuals(m: &Measured, kinds: &[TargetKind], t: &Targets, slope_scale: f64) -> Vec<f64> {
    kinds
        .iter()
        .map(|k| match k {
            TargetKind::ElasticModulus => {
                (m.elastic_modulus_pa / t.elastic_modulus_pa.unwrap_or(1.0)).ln()
            }
            TargetKind::YieldStrength => {
                (m.yield_strength_pa / t.yield_strength_pa.unwrap_or(1.0)).ln()
            }
            TargetKind::PlateauSlope => {
                (m.plateau_slope_pa - t.plateau_slope_pa.unwrap_or(0.0)) / slope_scale
            }
        })
        .collect()
}

fn relative_errors(
    m: &Measured,
    kinds: &[TargetKind],
    t: &Targets,
    slope_scale: f64,
) -> Vec<(TargetKind, f64)> {
    kinds
        .iter()
        .map(|k| {
            let e = match k {
                TargetKind::ElasticModulus => {
                    m.elastic_modulus_pa / t.elastic_modulus_pa.unwrap_or(1.0) - 1.0
                }
                TargetKind::YieldStrength => {
                    m.yield_strength_pa / t.yield_strength_pa.unwrap_or(1.0) - 1.0
                }
                // against E* (the slope scatters by 1-2% of E, some 10% of itself)
                TargetKind::PlateauSlope => {
                    (m.plateau_slope_pa - t.plateau_slope_pa.unwrap_or(0.0)) / slope_scale
                }
            };
            (*k, e)
        })
        .collect()
}

/// Solves the least-squares system `min |J dx + r|` (normal equations, Gaussian
/// elimination with partial pivoting); `None` if singular.
fn gauss_newton_step(j: &[Vec<f64>], r: &[f64]) -> Option<Vec<f64>> {
    let n = j.first()?.len();
    let mut a = vec![vec![0.0; n + 1]; n];
    for (row, ri) in j.iter().zip(r) {
        for p in 0..n {
            for q in 0..n {
                a[p][q] += row[p] * row[q];
            }
            a[p][n] -= row[p] * ri;
        }
    }
    let scale = a
        .iter()
        .map(|row| row[..n].iter().map(|v| v.abs()).fold(0.0, f64::max))
        .fold(0.0, f64::max);
    for c in 0..n {
        let piv = (c..n).max_by(|&x, &y| a[x][c].abs().total_cmp(&a[y][c].abs()))?;
        if a[piv][c].abs() <= 1e-12 * scale.max(f64::MIN_POSITIVE) {
            return None;
        }
        a.swap(c, piv);
        let pivot_row = a[c].clone();
        for (rr, row) in a.iter_mut().enumerate() {
            if rr != c {
                let f = row[c] / pivot_row[c];
                for (v, pv) in row.iter_mut().zip(&pivot_row).skip(c) {
                    *v -= f * pv;
                }
            }
        }
    }
    Some((0..n).map(|i| a[i][n] / a[i][i]).collect())
}

/// Half way from `a` to `b` in `(ln emod, eps, rsc)`.
fn midpoint(a: Params, b: Params) -> Params {
    let (x, y) = (a.to_x(), b.to_x());
    Params::from_x(std::array::from_fn(|i| 0.5 * (x[i] + y[i])))
}

/// Step limits and bounds on `x = (ln emod, eps, rsc)`.
fn limited(x: [f64; 3], dx: [f64; 3], eps_max: f64) -> [f64; 3] {
    let mut y = x;
    y[0] = x[0] + dx[0].clamp(-std::f64::consts::LN_2, std::f64::consts::LN_2);
    y[1] = (x[1] + dx[1]).clamp(0.5 * x[1], 2.0 * x[1]).min(eps_max);
    y[2] = (x[2] + dx[2].clamp(-0.25, 0.25)).clamp(0.0, 1.0);
    y
}

/// Relative size of the `eps_ysc` probe: large against the run-to-run scatter of the yield
/// strength (DEM is chaotic: a last-bit change of a parameter moves E by ~0.2% and the
/// yield strength by ~1% on a 1,700-ball sample), small against the curvature.
pub const EPS_PROBE: f64 = 1.08;

/// Absolute size of the `rsc` probe.
pub const RSC_PROBE: f64 = 0.1;

/// Probe of a parameter from `x`: `eps x EPS_PROBE` (or / at the bound), `rsc + RSC_PROBE` (or
/// `-` near 1; the plateau slope is weakly sensitive to rsc and scatters by ~1-2% of E).
fn probe(x: [f64; 3], p: FreeParam, eps_max: f64) -> [f64; 3] {
    let mut y = x;
    match p {
        FreeParam::Emod => y[0] += 0.05,
        FreeParam::EpsYsc => {
            y[1] = if x[1] * EPS_PROBE <= eps_max {
                x[1] * EPS_PROBE
            } else {
                x[1] / EPS_PROBE
            }
        }
        FreeParam::Rsc => {
            y[2] = if x[2] + RSC_PROBE <= 1.0 {
                x[2] + RSC_PROBE
            } else {
                x[2] - RSC_PROBE
            }
        }
    }
    y
}

/// Runs a calibration of the scenario at `path`.
pub fn calibrate(path: &Path, settings: &Settings) -> Result<Calibration, CalibrateError> {
    let started = Instant::now();
    let mut targets = settings.targets.clone();
    targets
        .complete_from_curve()
        .map_err(err)
        .map_err(bad_input)?;
    let kinds = targets.kinds();
    if kinds.len() < settings.free.len() {
        return Err(bad_input(err(format!(
            "{} free parameters need at least as many targets; given: {}",
            settings.free.len(),
            kinds.len()
        ))));
    }
    if settings.free.contains(&FreeParam::Rsc) && targets.plateau_slope_pa.is_none() {
        return Err(bad_input(err(
            "rsc is set by the plateau slope: give --target plateau_slope_pa=... or --target-curve",
        )));
    }
    if !(settings.tolerance > 0.0 && settings.tolerance.is_finite()) {
        return Err(bad_input(err("--tolerance must be a positive number")));
    }
    let round_size = 1 + settings
        .free
        .iter()
        .filter(|p| **p != FreeParam::Emod)
        .count();
    if settings.budget < round_size {
        return Err(bad_input(err(format!(
            "--budget {} is too small: one round takes {round_size} evaluations",
            settings.budget
        ))));
    }
    let plain = Problem::new(path, &settings.overrides, None).map_err(bad_input)?;
    let scenario_scale = plain.scale;
    let first_scale = match (settings.scale_first, scenario_scale) {
        (Some(s), _) => Some(s),
        (None, Some(s)) if s < 3.0 => Some(3.0),
        _ => None,
    };
    if let Some(s) = first_scale
        && !(s.is_finite() && s > 0.0)
    {
        return Err(bad_input(err("--scale-first must be a positive number")));
    }
    // an error of the small scenario is one of the scale it was given
    let at_scale = |e: CalibrateError| match first_scale {
        Some(s) => bad_input(err(format!(
            "at the small-sample scale {s} (--scale-first): {e}"
        ))),
        None => bad_input(e),
    };
    let small = match first_scale {
        Some(s) => Problem::new(path, &settings.overrides, Some(s)).map_err(at_scale)?,
        None => plain.clone(),
    };
    let start = settings.start.unwrap_or(small.start);
    small.scenario(&start).map_err(at_scale)?; // the start values are valid
    // eps_y = eps x factor must stay below 1
    let eps_max = {
        let s = small.scenario(&start).map_err(bad_input)?.scenario;
        let factor = s.stages[small.bond_stage]
            .contact
            .as_ref()
            .and_then(|c| c.ball_ball.as_ref())
            .and_then(|m| m.eps_ysc_factor)
            .filter(|_| small.eps_key == "eps_ysc")
            .unwrap_or(1.0);
        0.99 / factor
    };
    // the scale of the slope's residual and error: E* (or 10 sigma_y*), else the slope
    // itself (it was 1 Pa, which no calibration could meet)
    let slope_scale = targets
        .elastic_modulus_pa
        .or(targets.yield_strength_pa.map(|y| 10.0 * y))
        .or(targets.plateau_slope_pa.filter(|s| *s != 0.0))
        .unwrap_or(1.0)
        .abs();
    let say = |m: String| {
        if settings.verbose {
            eprintln!("{m}");
        }
    };
    say(format!(
        "calibrate: packing and bonding the sample at scale {} (stages up to `{}`)",
        first_scale
            .or(scenario_scale)
            .map(|s| format!("{s}"))
            .unwrap_or_else(|| "of the file".into()),
        small.bond_stage_name
    ));
    let sample = {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(
                std::thread::available_parallelism()
                    .map(|n| n.get())
                    .unwrap_or(1),
            )
            .build()
            .map_err(|e| err(format!("cannot start worker threads: {e}")))?;
        pool.install(|| small.pack())?
    };
    let mut evals: Vec<Evaluation> = Vec::new();
    let record = |evals: &mut Vec<Evaluation>,
                  phase: Phase,
                  round: usize,
                  role: &'static str,
                  scale: Option<f64>,
                  params: Params,
                  (outcome, wall_seconds): (Result<Measured, String>, f64)| {
        let (errors, rms_pa) = match &outcome {
            Ok(m) => (
                relative_errors(m, &kinds, &targets, slope_scale),
                targets
                    .curve
                    .as_ref()
                    .and_then(|c| curve::rms_over_common_range(&m.curve, c, 200)),
            ),
            Err(_) => (Vec::new(), None),
        };
        let e = Evaluation {
            phase,
            round,
            role,
            scale,
            params,
            outcome,
            errors,
            rms_pa,
            wall_seconds,
        };
        if settings.verbose {
            eprintln!("{}", describe(evals.len(), &e, small.eps_key));
        }
        evals.push(e);
    };
    let probed: Vec<FreeParam> = settings
        .free
        .iter()
        .copied()
        .filter(|p| *p != FreeParam::Emod)
        .collect();
    let mut centre = start;
    let mut best_centre: Option<(f64, Params)> = None;
    let mut round = 0;
    let converged = loop {
        round += 1;
        let left = settings.budget.saturating_sub(evals.len());
        if left == 0 {
            break false;
        }
        let x = centre.to_x();
        let mut params = vec![centre];
        for p in probed.iter().take(left - 1) {
            params.push(Params::from_x(probe(x, *p, eps_max)));
        }
        let points: Vec<[f64; 3]> = params.iter().map(|p| p.to_x()).collect();
        let results = small.evaluate_all(&sample, &params, settings.jobs);
        let first = evals.len();
        for (i, (r, p)) in results.into_iter().zip(&params).enumerate() {
            let role = if i == 0 {
                "centre"
            } else {
                probed[i - 1].name()
            };
            record(
                &mut evals,
                Phase::Small,
                round,
                role,
                first_scale.or(scenario_scale),
                *p,
                r,
            );
        }
        if evals[first..]
            .iter()
            .any(|e| e.max_error() <= settings.tolerance)
        {
            break true;
        }
        if crate::runner::interrupt_requested() {
            say(format!(
                "calibrate: {}; keeping the evaluations so far",
                split_run::INTERRUPTED
            ));
            break false;
        }
        let ce = &evals[first];
        let Ok(cm) = &ce.outcome else {
            // a failed centre: back toward the best centre, else stop
            match best_centre {
                Some((_, b)) => {
                    centre = midpoint(centre, b);
                    continue;
                }
                None => {
                    return Err(err(format!(
                        "the start point failed: {}",
                        ce.outcome.as_ref().err().cloned().unwrap_or_default()
                    )));
                }
            }
        };
        let norm = ce.max_error();
        if let Some((bn, b)) = best_centre
            && norm > bn
        {
            // worse than the best centre: half way back
            centre = midpoint(centre, b);
            continue;
        }
        best_centre = Some((norm, centre));
        if points.len() < 1 + probed.len() {
            break false; // budget exhausted before a full round
        }
        let r0 = residuals(cm, &kinds, &targets, slope_scale);
        // Jacobian over the free parameters
        let mut jac = vec![vec![0.0; settings.free.len()]; kinds.len()];
        let mut ok = true;
        for (c, p) in settings.free.iter().enumerate() {
            match p {
                FreeParam::Emod => {
                    for (row, k) in jac.iter_mut().zip(&kinds) {
                        row[c] = match k {
                            TargetKind::PlateauSlope => cm.plateau_slope_pa / slope_scale,
                            _ => 1.0,
                        };
                    }
                }
                _ => {
                    let i = 1 + probed.iter().position(|q| q == p).unwrap_or(0);
                    let h = points[i][p.index()] - x[p.index()];
                    match &evals[first + i].outcome {
                        Ok(pm) => {
                            let ri = residuals(pm, &kinds, &targets, slope_scale);
                            for (row, (a, b)) in jac.iter_mut().zip(ri.iter().zip(&r0)) {
                                row[c] = (a - b) / h;
                            }
                        }
                        Err(_) => ok = false,
                    }
                }
            }
        }
        let step = if ok {
            gauss_newton_step(&jac, &r0)
        } else {
            None
        };
        let Some(step) = step else {
            say("calibrate: the probes show no usable sensitivity; stopping".into());
            break false;
        };
        let mut dx = [0.0; 3];
        for (p, d) in settings.free.iter().zip(step) {
            dx[p.index()] = d;
        }
        centre = Params::from_x(limited(x, dx, eps_max));
    };
    let best = (0..evals.len())
        .min_by(|&a, &b| evals[a].max_error().total_cmp(&evals[b].max_error()))
        .ok_or_else(|| err("no evaluation ran"))?;
    if evals[best].outcome.is_err() {
        return Err(err("every evaluation failed"));
    }
    let mut confirmation = None;
    if settings.confirm
        && first_scale.is_some()
        && first_scale != scenario_scale
        && !crate::runner::interrupt_requested()
    {
        say(format!(
            "calibrate: confirmation at the scenario's scale {}",
            scenario_scale.map(|s| s.to_string()).unwrap_or_default()
        ));
        let p = evals[best].params;
        let t0 = Instant::now();
        let outcome = plain
            .pack()
            .map_err(|e| e.message)
            .and_then(|sample| plain.evaluate(&sample, &p));
        let dt = t0.elapsed().as_secs_f64();
        record(
            &mut evals,
            Phase::Confirm,
            0,
            "confirm",
            scenario_scale,
            p,
            (outcome, dt),
        );
        confirmation = Some(evals.len() - 1);
    }
    Ok(Calibration {
        problem: plain,
        targets,
        evaluations: evals,
        best,
        confirmation,
        converged,
        tolerance: settings.tolerance,
        scenario_scale,
        wall_seconds: started.elapsed().as_secs_f64(),
    })
}

fn describe(i: usize, e: &Evaluation, eps_key: &str) -> String {
    let p = e.params;
    let head = format!(
        "[{i:2}] {:7} {:8} emod={:.5e} {eps_key}={:.5} rsc={:.4}",
        match e.phase {
            Phase::Small => "small",
            Phase::Confirm => "confirm",
        },
        e.role,
        p.emod,
        p.eps,
        p.rsc
    );
    match &e.outcome {
        Ok(m) => {
            let errs: Vec<String> = e
                .errors
                .iter()
                .map(|(k, v)| format!("{} {:+.2}%", k.key(), 100.0 * v))
                .collect();
            format!(
                "{head}: E {:.4} MPa, yield {:.4} MPa, slope {:.4} MPa; {} ({:.1} s)",
                m.elastic_modulus_pa * 1e-6,
                m.yield_strength_pa * 1e-6,
                m.plateau_slope_pa * 1e-6,
                errs.join(", "),
                e.wall_seconds
            )
        }
        Err(msg) => format!("{head}: failed: {msg}"),
    }
}

/// The rows of `calibration.csv`: every evaluation with its phase, parameters, figures,
/// errors and wall time.
pub fn csv(c: &Calibration) -> String {
    let mut s = format!(
        "index,phase,round,role,scale,emod,{},rsc,elastic_modulus_pa,yield_strength_pa,yield_strain,plateau_slope_pa,rms_to_curve_pa,error_elastic_modulus,error_yield_strength,error_plateau_slope,max_error,wall_seconds,chosen,failure\n",
        c.problem.eps_key
    );
    let opt = |v: Option<f64>| v.map(|x| format!("{x:?}")).unwrap_or_default();
    for (i, e) in c.evaluations.iter().enumerate() {
        let m = e.outcome.as_ref().ok();
        let errf = |k: TargetKind| opt(e.errors.iter().find(|(kk, _)| *kk == k).map(|(_, v)| *v));
        s.push_str(&format!(
            "{i},{},{},{},{},{:?},{:?},{:?},{},{},{},{},{},{},{},{},{},{:.3},{},{}\n",
            match e.phase {
                Phase::Small => "small",
                Phase::Confirm => "confirm",
            },
            e.round,
            e.role,
            opt(e.scale),
            e.params.emod,
            e.params.eps,
            e.params.rsc,
            opt(m.map(|m| m.elastic_modulus_pa)),
            opt(m.map(|m| m.yield_strength_pa)),
            opt(m.map(|m| m.yield_strain)),
            opt(m.map(|m| m.plateau_slope_pa)),
            opt(e.rms_pa),
            errf(TargetKind::ElasticModulus),
            errf(TargetKind::YieldStrength),
            errf(TargetKind::PlateauSlope),
            opt(Some(e.max_error()).filter(|v| v.is_finite())),
            e.wall_seconds,
            i == c.best,
            e.outcome
                .as_ref()
                .err()
                .map(|m| csv_field(m))
                .unwrap_or_default()
        ));
    }
    s
}

/// Writes `calibration.csv`, `calibrated.toml` and `calibrated_stress_strain.csv` (the
/// chosen run's curve) into `out`.
pub fn write_outputs(c: &Calibration, out: &Path) -> Result<(), CalibrateError> {
    std::fs::create_dir_all(out)
        .map_err(|e| err(format!("cannot create {}: {e}", out.display())))?;
    let io = |p: PathBuf, e: std::io::Error| err(format!("cannot write {}: {e}", p.display()));
    let p = out.join("calibration.csv");
    atomic::write(&p, csv(c).as_bytes()).map_err(|e| io(p.clone(), e))?;
    let b = &c.evaluations[c.best];
    let mut header = vec![
        format!(
            "Calibrated by `csbdem calibrate` from {} ({} evaluations, {:.0} s).",
            c.problem.path.display(),
            c.evaluations.len(),
            c.wall_seconds
        ),
        format!(
            "Stage `{}`: emod = {:.6e}, {} = {:.6}, rsc = {:.6}{}.",
            c.problem.bond_stage_name,
            b.params.emod,
            c.problem.eps_key,
            b.params.eps,
            b.params.rsc,
            if c.problem.wall_emod_ratio.is_some() {
                " (ball_wall emod scaled with the ball-ball emod)"
            } else {
                ""
            }
        ),
    ];
    header.push(format!(
        "Small-sample errors (scale {}): {}.",
        b.scale
            .map(|s| s.to_string())
            .unwrap_or_else(|| "of the file".into()),
        errors_text(b)
    ));
    if let Some(i) = c.confirmation {
        header.push(format!(
            "Confirmation at the scenario's scale: {}.",
            errors_text(&c.evaluations[i])
        ));
    }
    let text = c.problem.calibrated_toml(&b.params, &header)?;
    let p = out.join("calibrated.toml");
    atomic::write(&p, text.as_bytes()).map_err(|e| io(p.clone(), e))?;
    if let Ok(m) = &b.outcome {
        let mut t = String::from("strain,stress_pa\n");
        for q in &m.curve {
            t.push_str(&format!("{:?},{:?}\n", q.strain, q.stress));
        }
        let p = out.join("calibrated_stress_strain.csv");
        atomic::write(&p, t.as_bytes()).map_err(|e| io(p.clone(), e))?;
    }
    Ok(())
}

/// `elastic_modulus_pa +0.12%, yield_strength_pa -0.40%` (or the failure).
pub fn errors_text(e: &Evaluation) -> String {
    match &e.outcome {
        Ok(_) => {
            let mut v: Vec<String> = e
                .errors
                .iter()
                .map(|(k, x)| format!("{} {:+.2}%", k.key(), 100.0 * x))
                .collect();
            if let Some(r) = e.rms_pa {
                v.push(format!("RMS to the curve {:.4} MPa", r * 1e-6));
            }
            v.join(", ")
        }
        Err(m) => format!("failed: {m}"),
    }
}

/// The closing report printed by the command.
pub fn report(c: &Calibration) -> String {
    let b = &c.evaluations[c.best];
    let p = b.params;
    let mut s = format!(
        "calibrated {} stage `{}`: emod = {:.5e} Pa, {} = {:.5}, rsc = {:.4}\n",
        c.problem.path.display(),
        c.problem.bond_stage_name,
        p.emod,
        c.problem.eps_key,
        p.eps,
        p.rsc
    );
    let small_n = c
        .evaluations
        .iter()
        .filter(|e| e.phase == Phase::Small)
        .count();
    s.push_str(&format!(
        "small sample (scale {}): {small_n} evaluations, {} (tolerance {:.2}%): {}\n",
        b.scale
            .map(|s| s.to_string())
            .unwrap_or_else(|| "of the file".into()),
        if c.converged {
            "converged"
        } else {
            "NOT converged"
        },
        100.0 * c.tolerance,
        errors_text(b)
    ));
    if let Ok(m) = &b.outcome {
        s.push_str(&format!(
            "  E {:.4} MPa, yield {:.4} MPa (strain {:.4}), plateau slope {:.4} MPa\n",
            m.elastic_modulus_pa * 1e-6,
            m.yield_strength_pa * 1e-6,
            m.yield_strain,
            m.plateau_slope_pa * 1e-6
        ));
    }
    match c.confirmation {
        Some(i) => s.push_str(&format!(
            "confirmation (scale {}): {}\n",
            c.scenario_scale.map(|s| s.to_string()).unwrap_or_default(),
            errors_text(&c.evaluations[i])
        )),
        None => s.push_str("no confirmation run at the scenario's scale\n"),
    }
    s.push_str(&format!("wall time {:.1} s", c.wall_seconds));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_free_parameters_and_targets() {
        assert_eq!(
            parse_free("eps_ysc, emod").unwrap(),
            vec![FreeParam::Emod, FreeParam::EpsYsc]
        );
        assert!(parse_free("emod,kn").is_err());
        assert!(parse_free("").is_err());
        assert_eq!(
            parse_target("elastic_modulus_pa=83.2e6").unwrap(),
            (TargetKind::ElasticModulus, 83.2e6)
        );
        assert_eq!(
            parse_target("plateau_slope_pa=-1e5").unwrap(),
            (TargetKind::PlateauSlope, -1e5)
        );
        assert!(parse_target("yield_strength_pa=-1").is_err());
        assert!(parse_target("yield_strength_pa=abc").is_err());
        assert!(parse_target("e=1").is_err());
        assert!(parse_target("noequals").is_err());
    }

    #[test]
    fn gauss_newton_solves_a_linear_model_and_rounding_prints_short() {
        // r = J dx + r0 with J = [[1, 2], [1, -1]]: the step zeroes r
        let j = vec![vec![1.0, 2.0], vec![1.0, -1.0]];
        let r0 = [3.0, 0.0];
        let dx = gauss_newton_step(&j, &r0).unwrap();
        assert!(
            (dx[0] + 1.0).abs() < 1e-12 && (dx[1] + 1.0).abs() < 1e-12,
            "{dx:?}"
        );
        assert!(gauss_newton_step(&[vec![1.0, 1.0], vec![1.0, 1.0]], &r0).is_none());
        assert_eq!(round6(1.234_567_89e8), 1.23457e8);
        assert_eq!(round6(0.0), 0.0);
        let p = Params::from_x(
            Params {
                emod: 1.2e8,
                eps: 0.675,
                rsc: 0.1,
            }
            .to_x(),
        );
        assert_eq!(
            p,
            Params {
                emod: 1.2e8,
                eps: 0.675,
                rsc: 0.1
            }
        );
    }

    #[test]
    fn reads_curves_with_or_without_header() {
        let dir = std::env::temp_dir().join(format!("csbdem_curve_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let a = dir.join("a.csv");
        std::fs::write(&a, "time,stress_pa,strain\n0,0,0\n1,1e5,0.01\n2,2e5,0.02\n").unwrap();
        let c = read_curve_file(&a).unwrap();
        assert_eq!((c[2].strain, c[2].stress), (0.02, 2e5));
        let b = dir.join("b.csv");
        std::fs::write(&b, "# exp\n0,0\n0.01,1e5\n0.02,2e5\n").unwrap();
        assert_eq!(read_curve_file(&b).unwrap().len(), 3);
        std::fs::write(&b, "0,0\n0.01,x\n0.02,2e5\n").unwrap();
        assert!(read_curve_file(&b).unwrap_err().contains("line 2"));
        // a run's own stress_strain.csv: its servo target is an empty field outside servo
        // stages, on the first row too
        let columns = crate::systems::output::recorders::STRESS_STRAIN_COLUMNS;
        let mut t = crate::systems::output::recorders::Table::new(&columns);
        for k in 0..4 {
            let mut row = vec![0.0; t.columns.len()];
            row[0] = 0.01 * k as f64;
            row[1] = 1e5 * k as f64;
            row[10] = f64::NAN;
            t.rows.push(row);
        }
        std::fs::write(&b, t.to_csv()).unwrap();
        let c = read_curve_file(&b).unwrap();
        assert_eq!(c.len(), 4);
        assert_eq!((c[3].strain, c[3].stress), (0.03, 3e5));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
