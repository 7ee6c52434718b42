//! A human hand model: the 25-point skeleton of ParaHome / Xsens MVN (the wrist and 24 finger
//! points) driven by joint angles.
//!
//! The model is built in its canonical frame ([`HandModel`](crate::geometry::HandModel)), which
//! has the Allegro palm's axes: +z from the wrist toward the fingers, +x out of the palm (palmar),
//! y = z × x, so that for a right hand +y points to the thumb side. Points of the action and
//! demonstration vectors are in the mocap wrist frame ([`Wrist`](crate::geometry::Wrist), the MVN
//! hand segment frame); [`canonical_to_wrist`] relates the two. In the MVN T-pose a right hand
//! points its fingers along −y of the mocap world with the palm down and the thumb forward, so
//! z_model = −y_wrist, x_model = −z_wrist, y_model = +x_wrist; a left hand has
//! z_model = +y_wrist, x_model = −z_wrist, y_model = −x_wrist.
//!
//! Joint angles (radians): each long finger has an abduction at the knuckle (MCP; positive toward
//! the thumb side) and flexions at MCP, PIP and DIP (positive closes the hand); the metacarpals are
//! rigid in the palm. The thumb has opposition and abduction at its carpometacarpal joint (CMC)
//! and flexions at MCP and IP. A left hand is the mirror image of the right hand with the same
//! angles.

use nalgebra::{Matrix3, Point3, Rotation3, Unit, Vector3};
use serde::{Deserialize, Serialize};

use crate::geometry::{HandModel, Transform, Wrist};
use crate::robots::HandSide;

/// The 24 finger points in ParaHome / Xsens MVN order (index 0 of the 25-point skeleton is the
/// wrist, so `HandPoint::FirstCmc` is skeleton point 1). First = thumb, Second = index,
/// Third = middle, Fourth = ring, Fifth = little.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(usize)]
pub enum HandPoint {
    FirstCmc = 0,
    SecondCmc,
    ThirdCmc,
    FourthCmc,
    FifthCmc,
    FifthMcp,
    FifthPip,
    FifthDip,
    FifthTip,
    FourthMcp,
    FourthPip,
    FourthDip,
    FourthTip,
    ThirdMcp,
    ThirdPip,
    ThirdDip,
    ThirdTip,
    SecondMcp,
    SecondPip,
    SecondDip,
    SecondTip,
    FirstMcp,
    FirstIp,
    FirstTip,
}

impl HandPoint {
    /// All 24, in order.
    pub const ALL: [HandPoint; 24] = [
        HandPoint::FirstCmc,
        HandPoint::SecondCmc,
        HandPoint::ThirdCmc,
        HandPoint::FourthCmc,
        HandPoint::FifthCmc,
        HandPoint::FifthMcp,
        HandPoint::FifthPip,
        HandPoint::FifthDip,
        HandPoint::FifthTip,
        HandPoint::FourthMcp,
        HandPoint::FourthPip,
        HandPoint::FourthDip,
        HandPoint::FourthTip,
        HandPoint::ThirdMcp,
        HandPoint::ThirdPip,
        HandPoint::ThirdDip,
        HandPoint::ThirdTip,
        HandPoint::SecondMcp,
        HandPoint::SecondPip,
        HandPoint::SecondDip,
        HandPoint::SecondTip,
        HandPoint::FirstMcp,
        HandPoint::FirstIp,
        HandPoint::FirstTip,
    ];

    /// The five fingertips: thumb, index, middle, ring, little.
    pub const TIPS: [HandPoint; 5] = [
        HandPoint::FirstTip,
        HandPoint::SecondTip,
        HandPoint::ThirdTip,
        HandPoint::FourthTip,
        HandPoint::FifthTip,
    ];

    /// The point's name as ParaHome and MVN spell it (without the side prefix).
    pub fn name(self) -> &'static str {
        HAND_POINT_NAMES[self as usize]
    }
}

