//! The simulated tabletop: a marker-tagged bottle, bowl and book, and a scripted demonstrator
//! whose right hand reaches one of them, grasps it, carries it and puts it down.
//!
//! The objects are boxes of a bottle's, a bowl's and a book's size with ArUco markers on their
//! top and sides (`calibration::synthetic::marker_box`); the world is the table top (z up). The
//! demonstrator stands behind the table, so the MVN world of its glove stream is the rig world
//! shifted down to the floor and back ([`Scene::t_world_mvn`], the registration the rig would
//! otherwise measure).

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Instant;

use calibration::board::Dictionary;
use calibration::render::Surface;
use calibration::tracking::ObjectModel;
use drivers::glove::emulator::HandScript;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use retarget::hand::{HandPoint, HandPoints, HandPose, HandShape, HumanHand};
use retarget::robots::HandSide;
use sim::objects::{ObjectKind, ObjectSpec};
use sim::tasks::task_description;

use crate::Error;

/// One object on the table.
#[derive(Debug, Clone)]
pub struct SceneObject {
    pub model: ObjectModel,
    /// Box extents (x, y, z), m.
    pub size: [f64; 3],
    /// Where it stands at the start of an episode (T_world_object).
    pub rest: Isometry3<f64>,
}

impl SceneObject {
    /// Its surfaces for the renderer at `pose`.
    pub fn surfaces(&self, pose: &Isometry3<f64>) -> Vec<Surface> {
        calibration::synthetic::box_surfaces(&self.model, self.size, pose).unwrap_or_default()
    }
}

/// The objects and where the demonstrator stands.
#[derive(Debug, Clone)]
pub struct Scene {
    pub objects: Vec<SceneObject>,
    /// The MVN (glove) world in the rig world.
    pub t_world_mvn: Isometry3<f64>,
}

/// The table's height above the floor, m.
const TABLE_HEIGHT: f64 = 0.75;

impl Scene {
    /// The bottle, the bowl and the book (DICT_4X4_50, ids 0–4, 20–29 and 40–41).
    pub fn tabletop() -> Self {
        let object =
            |name: &str, size: [f64; 3], first_id: u32, x: f64, y: f64, yaw: f64| SceneObject {
                model: calibration::synthetic::marker_box(
                    name,
                    size,
                    0.07,
                    Dictionary::Dict4x4_50,
                    first_id,
                    false,
                ),
                size,
                rest: Isometry3::from_parts(
                    Translation3::new(x, y, size[2] / 2.0),
                    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
                ),
            };
        Self {
            objects: vec![
                object("bottle", [0.1, 0.1, 0.24], 0, 0.0, -0.24, 0.2),
                object("bowl", [0.2, 0.2, 0.1], 20, 0.05, 0.28, -0.3),
                object("book", [0.24, 0.17, 0.04], 40, 0.0, 0.0, 0.1),
            ],
            t_world_mvn: Isometry3::translation(-0.45, 0.0, -TABLE_HEIGHT),
        }
    }

    /// The table with one task object of the physics world (its size; markers on its bounding
    /// box's faces, as tags stuck flat on it would be, the book's on both covers: it is stood
    /// up, and the hand lies on its front) standing at `rest`.
    pub fn task(kind: ObjectKind, rest: Isometry3<f64>) -> Self {
        let spec = ObjectSpec::of(kind);
        let size = spec.size();
        let (first_id, marker) = match kind {
            ObjectKind::Bottle => (0, 0.07),
            // Small enough for the 8 cm sides with their quiet zone.
            ObjectKind::Bowl => (20, 0.068),
            ObjectKind::Book => (40, 0.07),
        };
        Self {
            objects: vec![SceneObject {
                model: calibration::synthetic::marker_box(
                    kind.name(),
                    size,
                    marker,
                    Dictionary::Dict4x4_50,
                    first_id,
                    kind == ObjectKind::Book,
                ),
                size,
                rest,
            }],
            t_world_mvn: Self::tabletop().t_world_mvn,
        }
    }

    /// Where the simulated rig's xArm6 stands: on the table on the demonstrator's side, so that
    /// the human's reach is inside the robot's.
    pub fn t_world_robot_base(&self) -> Isometry3<f64> {
        Isometry3::translation(-0.45, -0.1, 0.0)
    }

    /// How the simulated rig's Allegro hand sits on the flange (the TCP is the palm frame, the
    /// hand model's axes: x out of the palm, z along the fingers): an angled bracket 5 cm long,
    /// so that with the flange pointing down the palm faces down and the fingers point along
    /// the flange's x axis, the way the operator's hand rests over the table.
    pub fn allegro_mount() -> Isometry3<f64> {
        let axes = nalgebra::Matrix3::new(0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0);
        Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.05),
            UnitQuaternion::from_matrix(&axes),
        )
    }

    /// The glove's pelvis frame in the world.
    pub fn t_world_pelvis(&self) -> Isometry3<f64> {
        self.t_world_mvn * Isometry3::translation(0.0, 0.0, drivers::glove::emulator::PELVIS_HEIGHT)
    }

    /// The object called `name`.
    pub fn find(&self, name: &str) -> Option<usize> {
        self.objects.iter().position(|o| o.model.name == name)
    }

    /// The object called `name`, or an error naming the objects there are.
    pub fn named(&self, name: &str) -> crate::Result<usize> {
        self.find(name).ok_or_else(|| Error::NoSuchObject {
            name: name.to_string(),
            available: self.names().iter().map(|n| n.to_string()).collect(),
        })
    }

    pub fn names(&self) -> Vec<&str> {
        self.objects.iter().map(|o| o.model.name.as_str()).collect()
    }
}

/// How far out from the xArm's base axis a task demo may take the flange, m: beyond, in the
/// book's pose, the elbow has to swing faster than the replay's joint speed limit (the xArm6
/// reaches 0.7 m in the best pose).
const ARM_REACH: f64 = 0.57;

