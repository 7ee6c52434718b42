//! A synthetic camera renderer with ground truth: planar textured surfaces (boards, markers on
//! objects, plain occluders) drawn into any calibrated camera.
//!
//! Each surface is warped projectively into a supersampled ideal pinhole image (far to near, with
//! a per-pixel depth test, so nearer surfaces occlude farther ones; surfaces seen from behind are
//! culled), averaged down to the camera's pixels through its distortion model, then blurred,
//! scaled for exposure and given Gaussian noise from a seeded generator. Pixel convention:
//! OpenCV's (centre of the top-left pixel at (0, 0)), so that `Camera::project_world` of a point
//! gives its true pixel.

use nalgebra::{Isometry3, Matrix3, Point2, Point3, Vector3};
use opencv::core::{Mat, Rect, Scalar, Size};
use opencv::prelude::*;
use opencv::{core as cvcore, imgproc};

use crate::CalibrationError;
use crate::board::Board;
use crate::camera::{Camera, Intrinsics};
use crate::markers::{cv_error, marker_image};

/// A planar textured surface. Texture pixel `(u, v)` (its centre) lies at
/// `origin + (u + ½)·texel·ex + (v + ½)·texel·ey` in the surface frame.
#[derive(Debug)]
pub struct Surface {
    /// 8-bit grey.
    pub texture: Mat,
    /// Coverage of the texture (255 inside, 0 in a ring around it), same size; `None` until
    /// the surface is prepared for rendering.
    mask: Option<Mat>,
    pub t_world_surface: Isometry3<f64>,
    /// Metres per texture pixel.
    pub texel: f64,
    pub origin: Vector3<f64>,
    pub ex: Vector3<f64>,
    pub ey: Vector3<f64>,
}

impl Surface {
    /// A board in its own frame (origin at its corner, x along the columns, y along the rows),
    /// with a white margin of `margin` metres around it; `px_per_square` texture pixels per
    /// square (per marker for a grid).
    pub fn board(
        board: &Board,
        t_world_board: Isometry3<f64>,
        px_per_square: u32,
        margin: f64,
    ) -> Result<Self, CalibrationError> {
        let (image, texel, margin_px) = board_image(board, px_per_square, margin)?;
        let margin = f64::from(margin_px) * texel;
        Self {
            texture: image,
            mask: None,
            t_world_surface: t_world_board,
            texel,
            origin: Vector3::new(-margin, -margin, 0.0),
            ex: Vector3::x(),
            ey: Vector3::y(),
        }
        .padded()
    }

    /// One marker in OpenCV's marker frame (centred, x right, y up, z out of the marker),
    /// `length` metres across its detected square, drawn `cell_px` pixels per cell.
    pub fn marker(
        dictionary: crate::board::Dictionary,
        id: u32,
        length: f64,
        t_world_marker: Isometry3<f64>,
        cell_px: u32,
    ) -> Result<Self, CalibrationError> {
        let m = marker_image(dictionary, id, cell_px)?;
        let texel = length / f64::from(m.side);
        let half_extent = texel * f64::from(m.offset) + length / 2.0;
        Self {
            texture: m.image,
            mask: None,
            t_world_surface: t_world_marker,
            texel,
            origin: Vector3::new(-half_extent, half_extent, 0.0),
            ex: Vector3::x(),
            ey: -Vector3::y(),
        }
        .padded()
    }

    /// A uniform rectangle (`width × height` metres, centred, normal +z), e.g. an occluder or a
    /// table top.
    pub fn plain(
        width: f64,
        height: f64,
        level: u8,
        t_world_surface: Isometry3<f64>,
    ) -> Result<Self, CalibrationError> {
        let texture =
            Mat::new_rows_cols_with_default(8, 8, cvcore::CV_8UC1, Scalar::all(f64::from(level)))
                .map_err(cv_error("plain surface"))?;
        Self {
            texture,
            mask: None,
            t_world_surface,
            texel: 1.0,
            origin: Vector3::new(-width / 2.0, height / 2.0, 0.0),
            ex: Vector3::x() * (width / 8.0),
            ey: -Vector3::y() * (height / 8.0),
        }
        .padded()
    }

    /// The same surface with its texture grown by two replicated texels on every side and a
    /// coverage mask that falls from 255 to 0 across the texture's true edge, so that the
    /// interpolated coverage is one half exactly on the edge.
    fn padded(mut self) -> Result<Self, CalibrationError> {
        let mut grown = Mat::default();
        cvcore::copy_make_border(
            &self.texture,
            &mut grown,
            2,
            2,
            2,
            2,
            cvcore::BORDER_REPLICATE,
            Scalar::default(),
        )
        .map_err(cv_error("texture border"))?;
        let inside = Mat::new_rows_cols_with_default(
            self.texture.rows(),
            self.texture.cols(),
            cvcore::CV_8UC1,
            Scalar::all(255.0),
        )
        .map_err(cv_error("texture mask"))?;
        let mut mask = Mat::default();
        cvcore::copy_make_border(
            &inside,
            &mut mask,
            2,
            2,
            2,
            2,
            cvcore::BORDER_CONSTANT,
            Scalar::all(0.0),
        )
        .map_err(cv_error("texture mask"))?;
        self.texture = grown;
        self.mask = Some(mask);
        self.origin -= 2.0 * self.texel * (self.ex + self.ey);
        Ok(self)
    }

