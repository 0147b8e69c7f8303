//! `csbdem calibrate` recovers known CSB parameters (issue: calibration, item 3).
//!
//! SLOW-ISH (about 1 minute on 2 shared cores, release build): the targets are made by a
//! known parameter set on a ~1,760-ball sample (uniaxial_small.toml at pack scale 4.0,
//! loaded to strain 0.12), then the calibration starts from the file's values and must
//! recover emod within 2% and eps_ysc within 3%.

use std::path::{Path, PathBuf};

use csbdem::calibrate::{self, FreeParam, Params, Problem, Settings, Targets};

fn scenario() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/uniaxial_small.toml")
}

fn small_sample() -> Vec<String> {
    vec![
        "stage.pack.pack.scale=4.0".to_string(),
        "stage.load.until.strain=0.12".to_string(),
    ]
}

#[test]
fn calibration_recovers_known_parameters() {
    let known = Params {
        emod: 0.95e8,
        eps: 0.6,
        rsc: 0.1,
    };
    let problem = Problem::new(&scenario(), &small_sample(), None).expect("scenario loads");
    assert_eq!(problem.bond_stage_name, "bond");
    assert_eq!(problem.eps_key, "eps_ysc");
    let sample = problem.pack().expect("sample packs");
    let m = problem.evaluate(&sample, &known).expect("known point runs");
    eprintln!(
        "targets from emod {:.3e}, eps_ysc {}: E {:.4e} Pa, yield {:.4e} Pa",
        known.emod, known.eps, m.elastic_modulus_pa, m.yield_strength_pa
    );
    let settings = Settings {
        free: vec![FreeParam::Emod, FreeParam::EpsYsc],
        targets: Targets {
            elastic_modulus_pa: Some(m.elastic_modulus_pa),
            yield_strength_pa: Some(m.yield_strength_pa),
            ..Targets::default()
        },
        budget: 12,
        tolerance: 0.005,
        scale_first: None,
        confirm: false,
        jobs: 2,
        overrides: small_sample(),
        start: None,
        verbose: true,
    };
    let c = calibrate::calibrate(&scenario(), &settings).expect("calibration runs");
    eprintln!("{}", calibrate::report(&c));
    let p = c.params();
    assert!(c.converged, "not converged: {}", calibrate::report(&c));
    assert!(c.evaluations.len() <= 12);
    assert!(
        ((p.emod - known.emod) / known.emod).abs() < 0.02,
        "emod {} vs {}",
        p.emod,
        known.emod
    );
    assert!(
        ((p.eps - known.eps) / known.eps).abs() < 0.03,
        "eps_ysc {} vs {}",
        p.eps,
        known.eps
    );
    // the outputs: every evaluation in the CSV, a calibrated scenario that loads
    let out = std::env::temp_dir().join(format!("csbdem_calibration_{}", std::process::id()));
    calibrate::write_outputs(&c, &out).expect("outputs written");
    let rows = std::fs::read_to_string(out.join("calibration.csv")).unwrap();
    assert_eq!(rows.lines().count(), 1 + c.evaluations.len());
    let loaded = csbdem::scenario::load(&out.join("calibrated.toml"), &[]).expect("loads");
    let bb = loaded.scenario.stages[1]
        .contact
        .as_ref()
        .and_then(|c| c.ball_ball.clone())
        .unwrap();
    assert_eq!(bb.emod, Some(p.emod));
    assert_eq!(bb.eps_ysc, Some(p.eps));
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn calibration_refuses_scenarios_without_csb_and_bad_requests() {
    let two_ball = Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/two_ball_elastic.toml");
    let e = Problem::new(&two_ball, &[], None).unwrap_err();
    assert!(e.message.contains("csb"), "{e}");
    let settings = Settings {
        free: vec![FreeParam::Emod, FreeParam::EpsYsc, FreeParam::Rsc],
        targets: Targets {
            elastic_modulus_pa: Some(83.2e6),
            yield_strength_pa: Some(5.72e6),
            ..Targets::default()
        },
        budget: 20,
        tolerance: 0.005,
        scale_first: None,
        confirm: false,
        jobs: 1,
        overrides: Vec::new(),
        start: None,
        verbose: false,
    };
    let e = calibrate::calibrate(&scenario(), &settings).unwrap_err();
    assert!(
        e.message.contains("targets") || e.message.contains("plateau"),
        "{e}"
    );
    assert!(e.bad_input, "found before any evaluation: bad input");
}
