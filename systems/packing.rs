//! Radius-expansion packing of the paper's sample (Section 3.3; spec Section 6).
//!
//! A closed cube of six walls; radii uniform in `[r_min, r_max] x scale`, as many balls as
//! make the target porosity (porosity = 1 - ball volume / box volume, as PFC computes it,
//! overlaps not subtracted); each ball is placed at random with radius `0.95 R` (the best of a
//! few random candidates, so deep overlaps are rare), then all radii grow to `R` in steps
//! while the assembly is cycled with damping, and cycling goes on until the unbalanced-force
//! ratio is small. Balls are spawned in cell order so that memory order is spatial.

use bevy_ecs::prelude::*;
use glam::DVec3;

use crate::components::*;
use crate::resources::SimClock;
use crate::rng::SimRng;
use crate::simulation::{BallSpec, Plugin, Simulation, StepSystems, WallSpec};
use crate::systems::broadphase::request_rebuild;

/// What to pack.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PackSpec {
    /// Cube edge, m.
    pub box_edge: f64,
    /// Smallest base radius, m (the paper: 100 um).
    pub radius_min: f64,
    /// Largest base radius, m (the paper: 125 um).
    pub radius_max: f64,
    /// Radius multiplier (the paper's chosen 1.5).
    pub scale: f64,
    /// Target porosity (the paper: 0.32).
    pub porosity: f64,
    /// Radius at insertion over the final radius (the paper: 0.95).
    pub insertion_fraction: f64,
    /// Random candidate positions tried per ball; the least overlapping is kept.
    pub candidates: u32,
    /// Steps over which radii grow to their final value.
    pub grow_steps: u64,
    /// Number of equal growth increments within `grow_steps`.
    pub grow_increments: u32,
    /// Ball density, kg/m^3.
    pub density: f64,
}

/// Expected number of balls: `(1 - n) L^3 / E[4/3 pi R^3]` with R uniform in the range.
pub fn expected_ball_count(spec: &PackSpec) -> f64 {
    let (a, b) = (spec.radius_min * spec.scale, spec.radius_max * spec.scale);
    let mean_r3 = if b > a {
        (b.powi(4) - a.powi(4)) / (4.0 * (b - a))
    } else {
        a.powi(3)
    };
    (1.0 - spec.porosity) * spec.box_edge.powi(3) / (4.0 / 3.0 * std::f64::consts::PI * mean_r3)
}

/// The volume of a ball of radius `r`, `4/3 pi r^3`, m^3 (porosity, packing counts, the
/// density a sample's masses carry).
#[inline]
pub fn sphere_volume(r: f64) -> f64 {
    4.0 / 3.0 * std::f64::consts::PI * r.powi(3)
}

/// Final radii drawn until their volume reaches `(1 - n) L^3` (the last ball is the one that
/// crosses it, if that is closer to the target than stopping before it).
pub fn draw_radii(spec: &PackSpec, rng: &mut SimRng) -> Vec<f64> {
    let target = (1.0 - spec.porosity) * spec.box_edge.powi(3);
    let (a, b) = (spec.radius_min * spec.scale, spec.radius_max * spec.scale);
    let mut radii = Vec::new();
    let mut volume = 0.0;
    loop {
        let r = rng.range(a, b);
        let v = sphere_volume(r);
        if volume + v > target {
            if volume + v - target < target - volume {
                radii.push(r);
            }
            return radii;
        }
        volume += v;
        radii.push(r);
    }
}

/// Places balls of radius `insertion_fraction x R` at random in the box, each at the least
/// overlapping of `candidates` random positions; returns (centre, final radius) in cell
/// (spatial) order.
pub fn place(spec: &PackSpec, radii: &[f64], rng: &mut SimRng) -> Vec<(DVec3, f64)> {
    let l = spec.box_edge;
    let rmax = radii.iter().cloned().fold(0.0, f64::max) * spec.insertion_fraction;
    let cell = (2.0 * rmax).max(l / 200.0);
    let dims = ((l / cell).ceil() as usize).max(1);
    let mut cells: Vec<Vec<u32>> = vec![Vec::new(); dims * dims * dims];
    let cell_of = |p: DVec3| -> [usize; 3] {
        let c = |x: f64| ((x / cell) as usize).min(dims - 1);
        [c(p.x), c(p.y), c(p.z)]
    };
    let mut placed: Vec<(DVec3, f64)> = Vec::with_capacity(radii.len());
    for &rf in radii {
        let r = rf * spec.insertion_fraction;
        let mut best = (DVec3::ZERO, f64::INFINITY);
        for _ in 0..spec.candidates.max(1) {
            let p = DVec3::new(
                rng.range(r, l - r),
                rng.range(r, l - r),
                rng.range(r, l - r),
            );
            let [cx, cy, cz] = cell_of(p);
            let mut worst = 0.0_f64;
            for z in cz.saturating_sub(1)..=(cz + 1).min(dims - 1) {
                for y in cy.saturating_sub(1)..=(cy + 1).min(dims - 1) {
                    for x in cx.saturating_sub(1)..=(cx + 1).min(dims - 1) {
                        for &j in &cells[(z * dims + y) * dims + x] {
                            let (q, rq) = placed[j as usize];
                            let ov = r + rq * spec.insertion_fraction - (p - q).length();
                            worst = worst.max(ov);
                        }
                    }
                }
            }
            if worst < best.1 {
                best = (p, worst);
                if worst <= 0.0 {
                    break;
                }
            }
        }
        let [cx, cy, cz] = cell_of(best.0);
        cells[(cz * dims + cy) * dims + cx].push(placed.len() as u32);
        placed.push((best.0, rf));
    }
    // spatial order: by cell, z-y-x
    let mut order: Vec<usize> = (0..placed.len()).collect();
    let key = |i: usize| {
        let [x, y, z] = cell_of(placed[i].0);
        (z * dims + y) * dims + x
    };
    order.sort_by_key(|&i| (key(i), i));
    order.into_iter().map(|i| placed[i]).collect()
}

