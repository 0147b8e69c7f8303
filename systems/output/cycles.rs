//! The cyclic test's results (spec Section 7; paper Figs. 19, 20): at the end of a stage that
//! ran a cosine servo target for a number of cycles, the recorded stress-strain history is
//! cut into cycles ([`crate::analysis::cycles::detect_cycles`]), the figures go to the
//! report, and `cycles.csv` and the charts are written.
//!
//! Residual strain of a cycle is the specimen's axial strain (from the strain origin of the
//! `specimen` stage) at the cycle's stress minimum; its increment is the difference from the
//! previous cycle's (for cycle 1: from the strain at the cycle's start, the 13.8% maximum, so
//! it holds the elastic recovery of the first unloading and is not a ratchet).

use std::path::Path;

use bevy_ecs::prelude::*;

use super::plot::{LineChart, Marker, PlotError, SecondaryAxis, Series, SeriesStyle};
use super::recorders::{Recorders, Table};
use super::report::Report;
use crate::analysis::cycles::{Cycle, Sample, detect_cycles};
use crate::scenario::TableKind;
use crate::systems::servo::{ServoControl, StressTarget};

/// What the last cyclic stage measured (kept for the files and for tests).
#[derive(Resource, Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CycleAnalysis {
    /// The complete cycles, in order.
    pub cycles: Vec<Cycle>,
    /// Period of the target, s.
    pub period: f64,
    /// Start of the first cycle (the target's first maximum), s.
    pub t0: f64,
    /// Target maximum, Pa.
    pub s_max: f64,
    /// Target minimum, Pa.
    pub s_min: f64,
    /// Largest |specimen stress - target| after the first cycle over the target amplitude.
    pub tracking_error_rel: f64,
    /// Root mean square of the same ratio after the first cycle.
    pub tracking_rms_rel: f64,
    /// Recorded `(time, strain, stress, target)` of the whole history, for the charts.
    pub history: Vec<[f64; 4]>,
}

impl CycleAnalysis {
    /// Whether the residual strain grows from every cycle to the next.
    pub fn residual_strain_rises(&self) -> bool {
        self.cycles
            .windows(2)
            .all(|w| w[1].residual_strain > w[0].residual_strain)
    }
}

fn history(table: &Table) -> Option<Vec<[f64; 4]>> {
    let t = table.column("time")?;
    let e = table.column("strain")?;
    let s = table.column("stress_pa")?;
    let g = table.column("target_stress_pa")?;
    Some((0..t.len()).map(|i| [t[i], e[i], s[i], g[i]]).collect())
}

/// Cuts the stress-strain record of the cyclic stage that just ended into cycles, stores a
/// [`CycleAnalysis`] and puts its figures into the [`Report`] under `cycles.`.
pub fn analyse_cycles(world: &mut World) {
    let Some(StressTarget::Cosine {
        mean,
        amplitude,
        period,
        t0,
    }) = world.get_resource::<ServoControl>().map(|s| s.target)
    else {
        return;
    };
    let Some(hist) = world
        .resource::<Recorders>()
        .tables
        .get(&TableKind::StressStrain)
        .and_then(history)
    else {
        return;
    };
    // this stage's rows only: the sampling interval of the loading stage does not count
    let samples: Vec<Sample> = hist
        .iter()
        .filter(|r| r[0] >= t0)
        .map(|r| Sample {
            time: r[0],
            strain: r[1],
            stress: r[2],
        })
        .collect();
    let cycles = detect_cycles(&samples, period, t0);
    let errors: Vec<f64> = hist
        .iter()
        .filter(|r| r[0] >= t0 + period && r[3].is_finite())
        .map(|r| (r[2] - r[3]).abs() / amplitude)
        .collect();
    let tracking_error_rel = errors.iter().copied().fold(0.0, f64::max);
    let tracking_rms_rel = if errors.is_empty() {
        f64::NAN
    } else {
        (errors.iter().map(|x| x * x).sum::<f64>() / errors.len() as f64).sqrt()
    };
    let analysis = CycleAnalysis {
        cycles,
        period,
        t0,
        s_max: mean + amplitude,
        s_min: mean - amplitude,
        tracking_error_rel,
        tracking_rms_rel,
        history: hist,
    };
    report(&mut world.resource_mut::<Report>(), &analysis);
    world.insert_resource(analysis);
}

