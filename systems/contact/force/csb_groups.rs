//! Compression-softening bonds and unbonded CSB contacts through the law [`LANES`] at a time.
//!
//! In the paper's sample most listed rows are bonds between two balls that neither yield nor
//! break in a step, and most others are unbonded contacts between balls that press. For such a
//! row [`contact`](super::contact) takes one path through the law: the elastic normal force
//! (or, once yielded, the elastic force capped at the residual force, with the plastic flow),
//! no tension without a bond, the shear force turned onto the new tangent plane and
//! incremented (capped by friction without a bond), the dashpots. Those paths run here on
//! lanes, operation for operation, so each row gets its bits: one for bonds and one for
//! unbonded contacts (`BONDED`). A lane that would yield or break this step, an unbonded one
//! whose normal force is zero or NaN, or one whose force is not finite, is left untouched and
//! handed back, and `contact` runs it from the same inputs.

use super::super::model::{CsbParams, ViscousDamping};
use super::super::row_bits::RowBits;
use super::super::stiffness::PairSize;
use super::{BallColumns, BlockOutputs, CheckedBlock, rows_of};
use crate::components::{ContactReading, ContactStiffness, flags};
use crate::systems::lanes::{F64s, LANES, LaneMask, LaneWork, Lanes, Vec3s, each};
use glam::DVec3;

/// A block's bonds between two balls, yielded or not, and its unbonded contacts between balls
/// that touch, through the law [`LANES`] at a time, as [`LaneWork`], so that they run on AVX2
/// registers inside one call a block. Gives back the rows left to
/// [`contact`](super::contact): the last few of each kind, fewer than a group, and those that
/// yield or break this step, unbonded ones whose normal force is zero or NaN, and any whose
/// force is not finite.
/// Made only by [`CsbGroups::new`], which checks what the groups then read unchecked.
pub(super) struct CsbGroups<
    'a,
    'b,
    'o,
    const SHEAR: bool,
    const ROTATION: bool,
    const VISCOUS: bool,
> {
    p: &'a CsbParams,
    viscous: Option<ViscousDamping>,
    balls: &'a BallColumns<'b>,
    dt: f64,
    bonded: RowBits,
    unbonded: RowBits,
    block: CheckedBlock<'a>,
    stiffness: &'a [ContactStiffness],
    out: &'a mut BlockOutputs<'o>,
}

impl<'a, 'b, 'o, const SHEAR: bool, const ROTATION: bool, const VISCOUS: bool>
    CsbGroups<'a, 'b, 'o, SHEAR, ROTATION, VISCOUS>
{
    /// The groups of the bonds between balls among a block's rows `rows`, and of the
    /// unbonded contacts among its rows `touching` (ball-ball rows that touch,
    /// [`RowClasses::touching`](super::RowClasses)), which lie among `rows`.
    ///
    /// # Safety
    /// `block` was made for this block's `out` ([`CheckedBlock::new`]), from a
    /// [`BallsInColumns`](super::BallsInColumns) checked against `balls`. The types carry
    /// these checks; they do not tie them to the columns passed beside them. Every row of
    /// `touching` is a ball-ball row. That the rows and the stiffnesses are the block's is
    /// checked here, once a block.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn new(
        p: &'a CsbParams,
        viscous: Option<ViscousDamping>,
        balls: &'a BallColumns<'b>,
        dt: f64,
        (rows, touching): (RowBits, RowBits),
        block: CheckedBlock<'a>,
        stiffness: &'a [ContactStiffness],
        out: &'a mut BlockOutputs<'o>,
    ) -> Self {
        let ends = block.ends;
        assert!(
            rows.below(ends.len()) && touching.below(ends.len()) && stiffness.len() == ends.len(),
            "the rows are the block's"
        );
        let mut bonded = RowBits::default();
        for i in rows {
            if out.state[i].has(flags::BONDED) && !ends[i].is_wall() {
                bonded = bonded.with(i);
            }
        }
        // the touching rows are ball-ball rows, so those among `rows` that are bonded are in
        // `bonded`: no second pass over the flags (the caller's touching rows all carry)
        let unbonded = touching.minus(touching.minus(rows)).minus(bonded);
        Self {
            p,
            viscous,
            balls,
            dt,
            bonded,
            unbonded,
            block,
            stiffness,
            out,
        }
    }
    /// The rows that go through the lanes.
    pub(super) fn rows(&self) -> RowBits {
        self.bonded.union(self.unbonded)
    }
}