    fn corners_world(&self) -> [Point3<f64>; 4] {
        let (w, h) = (self.texture.cols() as f64, self.texture.rows() as f64);
        let at = |u: f64, v: f64| {
            self.t_world_surface
                * Point3::from(self.origin + u * self.texel * self.ex + v * self.texel * self.ey)
        };
        [at(0.0, 0.0), at(w, 0.0), at(w, h), at(0.0, h)]
    }
}

/// Image formation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderSettings {
    /// Supersampling per axis (odd).
    pub supersample: u32,
    /// Optical blur, pixels (Gaussian sigma; 0 = none).
    pub blur_sigma: f64,
    /// Sensor noise, grey levels (Gaussian sigma).
    pub noise_sigma: f64,
    /// Exposure gain applied to the scene radiance.
    pub gain: f64,
    /// Grey level where no surface is.
    pub background: u8,
}

impl Default for RenderSettings {
    fn default() -> Self {
        Self {
            supersample: 3,
            blur_sigma: 0.6,
            noise_sigma: 2.0,
            gain: 1.0,
            background: 90,
        }
    }
}

/// The ideal (undistorted) canvas of a camera and the map from its pixels into it.
#[derive(Debug)]
struct Canvas {
    /// Final-resolution ideal pinhole: pixel = (fx·x + cx, fy·y + cy) of the normalised point.
    cx: f64,
    cy: f64,
    width: i32,
    height: i32,
    /// For each camera pixel, where its ray lands in the supersampled canvas, and a sparse
    /// sample of it (`None` without distortion: a plain area resize does).
    map: Option<(Mat, Mat, RaySamples)>,
}

/// Where the rays of every `STEP`-th camera pixel land in the canvas, and how far apart those of
/// neighbouring samples land at most: fixed per camera, so found once with its map.
#[derive(Debug)]
struct RaySamples {
    /// (x, y) of the camera pixel, (x, y) in the canvas.
    points: Vec<(i32, i32, f32, f32)>,
    /// Canvas pixels to grow a region by so that every camera pixel whose ray lands in it is
    /// within `STEP` of a sample landing in the grown region.
    margin: f32,
}

/// The spacing of [`RaySamples`], camera pixels.
const STEP: i32 = 8;

impl RaySamples {
    fn of(mx: &Mat, my: &Mat, width: i32, height: i32) -> Result<Self, CalibrationError> {
        let (dx, dy) = (
            mx.data_typed::<f32>().map_err(cv_error("distortion map"))?,
            my.data_typed::<f32>().map_err(cv_error("distortion map"))?,
        );
        let at = |x: i32, y: i32| {
            let i = (y * width + x) as usize;
            (dx[i], dy[i])
        };
        let mut points = Vec::new();
        for y in (0..height).step_by(STEP as usize).chain([height - 1]) {
            for x in (0..width).step_by(STEP as usize).chain([width - 1]) {
                let (sx, sy) = at(x, y);
                points.push((x, y, sx, sy));
            }
        }
        // How far apart (canvas pixels) the rays of two neighbouring samples land at most.
        let mut reach = 0.0f32;
        for &(x, y, sx, sy) in &points {
            for (nx, ny) in [
                ((x + STEP).min(width - 1), y),
                (x, (y + STEP).min(height - 1)),
            ] {
                let (tx, ty) = at(nx, ny);
                reach = reach.max((tx - sx).abs()).max((ty - sy).abs());
            }
        }
        // A pixel is within STEP of a sample along each axis.
        Ok(Self {
            points,
            margin: 2.0 * reach.ceil() + 1.0,
        })
    }
}

/// Renders surfaces into calibrated cameras; keeps each camera's distortion map.
#[derive(Debug, Default)]
pub struct Renderer {
    canvases: Vec<(Intrinsics, Canvas)>,
}

impl Renderer {
    pub fn new() -> Self {
        Self::default()
    }

    fn canvas(&mut self, k: &Intrinsics, ss: u32) -> Result<&Canvas, CalibrationError> {
        if let Some(i) = self.canvases.iter().position(|(c, _)| c == k) {
            return Ok(&self.canvases[i].1);
        }
        let canvas = build_canvas(k, ss)?;
        self.canvases.push((*k, canvas));
        Ok(&self.canvases[self.canvases.len() - 1].1)
    }

    /// Renders `surfaces` into `camera`. The noise comes from `seed`.
    pub fn render(
        &mut self,
        camera: &Camera,
        surfaces: &[Surface],
        settings: &RenderSettings,
        seed: u64,
    ) -> Result<Mat, CalibrationError> {
        let (ideal, drawn) = self.compose(camera, surfaces, settings)?;
        let image = self.downsample(&camera.intrinsics, settings, &ideal, drawn)?;
        finish(image, settings, seed)
    }

