//! Microstructure snapshots (paper Figs. 17, 18): statistics of a hand-built state, the
//! at-strain trigger on a small scenario, and the files it writes (VTK read back exactly).
//! The pure fabric and layer functions are tested in `src/analysis`.

use std::path::{Path, PathBuf};

use bevy_ecs::prelude::*;
use glam::DVec3;

use csbdem::analysis::fabric::{ROSE_SECTORS, rose_cell};
use csbdem::components::*;
use csbdem::runner::{RunOptions, run, run_protocol};
use csbdem::scenario::{self, LoadedScenario, build};
use csbdem::systems::microstructure::{Gathered, LayerGeometry, Snapshots, statistics, vtk_frame};
use csbdem::systems::output::{microstructure, vtk};

/// A fresh folder for one test's files.
fn scratch(name: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("microstructure-{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn state(flag_bits: u8) -> ContactState {
    ContactState {
        flags: flag_bits,
        ..Default::default()
    }
}

/// Four balls on the z axis' four sides at different heights, pushed out radially by
/// 0, 0.01, 0.02, 0.03; three yielded contacts at known reference heights.
fn hand_built() -> Gathered {
    let reference = vec![
        DVec3::new(1.0, 0.0, 0.1),
        DVec3::new(-1.0, 0.0, 0.3),
        DVec3::new(0.0, 1.0, 0.6),
        DVec3::new(0.0, -1.0, 0.9),
    ];
    let position: Vec<DVec3> = reference
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let radial = DVec3::new(r.x, r.y, 0.0).normalize();
            *r + radial * (0.01 * i as f64) + DVec3::new(0.0, 0.0, -0.05)
        })
        .collect();
    Gathered {
        position,
        reference,
        radius: vec![0.5, 0.5, 0.5, 1.5],
        velocity: vec![DVec3::ZERO; 4],
        id: vec![10, 11, 12, 13],
        contacts: vec![
            // bonded and yielded: reference point z = 0.1 + 0.5 * 0.2 = 0.2 (layer 0)
            (0, 1, state(flags::BONDED | flags::YIELDED), 2.0),
            // yielded, gapped: z = 0.3 + 0.5 * 0.3 = 0.45 (layer 1)
            (1, 2, state(flags::YIELDED), 0.5),
            // bonded only: in the fabric, not yielded
            (2, 3, state(flags::BONDED), -1.0),
            // yielded, unequal radii, touching (1.64 apart, radii sum 2):
            // z = 0.1 + 0.25 * 0.8 = 0.3 (layer 1)
            (0, 3, state(flags::YIELDED), 0.25),
        ],
    }
}

#[test]
fn snapshot_of_a_hand_built_state() {
    let g = hand_built();
    let geometry = LayerGeometry {
        z_lo: 0.0,
        z_hi: 1.0,
        layers: 4,
    };
    let s = statistics(&g, geometry);
    // fabric: the two bonded contacts and the touching one (1-2 is gapped and unbonded)
    assert_eq!(s.contacts, 3);
    assert_eq!(s.six_bins.iter().sum::<u64>(), 3);
    assert_eq!(s.rose.iter().sum::<u64>(), 6, "the rose counts n and -n");
    assert!(s.tensor.is_some());
    // yielded contacts per material layer
    assert_eq!(s.yielded, 3);
    assert_eq!(s.yielded_per_layer, vec![1, 2, 0, 0]);
    assert_eq!(s.yielded_six_bins.iter().sum::<u64>(), 3);
    // bulge about the mean reference axis (0, 0): layer i holds ball i, pushed out 0.01 i
    assert_eq!(s.axis_xy, [0.0, 0.0]);
    for (i, m) in s.bulge.iter().enumerate() {
        assert_eq!(m.count, 1, "layer {i}");
        let d = m.mean_radial_displacement.unwrap();
        assert!((d - 0.01 * i as f64).abs() < 1e-12, "layer {i}: {d}");
    }
    // VTK fields
    let f = vtk_frame(&g);
    assert_eq!(f.yielded_contacts, vec![2, 2, 1, 1]);
    assert_eq!(f.lines, vec![[0, 1], [1, 2], [2, 3], [0, 3]]);
    assert_eq!(f.bonded, vec![1, 0, 1, 0]);
    assert_eq!(f.yielded, vec![1, 1, 0, 1]);
    assert_eq!(f.normal_force, vec![2.0, 0.5, -1.0, 0.25]);
    assert_eq!(f.ball_id, vec![10, 11, 12, 13]);
    let d0 = f.displacement[1];
    assert!((d0[0] + 0.01).abs() < 1e-15 && (d0[2] + 0.05).abs() < 1e-15);
}

