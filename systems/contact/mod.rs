//! Contact geometry, stiffness and the contact laws (spec Sections 2-4), one file
//! each, and the force system that applies them to every contact.

pub mod compression_softening_bond;
pub mod force;
pub mod geometry;
pub mod hooke_history;
pub mod linear;
pub mod linear_contact_bond;
pub mod model;
pub mod row_bits;
pub mod shear;
pub mod stiffness;

use bevy_ecs::prelude::*;

use crate::components::{Ball, Contact, ContactEnds, ContactStiffness, Radius};
use crate::table::single_chunk;
use model::ContactModels;
use stiffness::PairSize;

/// Re-derives every contact's stiffness from the current models (after a stage switched
/// a group's model, or a system inserted new `ContactModels` or changed radii: stiffnesses
/// are set when a contact is made): the table keeps its rows, bonds and history.
pub fn refresh_stiffness(world: &mut World) {
    let models = *world.resource::<ContactModels>();
    let mut balls = world.query_filtered::<&Radius, With<Ball>>();
    let radius: Vec<f64> = balls.iter(world).map(|r| r.0).collect();
    let mut q = world.query_filtered::<(&ContactEnds, &mut ContactStiffness), With<Contact>>();
    if let Some((ends, mut state)) = q
        .contiguous_iter_mut(world)
        .ok()
        .and_then(|c| single_chunk(c, "contacts"))
    {
        for (e, s) in ends.iter().zip(state.bypass_change_detection().iter_mut()) {
            let ra = radius[e.a as usize];
            let size = if e.is_wall() {
                PairSize::wall(ra)
            } else {
                PairSize::balls(ra, radius[e.b as usize])
            };
            let (kn, ks) = models.get(e.group()).stiffness().stiffness(size);
            s.kn = kn;
            s.ks = ks;
        }
    }
}
