//! `csbdem sweep`: runs a scenario at every point of a parameter grid, several at a time,
//! one folder per point, and gathers E and yield strength into `sweep.csv` with an overlay
//! chart of all stress-strain curves (the paper's Fig. 15 studies).
//!
//! Each point runs on one thread when several run at once, and every run is deterministic
//! whatever its thread count, so the grid gives the same numbers however it is scheduled.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use serde_json::Value;

use crate::runner::{self, RunOptions};
use crate::scenario::{self, LoadedScenario, ScenarioError};
use crate::systems::output::atomic;
use crate::systems::output::plot::{LineChart, Series, SeriesStyle};
use crate::systems::output::recorders::csv_field;

/// One swept key and its values (as TOML literals).
#[derive(Clone, Debug, PartialEq)]
pub struct Param {
    /// Dotted key path.
    pub key: String,
    /// Values, as written.
    pub values: Vec<String>,
}

/// Parses `key=v1,v2,...`.
pub fn parse_param(text: &str) -> Result<Param, String> {
    let (key, raw) = text
        .split_once('=')
        .ok_or_else(|| format!("--param `{text}`: expected key=v1,v2,..."))?;
    // split on commas outside brackets and quotes, so array values like [0,0,-1] stay whole
    let mut values = Vec::new();
    let (mut depth, mut quoted, mut cur) = (0i32, false, String::new());
    for ch in raw.chars() {
        match ch {
            '"' => quoted = !quoted,
            '[' | '{' if !quoted => depth += 1,
            ']' | '}' if !quoted => depth -= 1,
            ',' if depth == 0 && !quoted => {
                values.push(cur.trim().to_string());
                cur = String::new();
                continue;
            }
            _ => {}
        }
        cur.push(ch);
    }
    values.push(cur.trim().to_string());
    if key.trim().is_empty() || values.iter().any(|v| v.is_empty()) {
        return Err(format!("--param `{text}`: empty key or value"));
    }
    Ok(Param {
        key: key.trim().to_string(),
        values,
    })
}

/// The keys of `params`, each once, as `canonical` resolves them (a stage by name or by
/// index is one key): a key swept twice would run only its last values while `sweep.csv`
/// reported the first.
pub fn check_distinct_keys(
    params: &[Param],
    canonical: impl Fn(&str) -> String,
) -> Result<(), String> {
    let keys: Vec<String> = params.iter().map(|p| canonical(&p.key)).collect();
    for (i, p) in params.iter().enumerate() {
        if let Some(o) = params[..i].iter().zip(&keys).find(|(_, k)| **k == keys[i]) {
            let same = if o.0.key == p.key {
                String::new()
            } else {
                format!(" (as `{}`)", o.0.key)
            };
            return Err(format!(
                "--param `{}` is given twice{same}: give all its values in one --param",
                p.key
            ));
        }
    }
    Ok(())
}