/// Names of the 24 finger points in order.
pub const HAND_POINT_NAMES: [&str; 24] = [
    "FirstCMC",
    "SecondCMC",
    "ThirdCMC",
    "FourthCMC",
    "FifthCMC",
    "FifthMCP",
    "FifthPIP",
    "FifthDIP",
    "FifthTip",
    "FourthMCP",
    "FourthPIP",
    "FourthDIP",
    "FourthTip",
    "ThirdMCP",
    "ThirdPIP",
    "ThirdDIP",
    "ThirdTip",
    "SecondMCP",
    "SecondPIP",
    "SecondDIP",
    "SecondTip",
    "FirstMCP",
    "IP",
    "FirstTip",
];

/// The 24 finger points of one hand, in ParaHome order, in one frame (the wrist at its origin).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct HandPoints(pub [Point3<f64>; 24]);

impl HandPoints {
    pub fn get(&self, point: HandPoint) -> &Point3<f64> {
        &self.0[point as usize]
    }

    /// Distance between two points of the hand, in metres.
    pub fn distance(&self, a: HandPoint, b: HandPoint) -> f64 {
        (self.get(a) - self.get(b)).norm()
    }

    /// The same points mapped by a rotation about the wrist.
    pub fn rotated(&self, rotation: &Rotation3<f64>) -> Self {
        Self(self.0.map(|p| rotation * p))
    }
}

impl Default for HandPoints {
    fn default() -> Self {
        Self([Point3::origin(); 24])
    }
}

/// The Xsens MVN finger segments of one hand, in streaming order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(usize)]
pub enum FingerSegment {
    Carpus = 0,
    FirstMetacarpal,
    FirstProximal,
    FirstDistal,
    SecondMetacarpal,
    SecondProximal,
    SecondMiddle,
    SecondDistal,
    ThirdMetacarpal,
    ThirdProximal,
    ThirdMiddle,
    ThirdDistal,
    FourthMetacarpal,
    FourthProximal,
    FourthMiddle,
    FourthDistal,
    FifthMetacarpal,
    FifthProximal,
    FifthMiddle,
    FifthDistal,
}

impl FingerSegment {
    /// All 20, in streaming order.
    pub const ALL: [FingerSegment; 20] = [
        FingerSegment::Carpus,
        FingerSegment::FirstMetacarpal,
        FingerSegment::FirstProximal,
        FingerSegment::FirstDistal,
        FingerSegment::SecondMetacarpal,
        FingerSegment::SecondProximal,
        FingerSegment::SecondMiddle,
        FingerSegment::SecondDistal,
        FingerSegment::ThirdMetacarpal,
        FingerSegment::ThirdProximal,
        FingerSegment::ThirdMiddle,
        FingerSegment::ThirdDistal,
        FingerSegment::FourthMetacarpal,
        FingerSegment::FourthProximal,
        FingerSegment::FourthMiddle,
        FingerSegment::FourthDistal,
        FingerSegment::FifthMetacarpal,
        FingerSegment::FifthProximal,
        FingerSegment::FifthMiddle,
        FingerSegment::FifthDistal,
    ];
}

/// The points of each long finger from the base: CMC, MCP, PIP, DIP, tip (index, middle, ring,
/// little).
pub const FINGER_CHAINS: [[HandPoint; 5]; 4] = [
    [
        HandPoint::SecondCmc,
        HandPoint::SecondMcp,
        HandPoint::SecondPip,
        HandPoint::SecondDip,
        HandPoint::SecondTip,
    ],
    [
        HandPoint::ThirdCmc,
        HandPoint::ThirdMcp,
        HandPoint::ThirdPip,
        HandPoint::ThirdDip,
        HandPoint::ThirdTip,
    ],
    [
        HandPoint::FourthCmc,
        HandPoint::FourthMcp,
        HandPoint::FourthPip,
        HandPoint::FourthDip,
        HandPoint::FourthTip,
    ],
    [
        HandPoint::FifthCmc,
        HandPoint::FifthMcp,
        HandPoint::FifthPip,
        HandPoint::FifthDip,
        HandPoint::FifthTip,
    ],
];