/// The demonstrator's script for one episode: pick up `object`, carry it forward, turn it, put it
/// down, let go and withdraw, over `duration` seconds.
#[derive(Debug, Clone)]
pub struct Demonstration {
    pub scene: Scene,
    pub object: usize,
    pub duration: f64,
    /// Right hand segment at rest, at the grasp and where it puts the object down (world).
    hand_rest: Isometry3<f64>,
    hand_grasp: Isometry3<f64>,
    hand_place: Isometry3<f64>,
    /// Where the hand comes to rest at the end (world).
    hand_end: Isometry3<f64>,
    /// Where the hand comes in from (and leaves to) in its own frame: back along the palm's
    /// normal, m (zero: straight from rest).
    approach: Vector3<f64>,
    /// The open hand's finger angles.
    open: HandPose,
    /// Phases (fractions of `duration`): reached, closed, lifting (the grip loaded in between),
    /// carried, opened, leaving (the fingers off the object in between).
    timeline: [f64; 6],
    /// How high the carry arcs over the straight path, m.
    lift: f64,
    /// How far the object falls when let go, m.
    drop: f64,
    /// The grasp's closure and whether it is a pinch (else a power grasp).
    closure: f64,
    pinch: bool,
    /// The closed hand of a task demo, fitted to the object ([`fitted_grasp`]); it replaces the
    /// closure above.
    grasp_shape: Option<HandPose>,
    /// The human hand segment against the palm path (in the segment's frame): a human hand,
    /// smaller than the Allegro, holds the object from closer in.
    hand_offset: Isometry3<f64>,
    /// The paper's task it performs, if it is one.
    task_kind: Option<ObjectKind>,
}

/// The glove's right hand segment in the palm's frame (the segment's axes are not the palm's:
/// x out of the palm, z along the fingers, turned by the hand model's axes).
fn segment_from_palm() -> Isometry3<f64> {
    let axes = UnitQuaternion::from_rotation_matrix(
        &retarget::hand::canonical_to_wrist(HandSide::Right).rotation(),
    );
    Isometry3::from_parts(Translation3::identity(), axes.inverse())
}

/// How far a closed finger's pad presses into the object it holds, m: the fingertip points of
/// the hand model are on the bone's axis, and a grasping pad gives a few millimetres.
const PAD_DEPTH: f64 = 0.004;

/// The points of each digit of the hand model (thumb, index, middle, ring, little), the
/// joint-angle slots of [`HandPose::to_array`] that move them.
const DIGITS: [([HandPoint; 3], std::ops::Range<usize>); 5] = [
    (
        [HandPoint::FirstMcp, HandPoint::FirstIp, HandPoint::FirstTip],
        0..4,
    ),
    (
        [
            HandPoint::SecondPip,
            HandPoint::SecondDip,
            HandPoint::SecondTip,
        ],
        4..8,
    ),
    (
        [
            HandPoint::ThirdPip,
            HandPoint::ThirdDip,
            HandPoint::ThirdTip,
        ],
        8..12,
    ),
    (
        [
            HandPoint::FourthPip,
            HandPoint::FourthDip,
            HandPoint::FourthTip,
        ],
        12..16,
    ),
    (
        [
            HandPoint::FifthPip,
            HandPoint::FifthDip,
            HandPoint::FifthTip,
        ],
        16..20,
    ),
];

/// How deep the deepest of a digit's `digit` points (of `points`, in the frame of the hand
/// segment at `hand`) is inside the object at `object`, m: negative inside, positive outside.
fn deepest(
    digit: &[HandPoint],
    points: &HandPoints,
    hand: &Isometry3<f64>,
    surface: &sim::objects::Surface,
    object: &Isometry3<f64>,
) -> f64 {
    digit
        .iter()
        .map(|&k| surface.signed_distance(object, &(hand * points.get(k))))
        .fold(f64::INFINITY, f64::min)
}

/// The human hand's grasp of `spec` at `object` with the hand segment at `hand` (world): each
/// digit closes on its own from `open` toward `full`, its two proximal joints by one fraction
/// and its two distal ones by another, to where its deepest point presses `PAD_DEPTH` (4 mm) into
/// the object with the least flexion, as a hand closing around something does (or, where it
/// cannot reach the object, as close as it gets). The glove's hand model (the emulator's) gives
/// the points.
pub fn fitted_grasp(
    open: &HandPose,
    full: &HandPose,
    hand: &Isometry3<f64>,
    spec: &ObjectSpec,
    object: &Isometry3<f64>,
) -> HandPose {
    const STEPS: u32 = 40;
    let model = HumanHand::new(HandSide::Right, HandShape::default());
    let surface = spec.surface();
    let (open, full) = (open.to_array(), full.to_array());
    let mut fitted = open;
    for (points, slots) in DIGITS {
        // Proximal joints (abduction and MCP; the thumb's CMC) by `a`, distal ones by `b`.
        let at = |a: f64, b: f64| {
            let mut q = open;
            for (j, i) in slots.clone().enumerate() {
                let c = if j < 2 { a } else { b };
                q[i] = open[i] + c * (full[i] - open[i]);
            }
            q
        };
        let depth = |a: f64, b: f64| {
            let p = model.points(&HandPose::from_array(&at(a, b)));
            deepest(&points, &p, hand, &surface, object)
        };
        let cost = |a: f64, b: f64| (depth(a, b) + PAD_DEPTH).abs() + 0.002 * (a + b);
        let grid = |k: u32| f64::from(k) / f64::from(STEPS);
        let (mut a, mut b, mut best) = (0.0, 0.0, f64::INFINITY);
        for i in 0..=STEPS {
            for j in 0..=STEPS {
                let c = cost(grid(i), grid(j));
                if c < best {
                    (a, b, best) = (grid(i), grid(j), c);
                }
            }
        }
        // Between grid steps: the distal closure at which the pad presses just so.
        let step = 1.0 / f64::from(STEPS);
        let (mut lo, mut hi) = ((b - step).max(0.0), (b + step).min(1.0));
        let pressed = |b: f64| depth(a, b) <= -PAD_DEPTH;
        if !pressed(lo) && pressed(hi) {
            for _ in 0..10 {
                let mid = 0.5 * (lo + hi);
                if pressed(mid) { hi = mid } else { lo = mid }
            }
            b = hi;
        }
        let q = at(a, b);
        fitted[slots.clone()].copy_from_slice(&q[slots]);
    }
    HandPose::from_array(&fitted)
}

