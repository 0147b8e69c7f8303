//! Cyclic loading under servo stress control (spec Section 7; paper Figs. 19, 20): the servo
//! holds and follows stress targets on an elastic sample, the cycle detector measures a
//! synthetic signal, and a small CSB sample ratchets (its residual strain rises every cycle).

use std::path::Path;

use csbdem::analysis::cycles::{Sample, detect_cycles};
use csbdem::components::{WallName, WallVelocity};
use csbdem::runner::run_protocol;
use csbdem::scenario::{self, TableKind, build};
use csbdem::systems::output::cycles::CycleAnalysis;
use csbdem::systems::output::recorders::Recorders;
use csbdem::systems::servo::ServoControl;

/// A frictionless linear 3 x 3 grid of 4-ball columns (radius 1 mm, simple cubic, touching)
/// between two platens: an elastic sample whose stiffness does not change under load.
/// `stages` is appended after the specimen definition.
fn elastic_sample(stages: &str) -> String {
    let r = 1.0e-3;
    let mut balls = String::new();
    for i in 0..3 {
        for j in 0..3 {
            for k in 0..4 {
                let (x, y, z) = (
                    (2 * i + 1) as f64 * r,
                    (2 * j + 1) as f64 * r,
                    (2 * k + 1) as f64 * r,
                );
                balls.push_str(&format!(
                    "  {{ position = [{x:e}, {y:e}, {z:e}], radius = {r:e} }},\n"
                ));
            }
        }
    }
    format!(
        r#"version = 1
name = "elastic_servo"
[bodies]
density = 1000.0
balls = [
{balls}]
walls = [
  {{ name = "bottom", point = [0, 0, 0], normal = [0, 0, 1] }},
  {{ name = "top", point = [0, 0, 8.0e-3], normal = [0, 0, -1] }},
]
[contact.ball_ball]
model = "linear"
kn = 1.0e5
[contact.ball_wall]
model = "linear"
kn = 1.0e5
[motion]
local_damping = 0.7

[[stage]]
name = "specimen"
specimen = {{ top = "top", bottom = "bottom", area = 3.6e-5 }}
{stages}"#
    )
}

/// About 1 N per column: overlaps of 1% of the radius.
const TARGET: f64 = 2.5e5;

fn run_text(text: &str) -> csbdem::Simulation {
    let s = scenario::parse(text, "elastic_servo.toml", &[]).expect("scenario is valid");
    let mut sim = build::simulation(&s);
    let (_, failure) = run_protocol(&mut sim, &s, "elastic_servo.toml", true, |_, _| Ok(()));
    assert!(failure.is_none(), "{failure:?}");
    sim
}

fn column(sim: &csbdem::Simulation, name: &str) -> Vec<f64> {
    sim.world.resource::<Recorders>().tables[&TableKind::StressStrain]
        .column(name)
        .unwrap()
}

#[test]
fn servo_holds_a_constant_target_on_an_elastic_sample() {
    let mut sim = run_text(&elastic_sample(&format!(
        r#"
[[stage]]
name = "hold"
servo = {{ wall = "top", gain = 0.5, max_speed = 0.1, target = "constant", stress = {TARGET:e} }}
record = [{{ table = "stress_strain", every = 10 }}]
until = {{ steps = 6000 }}

[[stage]]
name = "after"
until = {{ steps = 10 }}
"#
    )));
    let stress = column(&sim, "stress_pa");
    let target = column(&sim, "target_stress_pa");
    assert!(target.iter().all(|t| *t == TARGET));
    // settled: the last third of the stage stays within 1% of the target
    let tail = &stress[stress.len() * 2 / 3..];
    let worst = tail
        .iter()
        .map(|s| (s - TARGET).abs() / TARGET)
        .fold(0.0, f64::max);
    eprintln!("constant target: worst relative error when settled {worst:.2e}");
    assert!(worst < 0.01, "worst relative error {worst}");
    let servo = sim.world.resource::<ServoControl>();
    assert!((servo.last_measured - TARGET).abs() < 0.01 * TARGET);
    // a stage without `servo` switches it off and halts the platen
    assert!(!servo.active);
    let mut q = sim.world.query::<(&WallName, &WallVelocity)>();
    let (_, v) = q
        .iter(&sim.world)
        .find(|(n, _)| n.0 == "top")
        .expect("top platen");
    assert_eq!(v.0.length(), 0.0);
}

#[test]
fn servo_follows_a_cosine_target_within_two_percent_of_its_amplitude() {
    let period = 0.05;
    let sim = run_text(&elastic_sample(&format!(
        r#"
[[stage]]
name = "approach"
servo = {{ wall = "top", gain = 0.5, max_speed = 0.1, target = "constant", stress = {TARGET:e} }}
until = {{ steps = 4000 }}

[[stage]]
name = "cycles"
servo = {{ wall = "top", gain = 0.5, max_speed = 0.1, target = "cosine", s_max = "current", s_min_ratio = 0.5, period = {period:e} }}
record = [{{ table = "stress_strain", every = 10 }}]
until = {{ cycles = 3 }}
"#
    )));
    let a = sim.world.resource::<CycleAnalysis>();
    eprintln!(
        "elastic cosine: tracking error max {:.4}, rms {:.4} of the amplitude",
        a.tracking_error_rel, a.tracking_rms_rel
    );
    assert_eq!(a.cycles.len(), 3);
    assert!((a.s_min / a.s_max - 0.5).abs() < 1e-12);
    assert!(
        (a.s_max - TARGET).abs() < 0.01 * TARGET,
        "s_max {}",
        a.s_max
    );
    assert!(
        a.tracking_error_rel < 0.02,
        "tracking error {} of the amplitude after the first cycle",
        a.tracking_error_rel
    );
    // elastic: nothing ratchets, loading and unloading moduli agree
    for c in &a.cycles[1..] {
        assert!(c.residual_strain_increment.abs() < 1e-4, "{c:?}");
        let (l, u) = (c.loading_modulus.unwrap(), c.unloading_modulus.unwrap());
        assert!((l - u).abs() < 0.02 * l, "{l} {u}");
    }
}