/// Two slightly overlapping pairs, one vertical and one horizontal, between two platens;
/// the top platen moves down to 0.2% strain with snapshots at 0.1% and 0.2%.
const SCENE: &str = r#"
version = 1
name = "micro_test"
[bodies]
density = 1000.0
balls = [
  { position = [0.0, 0.0, 1.0e-3], radius = 1.0e-3 },
  { position = [0.0, 0.0, 2.99e-3], radius = 1.0e-3 },
  { position = [5.0e-3, 0.0, 1.0e-3], radius = 1.0e-3 },
  { position = [6.99e-3, 0.0, 1.0e-3], radius = 1.0e-3 },
]
walls = [
  { name = "z-", point = [0.0, 0.0, 0.0], normal = [0.0, 0.0, 1.0] },
  { name = "z+", point = [0.0, 0.0, 4.0e-3], normal = [0.0, 0.0, -1.0] },
]
[contact.ball_ball]
model = "linear"
kn = 1.0e4
[contact.ball_wall]
model = "linear"
kn = 1.0e4
[motion]
local_damping = 0.7

[[stage]]
name = "settle"
until = { steps = 1 }

[[stage]]
name = "load"
specimen = { top = "z+", bottom = "z-", area = 1.0e-5 }
wall_velocity = [{ wall = "z+", velocity = [0.0, 0.0, -0.01] }]
snapshots = { strains = [0.001, 0.002], layers = 4 }
until = { strain = 0.002 }
"#;

fn scene() -> scenario::Scenario {
    scenario::parse(SCENE, "micro_test.toml", &[]).unwrap()
}

