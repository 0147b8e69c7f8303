//! Several contacts or balls at once: lanes of `f64` and 3-vectors of lanes, for the force
//! kernel's laws and for integration.
//!
//! Each operation is one IEEE operation per lane, in the order the scalar code (glam's
//! `DVec3`) performs it, and Rust never fuses a multiply and an add on its own. So a law
//! written on lanes gives each contact the bits of the scalar law, whatever holds the lanes.
//! [`F64s`] keeps them in an array and leaves the packing into vector registers to the
//! compiler; in the Hooke kernel that cut the force time by a tenth although callgrind counts
//! 2% more instructions: four contacts' chains of dependent operations run side by side
//! (docs/performance.md, "Sixth session"). [`avx2`] keeps them in AVX2 registers.

#[cfg(target_arch = "x86_64")]
pub mod avx2;

use std::ops::{Add, Div, Mul, Neg, Sub};

use glam::DVec3;

/// Contacts per group.
pub const LANES: usize = 4;

/// `f` on each of a group's values, written out: `array::map` is generic code that, called
/// inside a function compiled for AVX2 ([`avx2`]), was not inlined into it.
#[inline(always)]
pub fn each<T, U>([a, b, c, d]: [T; LANES], mut f: impl FnMut(T) -> U) -> [U; LANES] {
    [f(a), f(b), f(c), f(d)]
}

/// A set of [`LANES`] `f64` lanes, as the laws on lanes need it: each operation is the IEEE
/// operation on each lane.
pub trait Lanes:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Mul<Vec3s<Self>, Output = Vec3s<Self>>
{
    /// One condition per lane.
    type Mask: LaneMask<Self>;
    /// The same value in every lane.
    fn splat(v: f64) -> Self;
    /// Lane `l` from `f(l)`: a gather.
    fn from_fn(f: impl FnMut(usize) -> f64) -> Self;
    /// The lanes in order: a scatter.
    fn to_array(self) -> [f64; LANES];
    /// Square root of each lane.
    fn sqrt(self) -> Self;
    /// Absolute value of each lane (the sign bit cleared, as `f64::abs`).
    fn abs(self) -> Self;
    /// Where `self > rhs` (false for NaN).
    fn gt(self, rhs: Self) -> Self::Mask;
    /// Where `self >= rhs` (false for NaN).
    fn ge(self, rhs: Self) -> Self::Mask;
    /// Where `self != rhs` (IEEE: true for NaN, `-0.0 == 0.0`).
    fn ne(self, rhs: Self) -> Self::Mask;
    /// Where the lane is finite (`f64::is_finite`).
    fn is_finite(self) -> Self::Mask;
    /// Lane `l` from `v[l]`: the gather of a 3-vector column.
    #[inline(always)]
    fn gather3(v: [&DVec3; LANES]) -> Vec3s<Self> {
        Vec3s {
            x: Self::from_fn(|l| v[l].x),
            y: Self::from_fn(|l| v[l].y),
            z: Self::from_fn(|l| v[l].z),
        }
    }
    /// `v`'s lane `l` into `out[l]`: the scatter to a 3-vector column.
    #[inline(always)]
    fn scatter3(v: Vec3s<Self>, out: [&mut DVec3; LANES]) {
        let (x, y, z) = (v.x.to_array(), v.y.to_array(), v.z.to_array());
        for (l, o) in out.into_iter().enumerate() {
            *o = DVec3::new(x[l], y[l], z[l]);
        }
    }
}

/// Work written once over any [`Lanes`], so that it can run on the processor's best lanes:
/// [`avx2::run`] runs it on AVX2 registers, inside a function compiled for them (a
/// system outside the force kernel, such as integration, has no such function of its own).
/// Its `run` must be `#[inline(always)]`, so that the lanes' operations are compiled there,
/// and must not hand lanes to a closure: a closure is compiled on its own, without AVX2, and
/// where it stays out of line every lane operation in it is a call (integration's damping
/// ran 5x slower so, docs/performance.md, "Twenty-sixth session").
pub trait LaneWork: Sized {
    /// What the work gives.
    type Output;
    /// The work on the lanes `L`.
    fn run<L: Lanes>(self) -> Self::Output;
    /// The same work one item at a time: the same bits.
    fn one_at_a_time(self) -> Self::Output;
    /// On AVX2 registers where the processor has them, one at a time elsewhere (where
    /// [`F64s`] would leave the packing to the compiler).
    fn on_best_lanes(self) -> Self::Output {
        #[cfg(target_arch = "x86_64")]
        if let Some(detected) = avx2::detect() {
            return avx2::run(detected, self);
        }
        self.one_at_a_time()
    }
}

