//! Files of the microstructure snapshots (paper Figs. 17, 18): `fabric.csv`, `rose.csv`,
//! `yield_layers.csv`, `bulge.csv`, their PNG charts, the ParaView series under `vtk/`,
//! and the fabric figures in `summary.json` (through [`Report`]).
//!
//! [`write()`] is called with every output write (each stage end, and when a run stops): it
//! writes the VTK frames not yet written, and the tables and charts when a snapshot was added.
//! Every file is written atomically. The "before" snapshot is the first of the run (the stage
//! start of the first stage with snapshots), the "after" one the last.

use std::fmt::Write as _;
use std::path::Path;

use bevy_ecs::prelude::*;
use serde_json::{Value, json};

use super::plot::{BarChart, HeatMap, LineChart, Series, SeriesStyle};
use super::report::Report;
use super::{atomic, vtk};
use crate::analysis::fabric::{self, ROSE_BANDS, ROSE_CELLS, ROSE_SECTORS, SIX_BIN_EDGES};
use crate::systems::microstructure::{Snapshot, Snapshots, VtkFrame};

/// Writes what is new since the last call into `dir`; returns every file name produced so
/// far (relative to `dir`), for the summary's file list. The error is a message naming the
/// file.
pub fn write(world: &mut World, dir: &Path) -> Result<Vec<String>, String> {
    let Some(snaps) = world.get_resource::<Snapshots>().cloned() else {
        return Ok(Vec::new());
    };
    if snaps.taken.is_empty() && snaps.frames.is_empty() {
        return Ok(Vec::new());
    }
    let mut files = snaps.files.clone();
    let add = |files: &mut Vec<String>, name: &str| {
        if !files.iter().any(|f| f == name) {
            files.push(name.to_string());
        }
    };
    if !snaps.pending_frames.is_empty() {
        let vdir = dir.join("vtk");
        std::fs::create_dir_all(&vdir)
            .map_err(|e| format!("cannot create {}: {e}", vdir.display()))?;
        for f in &snaps.pending_frames {
            write_frame(&vdir, f)?;
        }
        for (series, stem) in [("balls", "balls"), ("contacts", "contacts")] {
            let entries: Vec<vtk::PvdEntry> = snaps
                .frames
                .iter()
                .map(|r| vtk::PvdEntry {
                    time: r.time,
                    file: format!("{stem}_{:04}.vtu", r.index),
                })
                .collect();
            let path = vdir.join(format!("{series}.pvd"));
            vtk::write_pvd(&path, &entries)
                .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            add(&mut files, &format!("vtk/{series}.pvd"));
        }
    }
    let mut written = snaps.written;
    if written < snaps.taken.len() {
        for name in write_tables(&snaps.taken, dir)? {
            add(&mut files, &name);
        }
        report(world, &snaps.taken);
        written = snaps.taken.len();
    }
    // the writer's own bookkeeping; the trigger's plan and snapshots stay as they are
    let mut live = world.resource_mut::<Snapshots>();
    live.pending_frames.clear();
    live.written = written;
    live.files = files.clone();
    Ok(files)
}

/// Writes the balls and contacts `.vtu` of one frame into `vdir`.
pub fn write_frame(vdir: &Path, f: &VtkFrame) -> Result<(), String> {
    let balls = vdir.join(format!("balls_{:04}.vtu", f.index));
    vtk::write_points_vtu(
        &balls,
        &vtk::PointCloud {
            positions: &f.positions,
            point_data: vec![
                vtk::DataArray::Int {
                    name: "id",
                    values: &f.ball_id,
                },
                vtk::DataArray::Scalar {
                    name: "radius",
                    values: &f.radius,
                },
                vtk::DataArray::Vector {
                    name: "velocity",
                    values: &f.velocity,
                },
                vtk::DataArray::Vector {
                    name: "displacement",
                    values: &f.displacement,
                },
                vtk::DataArray::Int {
                    name: "yielded_contacts",
                    values: &f.yielded_contacts,
                },
            ],
        },
    )
    .map_err(|e| format!("cannot write {}: {e}", balls.display()))?;
    let contacts = vdir.join(format!("contacts_{:04}.vtu", f.index));
    vtk::write_lines_vtu(
        &contacts,
        &vtk::LineCells {
            points: &f.positions,
            lines: &f.lines,
            cell_data: vec![
                vtk::DataArray::Scalar {
                    name: "normal_force",
                    values: &f.normal_force,
                },
                vtk::DataArray::Scalar {
                    name: "overlap",
                    values: &f.overlap,
                },
                vtk::DataArray::Int {
                    name: "bonded",
                    values: &f.bonded,
                },
                vtk::DataArray::Int {
                    name: "yielded",
                    values: &f.yielded,
                },
                vtk::DataArray::Int {
                    name: "broken",
                    values: &f.broken,
                },
            ],
        },
    )
    .map_err(|e| format!("cannot write {}: {e}", contacts.display()))
}