fn report(r: &mut Report, a: &CycleAnalysis) {
    use serde_json::Value;
    let list = |f: &dyn Fn(&Cycle) -> Option<f64>| -> Value {
        Value::Array(
            a.cycles
                .iter()
                .map(|c| {
                    f(c).filter(|x| x.is_finite())
                        .map_or(Value::Null, Value::from)
                })
                .collect(),
        )
    };
    r.set("cycles.count", a.cycles.len() as f64);
    r.set("cycles.period_s", a.period);
    r.set("cycles.s_max_pa", a.s_max);
    r.set("cycles.s_min_pa", a.s_min);
    r.set(
        "cycles.tracking_error_max_over_amplitude",
        a.tracking_error_rel,
    );
    r.set(
        "cycles.tracking_error_rms_over_amplitude",
        a.tracking_rms_rel,
    );
    r.set_value(
        "cycles.residual_strain_rule",
        "specimen axial strain at each cycle's stress minimum (strain origin: the specimen stage)"
            .into(),
    );
    r.set_value("cycles.residual_strain", list(&|c| Some(c.residual_strain)));
    r.set_value(
        "cycles.residual_strain_increment",
        list(&|c| Some(c.residual_strain_increment)),
    );
    r.set_value("cycles.loading_modulus_pa", list(&|c| c.loading_modulus));
    r.set_value(
        "cycles.unloading_modulus_pa",
        list(&|c| c.unloading_modulus),
    );
    r.set_value(
        "cycles.residual_strain_rises",
        a.residual_strain_rises().into(),
    );
    for (k, c) in a.cycles.iter().enumerate() {
        if k == 0 || k == 8 || k + 1 == a.cycles.len() {
            r.set(
                &format!("cycles.residual_strain_cycle_{}", c.index),
                c.residual_strain,
            );
        }
    }
    if let (Some(first), Some(last)) = (a.cycles.first(), a.cycles.last()) {
        r.set(
            "cycles.residual_strain_growth_first_to_last",
            last.residual_strain - first.residual_strain,
        );
    }
    let mean = |f: &dyn Fn(&Cycle) -> Option<f64>| -> f64 {
        let v: Vec<f64> = a.cycles.iter().filter_map(f).collect();
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let ml = mean(&|c| c.loading_modulus);
    let mu = mean(&|c| c.unloading_modulus);
    r.set("cycles.loading_modulus_mean_pa", ml);
    r.set("cycles.unloading_modulus_mean_pa", mu);
    r.set(
        "cycles.modulus_difference_over_mean",
        (ml - mu).abs() / (0.5 * (ml + mu)),
    );
}

/// `cycles.csv`: `cycle,residual_strain,residual_strain_increment,loading_modulus_pa,
/// unloading_modulus_pa` (a modulus that could not be fitted is NaN, an empty field in the CSV).
pub fn cycles_table(cycles: &[Cycle]) -> Table {
    let mut t = Table::new(&[
        "cycle",
        "residual_strain",
        "residual_strain_increment",
        "loading_modulus_pa",
        "unloading_modulus_pa",
    ]);
    for c in cycles {
        t.rows.push(vec![
            c.index as f64,
            c.residual_strain,
            c.residual_strain_increment,
            c.loading_modulus.unwrap_or(f64::NAN),
            c.unloading_modulus.unwrap_or(f64::NAN),
        ]);
    }
    t
}

/// The files [`write_cycle_outputs`] writes, in its order: the table, then the charts.
pub const CYCLE_FILES: [&str; 6] = [
    "cycles.csv",
    "cycles_fig19_stress_strain.png",
    "cycles_fig19_loops.png",
    "cycles_fig20a_residual_strain.png",
    "cycles_fig20b_residual_strain_increment.png",
    "cycles_servo_tracking.png",
];

/// Writes `cycles.csv` and the cyclic charts into `dir`; failures go to the report (the run
/// goes on: the numbers are in `summary.json` anyway).
pub fn write_cycle_outputs(world: &mut World, dir: &Path) {
    let Some(a) = world.get_resource::<CycleAnalysis>().cloned() else {
        return;
    };
    let mut errors = Vec::new();
    let [table, history, loops, residual, increment, tracking] = CYCLE_FILES.map(|f| dir.join(f));
    if let Err(e) = cycles_table(&a.cycles).write_csv(&table) {
        errors.push(format!("cannot write {}: {e}", table.display()));
    }
    for r in [
        loops_chart(&a, &history, false),
        loops_chart(&a, &loops, true),
        residual_chart(&a, &residual),
        increment_chart(&a, &increment),
        tracking_chart(&a, &tracking),
    ] {
        if let Err(e) = r {
            errors.push(e.to_string());
        }
    }
    if !errors.is_empty() {
        world
            .resource_mut::<Report>()
            .set_value("cycles.output_errors", errors.into());
    }
}

const MPA: f64 = 1e-6;

/// Fig. 19: stress against strain, the monotonic loading and the cycles (`zoom`: the cycles
/// only, one colour per cycle).
fn loops_chart(a: &CycleAnalysis, path: &Path, zoom: bool) -> Result<(), PlotError> {
    let mut chart = LineChart::new(
        if zoom {
            "Cyclic loading: the loops (cf. paper Fig. 19)"
        } else {
            "Cyclic loading: stress-strain history (cf. paper Fig. 19)"
        },
        "axial strain",
        "axial stress (MPa)",
    );
    let point = |r: &[f64; 4]| (r[1], r[2] * MPA);
    if !zoom {
        chart.series.push(Series::new(
            "monotonic loading",
            a.history
                .iter()
                .filter(|r| r[0] < a.t0)
                .map(point)
                .collect(),
            SeriesStyle::Line,
        ));
        chart.series.push(Series::new(
            format!("{} cycles", a.cycles.len()),
            a.history
                .iter()
                .filter(|r| r[0] >= a.t0)
                .map(point)
                .collect(),
            SeriesStyle::Line,
        ));
    } else {
        for c in &a.cycles {
            chart.series.push(Series::new(
                format!("cycle {}", c.index),
                a.history
                    .iter()
                    .filter(|r| r[0] >= c.t_begin && r[0] <= c.t_end)
                    .map(point)
                    .collect(),
                SeriesStyle::Line,
            ));
        }
    }
    if let Some(first) = a.history.iter().find(|r| r[0] >= a.t0) {
        chart.markers.push(Marker {
            label: format!("Smax {:.2} MPa", a.s_max * MPA),
            x: first[1],
            y: a.s_max * MPA,
        });
    }
    chart.render_png(path)
}

/// Fig. 20 (a): residual strain against the normalised cycle number `n / N`.
fn residual_chart(a: &CycleAnalysis, path: &Path) -> Result<(), PlotError> {
    let n = a.cycles.len().max(1) as f64;
    let mut chart = LineChart::new(
        "Residual strain under cycles (cf. paper Fig. 20a)",
        "normalised cycle number n / N",
        "residual strain (%)",
    );
    chart.series.push(Series::new(
        "strain at the cycle's stress minimum",
        a.cycles
            .iter()
            .map(|c| (c.index as f64 / n, 100.0 * c.residual_strain))
            .collect(),
        SeriesStyle::LineAndPoints,
    ));
    chart.render_png(path)
}

/// Fig. 20 (b): the residual strain increment against `n / N`, from cycle 2 (cycle 1's
/// increment is measured from the 13.8% maximum and holds the elastic recovery).
fn increment_chart(a: &CycleAnalysis, path: &Path) -> Result<(), PlotError> {
    let n = a.cycles.len().max(1) as f64;
    let mut chart = LineChart::new(
        "Residual strain increment under cycles (cf. paper Fig. 20b)",
        "normalised cycle number n / N",
        "residual strain increment (%)",
    );
    chart.series.push(Series::new(
        "increment over the previous cycle",
        a.cycles
            .iter()
            .skip(1)
            .map(|c| (c.index as f64 / n, 100.0 * c.residual_strain_increment))
            .collect(),
        SeriesStyle::LineAndPoints,
    ));
    chart.render_png(path)
}

/// The servo at work: measured specimen stress and target against time in the cycles, and
/// their difference over the target amplitude on the right axis.
fn tracking_chart(a: &CycleAnalysis, path: &Path) -> Result<(), PlotError> {
    let mut chart = LineChart::new(
        "Servo tracking: specimen stress and target",
        "time since the start of cycling (ms)",
        "axial stress (MPa)",
    );
    let rows: Vec<&[f64; 4]> = a.history.iter().filter(|r| r[0] >= a.t0).collect();
    chart.series.push(Series::new(
        "measured (mean of both platens)",
        rows.iter()
            .map(|r| (1e3 * (r[0] - a.t0), r[2] * MPA))
            .collect(),
        SeriesStyle::Line,
    ));
    chart.series.push(Series::new(
        "target",
        rows.iter()
            .map(|r| (1e3 * (r[0] - a.t0), r[3] * MPA))
            .collect(),
        SeriesStyle::Line,
    ));
    let amplitude = 0.5 * (a.s_max - a.s_min);
    chart.secondary = Some(SecondaryAxis {
        y_label: "(measured - target) / amplitude (%)".into(),
        series: vec![Series::new(
            "tracking error",
            rows.iter()
                .map(|r| (1e3 * (r[0] - a.t0), 100.0 * (r[2] - r[3]) / amplitude))
                .collect(),
            SeriesStyle::Line,
        )],
    });
    chart.render_png(path)
}
