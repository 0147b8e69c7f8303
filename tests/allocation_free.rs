//! A step without a neighbour-list rebuild allocates nothing: the hot loops work in the
//! tables and in buffers kept from earlier steps. Counted with a global allocator that counts
//! every allocation of this test binary.

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use csbdem::bench;

struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

// SAFETY: forwards to the system allocator; the counter has no effect on the memory.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The counter is process-wide: the tests of this file take turns.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn steps_between_rebuilds_allocate_nothing() {
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("a pool");
    pool.install(|| {
        let mut sim = bench::peer_scene(root).expect("the peer scene");
        sim.step_n(20).expect("warm-up");
        let rebuilds = |sim: &csbdem::simulation::Simulation| {
            sim.world
                .resource::<csbdem::systems::broadphase::NeighborList>()
                .rebuilds
        };
        let r0 = rebuilds(&sim);
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        sim.step_n(50).expect("the steps");
        let allocated = ALLOCATIONS.load(Ordering::Relaxed) - before;
        assert_eq!(rebuilds(&sim), r0, "a rebuild happened: pick other steps");
        println!("{allocated} allocations in 50 steps");
        assert_eq!(allocated, 0, "{allocated} allocations in 50 steps");
    });
}

/// The paper's CSB loading (scale 3.0, packing cut short): the hot systems of a step (reset,
/// displacement check, the CSB force kernel with shear and rotation, accumulation,
/// integration) allocate nothing either, and neither do whole loading steps that do not
/// measure or record (the specimen reading and the snapshot trigger run in every one).
#[test]
fn csb_loading_steps_allocate_nothing() {
    use bevy_ecs::schedule::{IntoScheduleConfigs, Schedule};
    use csbdem::runner::run_protocol;
    use csbdem::scenario::{self, build};
    use csbdem::systems::{accumulate, broadphase, contact, integrate};
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let overrides = [
        "stage.pack.pack.scale=3.0".to_string(),
        "stage.pack.pack.grow_steps=200".to_string(),
        "stage.pack.until={ steps = 400 }".to_string(),
        "stage.release.until={ steps = 50 }".to_string(),
        "stage.load.until={ steps = 10 }".to_string(),
    ];
    let loaded =
        scenario::load(&root.join("scenarios/uniaxial.toml"), &overrides).expect("the scenario");
    let s = &loaded.scenario;
    let mut sim = build::simulation(s);
    let (_, failure) = run_protocol(&mut sim, s, "uniaxial.toml", true, |_, _| Ok(()));
    assert!(failure.is_none(), "{failure:?}");
    let mut hot = Schedule::default();
    hot.add_systems(
        (
            accumulate::reset_forces,
            broadphase::check_displacements,
            contact::force::compute_contact_forces,
            accumulate::accumulate_forces,
            integrate::integrate_translation,
            integrate::integrate_rotation,
            integrate::move_walls,
        )
            .chain(),
    );
    // inside a pool, as `csbdem run` steps (jobs pushed from outside a pool go through
    // rayon's injector queue, which allocates a block every 63 jobs)
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .expect("a pool");
    let allocated = pool.install(|| {
        // the first runs initialise the systems' cached state and grow rayon's work queues
        for _ in 0..10 {
            hot.run(&mut sim.world);
        }
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        for _ in 0..40 {
            hot.run(&mut sim.world);
        }
        ALLOCATIONS.load(Ordering::Relaxed) - before
    });
    println!("{allocated} allocations in 40 runs of the hot systems");
    assert_eq!(
        allocated, 0,
        "{allocated} allocations in 40 runs of the hot systems"
    );
    // whole steps between a record (every 100 steps) and a measurement (every 50)
    let whole = pool.install(|| {
        let step = sim.world.resource::<csbdem::resources::SimClock>().step;
        sim.step_n(100 - step % 100 + 1)
            .expect("to the next record");
        let before = ALLOCATIONS.load(Ordering::Relaxed);
        sim.step_n(40).expect("the steps");
        ALLOCATIONS.load(Ordering::Relaxed) - before
    });
    println!("{whole} allocations in 40 whole CSB loading steps");
    assert_eq!(
        whole, 0,
        "{whole} allocations in 40 whole CSB loading steps"
    );
}