/// Column label of a snapshot: `start` or `e<target>`, prefixed by the stage name when the
/// run has snapshots in several stages.
pub fn label(s: &Snapshot, several_stages: bool) -> String {
    let base = match s.target {
        None => "start".to_string(),
        Some(t) => format!("e{t}"),
    };
    if several_stages {
        format!("{}_{base}", s.stage)
    } else {
        base
    }
}

fn several_stages(taken: &[Snapshot]) -> bool {
    taken.iter().any(|s| s.stage != taken[0].stage)
}

fn legend(s: &Snapshot) -> String {
    match s.target {
        None => format!("before loading (strain {:.3})", s.strain),
        Some(_) => format!("strain {:.3}", s.strain),
    }
}

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:?}")
    } else {
        String::new()
    }
}

fn csv(dir: &Path, name: &str, text: &str) -> Result<String, String> {
    let path = dir.join(name);
    atomic::write(&path, text.as_bytes())
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(name.to_string())
}

fn png(r: Result<(), super::plot::PlotError>, name: &str) -> Result<String, String> {
    r.map_err(|e| e.to_string())?;
    Ok(name.to_string())
}

/// The CSV tables and PNG charts of all snapshots; returns the file names.
pub fn write_tables(taken: &[Snapshot], dir: &Path) -> Result<Vec<String>, String> {
    let Some(first) = taken.first() else {
        return Ok(Vec::new());
    };
    let Some(last) = taken.last() else {
        return Ok(Vec::new());
    };
    let several = several_stages(taken);
    let labels: Vec<String> = taken.iter().map(|s| label(s, several)).collect();
    let header = |prefix: &str| {
        labels
            .iter()
            .map(|l| format!("{prefix}_{l}"))
            .collect::<Vec<_>>()
            .join(",")
    };
    let mut files = Vec::new();

    // fabric.csv: six bins
    let mut t = format!(
        "bin,cos_lo,cos_hi,phi_lo_deg,phi_hi_deg,{},{}\n",
        header("count"),
        header("yielded")
    );
    for b in 0..6 {
        let (hi, lo) = (SIX_BIN_EDGES[b], SIX_BIN_EDGES[b + 1]);
        let _ = write!(
            t,
            "{},{},{},{},{}",
            b + 1,
            num(lo),
            num(hi),
            num(hi.acos().to_degrees()),
            num(lo.acos().to_degrees())
        );
        for s in taken {
            let _ = write!(t, ",{}", s.six_bins[b]);
        }
        for s in taken {
            let _ = write!(t, ",{}", s.yielded_six_bins[b]);
        }
        t.push('\n');
    }
    files.push(csv(dir, "fabric.csv", &t)?);

    // rose.csv: 256 cells, counting n and -n
    let mut t = format!(
        "cell,band,sector,cos_lo,cos_hi,az_lo_deg,az_hi_deg,{}\n",
        header("count")
    );
    for c in 0..ROSE_CELLS {
        let (c0, c1, a0, a1) = fabric::rose_cell_bounds(c);
        let _ = write!(
            t,
            "{c},{},{},{},{},{},{}",
            c / ROSE_SECTORS,
            c % ROSE_SECTORS,
            num(c0),
            num(c1),
            num(a0.to_degrees()),
            num(a1.to_degrees())
        );
        for s in taken {
            let _ = write!(t, ",{}", s.rose[c]);
        }
        t.push('\n');
    }
    files.push(csv(dir, "rose.csv", &t)?);

    // yield_layers.csv and bulge.csv: layers of the last snapshot's geometry
    let g = last.geometry;
    let bounds = crate::analysis::layers::layer_bounds(g.z_lo, g.z_hi, g.layers);
    let mut ty = format!("layer,z_lo,z_hi,{}\n", header("yielded"));
    let mut tb = format!(
        "layer,z_lo,z_hi,{},{}\n",
        header("radial_disp_m"),
        header("balls")
    );
    for (i, (lo, hi)) in bounds.iter().enumerate() {
        let _ = write!(ty, "{i},{},{}", num(*lo), num(*hi));
        let _ = write!(tb, "{i},{},{}", num(*lo), num(*hi));
        for s in taken {
            let _ = write!(ty, ",{}", s.yielded_per_layer.get(i).copied().unwrap_or(0));
            let d = s
                .bulge
                .get(i)
                .and_then(|m| m.mean_radial_displacement)
                .unwrap_or(f64::NAN);
            let _ = write!(tb, ",{}", num(d));
        }
        for s in taken {
            let _ = write!(tb, ",{}", s.bulge.get(i).map(|m| m.count).unwrap_or(0));
        }
        ty.push('\n');
        tb.push('\n');
    }
    files.push(csv(dir, "yield_layers.csv", &ty)?);
    files.push(csv(dir, "bulge.csv", &tb)?);

    // fabric.png: shares per bin, before against the snapshots (before and last if many)
    let shown: Vec<&Snapshot> = if taken.len() <= 6 {
        taken.iter().collect()
    } else {
        vec![first, last]
    };
    let mut chart = BarChart::new(
        "Contact normals by angle to z (cf. paper Fig. 18a; equal-area bins)",
        "bin (angle phi to the loading axis z)",
        "share of contacts (%)",
    );
    chart.categories = (0..6)
        .map(|b| {
            let lo = SIX_BIN_EDGES[b].acos().to_degrees();
            let hi = SIX_BIN_EDGES[b + 1].acos().to_degrees();
            format!("{}: {lo:.1}-{hi:.1}°", b + 1)
        })
        .collect();
    for s in &shown {
        let total: u64 = s.six_bins.iter().sum();
        let share = s
            .six_bins
            .iter()
            .map(|c| {
                if total > 0 {
                    100.0 * *c as f64 / total as f64
                } else {
                    f64::NAN
                }
            })
            .collect();
        chart.groups.push((legend(s), share));
    }
    files.push(png(
        chart.render_png(&dir.join("fabric.png")),
        "fabric.png",
    )?);

    // rose_before.png, rose_after.png
    for (s, name, when) in [
        (first, "rose_before.png", "before loading"),
        (last, "rose_after.png", "after loading"),
    ] {
        files.push(png(rose_chart(s, when, &dir.join(name)), name)?);
    }

    // yield_layers.png: yielded contacts per layer, one profile per snapshot
    let mm = 1e3;
    let mid = |(lo, hi): &(f64, f64)| 0.5 * (lo + hi) - g.z_lo;
    let mut chart = LineChart::new(
        "Yielded contacts per layer (cf. paper Fig. 17)",
        "yielded contacts in the layer",
        "height of the layer in the undeformed specimen (mm)",
    );
    for s in taken {
        chart.series.push(Series::new(
            format!("{} ({} yielded)", legend(s), s.yielded),
            bounds
                .iter()
                .zip(&s.yielded_per_layer)
                .map(|(b, n)| (*n as f64, mid(b) * mm))
                .collect(),
            SeriesStyle::LineAndPoints,
        ));
    }
    files.push(png(
        chart.render_png(&dir.join("yield_layers.png")),
        "yield_layers.png",
    )?);

    // bulge.png: mean radial displacement per layer
    let mut chart = LineChart::new(
        "Bulging: mean outward radial displacement per layer",
        "mean radial displacement (µm)",
        "height of the layer in the undeformed specimen (mm)",
    );
    for s in taken {
        chart.series.push(Series::new(
            legend(s),
            bounds
                .iter()
                .zip(&s.bulge)
                .map(|(b, m)| {
                    (
                        m.mean_radial_displacement.unwrap_or(f64::NAN) * 1e6,
                        mid(b) * mm,
                    )
                })
                .collect(),
            SeriesStyle::LineAndPoints,
        ));
    }
    files.push(png(chart.render_png(&dir.join("bulge.png")), "bulge.png")?);
    Ok(files)
}

