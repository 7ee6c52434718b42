//! The live view: `--view` targets, a rig built without rerun saying so, and (with the `rerun`
//! feature) a capture streamed into an `.rrd` file.

use capture::liveview::ViewTarget;

#[test]
fn view_targets_are_spawn_a_viewer_url_or_an_rrd_file() {
    assert_eq!(ViewTarget::parse("spawn").ok(), Some(ViewTarget::Spawn));
    assert_eq!(
        ViewTarget::parse("rerun+http://127.0.0.1:9876/proxy").ok(),
        Some(ViewTarget::Connect(
            "rerun+http://127.0.0.1:9876/proxy".into()
        ))
    );
    assert_eq!(
        ViewTarget::parse("out/capture.rrd").ok(),
        Some(ViewTarget::Save("out/capture.rrd".into()))
    );
    let error = ViewTarget::parse("capture.mp4")
        .err()
        .map(|e| e.to_string());
    assert!(error.is_some_and(|e| e.contains("FILE.rrd")));
}

#[cfg(not(feature = "rerun"))]
#[test]
fn a_rig_built_without_rerun_names_the_feature() {
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_rig"))
        .args([
            "capture",
            "--sim",
            "--seconds",
            "0.1",
            "--cameras",
            "2",
            "--view",
            "x.rrd",
        ])
        .output()
        .unwrap_or_else(|e| panic!("cannot run rig: {e}"));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(!output.status.success());
    assert!(stderr.contains("--features rerun"), "{stderr}");
}

/// The simulated capture streamed into an `.rrd` file: the file holds the recording, and grows
/// with the frame-sets logged.
#[cfg(feature = "rerun")]
#[test]
fn a_capture_streams_into_an_rrd_file() {
    let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
    let size = |seconds: f64, name: &str| {
        let path = dir.path().join(name);
        let config = simrig::pipeline::SimCaptureConfig {
            cameras: 3,
            seconds,
            ..simrig::pipeline::SimCaptureConfig::default()
        };
        let (mut pipeline, _) =
            simrig::pipeline::sim_pipeline(&config).unwrap_or_else(|e| panic!("{e:#}"));
        pipeline.view = Some(
            capture::liveview::LiveView::open(&ViewTarget::Save(path.clone()), 2)
                .unwrap_or_else(|e| panic!("{e:#}")),
        );
        let report = capture::pipeline::run(pipeline, None, &mut |_| {
            capture::pipeline::Control::Continue
        })
        .unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(report.sets, (seconds * 30.0).round() as u64);
        let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        // An rrd file starts with rerun's magic.
        assert_eq!(&bytes[..3], b"RRF", "{}", path.display());
        bytes.len()
    };
    let short = size(0.2, "short.rrd");
    let long = size(1.0, "long.rrd");
    assert!(
        long > 3 * short,
        "{short} bytes for 6 frame-sets, {long} for 30"
    );
}
