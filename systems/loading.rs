//! Loading of a specimen between two platens (spec Section 7): the axial strain is the
//! platen displacement over the initial height, the axial stress the mean of the two platen
//! forces over the initial cross-section.

use bevy_ecs::prelude::*;

use crate::components::*;

/// The specimen under test: its platens and initial dimensions, fixed when loading begins.
#[derive(Resource, Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Specimen {
    /// Top platen (moves).
    pub top: WallId,
    /// Bottom platen.
    pub bottom: WallId,
    /// Platen gap when loading began, m.
    pub initial_height: f64,
    /// Initial cross-section, m^2.
    pub area: f64,
}

/// One reading of the specimen.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SpecimenReading {
    /// Axial strain (compression positive).
    pub strain: f64,
    /// Axial stress, Pa (compression positive).
    pub stress: f64,
    /// Force on the top platen along its normal, N (compression positive).
    pub top_force: f64,
    /// Force on the bottom platen along its normal, N.
    pub bottom_force: f64,
}

/// Where each platen's entity was last found. The specimen is read every step and a new
/// query state allocates; the cache is checked on every use (a restore respawns the walls).
#[derive(Resource, Default)]
struct PlatenEntities(Vec<(WallId, Entity)>);

fn platen(world: &mut World, id: WallId) -> Option<(WallPlane, WallForce, WallVelocity)> {
    let cached = world
        .get_resource::<PlatenEntities>()
        .and_then(|c| c.0.iter().find(|(w, _)| *w == id).map(|(_, e)| *e))
        .filter(|&e| world.get::<WallId>(e) == Some(&id) && world.get::<Wall>(e).is_some());
    let entity = match cached {
        Some(e) => e,
        None => {
            let mut q = world.query_filtered::<(Entity, &WallId), With<Wall>>();
            let e = q.iter(world).find(|(_, w)| **w == id).map(|(e, _)| e)?;
            let mut cache = world.get_resource_or_insert_with(PlatenEntities::default);
            cache.0.retain(|(w, _)| *w != id);
            cache.0.push((id, e));
            e
        }
    };
    Some((
        *world.get::<WallPlane>(entity)?,
        *world.get::<WallForce>(entity)?,
        world
            .get::<WallVelocity>(entity)
            .copied()
            .unwrap_or_default(),
    ))
}

/// The compressive force the balls put on a platen, N: they push it against its normal.
pub fn platen_load(plane: &WallPlane, force: &WallForce) -> f64 {
    -force.0.dot(plane.normal)
}

/// The spec's axial stress: the mean of the two platens' loads over the area, Pa (the
/// servo drives the same number the specimen reading reports).
pub fn axial_stress(load: f64, other_load: f64, area: f64) -> f64 {
    0.5 * (load + other_load) / area
}

/// The platen gap measured along the bottom platen's normal, m.
pub fn platen_gap(world: &mut World, top: WallId, bottom: WallId) -> Option<f64> {
    let (t, _, _) = platen(world, top)?;
    let (b, _, _) = platen(world, bottom)?;
    Some((t.point - b.point).dot(b.normal))
}

/// Reads strain and stress of the specimen now (forces as of the last accumulation).
pub fn read_specimen(world: &mut World) -> Option<SpecimenReading> {
    reading(world, 0.0)
}

/// Reads the specimen as the step's forces saw it: the forces are evaluated before the
/// platens move in `Integrate`, so each platen is taken back by its move of this step, and
/// strain and stress describe one state (for records written after the step).
pub fn read_specimen_at_forces(world: &mut World) -> Option<SpecimenReading> {
    let dt = world.get_resource::<crate::resources::TimeStep>()?.dt;
    reading(world, dt)
}

/// The reading with each platen moved back by its velocity times `back` seconds.
fn reading(world: &mut World, back: f64) -> Option<SpecimenReading> {
    let spec = world.get_resource::<Specimen>()?.clone();
    let (tp, tf, tv) = platen(world, spec.top)?;
    let (bp, bf, bv) = platen(world, spec.bottom)?;
    // `back` = 0 gives the points themselves, bit for bit
    let gap = ((tp.point - tv.0 * back) - (bp.point - bv.0 * back)).dot(bp.normal);
    let top_force = platen_load(&tp, &tf);
    let bottom_force = platen_load(&bp, &bf);
    Some(SpecimenReading {
        strain: (spec.initial_height - gap) / spec.initial_height,
        stress: axial_stress(top_force, bottom_force, spec.area),
        top_force,
        bottom_force,
    })
}

/// Sets the specimen from two platens by name; returns an error message if one is missing.
pub fn define_specimen(
    world: &mut World,
    top: &str,
    bottom: &str,
    area: f64,
) -> Result<(), String> {
    let find = |world: &mut World, name: &str| -> Result<WallId, String> {
        let mut q = world.query_filtered::<(&WallId, &WallName), With<Wall>>();
        q.iter(world)
            .find(|(_, n)| n.0 == name)
            .map(|(id, _)| *id)
            .ok_or_else(|| format!("no wall named `{name}`"))
    };
    let top = find(world, top)?;
    let bottom = find(world, bottom)?;
    let h = platen_gap(world, top, bottom).ok_or("platens not found")?;
    if h <= 0.0 {
        return Err(format!(
            "the platens are {h} m apart: the top one must be above the bottom one"
        ));
    }
    world.insert_resource(Specimen {
        top,
        bottom,
        initial_height: h,
        area,
    });
    Ok(())
}

/// Marks every ball's current position as the reference for displacements.
pub fn set_reference_positions(world: &mut World) {
    let mut q = world.query_filtered::<(&Position, &mut ReferencePosition), With<Ball>>();
    for (p, mut r) in q.iter_mut(world) {
        r.0 = p.0;
    }
}