/// The rose as a heat map over azimuth and `cos phi`: each cell's count over the count a
/// uniform fabric would put there (cells have equal area, so 1 everywhere is isotropic).
fn rose_chart(s: &Snapshot, when: &str, path: &Path) -> Result<(), super::plot::PlotError> {
    let total: u64 = s.rose.iter().sum();
    let expected = total as f64 / ROSE_CELLS as f64;
    let mut h = HeatMap::new(
        format!(
            "Contact-normal rose {when}, strain {:.3} (cf. paper Fig. 18b,c)",
            s.strain
        ),
        "azimuth (degrees)",
        "cos phi (phi: angle to the loading axis z)",
    );
    h.x_edges = (0..=ROSE_SECTORS)
        .map(|k| 360.0 * k as f64 / ROSE_SECTORS as f64)
        .collect();
    h.y_edges = (0..=ROSE_BANDS)
        .map(|k| -1.0 + 2.0 * k as f64 / ROSE_BANDS as f64)
        .collect();
    h.values = (0..ROSE_BANDS)
        .map(|band| {
            (0..ROSE_SECTORS)
                .map(|sec| {
                    if expected > 0.0 {
                        s.rose[band * ROSE_SECTORS + sec] as f64 / expected
                    } else {
                        f64::NAN
                    }
                })
                .collect()
        })
        .collect();
    h.colour_label = "count / uniform count".into();
    h.render_png(path)
}

