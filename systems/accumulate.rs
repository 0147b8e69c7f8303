//! Force accumulation: each ball gathers the forces of its contacts in a fixed order
//! (the adjacency built at the last rebuild), in parallel over balls and without atomics,
//! so the sums are the same bits on any number of threads. Walls sum their contacts too.

use bevy_ecs::prelude::*;
use glam::DVec3;
use rayon::prelude::*;

use super::broadphase::ContactAdjacency;
use crate::components::*;
use crate::parallel::ROWS_PER_TASK;
use crate::resources::ModelFeatures;
use crate::table::single_chunk;

/// Zeroes ball forces and torques and wall forces (set `ResetForces`).
pub fn reset_forces(
    mut balls: Query<(&mut Force, &mut Torque), With<Ball>>,
    mut walls: Query<&mut WallForce, With<Wall>>,
    features: Res<ModelFeatures>,
) {
    if let Ok(chunks) = balls.contiguous_iter_mut()
        && let Some((mut f, mut t)) = single_chunk(chunks, "balls")
    {
        // in parallel: at two threads a serial fill cost a fifth of the accumulation's time
        // (docs/performance.md); a fill, so the task size cannot change the result
        f.bypass_change_detection()
            .par_chunks_mut(ROWS_PER_TASK)
            .for_each(|c| c.fill(Force::default()));
        if features.rotation {
            t.bypass_change_detection()
                .par_chunks_mut(ROWS_PER_TASK)
                .for_each(|c| c.fill(Torque::default()));
        }
    }
    for mut w in walls.iter_mut() {
        w.0 = DVec3::ZERO;
    }
}

/// Adds contact forces (and moments, with rotation) onto balls and walls (set `Accumulate`).
pub fn accumulate_forces(
    mut balls: Query<(&mut Force, &mut Torque), With<Ball>>,
    contacts: Query<(&ContactForce, &ContactMoments), With<Contact>>,
    mut walls: Query<(&WallId, &mut WallForce), With<Wall>>,
    adjacency: Res<ContactAdjacency>,
    features: Res<ModelFeatures>,
) {
    let Ok(contact_chunks) = contacts.contiguous_iter() else {
        return;
    };
    let Some((cforce, cmoment)) = single_chunk(contact_chunks, "contacts") else {
        return;
    };
    let Ok(ball_chunks) = balls.contiguous_iter_mut() else {
        return;
    };
    let Some((mut force, mut torque)) = single_chunk(ball_chunks, "balls") else {
        return;
    };
    let force = force.bypass_change_detection();
    let torque = torque.bypass_change_detection();
    let adj = &*adjacency;
    if adj.offsets.len() != force.len() + 1 {
        return; // no rebuild yet: no contacts
    }
    let rotation = features.rotation;
    (
        force.par_chunks_mut(ROWS_PER_TASK),
        torque.par_chunks_mut(ROWS_PER_TASK),
    )
        .into_par_iter()
        .enumerate()
        .for_each(|(c, (fchunk, tchunk))| {
            let base = c * ROWS_PER_TASK;
            for k in 0..fchunk.len() {
                let i = base + k;
                let mut f = DVec3::ZERO;
                let mut t = DVec3::ZERO;
                let (start, end) = (adj.offsets[i] as usize, adj.offsets[i + 1] as usize);
                if let Some(&own) = adj.own_first.get(i) {
                    // a table in (a, b) order: the list is the body-2 entries, then the
                    // ball's own rows, read here as one run of the table; the list's order,
                    // so the same sums
                    let own = own as usize;
                    for &entry in &adj.entries[start..own] {
                        let row = (entry >> 1) as usize;
                        f += cforce[row].0;
                        if rotation {
                            t += cmoment[row].on_b;
                        }
                    }
                    if own < end {
                        let first = (adj.entries[own] >> 1) as usize;
                        let rows = first..first + (end - own);
                        for (cf, cm) in cforce[rows.clone()].iter().zip(&cmoment[rows]) {
                            f -= cf.0;
                            if rotation {
                                t += cm.on_a;
                            }
                        }
                    }
                } else {
                    for &entry in &adj.entries[start..end] {
                        let row = (entry >> 1) as usize;
                        if entry & 1 == 0 {
                            f -= cforce[row].0;
                            if rotation {
                                t += cmoment[row].on_a;
                            }
                        } else {
                            f += cforce[row].0;
                            if rotation {
                                t += cmoment[row].on_b;
                            }
                        }
                    }
                }
                fchunk[k].0 += f;
                if rotation {
                    tchunk[k].0 += t;
                }
            }
        });
    for (id, mut wf) in walls.iter_mut() {
        if let Some(rows) = adj.wall_contacts.get(id.0 as usize) {
            let mut sum = DVec3::ZERO;
            for &r in rows {
                sum += cforce[r as usize].0;
            }
            wf.0 += sum;
        }
    }
}