/// How many digits must touch an object: two for a pinch (the bowl's rim between the thumb and
/// a finger), three for a power grasp.
fn digits_on(pinch: bool) -> usize {
    if pinch { 2 } else { 3 }
}

/// The palm's points: the carpometacarpal joints and the fingers' knuckles.
const PALM_POINTS: [HandPoint; 9] = [
    HandPoint::FirstCmc,
    HandPoint::SecondCmc,
    HandPoint::ThirdCmc,
    HandPoint::FourthCmc,
    HandPoint::FifthCmc,
    HandPoint::SecondMcp,
    HandPoint::ThirdMcp,
    HandPoint::FourthMcp,
    HandPoint::FifthMcp,
];

/// The fitted grasp ([`fitted_grasp`]) of a hand segment at `hand`, moved toward the object
/// along the palm's normal by the least of 0, 2, …, 30 mm at which `digits` digits touch it
/// (else as far as it goes before the palm's knuckles would sink into it), and that move (in
/// the segment's frame).
fn closer_grasp(
    full: &HandPose,
    digits: usize,
    hand: &Isometry3<f64>,
    spec: &ObjectSpec,
    object: &Isometry3<f64>,
) -> (HandPose, Isometry3<f64>) {
    let model = HumanHand::new(HandSide::Right, HandShape::default());
    let surface = spec.surface();
    let segment = segment_from_palm();
    let mut last = (HandPose::flat(), Isometry3::identity());
    for mm in (0..=30).step_by(2) {
        let offset =
            segment.inverse() * Isometry3::translation(f64::from(mm) * 1e-3, 0.0, 0.0) * segment;
        let at = hand * offset;
        let shape = fitted_grasp(&HandPose::flat(), full, &at, spec, object);
        let points = model.points(&shape);
        let palm_inside = PALM_POINTS
            .iter()
            .any(|&k| surface.signed_distance(object, &(at * points.get(k))) < 0.0);
        if palm_inside && mm > 0 {
            break;
        }
        let touching = DIGITS
            .iter()
            .filter(|(digit, _)| deepest(digit, &points, &at, &surface, object) <= 0.0)
            .count();
        last = (shape, offset);
        if touching >= digits {
            break;
        }
    }
    last
}

/// Smooth 0 → 1 over `[a, b]`.
fn ramp(s: f64, a: f64, b: f64) -> f64 {
    let u = ((s - a) / (b - a)).clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

fn blend(a: &Isometry3<f64>, b: &Isometry3<f64>, u: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        a.translation.vector.lerp(&b.translation.vector, u).into(),
        a.rotation.slerp(&b.rotation, u),
    )
}

/// Moves the task demo's `place` (T_world_object) toward the arm's base at `t_world_base`
/// until it is within the arm's reach, and so is the way out after it (the demonstrator works
/// in the robot's workspace): the hand segment holds the object as the Allegro's palm at
/// `t_object_palm` does (the segment at `segment` in the palm's frame), and leaves it by
/// `back`; five tries at most.
fn within_reach(
    place: &mut Isometry3<f64>,
    t_world_base: &Isometry3<f64>,
    t_object_palm: &Isometry3<f64>,
    segment: &Isometry3<f64>,
    back: &Isometry3<f64>,
) {
    // Where the flange would be too far out, the place comes nearer the arm's base.
    let reach = |place: &Isometry3<f64>| {
        let hand = place * t_object_palm * segment;
        [hand, hand * back]
            .iter()
            .map(|h| {
                let flange = t_world_base.inverse()
                    * h
                    * segment.inverse()
                    * Scene::allegro_mount().inverse();
                flange.translation.vector.xy().norm()
            })
            .fold(0.0, f64::max)
    };
    for _ in 0..5 {
        let excess = reach(place) - ARM_REACH;
        if excess <= 0.0 {
            break;
        }
        let toward = (t_world_base.translation.vector - place.translation.vector)
            .xy()
            .normalize();
        place.translation.x += toward.x * (excess + 1e-3);
        place.translation.y += toward.y * (excess + 1e-3);
    }
}

/// A task demo's phases (fractions of its duration: reached, closed, lifting, carried,
/// opened, leaving), each nominal length jittered by ±20 % from `rng`.
fn task_timeline(rng: &mut StdRng) -> [f64; 6] {
    let mut jitter = |nominal: f64| nominal * rng.random_range(0.8..1.2);
    let reach = jitter(0.25);
    let close = reach + jitter(0.1);
    // The hand holds still a moment once closed, as one does before lifting something
    // heavy: the Allegro, closing under its PD, needs that long to load its grip.
    let lift_at = close + jitter(0.06);
    let carry = lift_at + jitter(0.3);
    let open = carry + jitter(0.1);
    // And once open, so that the fingers are off the object before the hand leaves.
    let leave = open + jitter(0.05);
    // A quarter of the demo at least to withdraw and come back to rest: faster, the arm
    // could not follow.
    let scale = (0.75 / leave).min(1.0);
    [reach, close, lift_at, carry, open, leave].map(|p| p * scale)
}

