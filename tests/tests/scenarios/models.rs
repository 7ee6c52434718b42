//! The shipped robot models against independent descriptions of the same robots, and the
//! application's kinematics command against the library.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Matrix4, Vector3};
use proptest::prelude::*;
use retarget::kinematics::KinematicTree;
use retarget::robots::{AllegroHand, HandSide, XArm6, XArm6Joints};
use rig::cli::{FkArgs, RobotKind};
use rig_tests::asset;

/// a2 of the official DH table, √(284.5² + 53.5²) mm (docs/xarm6-protocol.md §4.1, whose decimal
/// "289.48866" has two digits swapped: the root is 289.48661).
fn a2() -> f64 {
    0.2845f64.hypot(0.0535)
}

/// The J2 / J3 offset of the DH table, atan(284.5 / 53.5) = 1.3849179 rad.
fn t_offset() -> f64 {
    (0.2845f64 / 0.0535).atan()
}

/// The flange pose from the official **modified (Craig) DH** table, written out independently of
/// the URDF: rows (alpha_{i-1}, a_{i-1}, d_i, theta offset).
fn modified_dh_flange(q: &[f64; 6]) -> Matrix4<f64> {
    let (a2, offset) = (a2(), t_offset());
    let rows = [
        (0.0, 0.0, 0.267, 0.0),
        (-FRAC_PI_2, 0.0, 0.0, -offset),
        (0.0, a2, 0.0, offset),
        (-FRAC_PI_2, 0.0775, 0.3425, 0.0),
        (FRAC_PI_2, 0.0, 0.0, 0.0),
        (-FRAC_PI_2, 0.076, 0.097, 0.0),
    ];
    let mut t = Matrix4::identity();
    for ((alpha, a, d, offset), qi) in rows.iter().zip(q) {
        let theta = qi + offset;
        let (sa, ca) = alpha.sin_cos();
        let (st, ct) = theta.sin_cos();
        #[rustfmt::skip]
        let step = Matrix4::new(
            ct,      -st,      0.0,  *a,
            st * ca,  ct * ca, -sa,  -sa * d,
            st * sa,  ct * sa,  ca,   ca * d,
            0.0,      0.0,      0.0,  1.0,
        );
        t *= step;
    }
    t
}

/// The same from the **standard DH** table: rows (d, alpha, a, theta offset).
fn standard_dh_flange(q: &[f64; 6]) -> Matrix4<f64> {
    let (a2, offset) = (a2(), t_offset());
    let rows = [
        (0.267, -FRAC_PI_2, 0.0, 0.0),
        (0.0, 0.0, a2, -offset),
        (0.0, -FRAC_PI_2, 0.0775, offset),
        (0.3425, FRAC_PI_2, 0.0, 0.0),
        (0.0, -FRAC_PI_2, 0.076, 0.0),
        (0.097, 0.0, 0.0, 0.0),
    ];
    let mut t = Matrix4::identity();
    for ((d, alpha, a, offset), qi) in rows.iter().zip(q) {
        let theta = qi + offset;
        let (sa, ca) = alpha.sin_cos();
        let (st, ct) = theta.sin_cos();
        #[rustfmt::skip]
        let step = Matrix4::new(
            ct, -st * ca,  st * sa, a * ct,
            st,  ct * ca, -ct * sa, a * st,
            0.0, sa,       ca,      *d,
            0.0, 0.0,      0.0,     1.0,
        );
        t *= step;
    }
    t
}

fn xarm() -> XArm6 {
    XArm6::from_urdf_file(&asset("robots/xarm6.urdf")).unwrap_or_else(|e| panic!("{e}"))
}

fn max_difference(a: &Isometry3<f64>, b: &Matrix4<f64>) -> f64 {
    (a.to_homogeneous() - b).abs().max()
}