/// One condition per lane of `L`.
pub trait LaneMask<L>: Copy {
    /// Lane `l`'s condition in bit `l`.
    fn bits(self) -> u32;
    /// Set where both are.
    fn and(self, rhs: Self) -> Self;
    /// Set where either is.
    fn or(self, rhs: Self) -> Self;
    /// `yes` where set, `no` elsewhere, bit for bit.
    fn select(self, yes: L, no: L) -> L;
    /// Whether any lane is set.
    #[inline(always)]
    fn any(self) -> bool {
        self.bits() != 0
    }
    /// Lane `l` as a bool.
    #[inline(always)]
    fn get(self, l: usize) -> bool {
        self.bits() >> l & 1 != 0
    }
    /// [`LaneMask::select`] on each component.
    #[inline(always)]
    fn select3(self, yes: Vec3s<L>, no: Vec3s<L>) -> Vec3s<L> {
        Vec3s {
            x: self.select(yes.x, no.x),
            y: self.select(yes.y, no.y),
            z: self.select(yes.z, no.z),
        }
    }
}

/// One `f64` per contact, in an array.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct F64s(pub [f64; LANES]);

/// One condition per contact of [`F64s`], all bits set where true, so a select is three bit
/// operations.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Mask(pub [u64; LANES]);

/// One 3-vector per contact, stored as three sets of lanes (x, y, z).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Vec3s<L> {
    /// x components.
    pub x: L,
    /// y components.
    pub y: L,
    /// z components.
    pub z: L,
}

#[inline(always)]
fn lanes(f: impl FnMut(usize) -> f64) -> F64s {
    F64s(std::array::from_fn(f))
}

#[inline(always)]
fn mask(f: impl FnMut(usize) -> bool) -> Mask {
    let mut f = f;
    Mask(std::array::from_fn(|l| if f(l) { !0 } else { 0 }))
}

impl Lanes for F64s {
    type Mask = Mask;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        Self([v; LANES])
    }
    #[inline(always)]
    fn from_fn(f: impl FnMut(usize) -> f64) -> Self {
        lanes(f)
    }
    #[inline(always)]
    fn to_array(self) -> [f64; LANES] {
        self.0
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        lanes(|l| self.0[l].sqrt())
    }
    #[inline(always)]
    fn abs(self) -> Self {
        lanes(|l| self.0[l].abs())
    }
    #[inline(always)]
    fn gt(self, rhs: Self) -> Mask {
        mask(|l| self.0[l] > rhs.0[l])
    }
    #[inline(always)]
    fn ge(self, rhs: Self) -> Mask {
        mask(|l| self.0[l] >= rhs.0[l])
    }
    #[inline(always)]
    fn ne(self, rhs: Self) -> Mask {
        mask(|l| self.0[l] != rhs.0[l])
    }
    #[inline(always)]
    fn is_finite(self) -> Mask {
        mask(|l| self.0[l].is_finite())
    }
}

impl LaneMask<F64s> for Mask {
    #[inline(always)]
    fn bits(self) -> u32 {
        (0..LANES).fold(0, |acc, l| acc | (((self.0[l] != 0) as u32) << l))
    }
    #[inline(always)]
    fn any(self) -> bool {
        self.0.iter().fold(0, |acc, m| acc | m) != 0
    }
    #[inline(always)]
    fn get(self, l: usize) -> bool {
        self.0[l] != 0
    }
    #[inline(always)]
    fn and(self, rhs: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] & rhs.0[l]))
    }
    #[inline(always)]
    fn or(self, rhs: Self) -> Self {
        Self(std::array::from_fn(|l| self.0[l] | rhs.0[l]))
    }
    #[inline(always)]
    fn select(self, yes: F64s, no: F64s) -> F64s {
        lanes(|l| {
            f64::from_bits((yes.0[l].to_bits() & self.0[l]) | (no.0[l].to_bits() & !self.0[l]))
        })
    }
}