/// The six walls of the cube `[0, L]^3`, named `x-`, `x+`, `y-`, `y+`, `z-`, `z+`.
pub fn box_walls(edge: f64) -> Vec<WallSpec> {
    let mut out = Vec::new();
    for (axis, name) in [(DVec3::X, "x"), (DVec3::Y, "y"), (DVec3::Z, "z")] {
        out.push(WallSpec {
            name: format!("{name}-"),
            plane: WallPlane {
                point: DVec3::ZERO,
                normal: axis,
            },
            velocity: DVec3::ZERO,
        });
        out.push(WallSpec {
            name: format!("{name}+"),
            plane: WallPlane {
                point: axis * edge,
                normal: -axis,
            },
            velocity: DVec3::ZERO,
        });
    }
    out
}

/// Radius growth in progress: final radii by ball row and the schedule of increments.
#[derive(Resource, Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct RadiusGrowth {
    /// Final radius of each ball row.
    pub target: Vec<f64>,
    /// Radius fraction at the start.
    pub from: f64,
    /// Step at which growth began.
    pub start_step: u64,
    /// Steps over which it runs.
    pub steps: u64,
    /// Number of increments.
    pub increments: u32,
    /// Increments applied so far.
    pub applied: u32,
    /// Density, to keep masses consistent with radii.
    pub density: f64,
}

impl RadiusGrowth {
    /// Whether all increments are applied.
    pub fn done(&self) -> bool {
        self.applied >= self.increments
    }
}

/// Packs the sample into `sim`: walls, balls at insertion size, and the growth schedule.
/// Returns the number of balls.
pub fn start_packing(sim: &mut Simulation, spec: &PackSpec) -> usize {
    let mut rng = *sim.world.resource::<SimRng>();
    let radii = draw_radii(spec, &mut rng);
    let placed = place(spec, &radii, &mut rng);
    sim.world.insert_resource(rng);
    for w in box_walls(spec.box_edge) {
        sim.spawn_wall(w);
    }
    let first = sim.ball_count();
    sim.spawn_balls(placed.iter().map(|(p, r)| BallSpec {
        position: *p,
        radius: r * spec.insertion_fraction,
        density: spec.density,
        velocity: DVec3::ZERO,
        motion: BallMotion::Free,
    }));
    let mut target = vec![0.0; first];
    {
        let mut q = sim.world.query_filtered::<&Radius, With<Ball>>();
        for (i, r) in q.iter(&sim.world).enumerate().take(first) {
            target[i] = r.0;
        }
    }
    target.extend(placed.iter().map(|(_, r)| *r));
    let step = sim.world.resource::<SimClock>().step;
    sim.world.insert_resource(RadiusGrowth {
        target,
        from: spec.insertion_fraction,
        start_step: step,
        steps: spec.grow_steps.max(1),
        increments: spec.grow_increments.max(1),
        applied: 0,
        density: spec.density,
    });
    if !sim.has_plugin("radius_growth") {
        sim.add_plugin(RadiusGrowthPlugin);
    }
    placed.len()
}

/// Applies growth increments on schedule.
pub struct RadiusGrowthPlugin;

impl Plugin for RadiusGrowthPlugin {
    fn build(&self, sim: &mut Simulation) {
        sim.add_systems(StepSystems::Loading, grow_radii);
    }
    fn name(&self) -> &'static str {
        "radius_growth"
    }
}

fn grow_radii(world: &mut World) {
    let Some(g) = world.get_resource::<RadiusGrowth>() else {
        return;
    };
    if g.done() {
        return;
    }
    let step = world.resource::<SimClock>().step;
    let due = ((step.saturating_sub(g.start_step) + 1) as f64 / g.steps as f64
        * g.increments as f64)
        .floor()
        .min(g.increments as f64) as u32;
    if due <= g.applied {
        return;
    }
    let g = g.clone();
    let fraction = g.from + (1.0 - g.from) * due as f64 / g.increments as f64;
    let mut q =
        world.query_filtered::<(&mut Radius, &mut Mass, &mut MomentOfInertia), With<Ball>>();
    for (i, (mut r, mut m, mut inertia)) in q.iter_mut(world).enumerate() {
        if let Some(t) = g.target.get(i) {
            r.0 = t * fraction;
            m.0 = g.density * 4.0 / 3.0 * std::f64::consts::PI * r.0.powi(3);
            inertia.0 = 0.4 * m.0 * r.0 * r.0;
        }
    }
    world.resource_mut::<RadiusGrowth>().applied = due;
    crate::systems::contact::refresh_stiffness(world);
    request_rebuild(world);
}

