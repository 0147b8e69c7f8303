//! Same physics as the peers: the LAMMPS peer scene (`csbdem bench --scene peer`) gives the
//! top-wall force history of LAMMPS 29Sep2021 (`assets/peers/debian_stress_strain.txt`, the
//! three-code consensus) within 1% at every sample. The run is cut to 1200 steps to keep
//! the suite fast; the full 3200-step comparison is in `docs/performance.md`.

use std::path::Path;

use csbdem::bench;

const STEPS: u64 = 1200;

#[test]
fn peer_history_matches_lammps_2021_within_one_percent() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let peer = bench::read_lammps_history(&root.join("assets/peers/debian_stress_strain.txt"))
        .expect("the LAMMPS history");
    let mut sim = bench::peer_scene(root).expect("the peer scene");
    let run = bench::run_peer(&mut sim, 200, STEPS - 200).expect("the run");
    assert_eq!(run.history.len() as u64, STEPS / 100 + 1);
    let mut compared = 0;
    for ours in &run.history {
        // step 0 is LAMMPS's run setup, where its moving region reports zero velocity
        if ours.step == 0 {
            continue;
        }
        let theirs = peer
            .iter()
            .find(|p| p.step == ours.step)
            .expect("LAMMPS samples every 100 steps");
        assert!(
            (ours.ztop - theirs.ztop).abs() < 1e-11,
            "{ours:?} {theirs:?}"
        );
        let rel = (ours.fz_on_wall / theirs.fz_on_wall - 1.0).abs();
        assert!(
            rel < 0.01,
            "step {}: ours {:.6} N, LAMMPS {:.6} N ({:.3}%)",
            ours.step,
            ours.fz_on_wall,
            theirs.fz_on_wall,
            100.0 * rel
        );
        compared += 1;
    }
    assert_eq!(compared, STEPS / 100);
}

/// Runs `f` in a pool of `threads` threads, as `csbdem bench --threads` does.
fn in_pool<T: Send>(threads: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("a pool")
        .install(f)
}

#[test]
fn peer_scene_is_the_same_on_one_and_two_threads() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let run = |threads: usize| {
        in_pool(threads, || {
            let mut sim = bench::peer_scene(root).expect("the peer scene");
            bench::run_peer(&mut sim, 5, 20).expect("the run")
        })
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a.checksum, b.checksum);
    assert_eq!(a.history, b.history);
}

/// The skin is a speed knob only: with half or a third of LAMMPS's skin the list is shorter
/// and rebuilt more often, and the run keeps its bits (a separated contact carries nothing,
/// so a listed gap adds exact zeros).
#[test]
fn peer_scene_keeps_its_bits_at_any_skin() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let run = |skin: f64| {
        let mut sim = bench::peer_scene_with_skin(root, skin).expect("the peer scene");
        let run = bench::run_peer(&mut sim, 5, 400).expect("the run");
        (run, sim.contact_count())
    };
    let (wide, wide_pairs) = run(bench::PEER_SKIN);
    for skin in [bench::PEER_SKIN / 2.0, bench::PEER_SKIN / 3.0] {
        let (narrow, pairs) = run(skin);
        assert!(
            narrow.rebuilds > wide.rebuilds,
            "{} rebuilds",
            narrow.rebuilds
        );
        assert!(
            pairs < wide_pairs,
            "{pairs} listed pairs against {wide_pairs}"
        );
        assert_eq!(narrow.checksum, wide.checksum, "skin {skin}");
        assert_eq!(narrow.history, wide.history);
    }
    for bad in [0.0, -1e-5, f64::NAN, 1.0] {
        let err = bench::peer_scene_with_skin(root, bad)
            .err()
            .expect("refused");
        assert!(
            err.contains("--skin") && err.contains("allowed range"),
            "{err}"
        );
    }
}

/// `--copies`: each block of the repeated packing is the original moved by whole box edges,
/// blocks in x, then y, then z; one copy is the scene itself, and a count out of range is
/// refused with the range.
#[test]
fn repeated_packing_moves_each_copy_by_whole_box_edges() {
    use glam::DVec3;
    let balls = [
        (DVec3::new(1e-3, 2e-3, 3e-3), 1e-4),
        (DVec3::new(9e-3, 5e-3, 1e-3), 2e-4),
    ];
    assert_eq!(bench::peer_packing_copies(&balls, 1), balls.to_vec());
    let copies = bench::peer_packing_copies(&balls, 2);
    assert_eq!(copies.len(), 16);
    for (block, pair) in copies.chunks(2).enumerate() {
        let shift = DVec3::new(
            (block % 2) as f64,
            (block / 2 % 2) as f64,
            (block / 4) as f64,
        ) * bench::PEER_EDGE;
        for (copy, original) in pair.iter().zip(&balls) {
            assert_eq!(copy.0, original.0 + shift, "block {block}");
            assert_eq!(copy.1, original.1);
        }
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    // one copy is the peer scene's packing, in its order, to the bit
    let packing = root.join(bench::PEER_PACKING);
    let shipped = csbdem::sample::read_xyzr(&packing).expect("the packing");
    assert_eq!(
        bench::spatial_order(bench::peer_packing_copies(&shipped, 1)),
        bench::packing_in_spatial_order(&packing).expect("the packing")
    );
    let mut sim = bench::peer_scene_copies(root, bench::PEER_SKIN, 2).expect("two copies");
    assert_eq!(sim.ball_count(), 8 * 33_000);
    for (name, point) in [
        ("x+", DVec3::new(0.02, 0.0, 0.0)),
        ("y+", DVec3::new(0.0, 0.02, 0.0)),
        ("z+", DVec3::new(0.0, 0.0, 0.02)),
        ("x-", DVec3::ZERO),
    ] {
        let wall = sim.wall_by_name(name).expect("a box wall");
        let plane = sim.world.get::<csbdem::components::WallPlane>(wall);
        assert_eq!(plane.map(|p| p.point), Some(point), "{name}");
    }
    for bad in [0, 4] {
        let err = bench::peer_scene_copies(root, bench::PEER_SKIN, bad)
            .err()
            .expect("refused");
        assert!(err.contains("--copies") && err.contains("1 to 3"), "{err}");
    }
}

/// The bench's per-system breakdown (`csbdem bench --scene peer` prints it after each run)
/// names the hot systems in order, gives each a finite positive figure per listed pair, and
/// its core figure is the sum of force, accumulation and integration.
#[test]
fn system_breakdown_reports_every_hot_system() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut sim = bench::peer_scene(root).expect("the peer scene");
    bench::run_peer(&mut sim, 5, 20).expect("the run");
    let (pairs, systems, core) = bench::system_breakdown(&mut sim);
    assert!(pairs > 100_000, "{pairs} listed pairs");
    let names: Vec<&str> = systems.iter().map(|s| s.0).collect();
    assert_eq!(
        names,
        ["force", "accumulate", "integrate", "displacement_check"]
    );
    for (name, ns) in &systems {
        assert!(ns.is_finite() && *ns > 0.0, "{name}: {ns}");
    }
    let sum: f64 = systems[..3].iter().map(|s| s.1).sum();
    assert!((core - sum).abs() <= 1e-12 * core, "{core} against {sum}");
}

