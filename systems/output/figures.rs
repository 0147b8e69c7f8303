//! The default chart of each recorded table, so a run's result is readable without
//! opening a CSV.

use std::path::Path;

use super::plot::{LineChart, PlotError, Series, SeriesStyle};
use super::recorders::Table;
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
