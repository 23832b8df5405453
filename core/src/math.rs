//! The only place the core computes square roots, trigonometry and rounding.
//!
//! Why a module of our own: micromath's `F32Ext` methods are silently shadowed by std's inherent methods
//! whenever std is linked, so a host build and a Cortex-M build would round differently. Everything here
//! is built from IEEE-754 `+ - * /`, which are exactly rounded on every target, so the results are the
//! same bits everywhere, with or without std.

use core::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

/// Square root of an `f32`; 0 for negative or NaN input.
///
/// micromath's bit-trick estimate, then Newton steps in plain arithmetic (bit-reproducible).
pub fn sqrt_f32(x: f32) -> f32 {
    if !(x > 0.0) || !x.is_finite() {
        return if x == f32::INFINITY { x } else { 0.0 };
    }
    let mut y = micromath::F32Ext::sqrt(x);
    if !(y > 0.0) {
        y = 1.0;
    }
    for _ in 0..3 {
        y = 0.5 * (y + x / y);
    }
    y
}

/// Square root of an `f64`; 0 for negative or NaN input.
pub fn sqrt_f64(x: f64) -> f64 {
    if !(x > 0.0) || !x.is_finite() {
        return if x == f64::INFINITY { x } else { 0.0 };
    }
    let mut y = f64::from(sqrt_f32(x as f32));
    if !(y > 0.0) {
        y = 1.0;
    }
    for _ in 0..4 {
        y = 0.5 * (y + x / y);
    }
    y
}