/// The kernel timed on a window of the table computes the window's rows and leaves the
/// others as they were; a window as large as the table is not timed.
#[test]
fn force_windows_run_the_kernel_on_the_middle_rows_only() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut sim = bench::peer_scene(root).expect("the peer scene");
    bench::run_peer(&mut sim, 5, 20).expect("the run");
    let forces = |sim: &mut csbdem::Simulation| -> Vec<csbdem::components::ContactForce> {
        let mut q = sim.world.query::<&csbdem::components::ContactForce>();
        q.iter(&sim.world).copied().collect()
    };
    let before = forces(&mut sim);
    let pairs = before.len();
    assert!(pairs > bench::FORCE_WINDOWS[0] && pairs < bench::FORCE_WINDOWS[1]);
    let windows = bench::force_on_windows(&mut sim, 5);
    assert_eq!(windows.len(), 1, "only the window smaller than the table");
    let (rows, ns) = windows[0];
    assert_eq!(rows, bench::FORCE_WINDOWS[0]);
    assert!(ns.is_finite() && ns > 0.0, "{ns}");
    let after = forces(&mut sim);
    let start = (pairs - rows) / 2;
    let changed = |r: std::ops::Range<usize>| r.filter(|&i| before[i] != after[i]).count();
    assert_eq!(changed(0..start), 0, "rows before the window");
    assert_eq!(changed(start + rows..pairs), 0, "rows after the window");
    // the shear history moves on at every run, so touching contacts change their force
    assert!(
        changed(start..start + rows) > rows / 4,
        "rows of the window"
    );
}

/// Accumulation reads a ball's own contacts as one run of the table when the table is in
/// `(a, b)` order (it is, after every rebuild); the ball forces and torques are the same
/// bits as walking the ball's contact list entry by entry, which it falls back to otherwise.
/// In a step the kernel makes that pass over each run (at 1 and 2 threads): accumulation run
/// alone after the step gives the step's sums again (the contact columns, moments too, are
/// current).
#[test]
fn accumulation_over_own_rows_gives_the_bits_of_the_list_walk() {
    use bevy_ecs::prelude::*;
    use csbdem::components::{Ball, Force, Torque};
    use csbdem::systems::accumulate::{accumulate_forces, reset_forces};
    use csbdem::systems::broadphase::ContactAdjacency;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    for threads in [1, 2] {
        in_pool(threads, || {
            let mut sim = bench::peer_scene(root).expect("the peer scene");
            bench::run_peer(&mut sim, 5, 20).expect("the run");
            let sums = |sim: &mut csbdem::Simulation| -> Vec<[u64; 6]> {
                let mut q = sim.world.query_filtered::<(&Force, &Torque), With<Ball>>();
                q.iter(&sim.world)
                    .map(|(f, t)| [f.0.x, f.0.y, f.0.z, t.0.x, t.0.y, t.0.z].map(f64::to_bits))
                    .collect()
            };
            let mut accumulate = Schedule::default();
            accumulate.add_systems((reset_forces, accumulate_forces).chain());
            let mut forces = |sim: &mut csbdem::Simulation| -> Vec<[u64; 6]> {
                accumulate.run(&mut sim.world);
                sums(sim)
            };
            assert!(
                !sim.world
                    .resource::<ContactAdjacency>()
                    .own_first
                    .is_empty(),
                "the rebuilt table is in (a, b) order"
            );
            let in_step = sums(&mut sim);
            let own_rows = forces(&mut sim);
            sim.world
                .resource_mut::<ContactAdjacency>()
                .own_first
                .clear();
            let list_walk = forces(&mut sim);
            assert_eq!(own_rows.len(), 33_000);
            assert!(
                own_rows.iter().any(|f| f[..3] != [0; 3]),
                "{threads} threads: forces are not all zero"
            );
            assert!(
                own_rows.iter().any(|f| f[3..] != [0; 3]),
                "{threads} threads: torques are not all zero"
            );
            assert!(own_rows == in_step, "{threads} threads: the step's sums");
            assert!(
                own_rows == list_walk,
                "{threads} threads: the two walks differ"
            );
        });
    }
}
