//! Synthetic rigs and board motions with known truth, for tests, benchmarks and the simulated rig.
//!
//! World frame: z up, the table top at z = 0, centred on the origin.

use nalgebra::{Isometry3, Point2, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

use crate::camera::{Camera, Distortion, Intrinsics};
use crate::markers::BoardPoints;
use crate::multicam::View;

/// `count` cameras on a ring of `radius` metres around the table, alternately at 1.4 and 1.9 m
/// height, each looking at a point 0.3 m above the table centre, `width × height` pixels with a
/// focal length of `focal` pixels; principal points and distortion vary a little per camera.
pub fn ring_rig(
    count: usize,
    radius: f64,
    width: u32,
    height: u32,
    focal: f64,
    seed: u64,
) -> Vec<Camera> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    (0..count)
        .map(|i| {
            let angle = std::f64::consts::TAU * i as f64 / count as f64;
            let z = if i % 2 == 0 { 1.4 } else { 1.9 };
            let centre = Point3::new(radius * angle.cos(), radius * angle.sin(), z);
            let target = Point3::new(0.0, 0.0, 0.3);
            // Camera frame: z along the view, x to the right, y down in the image.
            let forward = (target - centre).normalize();
            let right = forward.cross(&Vector3::z()).normalize();
            let down = forward.cross(&right);
            let r_world_cam = nalgebra::Rotation3::from_basis_unchecked(&[right, down, forward]);
            let t_world_cam = Isometry3::from_parts(
                Translation3::from(centre.coords),
                UnitQuaternion::from_rotation_matrix(&r_world_cam),
            );
            let f = focal * rng.random_range(0.97..1.03);
            Camera {
                name: format!("cam{i:02}"),
                intrinsics: Intrinsics {
                    width,
                    height,
                    fx: f,
                    fy: f * rng.random_range(0.998..1.002),
                    cx: (f64::from(width) - 1.0) / 2.0 + rng.random_range(-8.0..8.0),
                    cy: (f64::from(height) - 1.0) / 2.0 + rng.random_range(-8.0..8.0),
                    distortion: Distortion {
                        k1: rng.random_range(-0.12..-0.04),
                        k2: rng.random_range(0.0..0.04),
                        p1: rng.random_range(-0.0005..0.0005),
                        p2: rng.random_range(-0.0005..0.0005),
                        k3: 0.0,
                    },
                },
                t_cam_world: t_world_cam.inverse(),
            }
        })
        .collect()
}

/// Board poses (T_world_board) for a calibration: the first lies flat in the middle of the
/// table, printed side up, with its centre at the origin; the others are spread over a
/// `table_x × table_y` table and up to `max_height` above it, printed side up, tilted up to
/// 50° and turned freely. `board_size` is the board's extent in its own x and y.
pub fn board_motion(
    count: usize,
    board_size: (f64, f64),
    table: (f64, f64),
    max_height: f64,
    seed: u64,
) -> Vec<Isometry3<f64>> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    // The board's z points into the board: printed side up means board z = −world z.
    let face_up = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let centre = Vector3::new(board_size.0 / 2.0, board_size.1 / 2.0, 0.0);
    let place = |position: Vector3<f64>, rotation: UnitQuaternion<f64>| {
        Isometry3::from_parts(Translation3::from(position - rotation * centre), rotation)
    };
    let mut out = vec![place(Vector3::zeros(), face_up)];
    while out.len() < count {
        let position = Vector3::new(
            rng.random_range(-table.0 / 2.0..table.0 / 2.0),
            rng.random_range(-table.1 / 2.0..table.1 / 2.0),
            rng.random_range(0.05..max_height),
        );
        let turn = UnitQuaternion::from_axis_angle(
            &Vector3::z_axis(),
            rng.random_range(0.0..std::f64::consts::TAU),
        );
        let tilt_axis = nalgebra::Unit::new_normalize(Vector3::new(
            rng.random_range(-1.0..1.0),
            rng.random_range(-1.0..1.0),
            0.0,
        ));
        let tilt =
            UnitQuaternion::from_axis_angle(&tilt_axis, rng.random_range(0.0..50f64.to_radians()));
        out.push(place(position, tilt * turn * face_up));
    }
    out
}

/// Whether a camera sees the printed side of a planar target at `t_world_target` (normal −z of
/// the target frame) at less than `max_angle` from face-on.
pub fn faces(camera: &Camera, t_world_target: &Isometry3<f64>, max_angle: f64) -> bool {
    let face = t_world_target.rotation * -Vector3::z();
    let to_camera = (camera.centre() - Point3::from(t_world_target.translation.vector)).normalize();
    face.dot(&to_camera) > max_angle.cos()
}