impl Demonstration {
    pub fn new(scene: Scene, object: usize, duration: f64) -> Self {
        let target = &scene.objects[object];
        // Palm down, fingers pointing away from the demonstrator (+x).
        let palm_down =
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
        let above =
            target.rest.translation.vector + Vector3::new(-0.03, 0.0, target.size[2] / 2.0 + 0.05);
        let hand_grasp = Isometry3::from_parts(
            above.into(),
            palm_down
                * UnitQuaternion::from_axis_angle(
                    &Vector3::z_axis(),
                    target.rest.rotation.angle() * 0.5,
                ),
        );
        let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.6);
        let hand_place = Isometry3::from_parts(
            (above + Vector3::new(0.15, 0.0, 0.0)).into(),
            turn * hand_grasp.rotation,
        );
        let hand_rest = Isometry3::from_parts(Translation3::new(-0.25, -0.3, 0.25), palm_down);
        Self {
            scene,
            object,
            duration,
            hand_rest,
            hand_grasp,
            hand_place,
            hand_end: hand_rest,
            approach: Vector3::zeros(),
            open: HandPose::relaxed(),
            timeline: [0.25, 0.35, 0.35, 0.65, 0.75, 0.75],
            lift: 0.12,
            drop: 0.0,
            closure: 0.7,
            pinch: false,
            grasp_shape: None,
            hand_offset: Isometry3::identity(),
            task_kind: None,
        }
    }

    /// One demonstration of the paper's task with `kind` (§IV), varied by `seed`: the object
    /// starts somewhere on the table at some yaw, the hand grasps it the way the Allegro grasp
    /// of that object holds it ([`sim::grasp::Grasp`]: the human demo is something a robot hand
    /// could do), carries it along an arc of random height to a random place and puts it down:
    /// the bottle upright, the bowl upright, the book stood on a short edge. Timing varies by
    /// some ±20 % per phase.
    pub fn for_task(kind: ObjectKind, seed: u64, duration: f64) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let spec = ObjectSpec::of(kind);
        // The book lies across the table (its length along y): turned to stand about its
        // width from lying along x, the xArm's wrist passes near its singularity on the way
        // (joint 4 past 1.5 rad/s in most of 20 demos); and turned the other way round (−90°)
        // it stands less often in the Allegro's pinch (0 of 20 robot demos, against 11).
        let across = if kind == ObjectKind::Book {
            std::f64::consts::FRAC_PI_2
        } else {
            0.0
        };
        let start = spec.resting_at(
            rng.random_range(-0.02..0.08),
            rng.random_range(-0.22..-0.08),
            rng.random_range(-0.5..0.5) + across,
        );
        let scene = Scene::task(kind, start);
        let heading: f64 = rng.random_range(-0.6..0.9);
        let distance = rng.random_range(0.08..0.18);
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.random_range(-0.5..0.5));
        // The book is let go 3.5 cm above the table: the Allegro's pinch across its width
        // lets it slide some 2.5 cm down on the way, and a book still held as its edge meets
        // the table is pushed along in the fingers (lying along x, robot demos of seeds
        // 100–119: let go at 1 cm, 14 of 20 stood but 6–7 cm off the demo's place; at 3.5 cm
        // 15 stood within 5 cm, and 15 of seeds 200–219; at 4.5 cm 9, more toppling).
        let drop = if kind == ObjectKind::Book { 0.035 } else { 0.0 };
        let mut place = Isometry3::from_parts(
            Translation3::new(
                start.translation.x + distance * heading.cos(),
                start.translation.y + distance * heading.sin(),
                start.translation.z,
            ),
            yaw * start.rotation,
        );
        if kind == ObjectKind::Book {
            // Stood on a short edge, turned a quarter about its width (the axis of the pinch
            // across it): the −x end down, the +x end up. Stood on a long edge, one of the two
            // the hand holds would be the one it stands on.
            place.rotation *=
                UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -std::f64::consts::FRAC_PI_2);
            place.translation.z = spec.size()[0] / 2.0 + drop;
        }
        let grasp = sim::grasp::Grasp::for_object(&spec);
        let segment = segment_from_palm();
        let axes = segment.rotation.inverse();
        let hand_grasp = start * grasp.t_object_palm * segment;
        let approach = axes * grasp.approach;
        let back = Isometry3::from_parts(Translation3::from(-approach), UnitQuaternion::identity());
        within_reach(
            &mut place,
            &scene.t_world_robot_base(),
            &grasp.t_object_palm,
            &segment,
            &back,
        );
        let hand_place = place * grasp.t_object_palm * segment;
        // At rest the hand is already turned the way it will grasp (the arm's wrist would
        // otherwise have to turn faster than it may on the way).
        let hand_rest = Isometry3::from_parts(
            Translation3::new(
                -0.12 + rng.random_range(-0.03..0.03),
                -0.3 + rng.random_range(-0.03..0.03),
                0.25 + rng.random_range(-0.03..0.03),
            ),
            hand_grasp.rotation,
        );
        let pinch = kind == ObjectKind::Bowl;
        // The thumb's path: toward the index for a pinch, around the object for a power grasp;
        // the fingers may close as far as a fist.
        let full = HandPose {
            thumb: if pinch {
                HandPose::pinch().thumb
            } else {
                HandPose::power_grasp(1.0).thumb
            },
            ..HandPose::power_grasp(1.0)
        };
        let (grasp_shape, hand_offset) =
            closer_grasp(&full, digits_on(pinch), &hand_grasp, &spec, &start);
        let timeline = task_timeline(&mut rng);
        Self {
            scene,
            object: 0,
            duration,
            hand_rest,
            hand_grasp,
            hand_place,
            // Back at rest the hand stays turned the way it put the object down: turning back
            // on the way, the arm's wrist would have to turn faster than it may.
            hand_end: Isometry3::from_parts(hand_rest.translation, hand_place.rotation),
            // Straight in the way the grasp comes in (along the palm's normal but for the
            // bowl's), the hand open flat, as one comes at a large object.
            approach,
            open: HandPose::flat(),
            timeline,
            lift: rng.random_range(0.08..0.16),
            drop,
            closure: match kind {
                ObjectKind::Bottle => 0.75,
                ObjectKind::Bowl => 0.6,
                ObjectKind::Book => 0.65,
            } + rng.random_range(-0.05..0.05),
            // The bowl's rim between thumb and fingers.
            pinch,
            grasp_shape: Some(grasp_shape),
            hand_offset,
            task_kind: Some(kind),
        }
    }

    /// "pick up the bottle, turn it and put it down".
    pub fn task(&self) -> String {
        match self.task_kind {
            Some(kind) => task_description(kind).to_string(),
            None => format!(
                "pick up the {}, turn it and put it down",
                self.scene.objects[self.object].model.name
            ),
        }
    }

    /// The demonstration's progress at `t`, 0 … 1.
    pub fn phase(&self, t: f64) -> f64 {
        (t / self.duration).clamp(0.0, 1.0)
    }

    /// The paper's task it performs, if it is one.
    pub fn task_kind(&self) -> Option<ObjectKind> {
        self.task_kind
    }

    /// How far the hand has closed at `t`: 0 open … 1 the grasp's closure.
    pub fn grip(&self, t: f64) -> f64 {
        let s = self.phase(t);
        let [reach, close, _, carry, open_at, _] = self.timeline;
        ramp(s, reach, close) * (1.0 - ramp(s, carry, open_at))
    }

    /// Where the palm is at `t` (world; x out of the palm, z along the fingers, as the Allegro's
    /// palm frame): the hand segment turned by the hand model's axes.
    pub fn palm(&self, t: f64) -> Isometry3<f64> {
        self.hand_path(t).1 * segment_from_palm().inverse()
    }

    /// The right hand's finger pose and segment pose (world) at `t`.
    pub fn right_hand(&self, t: f64) -> (HandPose, Isometry3<f64>) {
        let (fingers, segment) = self.hand_path(t);
        (fingers, segment * self.hand_offset)
    }

    /// The finger pose, and the hand segment's pose on the palm's path (before
    /// `hand_offset`).
    fn hand_path(&self, t: f64) -> (HandPose, Isometry3<f64>) {
        let s = self.phase(t);
        let [reach, _, lift_at, carry, _, leave] = self.timeline;
        let closure = self.grip(t);
        let shape = match self.grasp_shape {
            Some(shape) => shape,
            None if self.pinch => HandPose::pinch(),
            None => HandPose::power_grasp(self.closure),
        };
        let (open, closed) = (self.open.to_array(), shape.to_array());
        let mut fingers = [0.0; 20];
        for i in 0..20 {
            fingers[i] = open[i] + closure * (closed[i] - open[i]);
        }
        let back = Isometry3::from_parts(
            Translation3::from(-self.approach),
            UnitQuaternion::identity(),
        );
        let approaching = self.approach.norm() > 0.0;
        // Over the pre-grasp (and the retreat) the hand passes 10 cm higher first, clear of
        // the object, as one reaches over a bowl's rim.
        let over = |pose: Isometry3<f64>| Translation3::new(0.0, 0.0, 0.1) * pose;
        let pose = if s < reach {
            let pregrasp = self.hand_grasp * back;
            let (a, b) = (0.5 * reach, 0.8 * reach);
            if approaching && s < a {
                blend(&self.hand_rest, &over(pregrasp), ramp(s, 0.0, a))
            } else if approaching && s < b {
                blend(&over(pregrasp), &pregrasp, ramp(s, a, b))
            } else if approaching {
                blend(&pregrasp, &self.hand_grasp, ramp(s, b, reach))
            } else {
                blend(&self.hand_rest, &self.hand_grasp, ramp(s, 0.0, reach))
            }
        } else if s < carry {
            let u = ramp(s, lift_at, carry);
            let mut p = blend(&self.hand_grasp, &self.hand_place, u);
            p.translation.vector.z += self.lift * (std::f64::consts::PI * u).sin();
            p
        } else if approaching {
            // Out the way it came in, up, then back to rest.
            let retreat = self.hand_place * back;
            let (a, b) = (leave + 0.25 * (1.0 - leave), leave + 0.4 * (1.0 - leave));
            if s < a {
                blend(&self.hand_place, &retreat, ramp(s, leave, a))
            } else if s < b {
                blend(&retreat, &over(retreat), ramp(s, a, b))
            } else {
                blend(&over(retreat), &self.hand_end, ramp(s, b, 1.0))
            }
        } else {
            blend(&self.hand_place, &self.hand_end, ramp(s, leave, 1.0))
        };
        (HandPose::from_array(&fingers), pose)
    }

    /// Every object's pose at `t` (T_world_object), in scene order.
    pub fn object_poses(&self, t: f64) -> Vec<Isometry3<f64>> {
        let s = self.phase(t);
        let carried = &self.scene.objects[self.object];
        let grip = self.hand_grasp.inverse() * carried.rest;
        let [_, close, _, carry, _, _] = self.timeline;
        let held = if s < close {
            carried.rest
        } else if s < carry {
            self.hand_path(t).1 * grip
        } else {
            Translation3::new(0.0, 0.0, -self.drop) * self.hand_place * grip
        };
        self.scene
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| if i == self.object { held } else { o.rest })
            .collect()
    }

    /// What the cameras see at `t`: the objects and the demonstrator's gloved right hand and
    /// forearm, which hide the markers behind them.
    pub fn surfaces(&self, t: f64) -> Vec<Surface> {
        let mut surfaces: Vec<Surface> = self
            .object_poses(t)
            .iter()
            .zip(&self.scene.objects)
            .flat_map(|(pose, o)| o.surfaces(pose))
            .collect();
        let (fingers, segment) = self.right_hand(t);
        surfaces.extend(hand_surfaces(&fingers, &segment));
        surfaces
    }
}