fn matrix(t: [[f64; 3]; 3]) -> Value {
    json!(t)
}

/// Fabric and snapshot figures into the report (before = first snapshot, after = last).
fn report(world: &mut World, taken: &[Snapshot]) {
    let (Some(first), Some(last)) = (taken.first(), taken.last()) else {
        return;
    };
    let several = several_stages(taken);
    let bin1 = |bins: &[u64; 6]| {
        let total: u64 = bins.iter().sum();
        if total > 0 {
            bins[0] as f64 / total as f64
        } else {
            f64::NAN
        }
    };
    let share1 = |s: &Snapshot| bin1(&s.six_bins);
    let list: Vec<Value> = taken
        .iter()
        .map(|s| {
            let peak = s
                .yielded_per_layer
                .iter()
                .enumerate()
                .max_by_key(|(i, n)| (**n, std::cmp::Reverse(*i)))
                .filter(|(_, n)| **n > 0)
                .map(|(i, _)| i);
            json!({
                "label": label(s, several),
                "stage": s.stage,
                "target_strain": s.target,
                "strain": s.strain,
                "step": s.step,
                "time_s": s.time,
                "contacts": s.contacts,
                "bin1_share": share1(s),
                "anisotropy": s.tensor.map(fabric::anisotropy),
                "yielded_contacts": s.yielded,
                "yielded_bin1_share": bin1(&s.yielded_six_bins),
                "yield_peak_layer": peak,
                "vtk_frame": s.frame,
            })
        })
        .collect();
    let first_yield = taken.iter().find(|s| s.yielded > 0);
    let mut r = world.resource_mut::<Report>();
    for (s, when) in [(first, "before"), (last, "after")] {
        if let Some(t) = s.tensor {
            r.set_value(&format!("fabric.tensor_{when}"), matrix(t));
            r.set_value(
                &format!("fabric.deviatoric_{when}"),
                matrix(fabric::deviatoric(t)),
            );
            r.set(&format!("fabric.anisotropy_{when}"), fabric::anisotropy(t));
        }
        r.set(&format!("fabric.strain_{when}"), s.strain);
        r.set(&format!("fabric.contacts_{when}"), s.contacts as f64);
        r.set(&format!("fabric.bin1_share_{when}"), share1(s));
        r.set(
            &format!("fabric.six_bin_chi_square_{when}"),
            fabric::chi_square_uniform(&s.six_bins),
        );
    }
    r.set(
        "fabric.yielded_bin1_share_after",
        bin1(&last.yielded_six_bins),
    );
    r.set(
        "fabric.six_bin_chi_square_critical_1pct",
        fabric::chi_square_critical_1pct(5),
    );
    r.set_value("microstructure.snapshots", Value::Array(list));
    r.set("microstructure.layers", last.geometry.layers as f64);
    if let Some(s) = first_yield {
        r.set("microstructure.first_yield_snapshot_strain", s.strain);
    }
    if let Some((i, m)) = last
        .bulge
        .iter()
        .enumerate()
        .filter_map(|(i, m)| m.mean_radial_displacement.map(|d| (i, d)))
        .max_by(|a, b| a.1.total_cmp(&b.1))
    {
        r.set("microstructure.bulge_max_radial_displacement_m", m);
        r.set("microstructure.bulge_max_layer", i as f64);
    }
}