    /// The supersampled ideal canvas with the surfaces drawn, and the part of it they were drawn
    /// on (the rest is background).
    fn compose(
        &mut self,
        camera: &Camera,
        surfaces: &[Surface],
        settings: &RenderSettings,
    ) -> Result<(Mat, Option<Rect>), CalibrationError> {
        let ss = settings.supersample.max(1) | 1;
        let k = camera.intrinsics;
        let canvas = self.canvas(&k, ss)?;
        let projection = CanvasProjection::of(&k, canvas, ss);
        let (cw, ch) = (projection.width, projection.height);
        let mut ideal = Mat::new_rows_cols_with_default(
            ch,
            cw,
            cvcore::CV_8UC1,
            Scalar::all(f64::from(settings.background)),
        )
        .map_err(cv_error("render canvas"))?;
        // Inverse depth of what is drawn at each canvas pixel (0: nothing): a surface is drawn
        // far to near, and only where nothing nearer is already there, so that a hand against
        // a face, or a long forearm behind an object, hides what it is in front of.
        let mut nearest = Mat::new_rows_cols_with_default(ch, cw, cvcore::CV_32F, Scalar::all(0.0))
            .map_err(cv_error("depth canvas"))?;
        // The part of the canvas any surface was drawn on; the rest is background.
        let mut drawn: Option<Rect> = None;
        for surface in far_to_near(camera, surfaces) {
            let Some(placed) = projection.place(camera, surface)? else {
                continue;
            };
            drawn = Some(drawn.map_or(placed.rect, |d| union(d, placed.rect)));
            draw_surface(&mut ideal, &mut nearest, surface, &placed)?;
        }
        Ok((ideal, drawn))
    }

    /// Averages the supersamples over each camera pixel (through its distortion). Only where
    /// something was `drawn`: averaging and resampling a uniform background gives the
    /// background, exactly.
    fn downsample(
        &mut self,
        k: &Intrinsics,
        settings: &RenderSettings,
        ideal: &Mat,
        drawn: Option<Rect>,
    ) -> Result<Mat, CalibrationError> {
        let ss = settings.supersample.max(1) | 1;
        let canvas = self.canvas(k, ss)?;
        let (cw, ch) = (canvas.width * ss as i32, canvas.height * ss as i32);
        let (w, h) = (k.width as i32, k.height as i32);
        let mut image = Mat::new_rows_cols_with_default(
            h,
            w,
            cvcore::CV_8UC1,
            Scalar::all(f64::from(settings.background)),
        )
        .map_err(cv_error("render image"))?;
        let ss = ss as i32;
        if let Some(drawn) = drawn {
            match &canvas.map {
                None => {
                    // Whole camera pixels (ss × ss blocks) around what was drawn.
                    let out = clip(
                        Rect::new(
                            drawn.x / ss - 1,
                            drawn.y / ss - 1,
                            (drawn.x + drawn.width) / ss - drawn.x / ss + 3,
                            (drawn.y + drawn.height) / ss - drawn.y / ss + 3,
                        ),
                        w,
                        h,
                    );
                    let source = Mat::roi(
                        ideal,
                        Rect::new(out.x * ss, out.y * ss, out.width * ss, out.height * ss),
                    )
                    .map_err(cv_error("downsampling"))?;
                    let mut roi =
                        Mat::roi_mut(&mut image, out).map_err(cv_error("downsampling"))?;
                    imgproc::resize(&source, &mut roi, out.size(), 0.0, 0.0, imgproc::INTER_AREA)
                        .map_err(cv_error("downsampling"))?;
                }
                Some((mx, my, samples)) => {
                    // The box average reaches ss/2 beyond what was drawn, the bilinear
                    // resampling one more pixel.
                    let grown = clip(grow(drawn, ss + 2), cw, ch);
                    let source = Mat::roi(ideal, grown).map_err(cv_error("downsampling"))?;
                    let mut boxed = Mat::default();
                    // A region of the canvas: its border comes from the canvas around it, as
                    // when the whole canvas is averaged.
                    imgproc::blur_def(&source, &mut boxed, Size::new(ss, ss))
                        .map_err(cv_error("downsampling"))?;
                    if let Some(out) = pixels_seeing(samples, grown, w, h) {
                        let shifted = |map: &Mat, by: i32| -> Result<Mat, CalibrationError> {
                            let part = Mat::roi(map, out).map_err(cv_error("distortion map"))?;
                            let mut moved = Mat::default();
                            cvcore::subtract(
                                &part,
                                &Scalar::all(f64::from(by)),
                                &mut moved,
                                &cvcore::no_array(),
                                -1,
                            )
                            .map_err(cv_error("distortion map"))?;
                            Ok(moved)
                        };
                        let (sx, sy) = (shifted(mx, grown.x)?, shifted(my, grown.y)?);
                        let mut roi =
                            Mat::roi_mut(&mut image, out).map_err(cv_error("distorting"))?;
                        // Rays landing outside the region see its edge, background.
                        imgproc::remap(
                            &boxed,
                            &mut roi,
                            &sx,
                            &sy,
                            imgproc::INTER_LINEAR,
                            cvcore::BORDER_REPLICATE,
                            Scalar::default(),
                        )
                        .map_err(cv_error("distorting"))?;
                    }
                }
            }
        }
        Ok(image)
    }
}