/// A segment's frame: origin at the joint at its base, orientation of its axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SegmentFrame {
    pub origin: Point3<f64>,
    pub rotation: Rotation3<f64>,
}

/// The rotation from the model's canonical frame to the mocap wrist frame for one side.
pub fn canonical_to_wrist(side: HandSide) -> Transform<Wrist, HandModel> {
    // Columns: the model's x, y, z axes in wrist coordinates.
    let m = match side {
        HandSide::Right => Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, -1.0, -1.0, 0.0, 0.0),
        HandSide::Left => Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, 1.0, -1.0, 0.0, 0.0),
    };
    Transform::from_rotation(Vector3::zeros(), &Rotation3::from_matrix_unchecked(m))
}

/// Lengths and knuckle positions of one long finger, in the canonical frame of a right hand.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FingerShape {
    /// Carpometacarpal point (base of the metacarpal), metres.
    pub cmc: [f64; 3],
    /// Knuckle (MCP), metres.
    pub mcp: [f64; 3],
    /// Proximal, middle and distal phalanx lengths (the last to the fingertip), metres.
    pub phalanges: [f64; 3],
}

/// Lengths and base of the thumb, in the canonical frame of a right hand.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThumbShape {
    /// Carpometacarpal point, metres.
    pub cmc: [f64; 3],
    /// Angle of the metacarpal at rest from the palm's +z axis toward the thumb side, in the palm
    /// plane, radians.
    pub rest_angle: f64,
    /// Metacarpal, proximal and distal (to the tip) lengths, metres.
    pub bones: [f64; 3],
}

/// The shape of a hand: the bone lengths of a person, measured once (or scaled from a default).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandShape {
    pub thumb: ThumbShape,
    /// Index, middle, ring, little.
    pub fingers: [FingerShape; 4],
}

impl Default for HandShape {
    /// An adult hand, 0.19 m from the wrist to the middle fingertip, built from typical
    /// anthropometric bone lengths.
    fn default() -> Self {
        Self {
            thumb: ThumbShape {
                cmc: [0.008, 0.022, 0.018],
                rest_angle: 40f64.to_radians(),
                bones: [0.046, 0.032, 0.028],
            },
            fingers: [
                FingerShape {
                    cmc: [0.0, 0.014, 0.028],
                    mcp: [0.0, 0.024, 0.095],
                    phalanges: [0.040, 0.024, 0.020],
                },
                FingerShape {
                    cmc: [0.0, 0.003, 0.030],
                    mcp: [0.0, 0.003, 0.098],
                    phalanges: [0.045, 0.028, 0.021],
                },
                FingerShape {
                    cmc: [0.0, -0.008, 0.028],
                    mcp: [0.003, -0.016, 0.092],
                    phalanges: [0.042, 0.027, 0.021],
                },
                FingerShape {
                    cmc: [0.0, -0.017, 0.025],
                    mcp: [0.006, -0.032, 0.083],
                    phalanges: [0.033, 0.019, 0.019],
                },
            ],
        }
    }
}

impl HandShape {
    /// Every length scaled by `factor` (a bigger or smaller person).
    pub fn scaled(&self, factor: f64) -> Self {
        let s = |v: [f64; 3]| v.map(|x| x * factor);
        Self {
            thumb: ThumbShape {
                cmc: s(self.thumb.cmc),
                rest_angle: self.thumb.rest_angle,
                bones: s(self.thumb.bones),
            },
            fingers: self.fingers.map(|f| FingerShape {
                cmc: s(f.cmc),
                mcp: s(f.mcp),
                phalanges: s(f.phalanges),
            }),
        }
    }
}

/// Joint angles of a long finger, radians.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FingerAngles {
    /// Spread at the knuckle, positive toward the thumb side.
    pub abduction: f64,
    pub mcp_flexion: f64,
    pub pip_flexion: f64,
    pub dip_flexion: f64,
}

