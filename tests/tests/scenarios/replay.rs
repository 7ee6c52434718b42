//! Replay: the pre-flight refuses what leaves the limits (naming the frame and joint), and a
//! valid trajectory runs on the emulators with its tracking error reported.

use retarget::repr::Trajectory;
use retarget::robots::{XArm6, XArm6Joints};
use rig_tests::asset;
use simrig::rig::SimRig;
use teleop::replay::{self, ReplayConfig, TrajectoryFile};

/// The replay on the simulated rig runs real-time loops: one test at a time.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

fn seed() -> XArm6Joints {
    XArm6Joints([0.0, -0.3, -1.2, 0.0, 1.5, 0.0])
}

fn refusal(edit: impl Fn(&mut Vec<retarget::repr::RobotActionFrame>)) -> String {
    let t = replay::demo_trajectory(3.0).unwrap_or_else(|e| panic!("{e:#}"));
    let mut frames = t.frames().to_vec();
    edit(&mut frames);
    let t = Trajectory::new(t.rate_hz(), frames).unwrap_or_else(|e| panic!("{e}"));
    match replay::preflight(&t, &seed(), &ReplayConfig::default()) {
        Ok(_) => panic!("the pre-flight accepted an invalid trajectory"),
        // The app's words: the error and its causes, as anyhow's `{:#}` prints them.
        Err(e) => format!("{:#}", anyhow::Error::from(e)),
    }
}

#[test]
fn the_preflight_names_the_frame_and_the_joint() {
    let arm = XArm6::builtin().unwrap_or_else(|e| panic!("{e}"));
    // Hand joint outside its limits.
    let err = refusal(|f| f[10].hand.0[12] = 0.0);
    assert!(
        err.contains("frame 10") && err.contains("joint_12.0"),
        "{err}"
    );
    // A jump of J1 between two frames: too fast.
    let err = refusal(|f| {
        let q = XArm6Joints([0.8, -0.3, -1.2, 0.0, 1.5, 0.0]);
        f[20].wrist = arm
            .flange_pose(&q)
            .unwrap_or_else(|e| panic!("{e}"))
            .relabel();
    });
    assert!(
        err.contains("frame 20") && err.contains("joint joint1 would move at"),
        "{err}"
    );
    // A wrist target outside the workspace.
    let err = refusal(|f| {
        let mut w = f[30].wrist;
        w = retarget::geometry::Transform::from_parts(
            w.translation() + nalgebra::Vector3::new(0.0, 0.0, 1.5),
            w.quaternion(),
        );
        f[30].wrist = w;
    });
    assert!(err.contains("frame 30") && err.contains("wrist z"), "{err}");
    // A wrist target whose IK sits at a joint limit.
    let err = refusal(|f| {
        // J3 ramps from −1.2 to 0.19 rad (its limit is 0.192) at 0.7 rad/s.
        for (k, frame) in f.iter_mut().enumerate() {
            let s = (k as f64 / 60.0).min(1.0);
            let q = XArm6Joints([0.0, -0.3, -1.2 + s * (1.2 + 0.19), 0.0, 1.5, 0.0]);
            frame.wrist = arm
                .flange_pose(&q)
                .unwrap_or_else(|e| panic!("{e}"))
                .relabel();
        }
    });
    assert!(err.contains("joint3"), "{err}");
    assert!(err.contains("frame "), "{err}");
}

/// The simulated rig and the shipped trajectory's plan from where its arm stands.
fn shipped_plan() -> (SimRig, ReplayConfig, replay::Plan) {
    let trajectory = TrajectoryFile::load(&asset("trajectories/demo_grasp_r.json"))
        .unwrap_or_else(|e| panic!("{e:#}"));
    let rig = SimRig::start().unwrap_or_else(|e| panic!("{e:#}"));
    let seed = rig
        .runtime
        .block_on(drivers::arm::Arm::joints(&rig.arm))
        .unwrap_or_else(|e| panic!("{e}"));
    let config = ReplayConfig::default();
    let plan = replay::preflight(&trajectory, &seed, &config).unwrap_or_else(|e| panic!("{e:#}"));
    (rig, config, plan)
}