/// The surfaces a camera sees from the front and wholly in front of it, farthest first (by
/// the distance of their middles).
fn far_to_near<'a>(camera: &Camera, surfaces: &'a [Surface]) -> Vec<&'a Surface> {
    let centre = camera.centre();
    let mut order: Vec<(f64, &Surface)> = Vec::new();
    for surface in surfaces {
        let corners = surface.corners_world();
        let normal = surface.t_world_surface.rotation * surface.ex.cross(&surface.ey);
        if (centre - corners[0]).dot(&normal) >= 0.0 {
            continue; // seen from behind
        }
        if corners.iter().any(|c| (camera.t_cam_world * c).z < 0.02) {
            continue; // crosses or lies behind the camera plane
        }
        let mid = corners.iter().fold(Vector3::zeros(), |a, c| a + c.coords) / 4.0;
        order.push(((Point3::from(mid) - centre).norm(), surface));
    }
    order.sort_by(|a, b| b.0.total_cmp(&a.0));
    order.into_iter().map(|(_, surface)| surface).collect()
}

/// The map from a camera's frame to its supersampled canvas.
struct CanvasProjection {
    /// Final ideal pixel → supersampled pixel.
    scale: Matrix3<f64>,
    /// The ideal pinhole camera matrix of the canvas.
    kmat: Matrix3<f64>,
    /// Size of the supersampled canvas, pixels.
    width: i32,
    height: i32,
}

/// Where a surface lands on the canvas.
struct Placement {
    /// Texture → region homography, for OpenCV.
    hmat: Mat,
    /// The canvas region the surface may cover.
    rect: Rect,
    /// The surface's inverse depth over the region: `g · (x, y, 1)` at region pixel (x, y).
    depth: [f32; 3],
}

impl CanvasProjection {
    /// The projection of camera `k` onto its `canvas` supersampled `ss` times per axis.
    fn of(k: &Intrinsics, canvas: &Canvas, ss: u32) -> Self {
        let s = f64::from(ss);
        let scale = Matrix3::new(
            s,
            0.0,
            (s - 1.0) / 2.0,
            0.0,
            s,
            (s - 1.0) / 2.0,
            0.0,
            0.0,
            1.0,
        );
        let kmat = Matrix3::new(k.fx, 0.0, canvas.cx, 0.0, k.fy, canvas.cy, 0.0, 0.0, 1.0);
        Self {
            scale,
            kmat,
            width: canvas.width * ss as i32,
            height: canvas.height * ss as i32,
        }
    }

    /// Where `surface` lands on the canvas (`None` if off it, or seen edge-on).
    fn place(
        &self,
        camera: &Camera,
        surface: &Surface,
    ) -> Result<Option<Placement>, CalibrationError> {
        let t = camera.t_cam_world * surface.t_world_surface;
        let r = t.rotation.to_rotation_matrix();
        let half = 0.5 * surface.texel * (surface.ex + surface.ey);
        let m = Matrix3::from_columns(&[
            r * (surface.ex * surface.texel),
            r * (surface.ey * surface.texel),
            r * (surface.origin + half) + t.translation.vector,
        ]);
        let h = self.scale * self.kmat * m;
        let Some((x0, y0, x1, y1)) = self.bounds(&h, surface) else {
            return Ok(None);
        };
        let shift = Matrix3::new(
            1.0,
            0.0,
            -f64::from(x0),
            0.0,
            1.0,
            -f64::from(y0),
            0.0,
            0.0,
            1.0,
        );
        let hr = shift * h;
        // The surface's inverse depth over the region is affine in the canvas pixel: the
        // last row of the inverse of the texture → region homography (singular only for a
        // surface seen edge-on, which shows nothing).
        let Some(depth) = hr.try_inverse().map(|inv| inv.row(2).into_owned()) else {
            return Ok(None);
        };
        let hmat = Mat::from_slice_2d(&[
            [hr[(0, 0)], hr[(0, 1)], hr[(0, 2)]],
            [hr[(1, 0)], hr[(1, 1)], hr[(1, 2)]],
            [hr[(2, 0)], hr[(2, 1)], hr[(2, 2)]],
        ])
        .map_err(cv_error("homography"))?;
        Ok(Some(Placement {
            hmat,
            rect: Rect::new(x0, y0, x1 - x0, y1 - y0),
            depth: [depth[0] as f32, depth[1] as f32, depth[2] as f32],
        }))
    }