/// The grey level of the mocap glove and the suit's sleeve (dark fabric).
const GLOVE_LEVEL: u8 = 60;

/// The grey levels of the Allegro's links (black anodised) and of its fingertips' pads.
const ALLEGRO_LEVEL: u8 = 35;
const ALLEGRO_TIP_LEVEL: u8 = 110;

/// What the cameras see of the Allegro in the physics world: its palm's and finger links' boxes,
/// and each rounded fingertip as the cube around its ball (the renderer draws flat surfaces).
/// The xArm's links are not drawn: the world does not have them.
pub fn allegro_surfaces(parts: &[sim::HandPart]) -> Vec<Surface> {
    let mut out = Vec::new();
    for part in parts {
        let (size, level, pose) = match part {
            sim::HandPart::Box { pose, size } => (*size, ALLEGRO_LEVEL, *pose),
            sim::HandPart::Tip { centre, radius } => (
                [2.0 * radius; 3],
                ALLEGRO_TIP_LEVEL,
                Isometry3::translation(centre.x, centre.y, centre.z),
            ),
        };
        if let Ok(faces) = calibration::synthetic::plain_box(size, level, &pose) {
            out.extend(faces);
        }
    }
    out
}

/// A gloved right hand with its finger pose, the hand segment at `segment` (world), and its
/// forearm, as the renderer's flat surfaces: each finger bone a square rod 1.8 cm thick, the palm
/// a plate 2.4 cm thick, the forearm a 25 cm box behind the wrist. Only what hides markers
/// matters here, not what the hand looks like.
pub fn hand_surfaces(fingers: &HandPose, segment: &Isometry3<f64>) -> Vec<Surface> {
    use HandPoint as P;
    let points = HumanHand::new(HandSide::Right, HandShape::default()).points(fingers);
    let at = |p: P| segment * points.get(p);
    let wrist = segment * nalgebra::Point3::origin();
    // The palm's axes: across the knuckles, toward them from the heel, and their normal.
    let knuckles = nalgebra::center(&at(P::SecondMcp), &at(P::FifthMcp));
    let heel = nalgebra::center(&at(P::SecondCmc), &at(P::FifthCmc));
    let across = (at(P::SecondMcp) - at(P::FifthMcp)).normalize();
    let along = (knuckles - heel).normalize();
    let normal = across.cross(&along).normalize();
    let frame = |x: Vector3<f64>, y: Vector3<f64>, centre: nalgebra::Point3<f64>| {
        let y = (y - x * x.dot(&y)).normalize();
        Isometry3::from_parts(
            Translation3::from(centre.coords),
            UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
                nalgebra::Matrix3::from_columns(&[x, y, x.cross(&y)]),
            )),
        )
    };
    let mut out = Vec::new();
    let mut plain = |w: f64, h: f64, pose: Isometry3<f64>| {
        if let Ok(surface) = Surface::plain(w, h, GLOVE_LEVEL, pose) {
            out.push(surface);
        }
    };
    let bones = [
        (P::FirstCmc, P::FirstMcp),
        (P::FirstMcp, P::FirstIp),
        (P::FirstIp, P::FirstTip),
        (P::SecondMcp, P::SecondPip),
        (P::SecondPip, P::SecondDip),
        (P::SecondDip, P::SecondTip),
        (P::ThirdMcp, P::ThirdPip),
        (P::ThirdPip, P::ThirdDip),
        (P::ThirdDip, P::ThirdTip),
        (P::FourthMcp, P::FourthPip),
        (P::FourthPip, P::FourthDip),
        (P::FourthDip, P::FourthTip),
        (P::FifthMcp, P::FifthPip),
        (P::FifthPip, P::FifthDip),
        (P::FifthDip, P::FifthTip),
    ];
    for (a, b) in bones {
        let (a, b) = (at(a), at(b));
        let length = (b - a).norm();
        if length < 1e-6 {
            continue;
        }
        let d = (b - a) / length;
        let mid = nalgebra::center(&a, &b);
        // A bone is a square rod 1.8 cm thick: four faces, each facing out (the renderer
        // draws a surface from its front only).
        let side = if (normal.cross(&d)).norm() > 0.1 {
            normal
        } else {
            across
        };
        let side = (side - d * d.dot(&side)).normalize();
        for axis in [side, -side, d.cross(&side), -d.cross(&side)] {
            plain(length, 0.018, frame(d, axis.cross(&d), mid + axis * 0.009));
        }
    }
    // The palm: a plate, its two faces facing out.
    let centre = nalgebra::center(&knuckles, &heel);
    let (width, length) = (
        (at(P::SecondMcp) - at(P::FifthMcp)).norm() + 0.02,
        (knuckles - heel).norm() + 0.02,
    );
    plain(width, length, frame(across, along, centre + normal * 0.012));
    plain(length, width, frame(along, across, centre - normal * 0.012));
    // The forearm back from the wrist, 7 cm across the palm's width and 5 cm thick: each face,
    // `offset` out along `axis` and facing that way, spans the arm's length and `size`.
    let (arm, width, thickness) = (0.25, 0.07, 0.05);
    let middle = wrist - along * (arm / 2.0);
    for (axis, offset, size) in [
        (normal, thickness / 2.0, width),
        (-normal, thickness / 2.0, width),
        (across, width / 2.0, thickness),
        (-across, width / 2.0, thickness),
    ] {
        plain(
            arm,
            size,
            frame(along, axis.cross(&along), middle + axis * offset),
        );
    }
    out
}