/// Joint angles of the thumb, radians.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThumbAngles {
    /// Swings the metacarpal about the palm's long axis to the front of the palm.
    pub cmc_opposition: f64,
    /// Lifts the metacarpal out of the palm plane (palmar abduction).
    pub cmc_abduction: f64,
    pub mcp_flexion: f64,
    pub ip_flexion: f64,
}

/// A hand posture: every joint angle of the model.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandPose {
    pub thumb: ThumbAngles,
    /// Index, middle, ring, little.
    pub fingers: [FingerAngles; 4],
}

/// Range of each angle of a healthy adult hand (active motion), radians.
#[derive(Debug, Clone, Copy)]
pub struct AngleRange {
    pub lower: f64,
    pub upper: f64,
}

const fn range(lower: f64, upper: f64) -> AngleRange {
    AngleRange { lower, upper }
}

impl HandPose {
    /// Ranges of [`FingerAngles`] fields in order: abduction, MCP, PIP, DIP.
    pub const FINGER_RANGES: [AngleRange; 4] = [
        range(-0.35, 0.35),
        range(-0.35, 1.6),
        range(0.0, 1.9),
        range(-0.1, 1.4),
    ];
    /// Ranges of [`ThumbAngles`] fields in order: opposition, abduction, MCP, IP.
    pub const THUMB_RANGES: [AngleRange; 4] = [
        range(0.0, 1.5),
        range(-0.3, 1.0),
        range(-0.2, 1.0),
        range(-0.3, 1.4),
    ];

    /// The flat hand: fingers straight and together, thumb in the palm plane. The paper's
    /// "zero-pose" hand.
    pub fn flat() -> Self {
        Self::default()
    }

    /// A relaxed hand, as it hangs when nothing is held.
    pub fn relaxed() -> Self {
        let finger = |k: f64| FingerAngles {
            abduction: 0.0,
            mcp_flexion: 0.35 * k,
            pip_flexion: 0.5 * k,
            dip_flexion: 0.3 * k,
        };
        Self {
            thumb: ThumbAngles {
                cmc_opposition: 0.4,
                cmc_abduction: 0.3,
                mcp_flexion: 0.2,
                ip_flexion: 0.2,
            },
            fingers: [finger(0.9), finger(1.0), finger(1.1), finger(1.2)],
        }
    }

    /// A cylindrical power grasp; `closure` 0 is the relaxed hand, 1 a tight fist around a thin
    /// handle.
    pub fn power_grasp(closure: f64) -> Self {
        let c = closure.clamp(0.0, 1.0);
        let relaxed = Self::relaxed();
        let closed_finger = FingerAngles {
            abduction: 0.0,
            mcp_flexion: 1.3,
            pip_flexion: 1.6,
            dip_flexion: 0.9,
        };
        let closed_thumb = ThumbAngles {
            cmc_opposition: 1.1,
            cmc_abduction: 0.6,
            mcp_flexion: 0.6,
            ip_flexion: 0.7,
        };
        let lerp = |a: f64, b: f64| a + c * (b - a);
        Self {
            thumb: ThumbAngles {
                cmc_opposition: lerp(relaxed.thumb.cmc_opposition, closed_thumb.cmc_opposition),
                cmc_abduction: lerp(relaxed.thumb.cmc_abduction, closed_thumb.cmc_abduction),
                mcp_flexion: lerp(relaxed.thumb.mcp_flexion, closed_thumb.mcp_flexion),
                ip_flexion: lerp(relaxed.thumb.ip_flexion, closed_thumb.ip_flexion),
            },
            fingers: relaxed.fingers.map(|f| FingerAngles {
                abduction: lerp(f.abduction, closed_finger.abduction),
                mcp_flexion: lerp(f.mcp_flexion, closed_finger.mcp_flexion),
                pip_flexion: lerp(f.pip_flexion, closed_finger.pip_flexion),
                dip_flexion: lerp(f.dip_flexion, closed_finger.dip_flexion),
            }),
        }
    }