/// The servo drives the spec's axial stress, the mean of both platens' forces over the area,
/// which the stress-strain table records: while the target moves, the two platens' forces
/// differ (the far one feels a move only through the sample), and the servo's reading is the
/// table's stress of the same step, not the driven platen's own.
#[test]
fn servo_measures_the_axial_stress_of_both_platens() {
    let sim = run_text(&elastic_sample(&format!(
        r#"
[[stage]]
name = "approach"
servo = {{ wall = "top", gain = 0.5, max_speed = 0.1, target = "constant", stress = {TARGET:e} }}
until = {{ steps = 4000 }}

[[stage]]
name = "moving"
servo = {{ wall = "top", gain = 0.5, max_speed = 0.1, target = "cosine", s_max = "current", s_min_ratio = 0.5, period = 0.05 }}
record = [{{ table = "stress_strain", every = 1 }}]
until = {{ steps = 300 }}
"#
    )));
    let (top, bottom) = (column(&sim, "top_force"), column(&sim, "bottom_force"));
    let stress = column(&sim, "stress_pa");
    let last = stress.len() - 1;
    assert_ne!(
        top[last], bottom[last],
        "the platens' forces differ while the target moves"
    );
    let servo = sim.world.resource::<ServoControl>();
    assert_eq!(servo.last_measured, stress[last]);
}

#[test]
fn cycle_detector_measures_a_synthetic_ratcheting_signal() {
    // 6 cycles of period 1 s from t = 1 s, 400 samples each; strain = elastic + a plastic
    // step of 1e-3 / k in the first 5% of cycle k (at the stress maximum)
    let (smax, smin, e) = (8.0e6, 4.0e6, 1.0e8);
    let (mean, amp) = (0.5 * (smax + smin), 0.5 * (smax - smin));
    let plastic = |t: f64| -> f64 {
        let x = t - 1.0;
        let k = x.floor() as usize;
        let done: f64 = (1..=k).map(|j| 1e-3 / j as f64).sum();
        done + 1e-3 / (k + 1) as f64 * ((x - k as f64) / 0.05).min(1.0)
    };
    let samples: Vec<Sample> = (0..=2400)
        .map(|i| {
            let t = 1.0 + i as f64 / 400.0;
            let stress = mean + amp * (std::f64::consts::TAU * (t - 1.0)).cos();
            Sample {
                time: t,
                strain: 0.138 + (stress - smax) / e + plastic(t),
                stress,
            }
        })
        .collect();
    let cycles = detect_cycles(&samples, 1.0, 1.0);
    assert_eq!(cycles.len(), 6);
    for (n, c) in cycles.iter().enumerate() {
        let k = (n + 1) as f64;
        let expected: f64 =
            0.138 - amp * 2.0 / e + (1..=n + 1).map(|j| 1e-3 / j as f64).sum::<f64>();
        assert!((c.residual_strain - expected).abs() < 1e-9, "{c:?}");
        if n > 0 {
            assert!((c.residual_strain_increment - 1e-3 / k).abs() < 1e-9);
        }
        for m in [c.loading_modulus.unwrap(), c.unloading_modulus.unwrap()] {
            assert!((m - e).abs() < 1e-6 * e, "{m}");
        }
    }
}

#[test]
fn residual_strain_rises_every_cycle_on_a_small_csb_sample() {
    // cyclic_small.toml on coarse balls (scale 6: about 500 balls) and 3 cycles
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/cyclic_small.toml");
    let overrides: Vec<String> = ["stage.pack.pack.scale=6.0", "stage.cycles.until.cycles=3"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let loaded = scenario::load(&path, &overrides).expect("scenario loads");
    let mut sim = build::simulation(&loaded.scenario);
    let (_, failure) = run_protocol(&mut sim, &loaded.scenario, "cyclic_small", true, |_, _| {
        Ok(())
    });
    assert!(failure.is_none(), "{failure:?}");
    let a = sim.world.resource::<CycleAnalysis>();
    assert_eq!(a.cycles.len(), 3);
    let r: Vec<f64> = a.cycles.iter().map(|c| c.residual_strain).collect();
    eprintln!(
        "small CSB: residual strains {r:?}, tracking error {:.4}",
        a.tracking_error_rel
    );
    assert!(a.residual_strain_rises(), "residual strains {r:?}");
    // the ratchet slows down
    let inc: Vec<f64> = a
        .cycles
        .iter()
        .map(|c| c.residual_strain_increment)
        .collect();
    assert!(inc[2] < inc[1], "increments {inc:?}");
    // the servo is stable on the yielding sample: stress stays near the target band
    assert!(a.tracking_error_rel < 0.05, "{}", a.tracking_error_rel);
}