/// A point folder's name from its values: letters, digits and `.=+-` kept, anything else
/// (a `/`, a space, a quote) as `_`, so that a value never names a folder outside `--out`.
fn folder_label(text: &str) -> String {
    text.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "._=+-".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// One grid point: its overrides and folder.
#[derive(Clone, Debug)]
pub struct Point {
    /// `key=value` for each swept key.
    pub assignments: Vec<(String, String)>,
    /// Output folder.
    pub dir: PathBuf,
}

/// Every combination of the values (the last parameter varies fastest).
pub fn grid(params: &[Param], out: &Path) -> Vec<Point> {
    let mut points: Vec<Vec<(String, String)>> = vec![Vec::new()];
    for p in params {
        points = points
            .into_iter()
            .flat_map(|prefix| {
                p.values.iter().map(move |v| {
                    let mut a = prefix.clone();
                    a.push((p.key.clone(), v.clone()));
                    a
                })
            })
            .collect();
    }
    points
        .into_iter()
        .enumerate()
        .map(|(i, assignments)| {
            let label: Vec<String> = assignments
                .iter()
                .map(|(k, v)| format!("{}={v}", k.rsplit('.').next().unwrap_or(k)))
                .collect();
            let dir = out.join(folder_label(&format!("point_{i:02}_{}", label.join("_"))));
            Point { assignments, dir }
        })
        .collect()
}

/// What one point gave.
#[derive(Clone, Debug)]
pub struct PointResult {
    /// The point.
    pub point: Point,
    /// Its summary, or the error that stopped it.
    pub outcome: Result<Value, String>,
    /// Whether the point's run wrote into its folder: not for a point that was not run or
    /// that its run refused before it began, so that `sweep.csv` names no folder for it.
    pub wrote_folder: bool,
}

/// Every point of the grid, loaded and checked: a key swept twice (under two spellings) or a
/// bad value stops the sweep before anything runs or any folder is made.
pub fn load_points(
    scenario_path: &Path,
    base_overrides: &[String],
    params: &[Param],
    out: &Path,
) -> Result<(Vec<Point>, Vec<LoadedScenario>), ScenarioError> {
    let file = scenario_path.display().to_string();
    // the file and the fixed overrides are checked first, before any swept key
    scenario::load(scenario_path, base_overrides)?;
    let mut doc: toml::Table = std::fs::read_to_string(scenario_path)
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or_default();
    for o in base_overrides {
        let _ = scenario::overrides::apply(&mut doc, o);
    }
    check_distinct_keys(params, |k| scenario::overrides::canonical_path(&doc, k))
        .map_err(|e| ScenarioError::new(&file, "", e))?;
    let points = grid(params, out);
    let mut loaded: Vec<LoadedScenario> = Vec::new();
    for p in &points {
        let mut o = base_overrides.to_vec();
        o.extend(p.assignments.iter().map(|(k, v)| format!("{k}={v}")));
        loaded.push(scenario::load(scenario_path, &o)?);
    }
    Ok((points, loaded))
}

/// Runs the points of [`load_points`] `jobs` at a time.
pub fn run(
    points: &[Point],
    loaded: &[LoadedScenario],
    jobs: usize,
    quiet: bool,
) -> Vec<PointResult> {
    let jobs = jobs.max(1).min(points.len().max(1));
    let threads_per_run = (std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        / jobs)
        .max(1);
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<PointResult>>> = Mutex::new(vec![None; points.len()]);
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::SeqCst);
                    if i >= points.len() {
                        break;
                    }
                    let opts = RunOptions {
                        out_dir: points[i].dir.clone(),
                        threads: Some(threads_per_run),
                        quiet: true,
                        timing: false,
                    };
                    // after Ctrl-C or SIGTERM the running points write their checkpoints;
                    // the others are not started, and sweep.csv says so
                    let (outcome, wrote_folder) = if runner::interrupt_requested() {
                        (Err("not run: the sweep was interrupted".to_string()), false)
                    } else {
                        if !quiet {
                            eprintln!("sweep: point {i} {:?}", points[i].assignments);
                        }
                        match runner::run(&loaded[i], &opts) {
                            Ok(summary) => (Ok(summary), true),
                            Err(e) => (Err(e.to_string()), !e.left_folder_as_it_was()),
                        }
                    };
                    if let Ok(mut r) = results.lock() {
                        r[i] = Some(PointResult {
                            point: points[i].clone(),
                            outcome,
                            wrote_folder,
                        });
                    }
                }
            });
        }
    });
    let results = results.into_inner().unwrap_or_default();
    results.into_iter().flatten().collect()
}