/// The demonstration on a clock that starts at `epoch` (before it the hand rests): the glove
/// emulator, the cameras and the object of a teleop recording share it.
#[derive(Debug, Clone)]
pub struct EpochScript {
    pub demo: Arc<Demonstration>,
    /// Set when the recording starts; until then the hand rests.
    pub epoch: Arc<OnceLock<Instant>>,
}

impl EpochScript {
    /// Seconds of the demonstration now (negative before its start).
    pub fn now(&self) -> f64 {
        let Some(&epoch) = self.epoch.get() else {
            return -1.0;
        };
        let now = Instant::now();
        if now >= epoch {
            now.duration_since(epoch).as_secs_f64()
        } else {
            -epoch.duration_since(now).as_secs_f64()
        }
    }
}

impl HandScript for EpochScript {
    fn hands_at(&self, _emulator_t: f64) -> [(HandSide, HandPose, Isometry3<f64>); 2] {
        self.demo.hands_at(self.now().max(0.0))
    }
}

/// Where the task object is while the robot handles it.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Held {
    Resting(Isometry3<f64>),
    /// Moves rigidly with the robot hand: the object in the TCP frame.
    Grasped(Isometry3<f64>),
}

/// Where the task object is held, and the poses of the last pulses.
type WorldState = (Held, BTreeMap<u64, Vec<Isometry3<f64>>>);