impl<const SHEAR: bool, const ROTATION: bool, const VISCOUS: bool> LaneWork
    for CsbGroups<'_, '_, '_, SHEAR, ROTATION, VISCOUS>
{
    type Output = RowBits;
    #[inline(always)]
    fn run<L: Lanes>(mut self) -> RowBits {
        let (mut bonded, mut unbonded) = (self.bonded, self.unbonded);
        let mut left = RowBits::default();
        // SAFETY (each group): the rows come out of `bonded` or `unbonded` in increasing
        // order, and those hold only rows `new` picked
        while bonded.count() >= LANES {
            let group: [usize; LANES] = std::array::from_fn(|_| bonded.take_lowest());
            left = left.union(unsafe { self.group::<L, true>(group) });
        }
        while unbonded.count() >= LANES {
            let group: [usize; LANES] = std::array::from_fn(|_| unbonded.take_lowest());
            left = left.union(unsafe { self.group::<L, false>(group) });
        }
        left.union(bonded).union(unbonded)
    }
    /// On arrays ([`F64s`], packed by the compiler): the same bits.
    #[inline(always)]
    fn one_at_a_time(self) -> RowBits {
        self.run::<F64s>()
    }
}

impl<const SHEAR: bool, const ROTATION: bool, const VISCOUS: bool>
    CsbGroups<'_, '_, '_, SHEAR, ROTATION, VISCOUS>
{
    /// One group of bonds (`BONDED`) or of unbonded contacts that touch: `contact`'s path for
    /// a row that neither yields nor breaks now, yielded or not, on the lanes `L`. Stores
    /// those rows and returns the others, untouched.
    ///
    /// # Safety
    /// `rows` increase strictly and are rows `new` picked, bonded ones if `BONDED` and
    /// unbonded ones otherwise: ball-ball rows below the block's length, which every column
    /// of the block has ([`CsbGroups::new`]).
    #[inline(always)]
    unsafe fn group<L: Lanes, const BONDED: bool>(&mut self, rows: [usize; LANES]) -> RowBits {
        let Self {
            p,
            viscous,
            balls,
            dt,
            block,
            stiffness,
            ref mut out,
            ..
        } = *self;
        // SAFETY (this and each `get_unchecked` on a row): every row is below the block's
        // length, which every column of the block has (the function's contract)
        let (a, b) = unsafe { block.group_bodies(rows) };
        let separations = block.separations;
        // SAFETY (each `get_unchecked` on a ball): every ball of the block's rows is below the
        // length of every ball column (the `BallsInColumns` that `CheckedBlock` was made
        // from), and these rows are ball-ball
        let radius = |i: usize| unsafe { balls.radius.get_unchecked(i).0 };
        let separation = |i: usize| unsafe { separations.get_unchecked(i) };
        let n = L::gather3(each(rows, |i| &separation(i).normal));
        let overlap = L::from_fn(|l| separation(rows[l]).overlap);
        let (ra_one, rb_one) = (each(a, radius), each(b, radius));
        let (ra, rb) = (L::from_fn(|l| ra_one[l]), L::from_fn(|l| rb_one[l]));
        let zero3 = Vec3s::<L>::zero();
        // geometry::ball_ball_motion; velocities matter only to shear and dashpots
        let (va, vb) = if SHEAR || VISCOUS {
            let velocity = |i: usize| unsafe { &balls.velocity.get_unchecked(i).0 };
            (L::gather3(each(a, velocity)), L::gather3(each(b, velocity)))
        } else {
            (zero3, zero3)
        };
        let half = L::splat(0.5);
        let (arm_a, arm_b) = (ra - half * overlap, rb - half * overlap);
        let mut relative_velocity = vb - va;
        if ROTATION {
            let spin = |i: usize| unsafe { &balls.angular_velocity.get_unchecked(i).0 };
            let (wa, wb) = (L::gather3(each(a, spin)), L::gather3(each(b, spin)));
            relative_velocity =
                relative_velocity - (wb.cross(n).scaled(arm_b) + wa.cross(n).scaled(arm_a));
        }
        // compression_softening_bond::normal_force of a contact that neither yields nor
        // breaks now: elastic before yield; after it, capped at the residual force with the
        // flow
        let stiffness = each(rows, |i| unsafe { *stiffness.get_unchecked(i) });
        let state = each(rows, |i| unsafe { out.state.get_unchecked(i) });
        let kn = L::from_fn(|l| stiffness[l].kn);
        let plastic = L::from_fn(|l| state[l].plastic_overlap);
        let reference = L::from_fn(|l| state[l].reference_overlap);
        let zero = L::splat(0.0);
        let strength: [(f64, f64); LANES] =
            std::array::from_fn(|l| p.strength.forces(PairSize::balls(ra_one[l], rb_one[l])));
        let trial = kn * (overlap - plastic);
        let yield_overlap = reference + L::splat(p.yield_strain) * (ra + rb);
        // false for NaN, as the force's finite check below: `contact` meets those itself
        let unyielding = yield_overlap.gt(overlap);
        // a group none of whose contacts has yielded (most of them, in the paper's test)
        // skips the residual force, its flow and its division: without this branch
        // `uniaxial_small`'s contact forces ran 1.3% more instructions (docs/performance.md,
        // "Twenty-eighth session")
        let (normal_force, flow, plastic, holds) = if state.iter().any(|s| s.has(flags::YIELDED)) {
            let yielded =
                L::from_fn(|l| f64::from(u8::from(state[l].has(flags::YIELDED)))).gt(zero);
            let residual = L::splat(p.rsc) * L::from_fn(|l| state[l].yield_force);
            let flow = yielded.and(trial.gt(residual));
            // the plastic overlap a flowing lane takes; the others keep theirs, bit for bit
            let plastic = flow.select(overlap - residual / kn, plastic);
            (
                flow.select(residual, trial),
                flow,
                plastic,
                yielded.or(unyielding),
            )
        } else {
            (trial, zero.gt(zero), plastic, unyielding)
        };
        // linear_contact_bond::tension
        let (normal_force, holds) = if BONDED {
            let tensile = L::from_fn(|l| strength[l].0);
            (normal_force, holds.and(normal_force.ge(-tensile)))
        } else {
            // no tension without a bond: `f64::max(Fn, 0.0)`, exactly, where `Fn` is neither
            // zero (whose sign `max` may not keep) nor NaN
            let pressed = normal_force.gt(zero);
            let sure = pressed.or(zero.gt(normal_force));
            (pressed.select(normal_force, zero), holds.and(sure))
        };
        let mut intact = holds;
        let mut sliding = zero.gt(zero);
        let mut total = zero3;
        let mut spring = zero3;
        if SHEAR || VISCOUS {
            let vn = relative_velocity.dot(n);
            let vt = relative_velocity - n.scaled(vn);
            let ks = L::from_fn(|l| stiffness[l].ks);
            if SHEAR {
                // shear::update of a contact that holds: rotate_onto_plane, then the
                // increment, then the bond's strength check or, without a bond, the cap
                let fs = L::gather3(each(rows, |i| unsafe { &out.shear.get_unchecked(i).0 }));
                let before = fs.length_squared();
                let projected = fs - n.scaled(fs.dot(n));
                let after = projected.length_squared();
                let turned = after
                    .gt(zero)
                    .select3(projected.scaled((before / after).sqrt()), zero3);
                let rotated = before.ne(zero).select3(turned, fs);
                let mut f = rotated - vt.scaled(L::splat(dt)).scaled(ks);
                if BONDED {
                    let shear_strength = L::from_fn(|l| strength[l].1);
                    intact = intact.and((shear_strength * shear_strength).ge(f.length_squared()));
                } else {
                    // the Coulomb cap (`normal_force` is not negative here, so its `max(0.0)`
                    // in `shear::update` leaves it as it is)
                    let limit = L::splat(p.friction) * normal_force;
                    let mag2 = f.length_squared();
                    sliding = mag2.gt(limit * limit);
                    f = sliding.select3(f.scaled(limit / mag2.sqrt()), f);
                }
                spring = f;
                total = total + f;
            }
            if VISCOUS && let Some(v) = viscous {
                let mass = |i: usize| unsafe { balls.mass.get_unchecked(i).0 };
                let (ma, mb) = (L::from_fn(|l| mass(a[l])), L::from_fn(|l| mass(b[l])));
                let m_eff = mb.is_finite().select(ma * mb / (ma + mb), ma);
                let normal = L::splat(2.0 * v.normal_ratio) * (m_eff * kn).sqrt() * vn;
                total = total - n.scaled(normal);
                if SHEAR {
                    total = total - vt.scaled(L::splat(2.0 * v.shear_ratio) * (m_eff * ks).sqrt());
                }
            }
        }
        total = total + n.scaled(normal_force);
        intact = intact.and(
            total
                .x
                .is_finite()
                .and(total.y.is_finite())
                .and(total.z.is_finite()),
        );
        let torque = n.cross(total);
        let (on_a, on_b) = (torque.scaled(-arm_a), torque.scaled(-arm_b));
        // each reading straight from the registers: two arrays taken once a group cost 7%
        // more instructions (docs/performance.md, "Twenty-seventh session")
        if intact.bits() == (1 << LANES) - 1 {
            for (l, &i) in rows.iter().enumerate() {
                // SAFETY: `i` is below the block's length, which every column has
                *unsafe { out.reading.get_unchecked_mut(i) } = ContactReading {
                    normal_force: normal_force.to_array()[l],
                    overlap: overlap.to_array()[l],
                };
            }
            if (SHEAR && !BONDED) || flow.any() {
                for (l, &i) in rows.iter().enumerate() {
                    // SAFETY: as above
                    let state = unsafe { out.state.get_unchecked_mut(i) };
                    if flow.get(l) {
                        state.plastic_overlap = plastic.to_array()[l];
                    }
                    if SHEAR && !BONDED {
                        state.set_sliding(sliding.get(l));
                    }
                }
            }
            // SAFETY (each `rows_of`): the rows increase inside the block (the contract)
            if SHEAR {
                L::scatter3(spring, unsafe { rows_of(out.shear, rows, |r| &mut r.0) });
            }
            L::scatter3(total, unsafe { rows_of(out.force, rows, |r| &mut r.0) });
            if ROTATION {
                L::scatter3(on_a, unsafe { rows_of(out.moments, rows, |m| &mut m.on_a) });
                L::scatter3(on_b, unsafe { rows_of(out.moments, rows, |m| &mut m.on_b) });
            }
            return RowBits::default();
        }
        // a contact yields or breaks, an unbonded one's normal force is zero or NaN, or a force
        // is not finite: its row is left as it was, for `contact`
        let (spring, force, on_a, on_b) = (
            vectors(spring),
            vectors(total),
            vectors(on_a),
            vectors(on_b),
        );
        let mut left = RowBits::default();
        for (l, &i) in rows.iter().enumerate() {
            if !intact.get(l) {
                left = left.with(i);
                continue;
            }
            // SAFETY: `i` is below the block's length, which every column has
            unsafe {
                *out.reading.get_unchecked_mut(i) = ContactReading {
                    normal_force: normal_force.to_array()[l],
                    overlap: overlap.to_array()[l],
                };
                let state = out.state.get_unchecked_mut(i);
                if flow.get(l) {
                    state.plastic_overlap = plastic.to_array()[l];
                }
                if SHEAR && !BONDED {
                    state.set_sliding(sliding.get(l));
                }
                if SHEAR {
                    out.shear.get_unchecked_mut(i).0 = spring[l];
                }
                out.force.get_unchecked_mut(i).0 = force[l];
                if ROTATION {
                    let m = out.moments.get_unchecked_mut(i);
                    m.on_a = on_a[l];
                    m.on_b = on_b[l];
                }
            }
        }
        left
    }
}

/// Each lane of `v` as a vector (no closure: one would take lanes out of line).
#[inline(always)]
fn vectors<L: Lanes>(v: Vec3s<L>) -> [DVec3; LANES] {
    let (x, y, z) = (v.x.to_array(), v.y.to_array(), v.z.to_array());
    std::array::from_fn(|l| DVec3::new(x[l], y[l], z[l]))
}