macro_rules! lane_op {
    ($trait:ident, $fn:ident, $op:tt) => {
        impl $trait for F64s {
            type Output = Self;
            #[inline(always)]
            fn $fn(self, rhs: Self) -> Self {
                lanes(|l| self.0[l] $op rhs.0[l])
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl Neg for F64s {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        lanes(|l| -self.0[l])
    }
}

/// `f64 * DVec3` per lane: each component times the lane's scalar.
impl Mul<Vec3s<F64s>> for F64s {
    type Output = Vec3s<F64s>;
    #[inline(always)]
    fn mul(self, rhs: Vec3s<F64s>) -> Vec3s<F64s> {
        rhs.scaled(self)
    }
}

impl<L: Lanes> Vec3s<L> {
    /// Zero in every lane.
    #[inline(always)]
    pub fn zero() -> Self {
        let zero = L::splat(0.0);
        Self {
            x: zero,
            y: zero,
            z: zero,
        }
    }
    /// Lane `l` from `f(l)`: tests build lanes from vectors (the kernel gathers with
    /// [`Lanes::gather3`]).
    #[cfg(test)]
    pub fn from_fn(mut f: impl FnMut(usize) -> DVec3) -> Self {
        let v: [DVec3; LANES] = std::array::from_fn(&mut f);
        L::gather3(std::array::from_fn(|l| &v[l]))
    }
    /// Lane `l` as a `DVec3`: tests read lanes back (the kernel scatters with
    /// [`Lanes::scatter3`]).
    #[cfg(test)]
    pub fn get(&self, l: usize) -> DVec3 {
        DVec3::new(
            self.x.to_array()[l],
            self.y.to_array()[l],
            self.z.to_array()[l],
        )
    }
    /// `s * self`, the lane's scalar times each component, as `f64 * DVec3`.
    #[inline(always)]
    pub fn scaled(self, s: L) -> Self {
        Self {
            x: s * self.x,
            y: s * self.y,
            z: s * self.z,
        }
    }
    /// `DVec3::dot`: `(x x') + (y y') + (z z')`.
    #[inline(always)]
    pub fn dot(self, rhs: Self) -> L {
        (self.x * rhs.x) + (self.y * rhs.y) + (self.z * rhs.z)
    }
    /// `DVec3::length_squared`.
    #[inline(always)]
    pub fn length_squared(self) -> L {
        self.dot(self)
    }
    /// `DVec3::cross`, term for term.
    #[inline(always)]
    pub fn cross(self, rhs: Self) -> Self {
        Self {
            x: self.y * rhs.z - rhs.y * self.z,
            y: self.z * rhs.x - rhs.z * self.x,
            z: self.x * rhs.y - rhs.x * self.y,
        }
    }
    /// Where the vector is not zero (`DVec3 != DVec3::ZERO`).
    #[inline(always)]
    pub fn ne_zero(self) -> L::Mask {
        let zero = L::splat(0.0);
        self.x.ne(zero).or(self.y.ne(zero)).or(self.z.ne(zero))
    }
}

impl<L: Lanes> Add for Vec3s<L> {
    type Output = Self;
    #[inline(always)]
    fn add(self, rhs: Self) -> Self {
        Self {
            x: self.x + rhs.x,
            y: self.y + rhs.y,
            z: self.z + rhs.z,
        }
    }
}

impl<L: Lanes> Sub for Vec3s<L> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, rhs: Self) -> Self {
        Self {
            x: self.x - rhs.x,
            y: self.y - rhs.y,
            z: self.z - rhs.z,
        }
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::rng::SimRng;

    fn v3(rng: &mut SimRng) -> DVec3 {
        DVec3::new(
            rng.range(-3.0, 3.0),
            rng.range(-3.0, 3.0),
            rng.range(-3.0, 3.0),
        )
    }

    /// Every operation of `L` gives each lane the bits of glam's scalar operation.
    pub(in super::super) fn lanes_give_the_bits_of_dvec3_on<L: Lanes>() {
        let mut rng = SimRng::seeded(11);
        for _ in 0..200 {
            let a: [DVec3; LANES] = std::array::from_fn(|_| v3(&mut rng));
            let b: [DVec3; LANES] = std::array::from_fn(|_| v3(&mut rng));
            let s: [f64; LANES] = std::array::from_fn(|_| rng.range(-2.0, 2.0));
            let (va, vb, vs) = (
                Vec3s::<L>::from_fn(|l| a[l]),
                Vec3s::<L>::from_fn(|l| b[l]),
                L::from_fn(|l| s[l]),
            );
            let dot = va.dot(vb).to_array();
            let cross = va.cross(vb);
            let scaled = vs * va - vb + va;
            let q = (vs.abs().sqrt() / va.x).to_array();
            let pick = vs.gt(L::splat(0.0)).select3(va, vb);
            let finite = (vs / L::splat(0.0)).is_finite().bits();
            let mut out = [DVec3::ZERO; LANES];
            let [o0, o1, o2, o3] = &mut out;
            L::scatter3(cross, [o0, o1, o2, o3]);
            let v_bits = |v: DVec3| v.to_array().map(f64::to_bits);
            for l in 0..LANES {
                assert_eq!(dot[l].to_bits(), a[l].dot(b[l]).to_bits());
                assert_eq!(v_bits(cross.get(l)), v_bits(a[l].cross(b[l])));
                assert_eq!(v_bits(out[l]), v_bits(a[l].cross(b[l])));
                assert_eq!(v_bits(scaled.get(l)), v_bits(s[l] * a[l] - b[l] + a[l]));
                assert_eq!(q[l].to_bits(), (s[l].abs().sqrt() / a[l].x).to_bits());
                assert_eq!(pick.get(l), if s[l] > 0.0 { a[l] } else { b[l] });
                assert_eq!(finite >> l & 1 != 0, (s[l] / 0.0).is_finite());
            }
            assert_eq!(finite, 0);
        }
        let z = Vec3s::<L>::from_fn(|l| {
            if l == 1 {
                DVec3::new(0.0, -0.0, 1e-300)
            } else {
                DVec3::new(-0.0, 0.0, 0.0)
            }
        });
        assert_eq!(z.ne_zero().bits(), 0b0010);
        assert!(z.ne_zero().any() && z.ne_zero().get(1) && !z.ne_zero().get(0));
        let nan = L::from_fn(|l| if l == 2 { f64::NAN } else { 1.0 });
        assert_eq!(nan.ne(nan).bits(), 0b0100);
        assert_eq!(nan.gt(L::splat(0.0)).bits(), 0b1011);
        assert_eq!(nan.is_finite().bits(), 0b1011);
        // `>` is strict, and -0.0 is not below +0.0
        assert_eq!(L::splat(0.0).gt(L::splat(0.0)).bits(), 0);
        assert_eq!(L::splat(0.0).gt(L::splat(-0.0)).bits(), 0);
        assert_eq!(L::splat(1e-300).gt(L::splat(0.0)).bits(), 0b1111);
        // `>=` is false for NaN, and -0.0 is not below +0.0
        assert_eq!(nan.ge(L::splat(1.0)).bits(), 0b1011);
        assert_eq!(L::splat(-0.0).ge(L::splat(0.0)).bits(), 0b1111);
        assert_eq!(L::splat(-1e-300).ge(L::splat(0.0)).bits(), 0);
        assert_eq!(
            (-L::splat(0.0)).to_array()[0].to_bits(),
            (-0.0f64).to_bits()
        );
        assert_eq!(
            L::splat(-0.0).abs().to_array()[3].to_bits(),
            0.0f64.to_bits()
        );
    }

    #[test]
    fn lanes_give_the_bits_of_dvec3() {
        lanes_give_the_bits_of_dvec3_on::<F64s>();
    }
}
