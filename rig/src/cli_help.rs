//! The texts shown after the options in `--help`: the environment the binary reads, and examples of
//! the main commands. Every line of an `Examples:` block that starts with `rig ` is a command that
//! parses as written (a test runs each through the parser); placeholders in capitals (RIG.toml,
//! DIR) are files the user supplies.

/// After the top-level options: the environment and the first commands to try.
pub const TOP: &str = "\
Environment:
  RUST_LOG   Which log lines go to stderr, in tracing's filter syntax (`debug`,
             `warn,capture=debug`); default `info`.
  RIG_LOG    The same, read by rig only; where both are set, RIG_LOG wins.
  NO_COLOR   Any non-empty value: no colour in the log lines, the recording console or the
             progress bars (https://no-color.org).

Examples:
  # Everything the rig does so far, end to end on the simulated rig
  rig demo
  # Shell completions and the manual pages
  rig completions bash > ~/.local/share/bash-completion/completions/rig
  rig man --out ~/.local/share/man/man1";

/// `rig demo`.
pub const DEMO: &str = "\
Examples:
  # Run it all in a temporary directory, removed at the end
  rig demo
  # Keep the episode, its LeRobot dataset and the training arrays
  rig demo --keep demo-out
  # The learned method on models of your own (rig train … --models models)
  rig demo --models models";

/// `rig record mocap`.
pub const RECORD_MOCAP: &str = "\
Examples:
  # 4 s on the simulated rig (16 synthetic cameras, the glove emulator)
  rig record mocap --sim --seconds 4 --out episodes
  # One of the paper's tasks, its variation from seed 3, marked a success
  rig record mocap --sim --task bottle --seed 3 --outcome success --out episodes --name bottle-3
  # A real rig, with the operator console (needs a terminal)
  rig record mocap --config RIG.toml --seconds 60 --console --out episodes";

/// `rig record teleop`.
pub const RECORD_TELEOP: &str = "\
Examples:
  # The simulated robot teleoperated by a scripted operator, 4 cameras at 15 Hz
  rig record teleop --sim --seconds 4 --out episodes
  # Fingertips and middle joints retargeted, 2 cameras at 640 x 480
  rig record teleop --sim --retargeter fingertip-midjoint --cameras 2 --out episodes
  # A real rig: its cameras, arm, hand, glove and deadman pendant from the rig file
  rig record teleop --config RIG.toml --seconds 60 --out episodes";

/// `rig capture`.
pub const CAPTURE: &str = "\
Examples:
  # 5 simulated seconds, every pulse processed as fast as the machine allows
  rig capture --sim --seconds 5
  # Paced by the trigger box emulator, 4 cameras; late frames are dropped and counted
  rig capture --sim --realtime --cameras 4 --seconds 10
  # A real rig's cameras, trigger and glove
  rig capture --config RIG.toml --seconds 30";

/// `rig calibrate intrinsics`.
pub const CALIBRATE_INTRINSICS: &str = "\
Examples:
  rig calibrate intrinsics --board assets/boards/charuco_5x7_40mm.toml --images shots/cam00 --out cam00.toml";

/// `rig calibrate cameras`.
pub const CALIBRATE_CAMERAS: &str = "\
Examples:
  # shots/cam00/0001.png, shots/cam01/0001.png, ...: same stem, same instant
  rig calibrate cameras --board assets/boards/charuco_5x7_40mm.toml --images shots --out calibration
  # The world frame on the board of instant 0007, intrinsics kept as calibrated alone
  rig calibrate cameras --board assets/boards/charuco_5x7_40mm.toml --images shots --out calibration --world-frame 0007 --fix-intrinsics";

/// `rig calibrate register`.
pub const CALIBRATE_REGISTER: &str = "\
Examples:
  # The robot from a teleop episode in which a marker cube on the flange was tracked
  rig calibrate register --device robot --episode episodes/teleop-1 --object marker_cube --out robot-registration.toml
  # The glove's body from pairs of poses (JSON lines)
  rig calibrate register --device glove --pairs pairs.jsonl --out glove-registration.toml";

/// `rig replay`.
pub const REPLAY: &str = "\
Examples:
  # Check the whole trajectory and print the plan; nothing moves
  rig replay assets/trajectories/demo_grasp_r.json --sim --dry-run
  # Replay it on the emulators at half speed and record it as an episode
  rig replay assets/trajectories/demo_grasp_r.json --sim --speed 0.5 --record episodes
  # On a real rig
  rig replay trajectory.json --config RIG.toml";

/// `rig export`.
pub const EXPORT: &str = "\
Examples:
  # A LeRobot v3 dataset of every successful episode in episodes/
  rig export lerobot episodes --out dataset
  # Two cameras only, failures included
  rig export lerobot episodes --out dataset --cameras cam00,cam01 --include-failures
  # The O / H / R arrays of each episode, as parquet files
  rig export trajectories episodes --out arrays";

/// `rig simulate demos`.
pub const SIMULATE_DEMOS: &str = "\
Examples:
  # 10 mocap demos of the bottle task, seeds 0-9, 8 cameras
  rig simulate demos --task bottle --count 10 --out demos
  # 5 teleop demos of the bowl task from seed 100, no cameras
  rig simulate demos --task bowl --kind teleop --count 5 --first-seed 100 --cameras 0 --out demos";

/// `rig eval`.
pub const EVAL: &str = "\
Examples:
  # Two baselines on held-out bottle and bowl demos
  rig eval --task bottle,bowl --method fingertip,fingertip-midjoint --episodes held-out --out results
  # The learned method with 5 mm of input noise, 4 demos per task
  rig eval --task bottle --method learned --models models --episodes held-out --noise 0.005 --limit 4 --out results
  # One replay at a time on the machine's clock, as the robot runs it (about 11 s per 10-s demo)
  rig eval --task bottle --method oracle --episodes held-out --realtime --out results-wall
  # Every task, two episodes at once: 100 demos per task is scripts/eval-at-scale.sh
  rig eval --task bottle,bowl,book --method fingertip,fingertip-midjoint,oracle --episodes held-out --jobs 2 --out results
  # The learned method on Ψs of 3 training seeds (rig train manifold-ohr --seeds 3): a row per
  # seed, and their spread in results/seeds.md
  rig eval --task bowl --method fingertip,learned --models models --seeds 3 --episodes held-out --out results";

/// `rig train regressor`.
pub const TRAIN_REGRESSOR: &str = "\
Examples:
  rig train regressor --episodes demos --models models
  # A quick small run, starting over
  rig train regressor --episodes demos --models models --epochs 5 --width 64 --fresh";

/// `rig train manifold-oh`.
pub const TRAIN_MANIFOLD_OH: &str = "\
Examples:
  rig train manifold-oh --task bottle --episodes demos --models models
  rig train manifold-oh --task book --episodes demos --models models --width 64 --epochs 60";

/// `rig train manifold-ohr`.
pub const TRAIN_MANIFOLD_OHR: &str = "\
Examples:
  # On the triplets `rig synthesize` wrote into models/bottle/triplets
  rig train manifold-ohr --task bottle --models models
  # Three trainings with seeds 0, 1, 2 (models/bowl/manifold-ohr, manifold-ohr-seed-1, -seed-2),
  # for rig eval --seeds 3
  rig train manifold-ohr --task bowl --models models --width 64 --epochs 30 --seeds 3";

/// `rig completions`.
pub const COMPLETIONS: &str = "\
Examples:
  # bash: loaded by bash-completion from the next shell on
  rig completions bash > ~/.local/share/bash-completion/completions/rig
  # zsh: a directory on $fpath
  rig completions zsh > ~/.zfunc/_rig
  # fish
  rig completions fish > ~/.config/fish/completions/rig.fish";

/// `rig man`.
pub const MAN: &str = "\
Examples:
  # One page per command (rig.1, rig-record-mocap.1, ...), then `man rig-record-mocap`
  rig man --out ~/.local/share/man/man1
  # The top page, read at once
  rig man | man -l -";
