//! `rig record teleop --sim`: the scripted operator's glove drives the xArm6 and Allegro
//! emulators through the teleop loop while the cameras track the bottle the robot's hand carries;
//! the episode holds O, the actions R actually sent and the measured robot, and exports as
//! training arrays and as a LeRobot dataset with `action` and `observation.state`.

use arrow_array::{Array, BooleanArray, FixedSizeListArray, Float32Array, RecordBatch};
use episode::{Episode, EpisodeKind};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use retarget::robots::{AllegroHand, AllegroJoints, HandSide, XArm6, XArm6Joints};
use rig::cli::{OutcomeArg, RecordTeleopArgs};
use rig_tests::check_lerobot_dataset;

fn column(batch: &RecordBatch, name: &str) -> Vec<Vec<f32>> {
    let list = batch
        .column_by_name(name)
        .and_then(|c| c.as_any().downcast_ref::<FixedSizeListArray>())
        .unwrap_or_else(|| panic!("no column {name}"));
    let width = list.value_length() as usize;
    let values = list
        .values()
        .as_any()
        .downcast_ref::<Float32Array>()
        .unwrap_or_else(|| panic!("{name} is not f32"));
    (0..list.len())
        .map(|i| values.values()[i * width..(i + 1) * width].to_vec())
        .collect()
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn a_teleop_episode_holds_o_r_and_the_measured_robot_and_exports() {
    let root = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let episodes = root.path().join("episodes");
    let mut args = RecordTeleopArgs::simulated(episodes.clone(), Some("teleop-bottle".into()), 6.0);
    args.episode.min_free_mb = 0;
    args.episode.outcome = Some(OutcomeArg::Success);
    let mut text = Vec::new();
    rig::commands::record::teleop(&args, &mut text).unwrap_or_else(|e| panic!("{e:#}"));
    let text = String::from_utf8_lossy(&text);
    println!("{text}");
    assert!(
        text.contains("arm errors 0"),
        "the teleop loop reported arm errors"
    );

    let episode = Episode::load(&episodes.join("teleop-bottle")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(episode.meta.kind, EpisodeKind::Teleop);
    // 1.5 s to engage, 6 s of task, 0.5 s after, at 15 Hz.
    assert_eq!(episode.frame_sets.len(), 120);
    let span = episode.meta.duration_s;
    assert!(
        episode.actions.len() as f64 > 200.0 * span,
        "{} actions in {span} s",
        episode.actions.len()
    );
    assert!(episode.arm_states.len() as f64 > 80.0 * span);
    // The hand is sampled once per loop cycle that sees a new PD cycle (at most 250 Hz).
    assert!(episode.hand_states.len() as f64 > 180.0 * span);
    assert!(
        episode.events.is_empty(),
        "no watchdog or deadman event: {:?}",
        episode.events
    );

    // Training arrays: O, H, R and the measured state at each frame-set.
    let out = root.path().join("arrays");
    dataset::export::trajectories(std::slice::from_ref(&episode), &out)
        .unwrap_or_else(|e| panic!("{e:#}"));
    let file =
        std::fs::File::open(out.join("teleop-bottle.parquet")).unwrap_or_else(|e| panic!("{e}"));
    let batch = ParquetRecordBatchReaderBuilder::try_new(file)
        .and_then(|b| b.build())
        .unwrap_or_else(|e| panic!("{e}"))
        .next()
        .unwrap_or_else(|| panic!("no rows"))
        .unwrap_or_else(|e| panic!("{e}"));
    let (o, r, state) = (
        column(&batch, "O"),
        column(&batch, "R"),
        column(&batch, "state"),
    );
    assert_eq!((o.len(), r.len(), state.len()), (120, 120, 120));
    assert_eq!((r[0].len(), state[0].len()), (25, 22));
    let valid = batch
        .column_by_name("action_valid")
        .and_then(|c| c.as_any().downcast_ref::<BooleanArray>().cloned())
        .unwrap_or_else(|| panic!("no action_valid"));
    assert!(valid.iter().flatten().filter(|v| *v).count() >= 115);
    let tracked = batch
        .column_by_name("object_tracked")
        .and_then(|c| c.as_any().downcast_ref::<BooleanArray>().cloned())
        .unwrap_or_else(|| panic!("no object_tracked"));
    // Four cameras: where only one sees the bottle (set down turned, its markers away from
    // three of them) the tracker reports it lost rather than guess its depth.
    let tracked = tracked.iter().flatten().filter(|v| *v).count();
    println!("the bottle tracked in {tracked} of 120 frame-sets");
    assert!(tracked >= 60, "{tracked}");

    // R's hand respects the Allegro's limits; R's wrist is where the arm went (FK of the
    // measured joints against the action in force).
    let hand = AllegroHand::builtin(HandSide::Right).unwrap_or_else(|e| panic!("{e}"));
    let arm = XArm6::builtin().unwrap_or_else(|e| panic!("{e}"));
    let mut tracking = Vec::new();
    for (k, (action, measured)) in r.iter().zip(&state).enumerate() {
        let mut q = AllegroJoints::default();
        for (j, v) in q.0.iter_mut().zip(&action[9..]) {
            *j = f64::from(*v);
        }
        // Within the limits, up to the f32 rounding of the arrays.
        let clamped = hand.tree().clamped(&q.0).unwrap_or_else(|e| panic!("{e}"));
        for (j, (v, c)) in q.0.iter().zip(&clamped).enumerate() {
            assert!(
                (v - c).abs() < 1e-6,
                "frame {k}: R's hand joint {j} = {v} is outside its limits"
            );
        }
        if !valid.value(k) {
            continue;
        }
        let joints = XArm6Joints(std::array::from_fn(|i| f64::from(measured[i])));
        let flange = arm.flange_pose(&joints).unwrap_or_else(|e| panic!("{e}"));
        let wrist = nalgebra::Vector3::new(action[0], action[1], action[2]).cast::<f64>();
        tracking.push((flange.translation() - wrist).norm());
    }
    let arm_tracking = median(tracking);
    println!(
        "R's wrist vs the measured flange: median {:.2} mm",
        arm_tracking * 1e3
    );
    assert!(arm_tracking < 0.01, "{arm_tracking}");

    // The object moved with the robot's hand: carried about 15 cm along x and put down.
    let (first, last) = (&o[0], &o[o.len() - 1]);
    let moved = nalgebra::Vector3::new(last[0] - first[0], last[1] - first[1], last[2] - first[2]);
    println!("the bottle moved {moved:?}");
    assert!(
        (0.08..0.25).contains(&f64::from(moved.x)) && f64::from(moved.z).abs() < 0.02,
        "{moved:?}"
    );

    // LeRobot: the robot's features, checked with pyarrow against the v3 layout.
    let dataset = root.path().join("dataset");
    let mut log = Vec::new();
    let info = dataset::export::lerobot(std::slice::from_ref(&episode), &[], &dataset, &mut log)
        .unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(info.robot_type, "xarm6_allegro");
    check_lerobot_dataset(&dataset);
    // A dataset holds one kind of episode.
    let mocap = dataset::export::lerobot(
        &[episode.clone(), {
            let mut m = episode.clone();
            m.meta.kind = EpisodeKind::Mocap;
            m
        }],
        &[],
        &root.path().join("mixed"),
        &mut log,
    );
    assert!(
        mocap.is_err_and(|e| e.to_string().contains("one kind")),
        "mixed kinds exported"
    );
}