/// The tabletop of a simulated teleop recording: the other objects rest, and the task object
/// moves with the robot. Between the demonstration's grasp and release (when the scripted
/// operator's hand closes and opens) it moves rigidly with the arm's true TCP, as read from the
/// xArm emulator; released, it settles upright on the table where the robot left it. This is a
/// kinematic grasp, not physics: contacts and slip belong to the physics world of the simulated
/// rig.
pub struct TeleopWorld {
    pub script: EpochScript,
    /// T_world_base of the arm.
    pub t_world_base: Isometry3<f64>,
    /// The arm's true TCP in its base frame now.
    tcp: Box<dyn Fn() -> Isometry3<f64> + Send + Sync>,
    /// The poses of each pulse, worked out once (by the first camera that renders it).
    state: Mutex<WorldState>,
}

impl std::fmt::Debug for TeleopWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TeleopWorld")
            .field("t_world_base", &self.t_world_base)
            .finish_non_exhaustive()
    }
}

impl TeleopWorld {
    pub fn new(
        script: EpochScript,
        t_world_base: Isometry3<f64>,
        tcp: Box<dyn Fn() -> Isometry3<f64> + Send + Sync>,
    ) -> Self {
        let demo = &script.demo;
        let rest = demo.scene.objects[demo.object].rest;
        Self {
            script,
            t_world_base,
            tcp,
            state: Mutex::new((Held::Resting(rest), BTreeMap::new())),
        }
    }

    /// Every object's pose at capture pulse `pulse`, worked out when first asked for (at that
    /// moment's demonstration time and TCP).
    pub fn poses(&self, pulse: u64) -> Vec<Isometry3<f64>> {
        let mut state = self.state.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(poses) = state.1.get(&pulse) {
            return poses.clone();
        }
        let demo = &self.script.demo;
        let s = demo.phase(self.script.now());
        let [_, close, _, carry, _, _] = demo.timeline;
        let tcp = self.t_world_base * (self.tcp)();
        let carried = &demo.scene.objects[demo.object];
        state.0 = match state.0 {
            Held::Resting(pose) if (close..carry).contains(&s) => {
                Held::Grasped(tcp.inverse() * pose)
            }
            Held::Grasped(grip) if s >= carry => {
                Held::Resting(settle(&(tcp * grip), carried.size[2] / 2.0))
            }
            held => held,
        };
        let held = match state.0 {
            Held::Resting(pose) => pose,
            Held::Grasped(grip) => tcp * grip,
        };
        let poses: Vec<Isometry3<f64>> = demo
            .scene
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| if i == demo.object { held } else { o.rest })
            .collect();
        state.1.insert(pulse, poses.clone());
        // Cameras render pulses close together: the last few are enough.
        while state.1.len() > 64 {
            state.1.pop_first();
        }
        poses
    }

    pub fn surfaces(&self, pulse: u64) -> Vec<Surface> {
        self.poses(pulse)
            .iter()
            .zip(&self.script.demo.scene.objects)
            .flat_map(|(pose, o)| o.surfaces(pose))
            .collect()
    }
}

