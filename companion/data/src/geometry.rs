//! Frames the flight side converts between: the camera (x right, y down in the image, z along the
//! optical axis), the body (FRD: forward, right, down; the camera looks straight down with the image
//! top towards the nose), the heading frame (body turned by yaw only, level) and local NED.

/// Body FRD -> NED rotation for roll, pitch, yaw (radians, aerospace ZYX order).
pub fn rot_nb(roll: f64, pitch: f64, yaw: f64) -> [[f64; 3]; 3] {
    let (sr, cr) = roll.sin_cos();
    let (sp, cp) = pitch.sin_cos();
    let (sy, cy) = yaw.sin_cos();
    [
        [cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
        [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
        [-sp, sr * cp, cr * cp],
    ]
}

pub fn mul(m: &[[f64; 3]; 3], v: [f64; 3]) -> [f64; 3] {
    [
        m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
        m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
        m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
    ]
}

/// A camera-frame vector in body axes (nadir camera, image top towards the nose).
pub fn cam_to_body(p: [f64; 3]) -> [f64; 3] {
    [-p[1], p[0], p[2]]
}

/// A body vector in camera axes.
pub fn body_to_cam(p: [f64; 3]) -> [f64; 3] {
    [p[1], -p[0], p[2]]
}

/// A camera-frame vector in the heading frame (forward, right, down; level), given roll and pitch.
pub fn cam_to_heading(p: [f64; 3], roll: f64, pitch: f64) -> [f64; 3] {
    mul(&rot_nb(roll, pitch, 0.0), cam_to_body(p))
}

/// Heading-frame horizontal vector (forward, right) in NED (north, east) for a yaw.
pub fn heading_to_ned(v: [f64; 2], yaw: f64) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

/// NED horizontal vector in the heading frame.
pub fn ned_to_heading(v: [f64; 2], yaw: f64) -> [f64; 2] {
    let (s, c) = yaw.sin_cos();
    [c * v[0] + s * v[1], -s * v[0] + c * v[1]]
}
