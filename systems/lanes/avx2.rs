//! [`Lanes`] in AVX2 registers: four `f64` lanes in one 256-bit register.
//!
//! [`F64s`](super::F64s) leaves the packing into registers to the compiler. In the
//! peer scene's Hooke kernel, built for baseline x86-64, a group of four contacts took 891
//! instructions, of which 217 copied between registers and 225 read or wrote the stack
//! (callgrind, docs/performance.md, "Seventeenth session"). Here a set of lanes is one register, the
//! gathers and scatters of 3-vectors are transposes, and the generic code of a [`LaneWork`]
//! (the kernel's groups and separations, integration) runs in a function compiled for AVX2. Each operation is the IEEE operation on each lane, with no
//! fused multiply-add, so the lanes give the bits of `F64s` and of the scalar law.
//!
//! The lane type is private: its values exist only inside [`run`], which takes a
//! [`Detected`], the proof that the processor has AVX2.

use std::arch::x86_64::*;
use std::ops::{Add, Div, Mul, Neg, Sub};

use glam::DVec3;

use super::{LaneMask, LaneWork, Lanes, Vec3s, each};

/// The proof that this processor has AVX2 (and POPCNT and BMI1), which every function of
/// this module needs: made only by [`detect`].
#[derive(Clone, Copy, Debug)]
pub struct Detected(());

/// [`Detected`] where the processor has AVX2, and with it POPCNT and BMI1 (a cached test,
/// cheap to repeat).
pub fn detect() -> Option<Detected> {
    (is_x86_feature_detected!("avx2")
        && is_x86_feature_detected!("popcnt")
        && is_x86_feature_detected!("bmi1"))
    .then_some(Detected(()))
}

/// `work` on AVX2 registers ([`LaneWork`]).
pub fn run<W: LaneWork>(_avx2: Detected, work: W) -> W::Output {
    // SAFETY: `Detected` exists only where the processor has AVX2, POPCNT and BMI1
    unsafe { run_avx2(work) }
}

/// With POPCNT and BMI1 beside AVX2, the groups' loops count and take their rows (`RowBits`)
/// in one instruction each: compiled for AVX2 alone, the count was a software popcount of
/// about 20 instructions a group (docs/performance.md, "Twenty-eighth session"). Every
/// processor with AVX2 has both.
#[target_feature(enable = "avx2,popcnt,bmi1")]
fn run_avx2<W: LaneWork>(work: W) -> W::Output {
    work.run::<Avx2>()
}

/// Four `f64` lanes in one register.
#[derive(Clone, Copy, Debug)]
struct Avx2(__m256d);

/// One condition per lane of [`Avx2`]: all bits set where true.
#[derive(Clone, Copy, Debug)]
struct Avx2Mask(__m256d);

// Every intrinsic call below is sound because values of these types are made only inside
// `run_avx2` above (and this module's tests, after `detect`), which runs only where the
// processor has AVX2; no other module can name them. The methods are inlined into it.

macro_rules! lane_op {
    ($trait:ident, $fn:ident, $intrinsic:ident) => {
        impl $trait for Avx2 {
            type Output = Self;
            #[inline(always)]
            fn $fn(self, rhs: Self) -> Self {
                // SAFETY: see above
                Self(unsafe { $intrinsic(self.0, rhs.0) })
            }
        }
    };
}
lane_op!(Add, add, _mm256_add_pd);
lane_op!(Sub, sub, _mm256_sub_pd);
lane_op!(Mul, mul, _mm256_mul_pd);
lane_op!(Div, div, _mm256_div_pd);

impl Neg for Avx2 {
    type Output = Self;
    /// The sign bit flipped, as `f64`'s negation.
    #[inline(always)]
    fn neg(self) -> Self {
        // SAFETY: see above
        Self(unsafe { _mm256_xor_pd(self.0, _mm256_set1_pd(-0.0)) })
    }
}

impl Mul<Vec3s<Avx2>> for Avx2 {
    type Output = Vec3s<Avx2>;
    #[inline(always)]
    fn mul(self, rhs: Vec3s<Avx2>) -> Vec3s<Avx2> {
        rhs.scaled(self)
    }
}

impl Avx2 {
    /// A comparison of each lane, as a mask.
    #[inline(always)]
    fn compare<const PREDICATE: i32>(self, rhs: Self) -> Avx2Mask {
        // SAFETY: see above
        Avx2Mask(unsafe { _mm256_cmp_pd::<PREDICATE>(self.0, rhs.0) })
    }
}