/// The views of `board` (points by id) at each pose in each camera: points inside the image (2
/// pixels from its edge), with the printed side facing the camera within 70°, at least
/// `min_points` of them; Gaussian noise of `noise_px` per coordinate.
pub fn project_views(
    cameras: &[Camera],
    board: &[Point3<f64>],
    poses: &[Isometry3<f64>],
    noise_px: f64,
    min_points: usize,
    seed: u64,
) -> Vec<View> {
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let normal = Normal::new(0.0, noise_px.max(1e-12)).ok();
    let mut views = Vec::new();
    for (frame, pose) in poses.iter().enumerate() {
        for (c, camera) in cameras.iter().enumerate() {
            if !faces(camera, pose, 70f64.to_radians()) {
                continue;
            }
            let k = &camera.intrinsics;
            let mut points: BoardPoints = Vec::new();
            for (id, p) in board.iter().enumerate() {
                if let Ok(px) = camera.project_world(&(pose * p)) {
                    let inside = px.x > 1.5
                        && px.y > 1.5
                        && px.x < f64::from(k.width) - 2.5
                        && px.y < f64::from(k.height) - 2.5;
                    if inside {
                        let mut noise = || normal.as_ref().map_or(0.0, |n| n.sample(&mut rng));
                        let noisy = if noise_px > 0.0 {
                            Point2::new(px.x + noise(), px.y + noise())
                        } else {
                            px
                        };
                        points.push((id as u32, noisy));
                    }
                }
            }
            if points.len() >= min_points {
                views.push(View {
                    camera: c,
                    frame,
                    points,
                });
            }
        }
    }
    views
}

/// Rigid alignment (Kabsch) of `estimated` points onto `truth`: T with T · estimated ≈ truth.
pub fn align(estimated: &[Point3<f64>], truth: &[Point3<f64>]) -> Isometry3<f64> {
    let n = estimated.len().max(1) as f64;
    let ce = estimated.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let ct = truth.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / n;
    let mut cov = nalgebra::Matrix3::zeros();
    for (e, t) in estimated.iter().zip(truth) {
        cov += (t.coords - ct) * (e.coords - ce).transpose();
    }
    let r = crate::registration::nearest_rotation(&cov);
    let t = ct - r * ce;
    Isometry3::from_parts(
        Translation3::from(t),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Renders `board` at each of `poses` into every camera that faces it and writes the images as
/// `dir/<camera name>/<frame:03>.png`, ready for `rig calibrate cameras`. Returns how many
/// images were written.
pub fn write_board_images(
    cameras: &[Camera],
    board: &crate::board::Board,
    poses: &[Isometry3<f64>],
    settings: &crate::render::RenderSettings,
    dir: &std::path::Path,
) -> Result<usize, crate::CalibrationError> {
    use crate::render::{Renderer, Surface};
    let mut renderer = Renderer::new();
    let mut written = 0;
    for (frame, pose) in poses.iter().enumerate() {
        let surface = [Surface::board(board, *pose, 60, 0.02)?];
        for (c, camera) in cameras.iter().enumerate() {
            if !faces(camera, pose, 75f64.to_radians()) {
                continue;
            }
            let image = renderer.render(
                camera,
                &surface,
                settings,
                (frame * cameras.len() + c) as u64,
            )?;
            crate::images::save(
                &dir.join(&camera.name).join(format!("{frame:03}.png")),
                &image,
            )?;
            written += 1;
        }
    }
    Ok(written)
}

/// A cube of `side` metres with a `length`-metre marker of `dictionary` on every face but the
/// bottom (ids from `first_id`: top, +x, −x, +y, −y); the object frame is at the cube's centre.
/// `assets/objects/marker_cube.toml` is this cube with side 0.1, length 0.07, DICT_4X4_50, ids 1–5.
pub fn marker_cube(
    side: f64,
    length: f64,
    dictionary: crate::board::Dictionary,
    first_id: u32,
) -> crate::tracking::ObjectModel {
    // (marker z = face normal, marker x, marker y), all in the object frame.
    let faces = [
        (Vector3::z(), Vector3::x(), Vector3::y()),
        (Vector3::x(), Vector3::y(), Vector3::z()),
        (-Vector3::x(), -Vector3::y(), Vector3::z()),
        (Vector3::y(), -Vector3::x(), Vector3::z()),
        (-Vector3::y(), Vector3::x(), Vector3::z()),
    ];
    let markers = faces
        .iter()
        .enumerate()
        .map(|(i, (z, x, y))| crate::tracking::MarkerPlacement {
            id: first_id + i as u32,
            length,
            t_object_marker: Isometry3::from_parts(
                Translation3::from(z * (side / 2.0)),
                UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
                    nalgebra::Matrix3::from_columns(&[*x, *y, *z]),
                )),
            ),
        })
        .collect();
    crate::tracking::ObjectModel {
        name: "marker_cube".into(),
        dictionary,
        markers,
    }
}

/// The surfaces of a marker-tagged object at `t_world_object` for the renderer: a light
/// `face × face` square behind each marker, the marker half a millimetre in front of it.
pub fn object_surfaces(
    model: &crate::tracking::ObjectModel,
    face: f64,
    t_world_object: &Isometry3<f64>,
) -> Result<Vec<crate::render::Surface>, crate::CalibrationError> {
    use crate::render::Surface;
    let mut out = Vec::with_capacity(2 * model.markers.len());
    for m in &model.markers {
        let pose = t_world_object * m.t_object_marker;
        out.push(Surface::plain(face, face, 245, pose)?);
        out.push(Surface::marker(
            model.dictionary,
            m.id,
            m.length,
            pose * Translation3::new(0.0, 0.0, 0.0005),
            10,
        )?);
    }
    Ok(out)
}

