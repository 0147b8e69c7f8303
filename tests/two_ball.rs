//! The two-ball checks of the engine: the paper's CSB load-unload-reload path (Fig. 11) and
//! an elastic head-on collision, both run from their scenario files without the CLI.

use std::path::Path;

use csbdem::components::Velocity;
use csbdem::runner::run_protocol;
use csbdem::scenario::{self, TableKind, build};
use csbdem::systems::output::recorders::{Recorders, Table};

fn run(file: &str, overrides: &[String]) -> (csbdem::Simulation, Table, Option<Table>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(file);
    let loaded = scenario::load(&path, overrides).expect("scenario loads");
    let mut sim = build::simulation(&loaded.scenario);
    let (_, failure) = run_protocol(&mut sim, &loaded.scenario, file, true, |_, _| Ok(()));
    assert!(failure.is_none(), "{failure:?}");
    let rec = sim.world.resource::<Recorders>();
    let forces = rec.tables[&TableKind::ContactForce].clone();
    let energy = rec.tables.get(&TableKind::Energy).cloned();
    (sim, forces, energy)
}

/// The spec's exact curve (Section 4, required check), by phase.
fn spec_force(overlap: f64, phase: usize) -> f64 {
    match phase {
        0 if overlap < 0.1 => 20.0 * overlap,
        0 => 0.6,
        1 => (20.0 * (overlap - 0.17)).max(0.0),
        _ => (20.0 * (overlap - 0.17)).clamp(0.0, 0.6),
    }
}

#[test]
fn csb_two_ball_path_is_the_spec_curve_to_round_off() {
    let (mut sim, t, _) = run("two_ball_csb.toml", &[]);
    let overlap = t.column("overlap").unwrap();
    let force = t.column("normal_force").unwrap();
    assert!(
        overlap.len() > 600,
        "every step recorded: {}",
        overlap.len()
    );
    // phases from the direction of motion: loading until the first maximum, unloading to 0
    let peak = overlap
        .iter()
        .enumerate()
        .take_while(|(i, _)| *i == 0 || overlap[*i] >= overlap[*i - 1])
        .count();
    let mut phase = 0;
    let mut checked = [0usize; 3];
    for i in 0..overlap.len() {
        if phase == 0 && i >= peak {
            phase = 1;
        }
        if phase == 1 && i > 0 && overlap[i] > overlap[i - 1] {
            phase = 2;
        }
        let e = spec_force(overlap[i], phase);
        // relative to the force, with the peak force 2.0 as the scale where it is zero
        let tol = 1e-9 * e.abs().max(2.0);
        assert!(
            (force[i] - e).abs() <= tol,
            "row {i} phase {phase}: overlap {} force {} expected {e}",
            overlap[i],
            force[i]
        );
        checked[phase] += 1;
    }
    assert!(
        checked.iter().all(|c| *c >= 190),
        "all three phases seen: {checked:?}"
    );
    // the last force row is at 0.299; the run ends with the balls at overlap 0.3
    let last = csbdem::runner::max_ball_overlap(&mut sim.world);
    assert!((last - 0.3).abs() < 1e-9, "reloaded to 0.3: {last}");
    // the force reached 2.0 just before the drop and 0.6 after it
    let before_drop = force.iter().cloned().fold(f64::MIN, f64::max);
    assert!(before_drop > 1.97 && before_drop <= 2.0);
}

fn collision_figures(dt: f64) -> (f64, f64, f64) {
    let steps = (400.0 * 5.0e-7 / dt).round() as u64;
    let (mut sim, t, energy) = run(
        "two_ball_elastic.toml",
        &[
            format!("motion.time_step={dt:e}"),
            format!("stage.collide.until.steps={steps}"),
        ],
    );
    let time = t.column("time").unwrap();
    let overlap = t.column("overlap").unwrap();
    // contact duration from linear interpolation of the zero crossings of the overlap
    let cross = |i: usize| {
        time[i] + (time[i + 1] - time[i]) * (0.0 - overlap[i]) / (overlap[i + 1] - overlap[i])
    };
    let start = (0..overlap.len() - 1)
        .find(|&i| overlap[i] <= 0.0 && overlap[i + 1] > 0.0)
        .unwrap();
    let end = (start..overlap.len() - 1)
        .find(|&i| overlap[i] > 0.0 && overlap[i + 1] <= 0.0)
        .unwrap();
    let duration = cross(end) - cross(start);
    let mut q = sim.world.query::<&Velocity>();
    let v: Vec<f64> = q.iter(&sim.world).map(|v| v.0.x).collect();
    let restitution = (v[1] - v[0]) / (0.1 - (-0.1));
    let e = energy.unwrap();
    let total = e.column("total_energy").unwrap();
    let energy_error = ((total[total.len() - 1] - total[0]) / total[0]).abs();
    (duration, restitution, energy_error)
}

#[test]
fn elastic_collision_duration_restitution_and_energy_order() {
    let m = 2500.0 * 4.0 / 3.0 * std::f64::consts::PI * 1e-9;
    let expected = std::f64::consts::PI * (0.5 * m / 1.0e4_f64).sqrt();
    let (duration, restitution, e1) = collision_figures(5.0e-7);
    assert!(
        ((duration - expected) / expected).abs() < 0.005,
        "duration {duration} vs pi sqrt(m_eff/kn) = {expected}"
    );
    assert!(
        (restitution - 1.0).abs() < 1e-3,
        "restitution {restitution}"
    );
    let (_, _, e2) = collision_figures(2.5e-7);
    // leapfrog is second order: the energy error of the whole collision falls ~4x per halving
    assert!(e1 > 0.0 && e2 > 0.0);
    eprintln!(
        "collision: duration {duration:.6e} s (expected {expected:.6e}), restitution {restitution:.6}, energy error {e1:.3e} at dt, {e2:.3e} at dt/2, ratio {:.2}",
        e1 / e2
    );
    assert!(
        e1 / e2 >= 2.0,
        "energy error {e1} at dt, {e2} at dt/2: ratio {}",
        e1 / e2
    );
}