    /// The canvas pixels (x0, y0) to (x1, y1), exclusive, that the texture's outline under `h`
    /// may reach, a pixel to spare (`None` if none).
    fn bounds(&self, h: &Matrix3<f64>, surface: &Surface) -> Option<(i32, i32, i32, i32)> {
        let (w, hgt) = (surface.texture.cols() as f64, surface.texture.rows() as f64);
        let mut lo = Point2::new(f64::MAX, f64::MAX);
        let mut hi = Point2::new(f64::MIN, f64::MIN);
        for (u, v) in [
            (-0.5, -0.5),
            (w - 0.5, -0.5),
            (w - 0.5, hgt - 0.5),
            (-0.5, hgt - 0.5),
        ] {
            let p = h * Vector3::new(u, v, 1.0);
            let (x, y) = (p.x / p.z, p.y / p.z);
            lo = Point2::new(lo.x.min(x), lo.y.min(y));
            hi = Point2::new(hi.x.max(x), hi.y.max(y));
        }
        let x0 = (lo.x.floor() as i32 - 1).max(0);
        let y0 = (lo.y.floor() as i32 - 1).max(0);
        let x1 = (hi.x.ceil() as i32 + 2).min(self.width);
        let y1 = (hi.y.ceil() as i32 + 2).min(self.height);
        if x1 <= x0 || y1 <= y0 {
            return None;
        }
        Some((x0, y0, x1, y1))
    }
}

/// Warps `src` by the homography `hmat` into an image of `size`.
fn warp(src: &Mat, hmat: &Mat, size: Size, border: i32) -> Result<Mat, CalibrationError> {
    let mut out = Mat::default();
    imgproc::warp_perspective(
        &src,
        &mut out,
        hmat,
        size,
        imgproc::INTER_LINEAR,
        border,
        Scalar::all(0.0),
    )
    .map_err(cv_error("warping a surface"))?;
    Ok(out)
}

/// Blends `surface` into `ideal` where it is placed, by its coverage, wherever the depth test
/// against `nearest` lets it show.
fn draw_surface(
    ideal: &mut Mat,
    nearest: &mut Mat,
    surface: &Surface,
    placed: &Placement,
) -> Result<(), CalibrationError> {
    let rect = placed.rect;
    let size = Size::new(rect.width, rect.height);
    let colour = warp(
        &surface.texture,
        &placed.hmat,
        size,
        cvcore::BORDER_REPLICATE,
    )?;
    let coverage = match &surface.mask {
        Some(mask) => warp(mask, &placed.hmat, size, cvcore::BORDER_CONSTANT)?,
        None => warp(
            &surface.texture,
            &placed.hmat,
            size,
            cvcore::BORDER_CONSTANT,
        )?,
    };
    let mut alpha = Mat::default();
    coverage
        .convert_to(&mut alpha, cvcore::CV_32F, 1.0 / 255.0, 0.0)
        .map_err(cv_error("coverage"))?;
    depth_test(&mut alpha, nearest, rect, placed.depth)?;
    let mut beta = Mat::default();
    cvcore::subtract(
        &Scalar::all(1.0),
        &alpha,
        &mut beta,
        &cvcore::no_array(),
        -1,
    )
    .map_err(cv_error("coverage"))?;
    let behind = Mat::roi(ideal, rect)
        .map_err(cv_error("render region"))?
        .try_clone()
        .map_err(cv_error("render region"))?;
    let mut roi = Mat::roi_mut(ideal, rect).map_err(cv_error("render region"))?;
    imgproc::blend_linear(&behind, &colour, &beta, &alpha, &mut roi)
        .map_err(cv_error("compositing"))?;
    Ok(())
}

fn union(a: Rect, b: Rect) -> Rect {
    let (x0, y0) = (a.x.min(b.x), a.y.min(b.y));
    let x1 = (a.x + a.width).max(b.x + b.width);
    let y1 = (a.y + a.height).max(b.y + b.height);
    Rect::new(x0, y0, x1 - x0, y1 - y0)
}

fn grow(r: Rect, by: i32) -> Rect {
    Rect::new(r.x - by, r.y - by, r.width + 2 * by, r.height + 2 * by)
}

/// `r` within a `width × height` image.
fn clip(r: Rect, width: i32, height: i32) -> Rect {
    let (x0, y0) = (r.x.clamp(0, width), r.y.clamp(0, height));
    let x1 = (r.x + r.width).clamp(x0, width);
    let y1 = (r.y + r.height).clamp(y0, height);
    Rect::new(x0, y0, x1 - x0, y1 - y0)
}

/// The camera pixels whose rays land in `region` of the canvas (a rectangle holding them all,
/// `None` if none does): the samples landing in the region grown by their margin, grown by
/// `STEP` (the map is smooth).
fn pixels_seeing(samples: &RaySamples, region: Rect, width: i32, height: i32) -> Option<Rect> {
    let margin = samples.margin;
    let (lo_x, lo_y) = (region.x as f32 - margin, region.y as f32 - margin);
    let (hi_x, hi_y) = (
        (region.x + region.width) as f32 + margin,
        (region.y + region.height) as f32 + margin,
    );
    let mut found: Option<Rect> = None;
    for &(x, y, sx, sy) in &samples.points {
        if sx >= lo_x && sx < hi_x && sy >= lo_y && sy < hi_y {
            let r = Rect::new(x, y, 1, 1);
            found = Some(found.map_or(r, |f| union(f, r)));
        }
    }
    found.map(|f| clip(grow(f, STEP), width, height))
}