/// A box of `size` metres (x, y, z; the object frame at its centre) with `length`-metre markers
/// of `dictionary` on its top and its four sides, as many per face as fit side by side with
/// 0.4 of a marker between them for their white borders (ids from `first_id`: top, +x, −x, +y,
/// −y, left to right; then the bottom's). Across a face a marker needs only its own quiet zone
/// (0.15 of its length); a face too small for one marker gets none. The bottom, which stands on
/// the table, carries markers only with `tag_bottom` (a book's back cover, seen once the book is
/// stood up).
pub fn marker_box(
    name: &str,
    size: [f64; 3],
    length: f64,
    dictionary: crate::board::Dictionary,
    first_id: u32,
    tag_bottom: bool,
) -> crate::tracking::ObjectModel {
    let [sx, sy, sz] = size;
    // (normal, marker x, marker y, face extent along x, along y, half-depth along the normal).
    let faces = [
        (Vector3::z(), Vector3::x(), Vector3::y(), sx, sy, sz / 2.0),
        (Vector3::x(), Vector3::y(), Vector3::z(), sy, sz, sx / 2.0),
        (-Vector3::x(), -Vector3::y(), Vector3::z(), sy, sz, sx / 2.0),
        (Vector3::y(), -Vector3::x(), Vector3::z(), sx, sz, sy / 2.0),
        (-Vector3::y(), Vector3::x(), Vector3::z(), sx, sz, sy / 2.0),
        (-Vector3::z(), Vector3::x(), -Vector3::y(), sx, sy, sz / 2.0),
    ];
    let pitch = 1.4 * length;
    let mut markers = Vec::new();
    let tagged = if tag_bottom {
        faces.len()
    } else {
        faces.len() - 1
    };
    for (z, x, y, along, across, depth) in faces.into_iter().take(tagged) {
        if across < 1.15 * length {
            continue;
        }
        let count = (along / pitch).floor() as usize;
        let rotation =
            UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
                nalgebra::Matrix3::from_columns(&[x, y, z]),
            ));
        for k in 0..count {
            let offset = (k as f64 - (count as f64 - 1.0) / 2.0) * pitch;
            markers.push(crate::tracking::MarkerPlacement {
                id: first_id + markers.len() as u32,
                length,
                // Printed on a sticker half a millimetre thick.
                t_object_marker: Isometry3::from_parts(
                    Translation3::from(z * (depth + 0.0005) + x * offset),
                    rotation,
                ),
            });
        }
    }
    crate::tracking::ObjectModel {
        name: name.into(),
        dictionary,
        markers,
    }
}

/// The six faces of a box of `size` (m; x, y, z) at `t_world_box` (its centre), each facing out
/// and of one grey `level`.
pub fn plain_box(
    size: [f64; 3],
    level: u8,
    t_world_box: &Isometry3<f64>,
) -> Result<Vec<crate::render::Surface>, crate::CalibrationError> {
    let [sx, sy, sz] = size;
    let faces = [
        (Vector3::z(), Vector3::x(), Vector3::y(), sx, sy, sz / 2.0),
        (-Vector3::z(), -Vector3::x(), Vector3::y(), sx, sy, sz / 2.0),
        (Vector3::x(), Vector3::y(), Vector3::z(), sy, sz, sx / 2.0),
        (-Vector3::x(), -Vector3::y(), Vector3::z(), sy, sz, sx / 2.0),
        (Vector3::y(), -Vector3::x(), Vector3::z(), sx, sz, sy / 2.0),
        (-Vector3::y(), Vector3::x(), Vector3::z(), sx, sz, sy / 2.0),
    ];
    faces
        .into_iter()
        .map(|(z, x, y, w, h, depth)| {
            let rotation =
                UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
                    nalgebra::Matrix3::from_columns(&[x, y, z]),
                ));
            let pose = t_world_box * Isometry3::from_parts(Translation3::from(z * depth), rotation);
            crate::render::Surface::plain(w, h, level, pose)
        })
        .collect()
}

/// The surfaces of a box of `size` with the markers of `model` on it (see [`marker_box`]) at
/// `t_world_object`: its six faces in a light grey, the markers half a millimetre in front.
pub fn box_surfaces(
    model: &crate::tracking::ObjectModel,
    size: [f64; 3],
    t_world_object: &Isometry3<f64>,
) -> Result<Vec<crate::render::Surface>, crate::CalibrationError> {
    use crate::render::Surface;
    let mut out = plain_box(size, 235, t_world_object)?;
    for m in &model.markers {
        out.push(Surface::marker(
            model.dictionary,
            m.id,
            m.length,
            t_world_object * m.t_object_marker,
            10,
        )?);
    }
    Ok(out)
}
