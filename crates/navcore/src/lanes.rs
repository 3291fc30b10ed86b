//! One arithmetic for two widths: the planner's bounds written once, over [`Real`], and run on one
//! `f64` (a single node's bound) or on [`Lanes`] of them (the bounds of a node's children side by side,
//! which the compiler packs into vector instructions: one division or square root serves several
//! children's chains, which is where the search spends its time).
//!
//! Each lane of a [`Lanes`] operation is the `f64` operation, so a lane's result is the same number
//! as the scalar code's. Comparisons give masks and `if` becomes [`Real::select`]: both sides are
//! computed, so code written over [`Real`] must not rely on a branch to avoid a NaN or an infinity.

use std::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Sub};

/// How many values a [`Lanes`] holds: four `f64`, an AVX register or two SSE2 registers.
pub(crate) const WIDTH: usize = 4;

/// The numbers the bounds are written over: `f64`, or [`Lanes`] of them.
pub(crate) trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
{
    /// The result of a comparison: `bool`, or one per lane.
    type Mask: Copy + BitAnd<Output = Self::Mask> + BitOr<Output = Self::Mask>;
    fn splat(v: f64) -> Self;
    fn mask(v: bool) -> Self::Mask;
    fn sqrt(self) -> Self;
    /// `f64::min` (a NaN on one side gives the other).
    fn min(self, other: Self) -> Self;
    /// `f64::max` (a NaN on one side gives the other).
    fn max(self, other: Self) -> Self;
    fn abs(self) -> Self;
    fn lt(self, other: Self) -> Self::Mask;
    fn le(self, other: Self) -> Self::Mask;
    fn gt(self, other: Self) -> Self::Mask;
    fn ge(self, other: Self) -> Self::Mask;
    /// `if mask { yes } else { no }`, lane by lane.
    fn select(mask: Self::Mask, yes: Self, no: Self) -> Self;
}

impl Real for f64 {
    type Mask = bool;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn mask(v: bool) -> bool {
        v
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn min(self, other: Self) -> Self {
        f64::min(self, other)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        f64::max(self, other)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn lt(self, other: Self) -> bool {
        self < other
    }
    #[inline(always)]
    fn le(self, other: Self) -> bool {
        self <= other
    }
    #[inline(always)]
    fn gt(self, other: Self) -> bool {
        self > other
    }
    #[inline(always)]
    fn ge(self, other: Self) -> bool {
        self >= other
    }
    #[inline(always)]
    fn select(mask: bool, yes: Self, no: Self) -> Self {
        if mask {
            yes
        } else {
            no
        }
    }
}

/// [`WIDTH`] `f64`s, operated on lane by lane.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(align(32))]
pub(crate) struct Lanes(pub [f64; WIDTH]);

/// One comparison's result per lane.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Mask(pub [bool; WIDTH]);

impl Lanes {
    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> Self {
        Self(std::array::from_fn(|l| f(self.0[l])))
    }

    #[inline(always)]
    fn zip(self, other: Self, f: impl Fn(f64, f64) -> f64) -> Self {
        Self(std::array::from_fn(|l| f(self.0[l], other.0[l])))
    }

    #[inline(always)]
    fn compare(self, other: Self, f: impl Fn(f64, f64) -> bool) -> Mask {
        Mask(std::array::from_fn(|l| f(self.0[l], other.0[l])))
    }

    /// The lanes' values, lane 0 first.
    pub(crate) fn to_array(self) -> [f64; WIDTH] {
        self.0
    }
}

macro_rules! lanes_op {
    ($trait:ident, $method:ident, $op:tt) => {
        impl $trait for Lanes {
            type Output = Self;
            #[inline(always)]
            fn $method(self, other: Self) -> Self {
                self.zip(other, |a, b| a $op b)
            }
        }
    };
}
lanes_op!(Add, add, +);
lanes_op!(Sub, sub, -);
lanes_op!(Mul, mul, *);
lanes_op!(Div, div, /);

impl Neg for Lanes {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        self.map(|a| -a)
    }
}

impl BitAnd for Mask {
    type Output = Self;
    #[inline(always)]
    fn bitand(self, other: Self) -> Self {
        Mask(std::array::from_fn(|l| self.0[l] & other.0[l]))
    }
}

impl BitOr for Mask {
    type Output = Self;
    #[inline(always)]
    fn bitor(self, other: Self) -> Self {
        Mask(std::array::from_fn(|l| self.0[l] | other.0[l]))
    }
}

impl Real for Lanes {
    type Mask = Mask;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        Self([v; WIDTH])
    }
    #[inline(always)]
    fn mask(v: bool) -> Mask {
        Mask([v; WIDTH])
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        self.map(f64::sqrt)
    }
    #[inline(always)]
    fn min(self, other: Self) -> Self {
        self.zip(other, f64::min)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        self.zip(other, f64::max)
    }
    #[inline(always)]
    fn abs(self) -> Self {
        self.map(f64::abs)
    }
    #[inline(always)]
    fn lt(self, other: Self) -> Mask {
        self.compare(other, |a, b| a < b)
    }
    #[inline(always)]
    fn le(self, other: Self) -> Mask {
        self.compare(other, |a, b| a <= b)
    }
    #[inline(always)]
    fn gt(self, other: Self) -> Mask {
        self.compare(other, |a, b| a > b)
    }
    #[inline(always)]
    fn ge(self, other: Self) -> Mask {
        self.compare(other, |a, b| a >= b)
    }
    #[inline(always)]
    fn select(mask: Mask, yes: Self, no: Self) -> Self {
        Self(std::array::from_fn(|l| {
            if mask.0[l] {
                yes.0[l]
            } else {
                no.0[l]
            }
        }))
    }
}