/// Blur, exposure and noise.
fn finish(image: Mat, settings: &RenderSettings, seed: u64) -> Result<Mat, CalibrationError> {
    let mut blurred = Mat::default();
    if settings.blur_sigma > 0.0 {
        imgproc::gaussian_blur(
            &image,
            &mut blurred,
            Size::new(0, 0),
            settings.blur_sigma,
            settings.blur_sigma,
            cvcore::BORDER_REPLICATE,
        )
        .map_err(cv_error("blur"))?;
    } else {
        blurred = image;
    }
    let mut radiance = Mat::default();
    blurred
        .convert_to(&mut radiance, cvcore::CV_32F, settings.gain, 0.0)
        .map_err(cv_error("exposure"))?;
    if settings.noise_sigma > 0.0 {
        // OpenCV's generator (multiply-with-carry, its Ziggurat normal), seeded: some five times
        // faster here than rand's per-pixel sampling.
        let mut noise = Mat::new_rows_cols_with_default(
            radiance.rows(),
            radiance.cols(),
            cvcore::CV_32F,
            Scalar::default(),
        )
        .map_err(cv_error("noise"))?;
        cvcore::RNG::new(seed)
            .and_then(|mut rng| {
                rng.fill(
                    &mut noise,
                    cvcore::RNG_NORMAL,
                    &Scalar::all(0.0),
                    &Scalar::all(settings.noise_sigma),
                    false,
                )
            })
            .map_err(cv_error("noise"))?;
        let mut noisy = Mat::default();
        cvcore::add(&radiance, &noise, &mut noisy, &cvcore::no_array(), -1)
            .map_err(cv_error("noise"))?;
        radiance = noisy;
    }
    let mut out = Mat::default();
    radiance
        .convert_to(&mut out, cvcore::CV_8U, 1.0, 0.0)
        .map_err(cv_error("quantising"))?;
    Ok(out)
}

fn build_canvas(k: &Intrinsics, ss: u32) -> Result<Canvas, CalibrationError> {
    if k.distortion.to_array().iter().all(|&d| d == 0.0) {
        return Ok(Canvas {
            cx: k.cx,
            cy: k.cy,
            width: k.width as i32,
            height: k.height as i32,
            map: None,
        });
    }
    // Where every camera pixel's ray lands on the ideal image plane (normalised coordinates).
    let (w, h) = (k.width as usize, k.height as usize);
    let mut rays = Vec::with_capacity(w * h);
    let (mut lo, mut hi) = (
        Point2::new(f64::MAX, f64::MAX),
        Point2::new(f64::MIN, f64::MIN),
    );
    for y in 0..h {
        for x in 0..w {
            let n = k.undistort(&Point2::new(x as f64, y as f64))?;
            lo = Point2::new(lo.x.min(n.x), lo.y.min(n.y));
            hi = Point2::new(hi.x.max(n.x), hi.y.max(n.y));
            rays.push(n);
        }
    }
    // An ideal canvas that holds them all, two pixels to spare.
    let cx = -lo.x * k.fx + 2.0;
    let cy = -lo.y * k.fy + 2.0;
    let width = ((hi.x - lo.x) * k.fx).ceil() as i32 + 5;
    let height = ((hi.y - lo.y) * k.fy).ceil() as i32 + 5;
    let s = f64::from(ss);
    let mut mx =
        Mat::new_rows_cols_with_default(h as i32, w as i32, cvcore::CV_32F, Scalar::default())
            .map_err(cv_error("distortion map"))?;
    let mut my = mx.clone();
    {
        let dx = mx
            .data_typed_mut::<f32>()
            .map_err(cv_error("distortion map"))?;
        for (i, n) in rays.iter().enumerate() {
            dx[i] = (s * (k.fx * n.x + cx + 0.5) - 0.5) as f32;
        }
    }
    {
        let dy = my
            .data_typed_mut::<f32>()
            .map_err(cv_error("distortion map"))?;
        for (i, n) in rays.iter().enumerate() {
            dy[i] = (s * (k.fy * n.y + cy + 0.5) - 0.5) as f32;
        }
    }
    Ok(Canvas {
        cx,
        cy,
        width,
        height,
        map: Some({
            let samples = RaySamples::of(&mx, &my, w as i32, h as i32)?;
            (mx, my, samples)
        }),
    })
}

