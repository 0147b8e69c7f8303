//! The default chart of each recorded table, so a run's result is readable without
//! opening a CSV.

use std::path::Path;

use super::plot::{
    Guide, GuideKind, LineChart, Marker, PlotError, SecondaryAxis, Series, SeriesStyle,
};
use super::recorders::Table;
use crate::analysis::uniaxial::{UniaxialReference, UniaxialResult};
use crate::scenario::TableKind;

/// Renders the chart of a table into `dir`; returns the file name, if the table has one.
pub fn chart_for(kind: TableKind, table: &Table, dir: &Path) -> Result<Option<String>, PlotError> {
    let (x, ys, title, xl, yl): (&str, &[&str], &str, &str, &str) = match kind {
        TableKind::ContactForce => (
            "overlap",
            &["normal_force"],
            "Contact normal force against overlap",
            "overlap",
            "normal force",
        ),
        TableKind::StressStrain => return Ok(None),
        TableKind::Energy => (
            "time",
            &["kinetic_energy", "elastic_energy", "total_energy"],
            "Energy",
            "time (s)",
            "energy (J)",
        ),
    };
    let Some(xs) = table.column(x) else {
        return Ok(None);
    };
    let mut chart = LineChart::new(title, xl, yl);
    for y in ys {
        if let Some(v) = table.column(y) {
            chart.series.push(Series::new(
                *y,
                xs.iter().copied().zip(v).collect(),
                SeriesStyle::Line,
            ));
        }
    }
    let name = format!("{}.png", kind.file_stem());
    chart.render_png(&dir.join(&name))?;
    Ok(Some(name))
}

/// The paper's Fig. 16: stress against strain with the experimental and simulated E and
/// yield marked, and yielded contacts against strain on a second axis.
pub fn uniaxial_chart(
    strain: &[f64],
    stress_pa: &[f64],
    yielded: &[f64],
    result: Option<&UniaxialResult>,
    paper: &UniaxialReference,
    path: &Path,
) -> Result<(), PlotError> {
    let mpa = 1e-6;
    let mut chart = LineChart::new(
        "Uniaxial compression (cf. paper Fig. 16)",
        "axial strain",
        "axial stress (MPa)",
    );
    chart.series.push(Series::new(
        "csbdem",
        strain
            .iter()
            .zip(stress_pa)
            .map(|(e, s)| (*e, s * mpa))
            .collect(),
        SeriesStyle::Line,
    ));
    let ey = paper.experiment_yield_strength_pa / paper.experiment_elastic_modulus_pa;
    chart.guides.push(Guide {
        label: format!(
            "experiment E = {:.1} MPa",
            paper.experiment_elastic_modulus_pa * mpa
        ),
        kind: GuideKind::Line {
            slope: paper.experiment_elastic_modulus_pa * mpa,
            intercept: 0.0,
            x_range: (0.0, ey),
        },
    });
    chart.markers.push(Marker {
        label: format!(
            "experiment yield {:.2} MPa",
            paper.experiment_yield_strength_pa * mpa
        ),
        x: ey,
        y: paper.experiment_yield_strength_pa * mpa,
    });
    let sy = paper.simulation_yield_strength_pa / paper.simulation_elastic_modulus_pa;
    chart.markers.push(Marker {
        label: format!(
            "paper's simulation: E {:.1}, yield {:.2} MPa",
            paper.simulation_elastic_modulus_pa * mpa,
            paper.simulation_yield_strength_pa * mpa
        ),
        x: sy,
        y: paper.simulation_yield_strength_pa * mpa,
    });
    if let Some(r) = result {
        let intercept = r.yield_strength_pa - r.elastic_modulus_pa * r.yield_strain;
        chart.guides.push(Guide {
            label: format!("csbdem E = {:.1} MPa", r.elastic_modulus_pa * mpa),
            kind: GuideKind::Line {
                slope: r.elastic_modulus_pa * mpa,
                intercept: intercept * mpa,
                x_range: (0.0, r.yield_strain),
            },
        });
        chart.markers.push(Marker {
            label: format!("csbdem yield {:.2} MPa", r.yield_strength_pa * mpa),
            x: r.yield_strain,
            y: r.yield_strength_pa * mpa,
        });
    }
    chart.secondary = Some(SecondaryAxis {
        y_label: "yielded contacts".into(),
        series: vec![Series::new(
            "yielded contacts",
            strain.iter().zip(yielded).map(|(e, n)| (*e, *n)).collect(),
            SeriesStyle::Line,
        )],
    });
    chart.render_png(path)
}
