//! `csbdem study speed-error` on a small sample (issue: speed against error, item 1).
//!
//! About 900 balls (uniaxial_small.toml at pack scale 5.0, loaded to strain 0.1), a few
//! knob values: the study must compare every run with its reference, put the reference on
//! its front, order the platen speeds by error and write its table and chart.

use std::path::{Path, PathBuf};

use csbdem::speed_error::{self, Axis, StudySettings};

fn scenario() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/uniaxial_small.toml")
}

#[test]
fn study_compares_every_run_with_its_reference() {
    let settings = StudySettings {
        study_scale: 5.0,
        platen_speeds: vec![0.5, 1.0, 4.0],
        safeties: vec![0.5, 0.8],
        local_dampings: vec![0.7],
        density_scalings: vec![1.0, 16.0],
        scales: vec![5.0, 6.0],
        check_reference: true,
        jobs: 2,
        overrides: vec!["stage.load.until.strain=0.1".to_string()],
        quiet: true,
    };
    let study = speed_error::run(&scenario(), &settings).expect("study runs");
    eprintln!("{}", speed_error::report(&study));
    let runs = &study.runs;
    let find = |axis: Axis, f: &dyn Fn(&speed_error::Knobs) -> bool| {
        runs.iter()
            .position(|r| r.axis == axis && f(&r.knobs))
            .unwrap_or_else(|| panic!("no {} run", axis.name()))
    };
    assert!(runs.iter().all(|r| r.failure.is_none()));

    // reference: slowest platen, smallest safety; exact against itself and on the front
    let r0 = &runs[0];
    assert_eq!(r0.axis, Axis::Reference);
    assert_eq!((r0.knobs.platen_speed, r0.knobs.safety), (0.5, 0.5));
    assert_eq!(r0.errors, Some([0.0, 0.0, 0.0]));
    assert!(r0.pareto);
    // its checks: the repeat's error is the noise figure; half the speed is close to it
    let repeat = find(Axis::Repeat, &|_| true);
    assert_eq!(study.noise, runs[repeat].error());
    assert!(study.noise.unwrap() > 0.0);
    let half = find(Axis::HalfSpeed, &|k| k.platen_speed == 0.25);
    assert!(runs[half].steps > r0.steps);
    assert!(
        runs[half].error().unwrap()
            < runs[find(Axis::PlatenSpeed, &|k| k.platen_speed == 4.0)]
                .error()
                .unwrap()
    );
    // the default run takes fewer steps than the reference (safety 0.8 against 0.5)
    let d = find(Axis::Default, &|_| true);
    assert!(runs[d].steps < r0.steps);
    assert!(runs[d].error().unwrap() > 0.0);

    // a faster platen costs fewer steps and gives a larger error
    let v1 = find(Axis::PlatenSpeed, &|k| k.platen_speed == 1.0);
    let v4 = find(Axis::PlatenSpeed, &|k| k.platen_speed == 4.0);
    assert!(runs[v4].steps < runs[v1].steps);
    assert!(
        runs[v4].error().unwrap() > runs[v1].error().unwrap(),
        "error at 4 m/s {:?} not above 1 m/s {:?}",
        runs[v4].errors,
        runs[v1].errors
    );
    // density scaling by 16 takes a quarter of the steps of the run it scales
    let f16 = find(Axis::DensityScaling, &|k| k.density_scaling == 16.0);
    let ratio = runs[f16].steps as f64 / runs[d].steps as f64;
    assert!((0.2..0.35).contains(&ratio), "step ratio {ratio}");

    // resolution axis: scale 5 shares the default run; scale 6 packs its own, fewer balls,
    // and is compared with scale 5
    let s5 = find(Axis::Scale, &|k| k.scale == 5.0);
    let s6 = find(Axis::Scale, &|k| k.scale == 6.0);
    assert_eq!(runs[s5].elastic_modulus_pa, runs[d].elastic_modulus_pa);
    assert_eq!(runs[s5].reference, s5);
    assert_eq!(runs[s6].reference, s5);
    assert!(runs[s6].pack_seconds.is_some());
    assert!(runs[s6].balls < runs[s5].balls);
    assert!(runs[s6].error().unwrap() > 0.0);

    let out = std::env::temp_dir().join(format!("csbdem_speed_error_{}", std::process::id()));
    speed_error::write_outputs(&study, &out).expect("outputs written");
    let csv = std::fs::read_to_string(out.join("speed_error.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + runs.len());
    assert!(csv.starts_with("run,axis,label,platen_speed_m_per_s,safety,"));
    let png = std::fs::metadata(out.join("speed_error.png")).unwrap();
    assert!(png.len() > 10_000);
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn study_refuses_a_scenario_without_bonding_or_loading() {
    let minimal = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/good/minimal.toml");
    let e = speed_error::run(&minimal, &StudySettings::default()).unwrap_err();
    assert!(e.message.contains("minimal.toml"), "{e}");
    assert!(e.message.contains("pack"), "{e}");
    let bad = StudySettings {
        safeties: vec![1.5],
        ..StudySettings::default()
    };
    let e = speed_error::run(&scenario(), &bad).unwrap_err();
    assert!(e.message.contains("motion.safety"), "{e}");
    let with = |o: &str| StudySettings {
        overrides: vec![o.to_string()],
        ..StudySettings::default()
    };
    let e = speed_error::run(&scenario(), &with("motion.time_step=1e-8")).unwrap_err();
    assert!(e.message.contains("motion.time_step"), "{e}");
    let e = speed_error::run(&scenario(), &with("stage.load.until={ steps = 100 }")).unwrap_err();
    assert!(e.message.contains("until.strain"), "{e}");
}