/// The board drawn for printing or rendering: `px_per_square` pixels per square (per marker for
/// a grid) and a white margin of about `margin` metres; returns the image, metres per pixel and the
/// margin in pixels.
pub fn board_image(
    board: &Board,
    px_per_square: u32,
    margin: f64,
) -> Result<(Mat, f64, i32), CalibrationError> {
    match board {
        Board::Charuco(b) => {
            let texel = b.square_length / f64::from(px_per_square);
            let margin_px = (margin / texel).round() as i32;
            let dictionary = crate::markers::opencv_dictionary(b.dictionary)?;
            let mut cv_board = opencv::aruco::CharucoBoard::create(
                b.squares_x as i32,
                b.squares_y as i32,
                b.square_length as f32,
                b.marker_length as f32,
                &dictionary,
            )
            .map_err(cv_error("ChArUco board"))?;
            let size = Size::new(
                (b.squares_x * px_per_square) as i32 + 2 * margin_px,
                (b.squares_y * px_per_square) as i32 + 2 * margin_px,
            );
            let mut image = Mat::default();
            cv_board
                .draw(size, &mut image, margin_px, 1)
                .map_err(cv_error("drawing the ChArUco board"))?;
            Ok((image, texel, margin_px))
        }
        Board::Grid(g) => {
            let probe = marker_image(g.dictionary, g.first_id, 1)?;
            let cell_px = (f64::from(px_per_square) / f64::from(probe.side))
                .round()
                .max(1.0) as u32;
            let side_px = probe.side * cell_px;
            let texel = g.marker_length / f64::from(side_px);
            let step_px = ((g.marker_length + g.marker_separation) / texel).round() as i32;
            let margin_px = (margin / texel).round() as i32;
            let width = margin_px * 2 + step_px * (g.markers_x as i32 - 1) + side_px as i32;
            let height = margin_px * 2 + step_px * (g.markers_y as i32 - 1) + side_px as i32;
            let mut image =
                Mat::new_rows_cols_with_default(height, width, cvcore::CV_8UC1, Scalar::all(255.0))
                    .map_err(cv_error("grid image"))?;
            for y in 0..g.markers_y {
                for x in 0..g.markers_x {
                    let id = g.first_id + y * g.markers_x + x;
                    let m = marker_image(g.dictionary, id, cell_px)?;
                    let (mw, mh) = (m.image.cols(), m.image.rows());
                    let left = margin_px + x as i32 * step_px - m.offset as i32;
                    let top = margin_px + y as i32 * step_px - m.offset as i32;
                    // AprilTag's outer ring may reach past the margin: clip it.
                    let (sx, sy) = ((-left).max(0), (-top).max(0));
                    let (ex, ey) = ((left + mw).min(width) - left, (top + mh).min(height) - top);
                    let src = Mat::roi(&m.image, Rect::new(sx, sy, ex - sx, ey - sy))
                        .map_err(cv_error("grid image"))?;
                    let mut dst =
                        Mat::roi_mut(&mut image, Rect::new(left + sx, top + sy, ex - sx, ey - sy))
                            .map_err(cv_error("grid image"))?;
                    src.copy_to(&mut dst).map_err(cv_error("grid image"))?;
                }
            }
            Ok((image, texel, margin_px))
        }
    }
}

/// How much nearer than what is there a surface must be to be drawn over it, relative (1 mm at
/// 2 m): a marker on a face, in its plane, is drawn over it as the far-to-near order has it.
const DEPTH_TOLERANCE: f32 = 5e-4;