    /// A precision pinch: thumb and index fingertips together, the other fingers curled away.
    pub fn pinch() -> Self {
        let curled = FingerAngles {
            abduction: 0.0,
            mcp_flexion: 1.0,
            pip_flexion: 1.3,
            dip_flexion: 0.8,
        };
        Self {
            thumb: ThumbAngles {
                cmc_opposition: 1.2,
                cmc_abduction: 0.2,
                mcp_flexion: 0.1,
                ip_flexion: 0.0,
            },
            fingers: [
                FingerAngles {
                    abduction: 0.0,
                    mcp_flexion: 1.0,
                    pip_flexion: 0.75,
                    dip_flexion: 0.35,
                },
                curled,
                curled,
                curled,
            ],
        }
    }

    /// Every angle clamped into its range.
    pub fn clamped(&self) -> Self {
        let clamp = |v: f64, r: AngleRange| v.clamp(r.lower, r.upper);
        let [o, a, m, i] = Self::THUMB_RANGES;
        let [ab, mcp, pip, dip] = Self::FINGER_RANGES;
        Self {
            thumb: ThumbAngles {
                cmc_opposition: clamp(self.thumb.cmc_opposition, o),
                cmc_abduction: clamp(self.thumb.cmc_abduction, a),
                mcp_flexion: clamp(self.thumb.mcp_flexion, m),
                ip_flexion: clamp(self.thumb.ip_flexion, i),
            },
            fingers: self.fingers.map(|f| FingerAngles {
                abduction: clamp(f.abduction, ab),
                mcp_flexion: clamp(f.mcp_flexion, mcp),
                pip_flexion: clamp(f.pip_flexion, pip),
                dip_flexion: clamp(f.dip_flexion, dip),
            }),
        }
    }

    /// The 20 angles as a flat vector: thumb (opposition, abduction, MCP, IP), then index, middle,
    /// ring, little (abduction, MCP, PIP, DIP).
    pub fn to_array(&self) -> [f64; 20] {
        let mut out = [0.0; 20];
        let t = &self.thumb;
        out[..4].copy_from_slice(&[
            t.cmc_opposition,
            t.cmc_abduction,
            t.mcp_flexion,
            t.ip_flexion,
        ]);
        for (k, f) in self.fingers.iter().enumerate() {
            out[4 + 4 * k..8 + 4 * k].copy_from_slice(&[
                f.abduction,
                f.mcp_flexion,
                f.pip_flexion,
                f.dip_flexion,
            ]);
        }
        out
    }

    /// The inverse of [`to_array`](Self::to_array).
    pub fn from_array(a: &[f64; 20]) -> Self {
        let finger = |k: usize| FingerAngles {
            abduction: a[4 + 4 * k],
            mcp_flexion: a[5 + 4 * k],
            pip_flexion: a[6 + 4 * k],
            dip_flexion: a[7 + 4 * k],
        };
        Self {
            thumb: ThumbAngles {
                cmc_opposition: a[0],
                cmc_abduction: a[1],
                mcp_flexion: a[2],
                ip_flexion: a[3],
            },
            fingers: [finger(0), finger(1), finger(2), finger(3)],
        }
    }
}

/// A person's hand: a side and a shape. Joint angles in, points out.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HumanHand {
    pub side: HandSide,
    pub shape: HandShape,
}

impl HumanHand {
    pub fn new(side: HandSide, shape: HandShape) -> Self {
        Self { side, shape }
    }

    /// The 24 finger points in the model's canonical frame (wrist at the origin).
    pub fn points_canonical(&self, pose: &HandPose) -> HandPoints {
        let segments = self.segments_canonical(pose);
        let mut points = [Point3::origin(); 24];
        let mut set = |p: HandPoint, v: Point3<f64>| points[p as usize] = v;
        set(
            HandPoint::FirstCmc,
            segments[FingerSegment::FirstMetacarpal as usize].origin,
        );
        set(
            HandPoint::FirstMcp,
            segments[FingerSegment::FirstProximal as usize].origin,
        );
        set(
            HandPoint::FirstIp,
            segments[FingerSegment::FirstDistal as usize].origin,
        );
        set(HandPoint::FirstTip, self.tip(&segments, 0));
        for (finger, names) in FINGER_CHAINS.iter().enumerate() {
            // Segments 4 + 4k … 7 + 4k: metacarpal, proximal, middle, distal.
            let base = 4 + 4 * finger;
            for (k, name) in names[..4].iter().enumerate() {
                set(*name, segments[base + k].origin);
            }
            set(names[4], self.tip(&segments, finger + 1));
        }
        HandPoints(points)
    }