/// sin and cos of `x` radians, |x| <= 2 pi, by Taylor series after reduction to [-pi/4, pi/4].
pub fn sin_cos(x: f64) -> (f64, f64) {
    if !x.is_finite() {
        return (0.0, 1.0);
    }
    // Reduce to [-pi, pi] without a library `rem`.
    let mut r = x;
    let mut guard = 0;
    while r > PI && guard < 64 {
        r -= 2.0 * PI;
        guard += 1;
    }
    while r < -PI && guard < 128 {
        r += 2.0 * PI;
        guard += 1;
    }
    // Quadrant: r = q * pi/2 + t, |t| <= pi/4.
    let (q, t) = if r > 3.0 * FRAC_PI_4 {
        (2, r - PI)
    } else if r > FRAC_PI_4 {
        (1, r - FRAC_PI_2)
    } else if r >= -FRAC_PI_4 {
        (0, r)
    } else if r >= -3.0 * FRAC_PI_4 {
        (3, r + FRAC_PI_2)
    } else {
        (2, r + PI)
    };
    let t2 = t * t;
    // Terms up to t^17: error far below f64 epsilon for |t| <= pi/4.
    let mut s = 0.0;
    let mut c = 0.0;
    let mut term_s = t;
    let mut term_c = 1.0;
    let mut k = 0.0;
    for _ in 0..9 {
        s += term_s;
        c += term_c;
        term_s *= -t2 / ((k + 2.0) * (k + 3.0));
        term_c *= -t2 / ((k + 1.0) * (k + 2.0));
        k += 2.0;
    }
    match q {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// tan of an angle in degrees; `None` at and beyond 90 degrees (a vertical slope has no tangent).
pub fn tan_deg(deg: f64) -> Option<f64> {
    if !deg.is_finite() || deg.abs() >= 90.0 {
        return None;
    }
    let (s, c) = sin_cos(deg * (PI / 180.0));
    Some(s / c)
}

/// atan of `x` in radians.
pub fn atan(x: f64) -> f64 {
    if x.is_nan() {
        return 0.0;
    }
    if x.is_infinite() {
        return if x > 0.0 { FRAC_PI_2 } else { -FRAC_PI_2 };
    }
    let (sign, a) = if x < 0.0 { (-1.0, -x) } else { (1.0, x) };
    // atan(a) = pi/2 - atan(1/a) keeps the series argument <= 1.
    let (inv, a) = if a > 1.0 { (true, 1.0 / a) } else { (false, a) };
    // Two half-angle reductions: atan(a) = 2 atan(a / (1 + sqrt(1 + a^2))), argument <= 0.199.
    let mut y = a;
    for _ in 0..2 {
        y /= 1.0 + sqrt_f64(1.0 + y * y);
    }
    let y2 = y * y;
    let mut term = y;
    let mut sum = 0.0;
    let mut n = 1.0;
    for _ in 0..14 {
        sum += term / n;
        term *= -y2;
        n += 2.0;
    }
    let r = 4.0 * sum;
    sign * if inv { FRAC_PI_2 - r } else { r }
}

/// atan in degrees.
pub fn atan_deg(x: f64) -> f64 {
    atan(x) * (180.0 / PI)
}

/// Nearest integer (ties away from zero), saturating at the i64 range; 0 for NaN.
pub fn round_i64(x: f64) -> i64 {
    if x.is_nan() {
        return 0;
    }
    // `as` saturates and truncates toward zero; shifting by a half first gives round-half-away.
    if x >= 0.0 { (x + 0.5) as i64 } else { (x - 0.5) as i64 }
}

/// Nearest integer of an `f32`, saturating at the i32 range; 0 for NaN.
pub fn round_i32(x: f32) -> i32 {
    if x.is_nan() {
        return 0;
    }
    if x >= 0.0 { (x + 0.5) as i32 } else { (x - 0.5) as i32 }
}

/// Largest integer <= x, saturating at the i32 range; 0 for NaN.
///
/// Branch-free (the comparison becomes a flag, not a jump): the integrator calls this per pixel on
/// values whose sign is noise, where a branch would mispredict half the time.
#[inline]
pub fn floor_i32(x: f32) -> i32 {
    let t = x as i32; // saturating, NaN -> 0
    t.saturating_sub(i32::from((t as f32) > x))
}

/// floor(x) for |x| <= 1e9 (the caller clamps), 0 for NaN: exact, for per-pixel use.
/// Outside that range the result is still an i32 but not the floor.
///
/// On x86-64, Rust's saturating `as i32` becomes per-lane branches under SSE2; there this form
/// vectorises instead. Every f32 is exact in f64, and adding 1.5 * 2^52 leaves x rounded to an
/// integer in the low mantissa bits (exact for |x| < 2^51), read back from the bits. Elsewhere the
/// cast is one instruction (aarch64) or f64 is software (Cortex-M4), so the cast stays: both forms
/// give the exact floor, so every target the same result.
#[inline(always)]
pub fn floor_i32_small(x: f32) -> i32 {
    #[cfg(target_arch = "x86_64")]
    {
        const MAGIC: f64 = 6_755_399_441_055_744.0; // 1.5 * 2^52
        let xd = f64::from(x);
        let shifted = xd + MAGIC;
        let nearest = shifted - MAGIC;
        let r = (shifted.to_bits() as i64).wrapping_sub(MAGIC.to_bits() as i64);
        let floor = r.wrapping_sub(i64::from(nearest > xd));
        // NaN lanes become 0, as `as i32` gives.
        (floor * i64::from(!xd.is_nan())) as i32
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let t = x as i32;
        // |x| <= 1e9 < 2^31: t is exact-truncated, and subtracting 0 or 1 cannot wrap.
        t.wrapping_sub(i32::from((t as f32) > x))
    }
}

/// The bound of [`floor_i32_narrow`]'s exact range, 2^22.
pub const NARROW_LIM: f32 = 4_194_304.0;

/// floor(x) for |x| <= 2^22 (the caller clamps to [`NARROW_LIM`]), 0 for NaN: exact, for cell
/// indices and weights.
///
/// On x86-64 in f32 lanes (four to an SSE register, twice [`floor_i32_small`]'s): adding 1.5 * 2^23
/// puts x in [2^23, 2^24], where the f32 spacing is 1, so the sum is x rounded to an integer, and its
/// bits minus the constant's bits are that integer. Elsewhere the plain cast (see
/// [`floor_i32_small`]): the same exact floor.
#[inline(always)]
pub fn floor_i32_narrow(x: f32) -> i32 {
    #[cfg(target_arch = "x86_64")]
    {
        const MAGIC: f32 = 12_582_912.0; // 1.5 * 2^23
        let shifted = x + MAGIC;
        let nearest = shifted - MAGIC;
        let r = (shifted.to_bits() as i32).wrapping_sub(MAGIC.to_bits() as i32);
        let floor = r.wrapping_sub(i32::from(nearest > x));
        floor & -i32::from(!x.is_nan())
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        floor_i32_small(x)
    }
}

/// Smallest integer >= x, saturating at the i32 range; 0 for NaN.
pub fn ceil_i32(x: f32) -> i32 {
    if x.is_nan() {
        return 0;
    }
    let t = x as i32;
    if (t as f32) < x { t.saturating_add(1) } else { t }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sqrt_matches_std_closely() {
        for &x in &[1e-6f32, 0.25, 1.0, 2.0, 3.0, 1234.5, 1e12] {
            let e = (sqrt_f32(x) - x.sqrt()).abs() / x.sqrt();
            assert!(e < 2e-7, "{x}: {e}");
            let e = (sqrt_f64(f64::from(x)) - f64::from(x).sqrt()).abs() / f64::from(x).sqrt();
            assert!(e < 1e-15, "{x}: {e}");
        }
        assert_eq!(sqrt_f32(-1.0), 0.0);
        assert_eq!(sqrt_f32(f32::NAN), 0.0);
    }

    #[test]
    fn trig_matches_std() {
        for i in -720..=720 {
            let deg = f64::from(i) * 0.5;
            let (s, c) = sin_cos(deg.to_radians());
            assert!((s - deg.to_radians().sin()).abs() < 1e-14, "{deg}");
            assert!((c - deg.to_radians().cos()).abs() < 1e-14, "{deg}");
        }
        for i in 0..89 {
            let d = f64::from(i);
            let t = tan_deg(d).unwrap();
            assert!((t - d.to_radians().tan()).abs() < 1e-12 * (1.0 + t), "{d}");
            assert!((atan_deg(t) - d).abs() < 1e-10, "{d}");
        }
        assert!(tan_deg(90.0).is_none());
        assert!((atan(-3.0) - (-3.0f64).atan()).abs() < 1e-15);
    }

    #[test]
    fn rounding() {
        assert_eq!(floor_i32(-0.5), -1);
        assert_eq!(floor_i32(2.0), 2);
        assert_eq!(ceil_i32(2.1), 3);
        assert_eq!(ceil_i32(-2.1), -2);
        assert_eq!(round_i32(-2.5), -3);
        assert_eq!(round_i64(2.5), 3);
        assert_eq!(floor_i32(1e20), i32::MAX);
        assert_eq!(floor_i32(f32::NAN), 0);
        for x in [-1e9f32, -3.5, -3.0, -2.5, -0.2, -0.0, 0.0, 0.5, 0.7, 1.5, 5.0, 8_388_607.5, 1e9, f32::NAN] {
            assert_eq!(floor_i32_small(x), floor_i32(x), "{x}");
        }
        for x in [-NARROW_LIM, -4_194_303.5, -0.5, -0.0, 0.0, 0.49, 0.5, 2.5, 4_194_303.5, NARROW_LIM, f32::NAN] {
            assert_eq!(floor_i32_narrow(x), floor_i32(x), "{x}");
        }
        let top = NARROW_LIM.to_bits();
        for bits in (0..=top).step_by((top / 500_000) as usize).chain([top]) {
            for x in [f32::from_bits(bits), -f32::from_bits(bits)] {
                assert_eq!(floor_i32_narrow(x), floor_i32(x), "{x}");
            }
        }
        // A million f32s spread over the whole allowed range, both signs, every exponent.
        let top = 1e9f32.to_bits();
        for bits in (0..=top).step_by((top / 500_000) as usize) {
            for x in [f32::from_bits(bits), -f32::from_bits(bits)] {
                assert_eq!(floor_i32_small(x), floor_i32(x), "{x}");
            }
        }
    }
}