impl Lanes for Avx2 {
    type Mask = Avx2Mask;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        // SAFETY: see above
        Self(unsafe { _mm256_set1_pd(v) })
    }
    #[inline(always)]
    fn from_fn(mut f: impl FnMut(usize) -> f64) -> Self {
        let (l0, l1, l2, l3) = (f(0), f(1), f(2), f(3));
        // SAFETY: see above
        Self(unsafe { _mm256_set_pd(l3, l2, l1, l0) })
    }
    #[inline(always)]
    fn to_array(self) -> [f64; 4] {
        let mut out = [0.0; 4];
        // SAFETY: see above; `out` holds four `f64`
        unsafe { _mm256_storeu_pd(out.as_mut_ptr(), self.0) };
        out
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        // SAFETY: see above
        Self(unsafe { _mm256_sqrt_pd(self.0) })
    }
    #[inline(always)]
    fn abs(self) -> Self {
        // SAFETY: see above
        Self(unsafe { _mm256_andnot_pd(_mm256_set1_pd(-0.0), self.0) })
    }
    #[inline(always)]
    fn gt(self, rhs: Self) -> Avx2Mask {
        self.compare::<_CMP_GT_OQ>(rhs)
    }
    #[inline(always)]
    fn ge(self, rhs: Self) -> Avx2Mask {
        self.compare::<_CMP_GE_OQ>(rhs)
    }
    #[inline(always)]
    fn ne(self, rhs: Self) -> Avx2Mask {
        self.compare::<_CMP_NEQ_UQ>(rhs)
    }
    /// `|x| < inf`: false for infinities and NaN, as `f64::is_finite`.
    #[inline(always)]
    fn is_finite(self) -> Avx2Mask {
        self.abs().compare::<_CMP_LT_OQ>(Self::splat(f64::INFINITY))
    }
    /// Two coordinates of each vector in one load, then a transpose.
    #[inline(always)]
    fn gather3(v: [&DVec3; 4]) -> Vec3s<Self> {
        let p = each(v, |v| v as *const DVec3 as *const f64);
        // SAFETY: see above; each pointer is a `DVec3`, three `f64` (`repr(C)`), so the
        // two read from its start and the one at offset 2 lie inside it
        unsafe {
            let (xy0, xy1) = (_mm_loadu_pd(p[0]), _mm_loadu_pd(p[1]));
            let (xy2, xy3) = (_mm_loadu_pd(p[2]), _mm_loadu_pd(p[3]));
            // [x0 y0 x2 y2] and [x1 y1 x3 y3]
            let t02 = _mm256_insertf128_pd::<1>(_mm256_castpd128_pd256(xy0), xy2);
            let t13 = _mm256_insertf128_pd::<1>(_mm256_castpd128_pd256(xy1), xy3);
            Vec3s {
                x: Self(_mm256_unpacklo_pd(t02, t13)),
                y: Self(_mm256_unpackhi_pd(t02, t13)),
                z: Self(_mm256_set_pd(
                    *p[3].add(2),
                    *p[2].add(2),
                    *p[1].add(2),
                    *p[0].add(2),
                )),
            }
        }
    }
    /// The transpose of [`Lanes::gather3`], two coordinates of each vector in one store.
    #[inline(always)]
    fn scatter3(v: Vec3s<Self>, out: [&mut DVec3; 4]) {
        let p = each(out, |v| v as *mut DVec3 as *mut f64);
        // SAFETY: see above; each pointer is a `DVec3`, written inside its three `f64`
        unsafe {
            // [x0 y0 x2 y2] and [x1 y1 x3 y3]
            let lo = _mm256_unpacklo_pd(v.x.0, v.y.0);
            let hi = _mm256_unpackhi_pd(v.x.0, v.y.0);
            _mm_storeu_pd(p[0], _mm256_castpd256_pd128(lo));
            _mm_storeu_pd(p[1], _mm256_castpd256_pd128(hi));
            _mm_storeu_pd(p[2], _mm256_extractf128_pd::<1>(lo));
            _mm_storeu_pd(p[3], _mm256_extractf128_pd::<1>(hi));
            let (z01, z23) = (
                _mm256_castpd256_pd128(v.z.0),
                _mm256_extractf128_pd::<1>(v.z.0),
            );
            _mm_store_sd(p[0].add(2), z01);
            _mm_storeh_pd(p[1].add(2), z01);
            _mm_store_sd(p[2].add(2), z23);
            _mm_storeh_pd(p[3].add(2), z23);
        }
    }
}

impl LaneMask<Avx2> for Avx2Mask {
    #[inline(always)]
    fn bits(self) -> u32 {
        // SAFETY: see above
        unsafe { _mm256_movemask_pd(self.0) as u32 }
    }
    #[inline(always)]
    fn and(self, rhs: Self) -> Self {
        // SAFETY: see above
        Self(unsafe { _mm256_and_pd(self.0, rhs.0) })
    }
    #[inline(always)]
    fn or(self, rhs: Self) -> Self {
        // SAFETY: see above
        Self(unsafe { _mm256_or_pd(self.0, rhs.0) })
    }
    /// A blend on each lane's sign bit, which is the whole lane's: bit for bit.
    #[inline(always)]
    fn select(self, yes: Avx2, no: Avx2) -> Avx2 {
        // SAFETY: see above
        Avx2(unsafe { _mm256_blendv_pd(no.0, yes.0, self.0) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The lanes' operations give the scalar bits, as `F64s` do; on a processor without
    /// AVX2 there is nothing to run. (The laws' tests run on these lanes through [`run`].)
    #[test]
    fn avx2_lanes_give_the_bits_of_dvec3() {
        if detect().is_none() {
            eprintln!("no AVX2 on this processor: the AVX2 lanes are never used here");
            return;
        }
        super::super::tests::lanes_give_the_bits_of_dvec3_on::<Avx2>();
    }
}