    /// The tip of a finger (0 thumb … 4 little): the end of its distal segment.
    fn tip(&self, segments: &[SegmentFrame; 20], finger: usize) -> Point3<f64> {
        let (distal, length) = match finger {
            0 => (
                FingerSegment::FirstDistal as usize,
                self.shape.thumb.bones[2],
            ),
            f => (3 + 4 * f, self.shape.fingers[f - 1].phalanges[2]),
        };
        // Bones run along their segment's +z (mirroring keeps z, so the left hand too).
        let s = &segments[distal];
        s.origin + s.rotation * Vector3::new(0.0, 0.0, length)
    }

    /// The 20 finger segments of the Xsens MVN finger model (carpus, then thumb metacarpal,
    /// proximal, distal, then metacarpal, proximal, middle, distal of each long finger) as
    /// frames in the canonical frame: each origin is the joint at the segment's base, and each
    /// segment's +z runs along its bone.
    pub fn segments_canonical(&self, pose: &HandPose) -> [SegmentFrame; 20] {
        let identity = SegmentFrame {
            origin: Point3::origin(),
            rotation: Rotation3::identity(),
        };
        let mut segments = [identity; 20];

        // Thumb: CMC → MCP (metacarpal) → IP (proximal) → tip (distal).
        let t = &self.shape.thumb;
        let a = &pose.thumb;
        let cmc = Vector3::from(t.cmc);
        let rest = Rotation3::from_axis_angle(&Vector3::x_axis(), -t.rest_angle);
        let metacarpal = Rotation3::from_axis_angle(&Vector3::z_axis(), -a.cmc_opposition)
            * rest
            * Rotation3::from_axis_angle(&Vector3::y_axis(), a.cmc_abduction);
        let proximal = metacarpal * Rotation3::from_axis_angle(&Vector3::x_axis(), a.mcp_flexion);
        let distal = proximal * Rotation3::from_axis_angle(&Vector3::x_axis(), a.ip_flexion);
        let mcp = cmc + metacarpal * Vector3::z() * t.bones[0];
        let ip = mcp + proximal * Vector3::z() * t.bones[1];
        segments[FingerSegment::FirstMetacarpal as usize] = SegmentFrame {
            origin: cmc.into(),
            rotation: metacarpal,
        };
        segments[FingerSegment::FirstProximal as usize] = SegmentFrame {
            origin: mcp.into(),
            rotation: proximal,
        };
        segments[FingerSegment::FirstDistal as usize] = SegmentFrame {
            origin: ip.into(),
            rotation: distal,
        };

        // Long fingers: the metacarpal is rigid; the chain starts at the knuckle.
        for (k, (shape, angles)) in self.shape.fingers.iter().zip(&pose.fingers).enumerate() {
            let cmc = Vector3::from(shape.cmc);
            let mcp = Vector3::from(shape.mcp);
            let base = finger_base_frame(&(mcp - cmc));
            let proximal = base
                * Rotation3::from_axis_angle(&Vector3::x_axis(), -angles.abduction)
                * Rotation3::from_axis_angle(&Vector3::y_axis(), angles.mcp_flexion);
            let middle =
                proximal * Rotation3::from_axis_angle(&Vector3::y_axis(), angles.pip_flexion);
            let distal =
                middle * Rotation3::from_axis_angle(&Vector3::y_axis(), angles.dip_flexion);
            let pip = mcp + proximal * Vector3::z() * shape.phalanges[0];
            let dip = pip + middle * Vector3::z() * shape.phalanges[1];
            let i = 4 + 4 * k;
            segments[i] = SegmentFrame {
                origin: cmc.into(),
                rotation: base,
            };
            segments[i + 1] = SegmentFrame {
                origin: mcp.into(),
                rotation: proximal,
            };
            segments[i + 2] = SegmentFrame {
                origin: pip.into(),
                rotation: middle,
            };
            segments[i + 3] = SegmentFrame {
                origin: dip.into(),
                rotation: distal,
            };
        }

        match self.side {
            HandSide::Right => segments,
            // The mirror image about the palm's x–z plane: M p and M R M.
            HandSide::Left => {
                let m = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0));
                segments.map(|s| SegmentFrame {
                    origin: Point3::new(s.origin.x, -s.origin.y, s.origin.z),
                    rotation: Rotation3::from_matrix_unchecked(m * s.rotation.matrix() * m),
                })
            }
        }
    }

    /// The 24 finger points in the mocap wrist frame, as the glove stream and the H vector have
    /// them.
    pub fn points(&self, pose: &HandPose) -> HandPoints {
        let to_wrist = canonical_to_wrist(self.side).rotation();
        self.points_canonical(pose).rotated(&to_wrist)
    }
}