#[test]
fn the_shipped_trajectory_replays_on_the_emulators() {
    let _serial = one_at_a_time();
    let (rig, config, plan) = shipped_plan();
    let report = execute(
        &rig,
        &plan,
        &config,
        None,
        &teleop::session::EStop::default(),
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    println!(
        "replay: {} frames, arm joint tracking RMS {:.5} rad (max {:.5}), hand RMS {:.4} rad",
        report.frames, report.arm_rms, report.arm_max, report.hand_rms
    );
    assert_eq!(report.frames, 91);
    assert!(report.arm_max < 0.05, "{report:?}");
}

/// The plan executed on the simulated rig.
fn execute(
    rig: &SimRig,
    plan: &replay::Plan,
    config: &ReplayConfig,
    record: Option<&std::sync::mpsc::Sender<episode::RobotRecord>>,
    estop: &teleop::session::EStop,
) -> anyhow::Result<replay::ReplayReport> {
    replay::execute(
        rig.runtime.handle(),
        plan,
        config,
        &rig.arm,
        &rig.hand,
        record,
        estop,
    )
    .map_err(anyhow::Error::from)
}

/// What the e-stop leaves: the arm stopped (state 4), the hand switched off.
fn assert_stopped(rig: &SimRig) {
    assert_eq!(
        rig.arm_emulator.with_controller(|c| c.state()),
        drivers::xarm::emulator::state::STOPPED
    );
    rig_tests::wait_until_servo_off(
        &rig.hand_emulator,
        std::time::Duration::from_secs(1),
        "the hand was not switched off",
    );
}

/// The e-stop during the streaming: the arm stops (state 4), the hand is switched off, and the
/// replay ends with an error naming the frame it had reached.
#[test]
fn the_estop_stops_a_replay_in_its_tracks() {
    let _serial = one_at_a_time();
    let (rig, config, plan) = shipped_plan();
    let estop = teleop::session::EStop::default();
    let (sender, records) = std::sync::mpsc::channel();
    let result = std::thread::scope(|scope| {
        let trigger = estop.clone();
        // The operator presses the e-stop once 100 servo commands (0.4 s) have gone out.
        scope.spawn(move || {
            let mut actions = 0;
            for record in records {
                if matches!(record, episode::RobotRecord::Action { .. }) {
                    actions += 1;
                    if actions == 100 {
                        trigger.trigger();
                    }
                }
            }
        });
        let result = execute(&rig, &plan, &config, Some(&sender), &estop);
        drop(sender);
        result
    });
    let err = match result {
        Ok(report) => panic!("the replay ran to its end despite the e-stop: {report:?}"),
        Err(e) => format!("{e:#}"),
    };
    assert!(
        err.contains("replay stopped by the e-stop at frame") && err.contains("of 91"),
        "{err}"
    );
    assert_stopped(&rig);
}

/// The e-stop during the slow approach to the first pose: the queued move is cut short, the arm
/// stopped (state 4) where it had got to, the hand off.
#[test]
fn the_estop_stops_a_replay_during_its_approach() {
    let _serial = one_at_a_time();
    let (rig, config, mut plan) = shipped_plan();
    let start = rig.arm_emulator.with_controller(|c| c.joints());
    // The first pose half a radian of J1 away: a 1.7 s approach at 0.3 rad/s.
    plan.arm[0].0[0] = start.0[0] + 0.5;
    let estop = teleop::session::EStop::default();
    let result = std::thread::scope(|scope| {
        let trigger = estop.clone();
        let emulator = &rig.arm_emulator;
        // The operator presses the e-stop once the arm has turned 0.1 rad toward it.
        scope.spawn(move || {
            let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
            while emulator.with_controller(|c| c.joints()).0[0] < start.0[0] + 0.1 {
                assert!(
                    std::time::Instant::now() < deadline,
                    "the approach never started"
                );
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            trigger.trigger();
        });
        execute(&rig, &plan, &config, None, &estop)
    });
    let err = match result {
        Ok(report) => panic!("the replay ran to its end despite the e-stop: {report:?}"),
        Err(e) => format!("{e:#}"),
    };
    assert!(
        err.contains("replay stopped by the e-stop during the approach to the first pose"),
        "{err}"
    );
    // Stopped on the way: J1 well short of the first pose.
    let stopped = rig.arm_emulator.with_controller(|c| c.joints()).0[0];
    assert!(stopped < start.0[0] + 0.3, "J1 at {stopped} rad");
    assert_stopped(&rig);
}

#[test]
fn a_trajectory_file_with_a_bad_row_is_refused_with_its_number() {
    let dir = std::env::temp_dir().join(format!("rig-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
    let path = dir.join("bad.json");
    let t = replay::demo_trajectory(1.0).unwrap_or_else(|e| panic!("{e:#}"));
    let mut file = TrajectoryFile::from_trajectory(&t).unwrap_or_else(|e| panic!("{e:#}"));
    file.frames[7].pop();
    file.save(&path).unwrap_or_else(|e| panic!("{e:#}"));
    let err = TrajectoryFile::load(&path)
        .err()
        .map(|e| format!("{:#}", anyhow::Error::from(e)))
        .unwrap_or_default();
    assert!(err.contains("frame 7 has 24 channels"), "{err}");
    file.frames[7].push(0.0);
    // A wrist rotation that is no rotation.
    for v in &mut file.frames[7][3..9] {
        *v = 0.0;
    }
    file.save(&path).unwrap_or_else(|e| panic!("{e:#}"));
    let err = TrajectoryFile::load(&path)
        .err()
        .map(|e| format!("{:#}", anyhow::Error::from(e)))
        .unwrap_or_default();
    assert!(
        err.contains("R frame 7") && err.contains("degenerate"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_hand_joint_at_its_limit_survives_the_trajectory_file() {
    // `rig retarget` clamps the Allegro's joints into their limits and writes f32: joint_3.0's
    // upper limit, 1.618, reads back as 1.6180000305…, past it.
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let path = dir.path().join("at-limit.json");
    let t = replay::demo_trajectory(1.0).unwrap_or_else(|e| panic!("{e:#}"));
    let mut frames = t.frames().to_vec();
    frames[10].hand.0[3] = 1.618;
    let t = Trajectory::new(t.rate_hz(), frames).unwrap_or_else(|e| panic!("{e}"));
    TrajectoryFile::from_trajectory(&t)
        .and_then(|f| f.save(&path))
        .unwrap_or_else(|e| panic!("{e:#}"));
    let loaded = TrajectoryFile::load(&path).unwrap_or_else(|e| panic!("{e:#}"));
    assert!(loaded.frames()[10].hand.0[3] > 1.618);
    let plan = replay::preflight(&loaded, &seed(), &ReplayConfig::default())
        .unwrap_or_else(|e| panic!("{e:#}"));
    assert_eq!(plan.hand[10].0[3], 1.618);
    // A thousandth of a radian past is no rounding: refused, named.
    let mut frames = loaded.frames().to_vec();
    frames[10].hand.0[3] = 1.619;
    let t = Trajectory::new(loaded.rate_hz(), frames).unwrap_or_else(|e| panic!("{e}"));
    let err = replay::preflight(&t, &seed(), &ReplayConfig::default())
        .err()
        .map(|e| format!("{:#}", anyhow::Error::from(e)))
        .unwrap_or_default();
    assert!(
        err.contains("frame 10") && err.contains("joint_3.0"),
        "{err}"
    );
}
