//! The physics world in the simulated rig: the Allegro emulator's fingers are the world's
//! bodies, moved by the torques the real driver sends over CAN, carried by the xArm emulator's
//! arm; scripted task demos are recorded and evaluated by `rig eval` through it.

use std::time::{Duration, Instant};

use drivers::arm::Arm;
use drivers::hand::Hand;
use drivers::lockstep::{DeviceClock, Lockstep, Role};
use retarget::robots::{AllegroJoints, XArm6, XArm6Joints};
use rig::cli::{DemoKind, EvalArgs, SimulateDemosArgs};
use sim::objects::ObjectSpec;
use sim::{World, WorldConfig};
use simrig::rig::{PhysicalWorld, SimRig};
use simrig::scene::Scene;
use teleop::replay::{self, ReplayConfig};

/// Both tests run emulators in real time: one at a time on a small machine.
fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());
    LOCK.lock().unwrap_or_else(|p| p.into_inner())
}

/// The tabletop with a bottle resting at (0.1, 0.2), and the Allegro where the xArm emulator's
/// power-on joints carry it: the scene, those joints and the physical world.
fn bottle_world() -> (Scene, XArm6Joints, PhysicalWorld) {
    let scene = Scene::tabletop();
    let bottle = ObjectSpec::bottle();
    let world = World::new(
        WorldConfig::default(),
        &[(bottle.clone(), bottle.resting_at(0.1, 0.2, 0.0))],
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let initial = drivers::xarm::emulator::EmulatorConfig::default().initial_joints;
    let physics = PhysicalWorld::new(
        world,
        scene.t_world_robot_base(),
        Scene::allegro_mount(),
        &initial,
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    (scene, initial, physics)
}

#[test]
fn the_drivers_pd_moves_the_physical_fingers_and_the_arm_carries_the_palm() {
    let _serial = one_at_a_time();
    let (scene, _, physics) = bottle_world();
    let rig =
        SimRig::start_physical(Default::default(), &physics).unwrap_or_else(|e| panic!("{e:#}"));

    // Fingers: half closed, through the driver's PD at 333 Hz and the emulator's CAN.
    let target = AllegroJoints([
        0.1, 0.8, 0.6, 0.5, 0.0, 0.8, 0.6, 0.5, -0.1, 0.8, 0.6, 0.5, 0.9, 0.4, 0.4, 0.4,
    ]);
    rig.hand
        .set_targets(&target)
        .unwrap_or_else(|e| panic!("{e}"));
    // The fingers settle where the P term holds their weight: the proximal joints of the index,
    // middle and ring fingers rest 0.0875 rad past their targets (Kp 0.5 duty/rad × 0.7 N·m at
    // full duty ≈ 0.03 N·m, about a finger's weight on its proximal joint; with the old ±0.5 rad
    // error clamp too). Wait until they have settled, then judge where they rest: the earlier
    // check, any 100 ms sample within 0.08 rad, passed only when a sample fell in the overshoot's
    // dip on the way there.
    let deadline = Instant::now() + Duration::from_secs(5);
    let mut previous = f64::NAN;
    let worst = loop {
        std::thread::sleep(Duration::from_millis(100));
        let (q, _) = physics
            .lock()
            .hand_joints()
            .unwrap_or_else(|e| panic!("{e}"));
        let worst = q
            .iter()
            .zip(&target.0)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        let settled = (worst - previous).abs() < 1e-3;
        previous = worst;
        if (settled && worst < 0.1) || Instant::now() > deadline {
            break worst;
        }
    };
    assert!(
        worst < 0.1,
        "the physical fingers are {worst} rad off their targets"
    );
    // The driver reads the world's joints back from the emulator.
    let measured = rig.hand.state().unwrap_or_else(|| panic!("no hand state"));
    assert!(
        (measured.positions.0[1] - 0.8).abs() < 0.1,
        "{:?}",
        measured.positions
    );

    // The arm moves; the palm follows its flange.
    let goal = XArm6Joints([0.3, -0.2, -1.1, 0.1, 1.4, 0.2]);
    rig.runtime
        .block_on(async {
            rig.arm.move_joints(&goal, 0.5, 2.0).await?;
            rig.arm.wait_until_idle(Duration::from_secs(20)).await
        })
        .unwrap_or_else(|e| panic!("{e}"));
    std::thread::sleep(Duration::from_millis(50));
    let palm = physics.lock().palm_pose().unwrap_or_else(|e| panic!("{e}"));
    let arm = XArm6::builtin().unwrap_or_else(|e| panic!("{e}"));
    let q = rig.arm_emulator.joint_reader()();
    let expected = scene.t_world_robot_base()
        * arm
            .flange_pose(&q)
            .unwrap_or_else(|e| panic!("{e}"))
            .isometry()
        * Scene::allegro_mount();
    let off = (palm.translation.vector - expected.translation.vector).norm();
    assert!(off < 0.002, "the palm is {off} m from the flange's mount");
    assert!(
        (q.0[0] - goal.0[0]).abs() < 0.01,
        "the arm did not reach its goal: {:?}",
        q.0
    );
}

/// What one replay on the simulated clock left: the simulated time it took, the streaming's
/// length and tracking, and where the arm, the fingers and the palm ended.
type Ending = (Duration, Duration, f64, XArm6Joints, [f64; 16], [f64; 7]);

/// A 2-s replay of the demonstration trajectory (the arm sweeps, the hand closes and opens) on a
/// simulated rig whose world, emulators and drivers run on one lockstep clock.
fn replay_on_the_simulated_clock() -> Ending {
    let clock = Lockstep::new();
    // This thread is the application's actor: nothing moves while the rig starts.
    let _main = clock.enter(Role::Application);
    let (_, initial, physics) = bottle_world();
    let rig = SimRig::start_physical_on(
        Default::default(),
        &physics,
        DeviceClock::Lockstep(clock.clone()),
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    let trajectory = replay::demo_trajectory(2.0).unwrap_or_else(|e| panic!("{e:#}"));
    let config = ReplayConfig::default();
    let plan =
        replay::preflight(&trajectory, &initial, &config).unwrap_or_else(|e| panic!("{e:#}"));
    let report = replay::execute(
        rig.runtime.handle(),
        &plan,
        &config,
        &rig.arm,
        &rig.hand,
        None,
        &teleop::session::EStop::default(),
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    let palm = physics.lock().palm_pose().unwrap_or_else(|e| panic!("{e}"));
    let q = palm.rotation.quaternion().coords;
    let t = palm.translation.vector;
    let ending = (
        clock.elapsed(),
        report.duration,
        report.arm_rms,
        rig.arm_emulator.joint_reader()(),
        rig.hand_emulator.positions(),
        [t.x, t.y, t.z, q.x, q.y, q.z, q.w],
    );
    assert_eq!(clock.lost(), 0, "messages lost on the simulated clock");
    // The devices' loops end with the clock released.
    clock.release();
    ending
}

/// On the simulated clock a replay is a function of its inputs: the same simulated time, the
/// same tracking and the same final state of the arm, the fingers and the palm, to the bit, on
/// two runs (on the machine's clock no two runs agree to the bit); and its streaming takes the
/// trajectory's simulated length, however fast it ran.
#[test]
fn a_replay_on_the_simulated_clock_is_the_same_on_every_run() {
    let _serial = one_at_a_time();
    let first = replay_on_the_simulated_clock();
    let second = replay_on_the_simulated_clock();
    assert_eq!(first, second);
    let streamed = first.1.as_secs_f64();
    assert!(
        (2.0..2.05).contains(&streamed),
        "the streaming took {streamed} simulated s for a 2-s trajectory"
    );
    assert!(first.0 > first.1, "{first:?}");
}

#[test]
fn scripted_task_demos_are_recorded_and_evaluated_through_the_physics_world() {
    let _serial = one_at_a_time();
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let demos = dir.path().join("demos");
    let mut out = Vec::new();
    rig::commands::simulate::demos(
        &SimulateDemosArgs {
            task: sim::objects::ObjectKind::Bottle,
            kind: DemoKind::Mocap,
            count: 1,
            first_seed: 0,
            out: demos.clone(),
            cameras: 4,
            width: 640,
            height: 480,
            // At 30 Hz the scripted grasp (the oracle below) holds the bottle on either clock.
            fps: 30.0,
            seconds: 10.0,
            // The rehearsal has its own test (rig's eval module).
            no_rehearsal: true,
            jobs: None,
        },
        &mut out,
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    let text = String::from_utf8_lossy(&out).to_string();
    assert!(text.contains("bottle-mocap-0000: 300 frame-sets"), "{text}");
    assert!(demos.join("bottle-mocap-0000/episode.json").exists());

    let eval_args = |methods: &str, jobs: Option<usize>, realtime: bool, out: &str| EvalArgs {
        task: vec![sim::objects::ObjectKind::Bottle],
        method: methods
            .split(',')
            .map(|m| rig::cli_values::method(m).unwrap_or_else(|e| panic!("{e}")))
            .collect(),
        episodes: vec![demos.clone()],
        noise: 0.0,
        models: None,
        limit: None,
        seed: 0,
        out: dir.path().join(out),
        latent: Default::default(),
        accept_damaged: false,
        realtime,
        jobs,
        seeds: 1,
    };
    let results = dir.path().join("eval");
    let mut out = Vec::new();
    rig::commands::eval::eval(&eval_args("fingertip", None, false, "eval"), &mut out)
        .unwrap_or_else(|e| panic!("{e:#}"));
    let text = String::from_utf8_lossy(&out).to_string();
    assert!(
        text.contains("[1/1] bottle fingertip bottle-mocap-0000"),
        "{text}"
    );
    for file in [
        "table.md",
        "table.csv",
        "episodes.json",
        "bottle-fingertip.png",
    ] {
        assert!(results.join(file).exists(), "no {file}: {text}");
    }
    let episodes: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(results.join("episodes.json")).unwrap_or_default(),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    // The robot executed the demo (no pre-flight refusal) and the object's error was measured.
    let first = &episodes[0];
    assert!(
        first["com_error_m"].as_f64().is_some_and(f64::is_finite),
        "{first}"
    );
    let csv = std::fs::read_to_string(results.join("table.csv")).unwrap_or_default();
    assert!(
        csv.lines()
            .nth(1)
            .is_some_and(|l| l.starts_with("bottle,fingertip,")),
        "{csv}"
    );

    // On the simulated clock the results do not depend on how many episodes run at once: the
    // same bytes with one and with two.
    let read = |dir: &str, file: &str| {
        std::fs::read(results.with_file_name(dir).join(file))
            .unwrap_or_else(|e| panic!("{dir}/{file}: {e}"))
    };
    for (jobs, name) in [(1, "jobs-1"), (2, "jobs-2")] {
        rig::commands::eval::eval(
            &eval_args("fingertip,oracle", Some(jobs), false, name),
            &mut Vec::new(),
        )
        .unwrap_or_else(|e| panic!("{e:#}"));
    }
    for file in ["episodes.json", "table.csv"] {
        assert!(
            read("jobs-1", file) == read("jobs-2", file),
            "{file} differs between --jobs 1 and --jobs 2"
        );
    }
    // The machine's clock, as the robot runs it, gives the same outcome (the baseline's, the
    // oracle's pick) and, for the baseline, nearly the same COM error as the simulated clock.
    rig::commands::eval::eval(
        &eval_args("fingertip,oracle", Some(1), true, "realtime"),
        &mut Vec::new(),
    )
    .unwrap_or_else(|e| panic!("{e:#}"));
    let json = |dir: &str, file: &str| -> Vec<serde_json::Value> {
        serde_json::from_slice(&read(dir, file)).unwrap_or_else(|e| panic!("{e}"))
    };
    let timing = json("realtime", "timing.json");
    for ((simulated, wall), pace) in json("jobs-1", "episodes.json")
        .iter()
        .zip(json("realtime", "episodes.json"))
        .zip(&timing)
    {
        let what = format!("{simulated}\n{wall}\n{pace}");
        // The machine's clock is only the robot's when the physics keeps up with it: on a
        // machine too loaded for that (the other tests), the two runs are not comparable.
        let rate = pace["world_rate"].as_f64().unwrap_or(0.0);
        if rate < MIN_WORLD_RATE {
            eprintln!("the world ran at {rate:.2}× real time: not compared ({what})");
            continue;
        }
        assert_eq!(simulated["method"], wall["method"], "{what}");
        let subtasks = |v: &serde_json::Value| v["subtasks"].as_u64().unwrap_or(0);
        if simulated["method"] == "oracle" {
            // The bottle is picked on both clocks. How it is put down is not compared, nor the
            // COM error that follows from it: a held bottle lands differently on two runs of the
            // machine's clock (3.5 or 9.5 cm from the demo's place; once tilted 17°, not at
            // rest; once toppled, 13 cm off, on CI's two cores at 1.00× real time).
            assert!(subtasks(simulated) >= 1 && subtasks(&wall) >= 1, "{what}");
            continue;
        }
        for key in ["success", "paper_success", "subtasks"] {
            assert_eq!(simulated[key], wall[key], "{key}: {what}");
        }
        // Knocked off the table on both clocks, within a tick of each other: where it comes to
        // rest on the floor is chaos (0.67 and 0.83 m of COM error on one run), not the clock.
        let fell = |v: &serde_json::Value| {
            v["failure"]
                .as_str()
                .is_some_and(|f| f.contains("left the table"))
        };
        if fell(simulated) && fell(&wall) {
            continue;
        }
        let com = |v: &serde_json::Value| v["com_error_m"].as_f64().unwrap_or(f64::NAN);
        let (a, b) = (com(simulated), com(&wall));
        assert!(
            (a - b).abs() <= COM_TOLERANCE_M + 0.1 * a.abs().max(b.abs()),
            "COM error {a} m on the simulated clock, {b} m on the machine's: {what}"
        );
    }
}

/// The pace of the physics on the machine's clock below which it fell behind the arm.
const MIN_WORLD_RATE: f64 = 0.97;

/// How far the baseline's COM errors on the two clocks may differ (beyond 10 % of the larger): on
/// the machine's clock the physics and the arm drift apart by a tick now and then, and the
/// fingers push the bottle by that much more or less.
const COM_TOLERANCE_M: f64 = 0.03;