/// A frame with z along the finger's metacarpal and x as close to the palm normal as possible.
fn finger_base_frame(direction: &Vector3<f64>) -> Rotation3<f64> {
    let z = Unit::new_normalize(*direction);
    let x = Unit::new_normalize(Vector3::x() - z.into_inner() * z.x);
    let y = z.cross(&x);
    Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x.into_inner(), y, z.into_inner()]))
}

#[cfg(test)]
mod tests {
    use approx::assert_relative_eq;

    use super::*;

    fn right() -> HumanHand {
        HumanHand::new(HandSide::Right, HandShape::default())
    }

    #[test]
    fn point_names_follow_parahome() {
        assert_eq!(HandPoint::ALL.len(), 24);
        for (i, p) in HandPoint::ALL.iter().enumerate() {
            assert_eq!(*p as usize, i);
        }
        assert_eq!(HandPoint::FirstCmc.name(), "FirstCMC");
        assert_eq!(HandPoint::FifthMcp as usize, 5);
        assert_eq!(HandPoint::ThirdTip as usize, 16);
        assert_eq!(HandPoint::FirstIp.name(), "IP");
        assert_eq!(HandPoint::FirstTip as usize, 23);
    }

    #[test]
    fn flat_hand_has_straight_fingers_of_the_right_length() {
        let hand = right();
        let p = hand.points_canonical(&HandPose::flat());
        // Wrist to middle tip: the metacarpal end plus the three phalanges along +z.
        assert_relative_eq!(
            p.get(HandPoint::ThirdTip).z,
            0.098 + 0.045 + 0.028 + 0.021,
            epsilon = 1e-9
        );
        // Every point of a flat hand lies near the palm plane x = 0 (the ring and little knuckles
        // sit slightly palmar, as in a real palm arch) ...
        for q in p.0 {
            assert!(q.x.abs() < 0.015, "{q:?}");
        }
        // ... and each long finger is straight: its joints lie on the line of its metacarpal.
        for [cmc, mcp, tip] in [
            [
                HandPoint::SecondCmc,
                HandPoint::SecondMcp,
                HandPoint::SecondTip,
            ],
            [
                HandPoint::FifthCmc,
                HandPoint::FifthMcp,
                HandPoint::FifthTip,
            ],
        ] {
            let along = (p.get(mcp) - p.get(cmc)).normalize();
            let to_tip = (p.get(tip) - p.get(mcp)).normalize();
            assert_relative_eq!(along, to_tip, epsilon = 1e-12);
        }
        // The thumb is on the +y side of a right hand, the little finger on −y.
        assert!(p.get(HandPoint::FirstTip).y > 0.04);
        assert!(p.get(HandPoint::FifthTip).y < -0.03);
    }

