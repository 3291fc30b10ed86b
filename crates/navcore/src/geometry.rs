//! Plane geometry in the local east/north frame (metres; angles in radians from east, counter-clockwise).

/// A position or direction in the local east/north frame.
pub type Vec2 = nalgebra::Vector2<f64>;

/// The unit vector at `angle_rad` from east.
#[inline]
pub fn unit(angle_rad: f64) -> Vec2 {
    let (s, c) = angle_rad.sin_cos();
    Vec2::new(c, s)
}

/// Rotates `v` by the angle whose (cosine, sine) is `rotation`, counter-clockwise.
#[inline]
pub fn rotate(v: Vec2, rotation: Vec2) -> Vec2 {
    Vec2::new(
        v.x * rotation.x - v.y * rotation.y,
        v.x * rotation.y + v.y * rotation.x,
    )
}

/// The angle of `v` from east, in (−π, π].
#[inline]
pub fn angle(v: Vec2) -> f64 {
    v.y.atan2(v.x)
}