/// A plane vector over [`Real`]: [`crate::geometry::Vec2`]'s operations that the bounds use, with
/// the same arithmetic (so an `f64` `V2` gives the same bits as a `Vec2`).
#[derive(Clone, Copy, Debug)]
pub(crate) struct V2<T> {
    pub x: T,
    pub y: T,
}

impl<T: Real> V2<T> {
    #[inline(always)]
    pub fn new(x: T, y: T) -> Self {
        Self { x, y }
    }
    #[inline(always)]
    pub fn zeros() -> Self {
        Self::new(T::splat(0.0), T::splat(0.0))
    }
    #[inline(always)]
    pub fn dot(self, b: Self) -> T {
        self.x * b.x + self.y * b.y
    }
    /// The perpendicular (cross) product, self.x b.y − self.y b.x.
    #[inline(always)]
    pub fn perp(self, b: Self) -> T {
        self.x * b.y - self.y * b.x
    }
    #[inline(always)]
    pub fn norm_squared(self) -> T {
        self.x * self.x + self.y * self.y
    }
    #[inline(always)]
    pub fn norm(self) -> T {
        self.norm_squared().sqrt()
    }
    #[inline(always)]
    pub fn scale(self, k: T) -> Self {
        Self::new(self.x * k, self.y * k)
    }
    #[inline(always)]
    pub fn select(mask: T::Mask, yes: Self, no: Self) -> Self {
        Self::new(T::select(mask, yes.x, no.x), T::select(mask, yes.y, no.y))
    }
}

impl<T: Real> Add for V2<T> {
    type Output = Self;
    #[inline(always)]
    fn add(self, b: Self) -> Self {
        Self::new(self.x + b.x, self.y + b.y)
    }
}

impl<T: Real> Sub for V2<T> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, b: Self) -> Self {
        Self::new(self.x - b.x, self.y - b.y)
    }
}

impl From<crate::geometry::Vec2> for V2<f64> {
    #[inline(always)]
    fn from(v: crate::geometry::Vec2) -> Self {
        Self::new(v.x, v.y)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every lane of a `Lanes` operation is the `f64` operation, NaN rules of min and max included.
    #[test]
    fn lanes_compute_what_f64_computes_lane_by_lane() {
        let a = Lanes([1.5, -2.0, f64::NAN, 0.0]);
        let b = Lanes([0.5, 3.0, 1.0, f64::INFINITY]);
        let scalar =
            |f: fn(f64, f64) -> f64| -> [f64; WIDTH] { std::array::from_fn(|l| f(a.0[l], b.0[l])) };
        let same = |x: [f64; WIDTH], y: [f64; WIDTH]| {
            x.iter()
                .zip(&y)
                .all(|(p, q)| p.to_bits() == q.to_bits() || (p.is_nan() && q.is_nan()))
        };
        assert!(same((a + b).0, scalar(|x, y| x + y)));
        assert!(same((a - b).0, scalar(|x, y| x - y)));
        assert!(same((a * b).0, scalar(|x, y| x * y)));
        assert!(same((a / b).0, scalar(|x, y| x / y)));
        assert!(same(a.min(b).0, scalar(f64::min)));
        assert!(same(a.max(b).0, scalar(f64::max)));
        assert_eq!(a.min(b).0[2], 1.0, "min(NaN, 1) is 1, as f64::min");
        assert!(same(a.sqrt().0, a.0.map(f64::sqrt)));
        assert_eq!(a.lt(b), Mask([false, true, false, true]));
        assert_eq!(a.ge(b), Mask([true, false, false, false]));
        assert_eq!(
            Lanes::select(a.lt(b) | a.ge(b), a, b).0[1..],
            [-2.0, 1.0, 0.0]
        );
    }
}