    #[test]
    fn flexion_closes_toward_the_palm() {
        let hand = right();
        let flat = hand.points_canonical(&HandPose::flat());
        let fist = hand.points_canonical(&HandPose::power_grasp(1.0));
        for tip in HandPoint::TIPS {
            assert!(
                fist.get(tip).x > flat.get(tip).x + 0.01,
                "{tip:?} moves palmar"
            );
        }
        // Bone lengths do not change with the pose.
        for pair in [
            (HandPoint::SecondMcp, HandPoint::SecondPip),
            (HandPoint::SecondDip, HandPoint::SecondTip),
            (HandPoint::FirstIp, HandPoint::FirstTip),
        ] {
            assert_relative_eq!(
                flat.distance(pair.0, pair.1),
                fist.distance(pair.0, pair.1),
                epsilon = 1e-12
            );
        }
    }

    #[test]
    fn pinch_brings_thumb_and_index_tips_together() {
        let hand = right();
        let flat = hand.points_canonical(&HandPose::flat());
        let pinch = hand.points_canonical(&HandPose::pinch());
        let d_flat = flat.distance(HandPoint::FirstTip, HandPoint::SecondTip);
        let d_pinch = pinch.distance(HandPoint::FirstTip, HandPoint::SecondTip);
        assert!(d_flat > 0.07, "flat: {d_flat}");
        assert!(d_pinch < 0.015, "pinch: {d_pinch}");
    }

    #[test]
    fn left_hand_is_the_mirror_of_the_right() {
        let pose = HandPose::relaxed();
        let r = right().points_canonical(&pose);
        let l = HumanHand::new(HandSide::Left, HandShape::default()).points_canonical(&pose);
        for (a, b) in r.0.iter().zip(l.0.iter()) {
            assert_relative_eq!(*b, Point3::new(a.x, -a.y, a.z), epsilon = 1e-12);
        }
    }

    #[test]
    fn wrist_frame_matches_the_mvn_t_pose() {
        // Right hand in the MVN T-pose: fingers along −y, palm (palmar side) down, thumb forward.
        let p = right().points(&HandPose::flat());
        let middle = p.get(HandPoint::ThirdTip);
        assert!(middle.y < -0.18 && middle.x.abs() < 0.01, "{middle:?}");
        assert!(p.get(HandPoint::FirstTip).x > 0.04);
        let fist = right().points(&HandPose::power_grasp(1.0));
        assert!(
            fist.get(HandPoint::ThirdTip).z < -0.02,
            "fingers curl downward"
        );
        // Left hand: fingers along +y, thumb forward.
        let left = HumanHand::new(HandSide::Left, HandShape::default()).points(&HandPose::flat());
        assert!(left.get(HandPoint::ThirdTip).y > 0.18);
        assert!(left.get(HandPoint::FirstTip).x > 0.04);
        for side in [HandSide::Right, HandSide::Left] {
            let r = canonical_to_wrist(side).rotation();
            assert_relative_eq!(r.matrix().determinant(), 1.0, epsilon = 1e-12);
        }
    }

    #[test]
    fn scaling_scales_every_distance() {
        let pose = HandPose::pinch();
        let big = HumanHand::new(HandSide::Right, HandShape::default().scaled(1.2)).points(&pose);
        let normal = right().points(&pose);
        for (a, b) in big.0.iter().zip(normal.0.iter()) {
            assert_relative_eq!(a.coords, b.coords * 1.2, epsilon = 1e-12);
        }
    }

    #[test]
    fn pose_array_round_trip_and_clamp() {
        let pose = HandPose::pinch();
        assert_eq!(HandPose::from_array(&pose.to_array()), pose);
        let mut wild = pose;
        wild.fingers[2].pip_flexion = 5.0;
        wild.thumb.cmc_opposition = -1.0;
        let c = wild.clamped();
        assert_eq!(c.fingers[2].pip_flexion, 1.9);
        assert_eq!(c.thumb.cmc_opposition, 0.0);
    }
}