/// Porosity of balls in a box: `1 - sum(4/3 pi R^3) / L^3` (overlaps not subtracted, as PFC).
pub fn porosity(world: &mut World, box_volume: f64) -> f64 {
    let mut q = world.query_filtered::<&Radius, With<Ball>>();
    let v: f64 = q.iter(world).map(|r| sphere_volume(r.0)).sum();
    1.0 - v / box_volume
}

/// Bonds every ball-ball contact whose gap is at most `gap_tolerance` (from the current
/// positions): bonded, no yield history. With `force_free_now` the bond's plastic overlap is
/// set to the present overlap, so it carries no force until loaded further; otherwise it is 0.
/// Returns the number of bonds.
pub fn bond_contacts(world: &mut World, gap_tolerance: f64, force_free_now: bool) -> usize {
    let mut balls = world.query_filtered::<(&Position, &Radius), With<Ball>>();
    let geo: Vec<(DVec3, f64)> = balls.iter(world).map(|(p, r)| (p.0, r.0)).collect();
    let mut q =
        world.query_filtered::<(&ContactEnds, &mut ContactState, &mut ShearForce), With<Contact>>();
    let mut n = 0;
    for (e, mut s, mut fs) in q.iter_mut(world) {
        if e.is_wall() {
            continue;
        }
        let (pa, ra) = geo[e.a as usize];
        let (pb, rb) = geo[e.b as usize];
        let gap = (pb - pa).length() - ra - rb;
        if gap <= gap_tolerance {
            s.flags = flags::BONDED;
            s.plastic_overlap = if force_free_now { -gap } else { 0.0 };
            s.reference_overlap = s.plastic_overlap;
            s.yield_force = 0.0;
            fs.0 = DVec3::ZERO;
            n += 1;
        }
    }
    n
}

/// Mean coordination number: 2 x touching ball-ball contacts / balls.
pub fn coordination_number(world: &mut World) -> f64 {
    let mut balls = world.query_filtered::<(&Position, &Radius), With<Ball>>();
    let geo: Vec<(DVec3, f64)> = balls.iter(world).map(|(p, r)| (p.0, r.0)).collect();
    if geo.is_empty() {
        return 0.0;
    }
    let mut q = world.query_filtered::<&ContactEnds, With<Contact>>();
    let touching = q
        .iter(world)
        .filter(|e| {
            !e.is_wall() && {
                let (pa, ra) = geo[e.a as usize];
                let (pb, rb) = geo[e.b as usize];
                (pb - pa).length() <= ra + rb
            }
        })
        .count();
    2.0 * touching as f64 / geo.len() as f64
}

/// Mean wall stress: the mean over walls of the normal force on each over the face area, Pa.
pub fn mean_wall_stress(world: &mut World, face_area: f64) -> f64 {
    let mut q = world.query_filtered::<(&WallPlane, &WallForce), With<Wall>>();
    let (sum, n) = q.iter(world).fold((0.0, 0usize), |(s, n), (p, f)| {
        (s - f.0.dot(p.normal), n + 1)
    });
    if n == 0 {
        0.0
    } else {
        sum / n as f64 / face_area
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper(scale: f64) -> PackSpec {
        PackSpec {
            box_edge: 0.01,
            radius_min: 100e-6,
            radius_max: 125e-6,
            scale,
            porosity: 0.32,
            insertion_fraction: 0.95,
            candidates: 8,
            grow_steps: 1000,
            grow_increments: 10,
            density: 290.0 / 0.68,
        }
    }

    #[test]
    fn expected_counts_follow_the_radius_cube() {
        let n15 = expected_ball_count(&paper(1.5));
        let n10 = expected_ball_count(&paper(1.0));
        assert!((n15 - 33_373.0).abs() < 50.0, "{n15}");
        assert!((n10 / n15 - 3.375).abs() < 1e-9);
    }

    #[test]
    fn drawn_radii_hit_the_porosity_and_placement_is_seeded() {
        let spec = paper(3.0);
        let mut rng = SimRng::seeded(7);
        let radii = draw_radii(&spec, &mut rng);
        let v: f64 = radii.iter().map(|&r| sphere_volume(r)).sum();
        let n = 1.0 - v / 1e-6;
        assert!((n - 0.32).abs() < 1e-3, "porosity {n}");
        let a = place(&spec, &radii, &mut SimRng::seeded(1));
        let b = place(&spec, &radii, &mut SimRng::seeded(1));
        assert_eq!(a, b);
        assert!(a.iter().all(|(p, r)| {
            let ri = r * 0.95;
            p.min_element() >= ri - 1e-15 && p.max_element() <= 0.01 - ri + 1e-15
        }));
    }
}