/// Writes `sweep.csv` and the overlay chart `sweep.png`.
pub fn write_outputs(out: &Path, params: &[Param], results: &[PointResult]) -> std::io::Result<()> {
    let mut csv = String::from("point,");
    for p in params {
        csv.push_str(&p.key);
        csv.push(',');
    }
    csv.push_str(
        "elastic_modulus_pa,yield_strength_pa,peak_stress_pa,balls,wall_seconds,completed,failure,folder\n",
    );
    let mut chart = LineChart::new(
        "Parameter study: stress-strain curves",
        "axial strain",
        "axial stress (MPa)",
    );
    for (i, r) in results.iter().enumerate() {
        csv.push_str(&format!("{i},"));
        for (_, v) in &r.point.assignments {
            csv.push_str(&csv_field(v));
            csv.push(',');
        }
        let num = |s: &Value, k: &str| {
            s.get(k)
                .and_then(|v| v.as_f64())
                .map(|x| format!("{x:?}"))
                .unwrap_or_default()
        };
        let count = |s: &Value, k: &str| {
            s.get(k)
                .and_then(|v| v.as_u64())
                .map(|n| n.to_string())
                .unwrap_or_default()
        };
        match &r.outcome {
            Ok(s) => csv.push_str(&format!(
                "{},{},{},{},{},true,,",
                num(s, "elastic_modulus_pa"),
                num(s, "yield_strength_pa"),
                num(s, "peak_stress_pa"),
                count(s, "balls"),
                num(s, "wall_seconds"),
            )),
            Err(e) => csv.push_str(&format!(",,,,,false,{},", csv_field(e))),
        }
        if r.wrote_folder {
            csv.push_str(&csv_field(&r.point.dir.display().to_string()));
        }
        csv.push('\n');
        // only a completed point's curve: a failed or interrupted one is partial, or stale
        let curve = r
            .outcome
            .as_ref()
            .ok()
            .and_then(|_| read_curve(&r.point.dir.join("stress_strain.csv")));
        if let Some(curve) = curve {
            let label: Vec<String> = r
                .point
                .assignments
                .iter()
                .map(|(k, v)| format!("{k}={v}"))
                .collect();
            chart.series.push(Series::new(
                label.join(", "),
                curve.into_iter().map(|(e, s)| (e, s * 1e-6)).collect(),
                SeriesStyle::Line,
            ));
        }
    }
    atomic::write(&out.join("sweep.csv"), csv.as_bytes())?;
    chart
        .render_png(&out.join("sweep.png"))
        .map_err(|e| std::io::Error::other(e.to_string()))
}

/// `(strain, stress)` pairs of a stress-strain CSV written by a run.
pub fn read_curve(path: &Path) -> Option<Vec<(f64, f64)>> {
    let text = std::fs::read_to_string(path).ok()?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next()?.split(',').collect();
    let ie = header.iter().position(|c| *c == "strain")?;
    let is = header.iter().position(|c| *c == "stress_pa")?;
    Some(
        lines
            .filter_map(|l| {
                let f: Vec<&str> = l.split(',').collect();
                Some((f.get(ie)?.parse().ok()?, f.get(is)?.parse().ok()?))
            })
            .collect(),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_is_the_cartesian_product() {
        let ps = vec![
            parse_param("contact.ball_ball.rsc=0,0.1").unwrap(),
            parse_param("seed=1,2,3").unwrap(),
        ];
        let g = grid(&ps, Path::new("o"));
        assert_eq!(g.len(), 6);
        assert_eq!(g[1].assignments[1], ("seed".to_string(), "2".to_string()));
        assert!(g[5].dir.ends_with("point_05_rsc=0.1_seed=3"));
        let names = vec![parse_param("stage.3.name=a/b,../../esc").unwrap()];
        let g = grid(&names, Path::new("o"));
        assert!(g[0].dir.ends_with("point_00_name=a_b"), "{:?}", g[0].dir);
        assert_eq!(g[1].dir, Path::new("o/point_01_name=.._.._esc"));
        let twice = vec![
            parse_param("stage.bond.x=1").unwrap(),
            parse_param("stage.1.x=2").unwrap(),
        ];
        let canonical = |k: &str| k.replace("stage.bond", "stage.1");
        let e = check_distinct_keys(&twice, canonical).unwrap_err();
        assert!(
            e.contains("`stage.1.x` is given twice (as `stage.bond.x`)"),
            "{e}"
        );
        assert!(check_distinct_keys(&twice, |k: &str| k.to_string()).is_ok());
        assert!(parse_param("novalues").is_err());
        assert!(parse_param("k=1,,2").is_err());
        let v = parse_param("a.b=[0,0,-1],[0, 0, -2]").unwrap();
        assert_eq!(
            v.values,
            vec!["[0,0,-1]".to_string(), "[0, 0, -2]".to_string()]
        );
    }
}