/// A released object on the table: upright, its bottom on the table top, its yaw kept.
pub fn settle(pose: &Isometry3<f64>, half_height: f64) -> Isometry3<f64> {
    let x = pose.rotation * Vector3::x();
    let yaw = x.y.atan2(x.x);
    Isometry3::from_parts(
        Translation3::new(pose.translation.x, pose.translation.y, half_height),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

impl HandScript for Demonstration {
    fn hands_at(&self, t: f64) -> [(HandSide, HandPose, Isometry3<f64>); 2] {
        let to_mvn = self.scene.t_world_mvn.inverse();
        let (fingers, right) = self.right_hand(t);
        // The left hand hangs by the body, relaxed.
        let left = Isometry3::from_parts(
            Translation3::new(-0.45, 0.3, -0.05),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), -std::f64::consts::FRAC_PI_2),
        );
        [
            (HandSide::Right, fingers, to_mvn * right),
            (HandSide::Left, HandPose::relaxed(), to_mvn * left),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use retarget::geometry::Transform;
    use retarget::repr::{RobotActionFrame, Trajectory};
    use retarget::robots::AllegroJoints;

    #[test]
    fn the_carried_object_moves_with_the_hand_and_comes_to_rest() {
        let scene = Scene::tabletop();
        let bottle = scene.find("bottle").unwrap_or(0);
        let demo = Demonstration::new(scene, bottle, 6.0);
        let start = demo.object_poses(0.0);
        let end = demo.object_poses(6.0);
        // The bottle moved about 15 cm forward and turned; the others stayed.
        let moved = end[bottle].translation.vector - start[bottle].translation.vector;
        assert!(
            moved.x > 0.12 && moved.x < 0.18 && moved.y.abs() < 0.03,
            "moved {moved}"
        );
        assert!((end[bottle].rotation.angle_to(&start[bottle].rotation) - 0.6).abs() < 1e-9);
        assert!((end[bottle].translation.z - start[bottle].translation.z).abs() < 1e-12);
        for i in (0..3).filter(|&i| i != bottle) {
            assert_eq!(start[i], end[i]);
        }
        // While carried, the grip is rigid.
        let grip = |t: f64| demo.right_hand(t).1.inverse() * demo.object_poses(t)[bottle];
        let (a, b) = (grip(2.5), grip(3.5));
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-9);
        // The hand ends where it started.
        assert!(
            (demo.right_hand(0.0).1.translation.vector - demo.right_hand(6.0).1.translation.vector)
                .norm()
                < 1e-12
        );
    }

    /// Every task demo's palm path is one the xArm can follow at the demo's pace, or at 0.8 of
    /// it now and then (as `rig eval` slows a replay down): its flange's inverse kinematics stays
    /// within the joint limits and the replay's joint speed limit at 30 Hz, as `rig replay`'s
    /// pre-flight checks it.
    #[test]
    fn the_arm_can_follow_every_task_demo_at_its_pace() {
        let arm = retarget::robots::XArm6::builtin().unwrap_or_else(|e| panic!("{e}"));
        let rate = 30.0;
        let (mut refused, mut slowed) = (Vec::new(), Vec::new());
        for kind in ObjectKind::ALL {
            for seed in 0..20 {
                let demo = Demonstration::for_task(kind, seed, 10.0);
                let t_base_world = demo.scene.t_world_robot_base().inverse();
                let frames: Vec<RobotActionFrame> = (0..=(10.0 * rate) as usize)
                    .map(|k| {
                        let flange = t_base_world
                            * demo.palm(k as f64 / rate)
                            * Scene::allegro_mount().inverse();
                        RobotActionFrame {
                            wrist: Transform::from_isometry(flange),
                            hand: AllegroJoints::home(),
                        }
                    })
                    .collect();
                let trajectory = Trajectory::new(rate, frames).unwrap_or_else(|e| panic!("{e}"));
                let initial = arm
                    .inverse_kinematics(
                        &trajectory.frames()[0].wrist.relabel(),
                        &drivers::xarm::emulator::EmulatorConfig::default().initial_joints,
                        &Default::default(),
                    )
                    .unwrap_or_else(|e| panic!("{} seed {seed}: {e}", kind.name()));
                let at = |speed: f64| {
                    let config = teleop::replay::ReplayConfig {
                        speed,
                        ..Default::default()
                    };
                    teleop::replay::preflight(&trajectory, &initial, &config)
                        .map_err(|e| format!("{} seed {seed} at {speed}×: {e:#}", kind.name()))
                };
                if let Err(e) = at(1.0) {
                    slowed.push(e);
                    if let Err(e) = at(0.8) {
                        refused.push(e);
                    }
                }
            }
        }
        assert!(refused.is_empty(), "{}", refused.join("\n"));
        // 5 of 60 at most: these are the odd ones, not the rule.
        assert!(slowed.len() <= 5, "{}", slowed.join("\n"));
    }

    /// The task demos' hand closes on the object: while it is carried, at least three digits of
    /// every demo touch it, none deeper than a pad gives.
    #[test]
    fn the_human_hand_closes_on_the_object_it_carries() {
        let model = HumanHand::new(HandSide::Right, HandShape::default());
        for kind in ObjectKind::ALL {
            let spec = ObjectSpec::of(kind);
            let surface = spec.surface();
            for seed in 0..4 {
                let demo = Demonstration::for_task(kind, seed, 10.0);
                let [_, _, lift_at, carry, _, _] = demo.timeline;
                let t = 0.5 * (lift_at + carry) * demo.duration;
                assert!((demo.grip(t) - 1.0).abs() < 1e-9);
                let (fingers, hand) = demo.right_hand(t);
                let object = demo.object_poses(t)[0];
                let points = model.points(&fingers);
                let depths: Vec<f64> = DIGITS
                    .iter()
                    .map(|(digit, _)| deepest(digit, &points, &hand, &surface, &object))
                    .collect();
                let touching = depths.iter().filter(|&&d| d <= 0.0).count();
                assert!(
                    touching >= digits_on(demo.pinch),
                    "{} seed {seed}: digits' depths {depths:?} m",
                    kind.name()
                );
                assert!(
                    depths.iter().all(|&d| d > -PAD_DEPTH - 1e-3),
                    "{} seed {seed}: a digit {depths:?} m deep",
                    kind.name()
                );
            }
        }
    }

    #[test]
    fn every_object_carries_markers_of_its_own() {
        let mut ids = std::collections::BTreeSet::new();
        let mut count = 0;
        for o in Scene::tabletop().objects {
            assert!(o.model.markers.len() >= 2, "{}", o.model.name);
            ids.extend(o.model.markers.iter().map(|m| m.id));
            count += o.model.markers.len();
        }
        assert_eq!(ids.len(), count, "marker ids are shared between objects");
    }

    /// The book, stood up, shows both covers: each carries two markers, flat on it and facing
    /// out (a marker turned the wrong way round would be seen mirrored, a different id or none).
    #[test]
    fn the_book_is_tagged_on_both_covers() {
        let spec = ObjectSpec::book();
        let scene = Scene::task(ObjectKind::Book, spec.resting_at(0.0, 0.0, 0.0));
        let half = spec.size()[2] / 2.0;
        let facing = |out: f64| {
            scene.objects[0]
                .model
                .markers
                .iter()
                .filter(|m| {
                    let normal = m.t_object_marker.rotation * Vector3::z();
                    (normal.z - out).abs() < 1e-9
                        && (m.t_object_marker.translation.z - out * (half + 0.0005)).abs() < 1e-9
                })
                .map(|m| m.id)
                .collect::<Vec<_>>()
        };
        assert_eq!(facing(1.0), [40, 41]);
        assert_eq!(facing(-1.0), [42, 43]);
        // The bottle and the bowl stand on their bottoms, which stay bare.
        for kind in [ObjectKind::Bottle, ObjectKind::Bowl] {
            let scene = Scene::task(kind, ObjectSpec::of(kind).resting_at(0.0, 0.0, 0.0));
            assert!(
                scene.objects[0]
                    .model
                    .markers
                    .iter()
                    .all(|m| (m.t_object_marker.rotation * Vector3::z()).z > -0.5)
            );
        }
    }

    #[test]
    fn task_demonstrations_succeed_by_the_papers_criteria_and_vary_with_the_seed() {
        for kind in ObjectKind::ALL {
            let demo = Demonstration::for_task(kind, 7, 8.0);
            let trajectory: Vec<(f64, Isometry3<f64>)> = (0..=240)
                .map(|k| {
                    let t = k as f64 / 30.0;
                    (t, demo.object_poses(t)[0])
                })
                .collect();
            let spec = ObjectSpec::of(kind);
            let outcome =
                sim::tasks::evaluate(&spec, &trajectory, &sim::tasks::Criteria::default());
            assert!(outcome.success, "{}: {outcome:?}", kind.name());
            assert!(demo.task().starts_with(kind.name()));
            // The same seed gives the same demonstration, another seed another one.
            let again = Demonstration::for_task(kind, 7, 8.0);
            let other = Demonstration::for_task(kind, 8, 8.0);
            assert_eq!(again.object_poses(4.0), demo.object_poses(4.0));
            assert_ne!(other.object_poses(8.0), demo.object_poses(8.0));
        }
    }
}