#[test]
fn snapshots_fire_at_the_strains_and_vtk_reads_back_exactly() {
    let dir = scratch("protocol");
    let s = scene();
    let mut sim = build::simulation(&s);
    let (stages, failure) = run_protocol(&mut sim, &s, "micro_test.toml", true, |sim, _| {
        microstructure::write(&mut sim.world, &dir)
            .map(|_| ())
            .map_err(csbdem::runner::RunError::Io)
    });
    assert!(failure.is_none(), "{failure:?}");
    assert_eq!(stages.len(), 2);

    let snaps = sim.world.resource::<Snapshots>().clone();
    assert_eq!(snaps.taken.len(), 3, "start, 0.001, 0.002");
    let start = &snaps.taken[0];
    assert_eq!(start.target, None);
    assert_eq!(start.strain, 0.0);
    // the vertical pair in bin 1, the horizontal one in bin 6
    assert_eq!(start.contacts, 2);
    assert_eq!(start.six_bins, [1, 0, 0, 0, 0, 1]);
    let up = rose_cell([0.0, 0.0, 1.0]);
    let down = rose_cell([0.0, 0.0, -1.0]);
    let east = rose_cell([1.0, 0.0, 0.0]);
    let west = rose_cell([-1.0, 0.0, 0.0]);
    assert_eq!(
        (up, down, east, west),
        (15 * ROSE_SECTORS, 0, 8 * ROSE_SECTORS, 8 * ROSE_SECTORS + 8)
    );
    for c in [up, down, east, west] {
        assert_eq!(start.rose[c], 1, "cell {c}");
    }
    for (snap, target) in snaps.taken[1..].iter().zip([0.001, 0.002]) {
        assert_eq!(snap.target, Some(target));
        assert!(
            snap.strain >= target * (1.0 - 1e-9),
            "{} < {target}",
            snap.strain
        );
        assert!(snap.strain < target * 1.5, "taken late: {}", snap.strain);
        assert!(snap.step > start.step);
    }
    assert_eq!(snaps.frames.len(), 3);
    assert!(snaps.pending_frames.is_empty(), "all frames written");

    // the last frame was taken on the step that ended the run: it is the final state
    let mut q = sim
        .world
        .query_filtered::<(&Position, &ReferencePosition, &Radius, &Velocity, &BallId), With<Ball>>(
        );
    let balls: Vec<_> = q
        .iter(&sim.world)
        .map(|(p, r, rad, v, id)| (*p, *r, *rad, *v, *id))
        .collect();
    let read = vtk::read_vtu(&dir.join("vtk/balls_0002.vtu")).unwrap();
    assert_eq!(read.points.len(), 4);
    let array = |name: &str| {
        read.point_arrays
            .iter()
            .find(|(n, _, _)| n == name)
            .unwrap_or_else(|| panic!("no array {name}"))
            .2
            .clone()
    };
    let (radius, velocity, displacement, id) = (
        array("radius"),
        array("velocity"),
        array("displacement"),
        array("id"),
    );
    for (i, (p, r, rad, v, bid)) in balls.iter().enumerate() {
        assert_eq!(read.points[i], p.0.to_array(), "ball {i} position");
        assert_eq!(radius[i], rad.0);
        assert_eq!(&velocity[3 * i..3 * i + 3], &v.0.to_array());
        assert_eq!(&displacement[3 * i..3 * i + 3], &(p.0 - r.0).to_array());
        assert_eq!(id[i], bid.0 as f64);
    }
    assert_eq!(array("yielded_contacts"), vec![0.0; 4]);

    // contacts of the start frame: the two pairs as lines, bonded/yielded flags 0
    let c = vtk::read_vtu(&dir.join("vtk/contacts_0000.vtu")).unwrap();
    assert_eq!(c.types, vec![vtk::VTK_LINE; 2]);
    assert_eq!(c.connectivity, vec![0, 1, 2, 3]);
    let cell = |name: &str| {
        c.cell_arrays
            .iter()
            .find(|(n, _, _)| n == name)
            .unwrap_or_else(|| panic!("no cell array {name}"))
            .2
            .clone()
    };
    assert_eq!(cell("bonded"), vec![0.0, 0.0]);
    assert_eq!(cell("yielded"), vec![0.0, 0.0]);
    for o in cell("overlap") {
        assert!(o > 0.0 && o < 2e-5, "overlap {o}");
    }
    assert_eq!(cell("normal_force").len(), 2);

    // both series list the three frames in time order
    for series in ["balls", "contacts"] {
        let entries = vtk::read_pvd(&dir.join(format!("vtk/{series}.pvd"))).unwrap();
        let files: Vec<&str> = entries.iter().map(|e| e.file.as_str()).collect();
        assert_eq!(
            files,
            (0..3)
                .map(|i| format!("{series}_{i:04}.vtu"))
                .collect::<Vec<_>>()
        );
        assert!(entries.windows(2).all(|w| w[0].time < w[1].time));
        assert_eq!(entries[2].time, snaps.taken[2].time);
    }
}

/// Runs the test scene into `dir`, one thread, quiet; returns the summary.
fn run_scene(dir: &Path, timing: bool) -> serde_json::Value {
    let loaded = LoadedScenario {
        scenario: scene(),
        path: PathBuf::from("micro_test.toml"),
    };
    let options = RunOptions {
        out_dir: dir.to_path_buf(),
        threads: Some(1),
        quiet: true,
        timing,
    };
    run(&loaded, &options).unwrap()
}