/// Keeps a surface's coverage `alpha` (its region `rect`) only where it is at least as near as
/// what `nearest` holds, by its inverse depth `g · (x, y, 1)` at region pixel (x, y), and
/// records it there where it covers the pixel.
fn depth_test(
    alpha: &mut Mat,
    nearest: &mut Mat,
    rect: Rect,
    g: [f32; 3],
) -> Result<(), CalibrationError> {
    let mut region = Mat::roi_mut(nearest, rect).map_err(cv_error("depth region"))?;
    for y in 0..rect.height {
        let row = region.at_row_mut::<f32>(y).map_err(cv_error("depth row"))?;
        let coverage = alpha
            .at_row_mut::<f32>(y)
            .map_err(cv_error("coverage row"))?;
        let base = g[1] * y as f32 + g[2];
        for (x, (near, a)) in row.iter_mut().zip(coverage.iter_mut()).enumerate() {
            if *a <= 0.0 {
                continue;
            }
            let w = base + g[0] * x as f32;
            if w < *near * (1.0 - DEPTH_TOLERANCE) {
                *a = 0.0;
            } else if *a >= 0.5 {
                *near = w;
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A surface behind another is hidden by it even where the far-to-near order (by their
    /// middles) draws it last: a long strip whose near end is in front of a small square,
    /// though the strip's middle is farther from the camera than the square.
    #[test]
    fn a_surface_behind_another_is_hidden_where_it_is_behind() {
        let mut camera = crate::synthetic::ring_rig(2, 1.8, 320, 240, 225.0, 7)
            .into_iter()
            .next()
            .unwrap_or_else(|| panic!("no camera"));
        camera.intrinsics.distortion = Default::default();
        let world = camera.t_cam_world.inverse();
        // Camera frame: z forward. The strip runs 2 m from 0.6 m away on the left to 2.4 m on
        // the right, facing the camera; the square, 1.2 m away, behind its near end.
        let along = Vector3::new(0.5, 0.0, 1.0).normalize();
        let facing = |x: Vector3<f64>, centre: Vector3<f64>| {
            let y = Vector3::y();
            let mut z = x.cross(&y);
            if z.dot(&centre) > 0.0 {
                z = -z;
            }
            let y = z.cross(&x);
            world
                * Isometry3::from_parts(
                    nalgebra::Translation3::from(centre),
                    nalgebra::UnitQuaternion::from_rotation_matrix(
                        &nalgebra::Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
                            x, y, z,
                        ])),
                    ),
                )
        };
        let strip_centre = Vector3::new(0.5, 0.0, 1.5);
        let behind = (strip_centre - along * 0.8) * (1.2 / (strip_centre - along * 0.8).z);
        let strip = || {
            Surface::plain(2.0, 0.2, 220, facing(along, strip_centre))
                .unwrap_or_else(|e| panic!("{e}"))
        };
        let square = || {
            Surface::plain(0.05, 0.05, 20, facing(Vector3::x(), behind))
                .unwrap_or_else(|e| panic!("{e}"))
        };
        assert!(
            strip_centre.norm() > behind.norm(),
            "the strip is drawn first"
        );
        let pixel = camera
            .intrinsics
            .project(&Point3::from(behind))
            .unwrap_or_else(|e| panic!("{e}"));
        let settings = RenderSettings::default();
        let mut renderer = Renderer::new();
        let level = |surfaces: &[Surface], renderer: &mut Renderer| -> u8 {
            let image = renderer
                .render(&camera, surfaces, &settings, 0)
                .unwrap_or_else(|e| panic!("{e}"));
            *image
                .at_2d::<u8>(pixel.y.round() as i32, pixel.x.round() as i32)
                .unwrap_or_else(|e| panic!("{e}"))
        };
        // In view on its own, hidden behind the strip.
        assert!(level(&[square()], &mut renderer) < 40);
        let both = level(&[strip(), square()], &mut renderer);
        assert!(
            both > 200,
            "the square shows through the strip: level {both}"
        );
    }

    /// The downsampling limited to what was drawn gives the same image, pixel for pixel, as
    /// averaging and resampling the whole canvas; with distortion and without, for surfaces in
    /// the middle, at the edge and out of view.
    #[test]
    fn downsampling_what_was_drawn_equals_downsampling_everything() {
        let distorted = crate::synthetic::ring_rig(2, 1.8, 320, 240, 225.0, 7)
            .into_iter()
            .next()
            .unwrap_or_else(|| panic!("no camera"));
        let mut pinhole = distorted.clone();
        pinhole.intrinsics.distortion = Default::default();
        let settings = RenderSettings::default();
        let dictionary = crate::board::Dictionary::Dict4x4_50;
        for camera in [distorted, pinhole] {
            let k = camera.intrinsics;
            // Markers half a metre in front of the camera: at the centre, near a corner, far
            // off to the side.
            let at = |x: f64, y: f64| {
                camera.t_cam_world.inverse()
                    * Isometry3::from_parts(
                        nalgebra::Translation3::new(x, y, 0.5),
                        nalgebra::UnitQuaternion::from_axis_angle(
                            &Vector3::x_axis(),
                            std::f64::consts::PI,
                        ),
                    )
            };
            for (x, y) in [(0.0, 0.0), (0.3, 0.2), (3.0, 0.0)] {
                let surfaces = [Surface::marker(dictionary, 3, 0.05, at(x, y), 10)
                    .unwrap_or_else(|e| panic!("{e}"))];
                let mut renderer = Renderer::new();
                let (ideal, drawn) = renderer
                    .compose(&camera, &surfaces, &settings)
                    .unwrap_or_else(|e| panic!("{e}"));
                let whole = Rect::new(0, 0, ideal.cols(), ideal.rows());
                let part = renderer
                    .downsample(&k, &settings, &ideal, drawn)
                    .unwrap_or_else(|e| panic!("{e}"));
                let all = renderer
                    .downsample(&k, &settings, &ideal, Some(whole))
                    .unwrap_or_else(|e| panic!("{e}"));
                let (a, b) = (
                    part.data_bytes().unwrap_or_else(|e| panic!("{e}")),
                    all.data_bytes().unwrap_or_else(|e| panic!("{e}")),
                );
                let differ = a.iter().zip(b).filter(|(p, q)| p != q).count();
                assert_eq!(differ, 0, "marker at ({x}, {y}): {differ} pixels differ");
                let marked = b.iter().filter(|&&v| v != settings.background).count();
                if x < 1.0 {
                    let d = drawn.unwrap_or_else(|| panic!("nothing drawn at ({x}, {y})"));
                    assert!(
                        d.area() * 10 < whole.area() && marked > 100,
                        "marker at ({x}, {y}): drawn {d:?}, {marked} pixels"
                    );
                } else {
                    assert_eq!(marked, 0, "marker at ({x}, {y}) is out of view");
                }
            }
        }
    }
}