#[test]
fn every_shipped_urdf_builds_a_tree_with_finite_kinematics() {
    let dir = asset("robots");
    let mut count = 0;
    let entries = std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    for entry in entries.flatten() {
        let path = entry.path();
        if path.extension().and_then(|e| e.to_str()) != Some("urdf") {
            continue;
        }
        let tree = KinematicTree::from_urdf_file(&path).unwrap_or_else(|e| panic!("{e}"));
        assert!(tree.dof() > 0, "{}", path.display());
        let poses = tree
            .all_link_poses(&tree.mid_range())
            .unwrap_or_else(|e| panic!("{e}"));
        for pose in poses {
            assert!(pose.to_homogeneous().iter().all(|v| v.is_finite()));
        }
        for joint in tree.actuated_joints() {
            let limits = joint.limits();
            assert!(
                limits.is_some_and(|l| l.lower < l.upper && l.velocity > 0.0),
                "{}: {} needs limits",
                path.display(),
                joint.name()
            );
        }
        count += 1;
    }
    assert_eq!(count, 3, "xarm6, allegro_right, allegro_left");
}

#[test]
fn the_files_load_as_the_typed_robots() {
    let _ = xarm();
    for (side, file) in [
        (HandSide::Right, "allegro_right.urdf"),
        (HandSide::Left, "allegro_left.urdf"),
    ] {
        let hand = AllegroHand::from_urdf_file(side, &asset(&format!("robots/{file}")))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(hand.tree().dof(), 16);
    }
}

#[test]
fn xarm6_limits_are_the_sdk_table() {
    let arm = xarm();
    let limits: Vec<(f64, f64)> = arm
        .tree()
        .actuated_joints()
        .filter_map(|j| j.limits().map(|l| (l.lower, l.upper)))
        .collect();
    let expected = [
        (-2.0 * PI, 2.0 * PI),
        (-2.059488, 2.094395),
        (-3.92699, 0.191986),
        (-2.0 * PI, 2.0 * PI),
        (-1.692969, PI),
        (-2.0 * PI, 2.0 * PI),
    ];
    for (got, want) in limits.iter().zip(expected) {
        assert!(
            (got.0 - want.0).abs() < 1e-6 && (got.1 - want.1).abs() < 1e-6,
            "{got:?} vs {want:?}"
        );
    }
    // The URDF's velocity limit is the rounded 3.14 rad/s of xarm_ros, just under π.
    for joint in arm.tree().actuated_joints() {
        let velocity = joint.limits().map_or(0.0, |l| l.velocity);
        assert!((velocity - PI).abs() < 0.002, "{velocity}");
    }
}

fn within_xarm_limits() -> impl Strategy<Value = [f64; 6]> {
    (
        -PI..PI,
        -2.05f64..2.09,
        -3.9f64..0.19,
        -PI..PI,
        -1.69f64..PI,
        -PI..PI,
    )
        .prop_map(|(a, b, c, d, e, f)| [a, b, c, d, e, f])
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn xarm6_urdf_matches_both_dh_tables(q in within_xarm_limits()) {
        let pose = xarm()
            .flange_pose(&XArm6Joints(q))
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        let modified = max_difference(pose.isometry(), &modified_dh_flange(&q));
        let standard = max_difference(pose.isometry(), &standard_dh_flange(&q));
        prop_assert!(modified < 1e-7, "modified DH differs by {}", modified);
        prop_assert!(standard < 1e-7, "standard DH differs by {}", standard);
    }
}

#[test]
fn the_fk_command_prints_what_the_library_computes() {
    let q = [0.3, -0.4, -1.1, 0.2, 1.2, -0.7];
    let args = FkArgs {
        robot: RobotKind::Xarm6,
        joints: q.iter().map(|v| v.to_string()).collect(),
        ignore_limits: false,
        urdf: Some(asset("robots/xarm6.urdf")),
    };
    let mut out = Vec::new();
    rig::commands::kinematics::fk(&args, &mut out).unwrap_or_else(|e| panic!("{e:#}"));
    let json: serde_json::Value = serde_json::from_slice(&out).unwrap_or_else(|e| panic!("{e}"));
    let printed: Vec<f64> = json["position"]
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_f64()).collect())
        .unwrap_or_default();
    let pose = xarm()
        .flange_pose(&XArm6Joints(q))
        .unwrap_or_else(|e| panic!("{e}"));
    let expected: Vector3<f64> = pose.translation();
    assert_eq!(printed, vec![expected.x, expected.y, expected.z]);
}