#[test]
fn a_run_writes_the_tables_charts_and_summary() {
    let dir = scratch("run");
    let summary = run_scene(&dir, false);
    assert!(summary.get("step_seconds").is_none(), "timing is opt-in");
    assert!(summary.get("kernel_run_seconds").is_none());
    assert!(summary.get("kernel_run_wait_seconds").is_none());
    for f in [
        "fabric.csv",
        "rose.csv",
        "yield_layers.csv",
        "bulge.csv",
        "fabric.png",
        "rose_before.png",
        "rose_after.png",
        "yield_layers.png",
        "bulge.png",
        "vtk/balls.pvd",
        "vtk/contacts.pvd",
    ] {
        assert!(dir.join(f).is_file(), "{f} missing");
        assert!(
            summary["files"].as_array().unwrap().iter().any(|v| v == f),
            "{f} not in the summary's file list"
        );
    }
    let fabric = std::fs::read_to_string(dir.join("fabric.csv")).unwrap();
    let lines: Vec<&str> = fabric.lines().collect();
    assert_eq!(
        lines[0],
        "bin,cos_lo,cos_hi,phi_lo_deg,phi_hi_deg,count_start,count_e0.001,count_e0.002,\
         yielded_start,yielded_e0.001,yielded_e0.002"
    );
    assert_eq!(lines.len(), 7);
    assert!(lines[1].starts_with("1,0.8333333333333334,1.0,0.0,33.5573"));
    assert!(lines[1].contains(",1,"), "{}", lines[1]);
    let rose = std::fs::read_to_string(dir.join("rose.csv")).unwrap();
    assert_eq!(rose.lines().count(), 257);
    let layers = std::fs::read_to_string(dir.join("yield_layers.csv")).unwrap();
    assert_eq!(layers.lines().count(), 5);
    assert!(layers.lines().nth(1).unwrap().starts_with("0,0.0,0.001,"));

    let t = &summary["fabric"]["tensor_before"];
    // one vertical and one horizontal normal: diag(1/2, 0, 1/2)
    assert_eq!(t[0][0].as_f64(), Some(0.5));
    assert_eq!(t[2][2].as_f64(), Some(0.5));
    assert_eq!(t[1][1].as_f64(), Some(0.0));
    assert!(summary["fabric"]["deviatoric_after"].is_array());
    assert!(summary["fabric"]["anisotropy_after"].is_f64());
    assert_eq!(
        summary["microstructure"]["snapshots"]
            .as_array()
            .unwrap()
            .len(),
        3
    );
}

#[test]
fn a_timed_run_writes_the_seconds_of_each_step_set() {
    let dir = scratch("timed");
    let summary = run_scene(&dir, true);
    let sets = summary["step_seconds"].as_object().unwrap();
    let keys: Vec<&str> = sets.keys().map(|k| k.as_str()).collect();
    for key in [
        "reset_forces",
        "broad_phase",
        "contact_forces",
        "integrate",
        "output",
    ] {
        assert!(keys.contains(&key), "{key} missing from {keys:?}");
    }
    assert_eq!(sets.len(), csbdem::StepSystems::ORDER.len());
    let total: f64 = sets.values().map(|v| v.as_f64().unwrap()).sum();
    assert!(total > 0.0 && total <= summary["wall_seconds"].as_f64().unwrap());
    assert!(sets["contact_forces"].as_f64().unwrap() > 0.0);
    assert_eq!(summary["timed_steps"], summary["steps"]);
    // one thread: the kernel's pass is one run of balls
    let runs = summary["kernel_run_seconds"].as_array().unwrap();
    assert_eq!(runs.len(), 1, "{runs:?}");
    assert!(runs[0].as_f64().unwrap() > 0.0);
    // alone in its step, the run waits for none
    assert_eq!(summary["kernel_run_wait_seconds"], serde_json::json!([0.0]));
    let written = std::fs::read_to_string(dir.join("summary.json")).unwrap();
    assert!(written.contains("\"step_seconds\""));
}

#[test]
fn snapshot_keys_are_checked() {
    for (set, key) in [
        (
            "stage.load.snapshots.strains=[0.002, 0.001]",
            "stage[1].snapshots.strains[1]",
        ),
        ("stage.load.snapshots.layers=0", "stage[1].snapshots.layers"),
        (
            "stage.load.snapshots.vtk_every=0",
            "stage[1].snapshots.vtk_every",
        ),
        (
            "stage.load.snapshots.strains=[1.5]",
            "stage[1].snapshots.strains[0]",
        ),
    ] {
        let e = scenario::parse(SCENE, "micro_test.toml", &[set.to_string()])
            .expect_err(set)
            .to_string();
        assert!(e.contains(key), "{set}: {e}");
    }
    let e = scenario::parse(
        SCENE,
        "micro_test.toml",
        &["stage.load.snapshots.every=3".to_string()],
    )
    .expect_err("unknown key")
    .to_string();
    assert!(e.contains("every"), "{e}");
}
