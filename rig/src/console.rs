//! The operator console for recording sessions (ratatui): the devices and their rates, drops,
//! the current episode and its length, and keys to stop, discard and mark the episode.
//!
//! | key | action |
//! |---|---|
//! | `s` | stop and keep the episode |
//! | `d` | stop and discard it (its directory is removed) |
//! | `y` / `n` | mark it a success / a failure (written into `episode.json`) |
//! | `q`, Esc, Ctrl-C | as `s` |
//!
//! SIGINT and SIGTERM from outside stop and keep the episode too, as `s` does. With `NO_COLOR`
//! set (non-empty) the console draws without colour. It needs a terminal: the terminal is taken
//! before the capture starts, so that a console that cannot run creates no episode.

use std::io::Write;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ratatui::Terminal;
use ratatui::backend::Backend;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Color, Style, Stylize};
use ratatui::text::Line;
use ratatui::widgets::{Block, Borders, Gauge, Paragraph};

use capture::pipeline::{Control, Pipeline, Progress, RecordSettings};
use episode::{EpisodeMeta, Outcome};

/// What the console shows.
#[derive(Debug, Clone)]
pub struct ConsoleState {
    pub episode: String,
    pub task: String,
    pub cameras: usize,
    pub fps: f64,
    pub progress: Option<Progress>,
    pub started: Instant,
    pub outcome: Option<Outcome>,
    pub stop: Option<Action>,
    pub finished: bool,
    pub message: Option<String>,
    /// Draw in colour (false where `NO_COLOR` is set).
    pub colour: bool,
}

/// What a key asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    Stop,
    Discard,
    Mark(Outcome),
}

/// The action of a key, if it has one.
pub fn action_of(key: KeyCode) -> Option<Action> {
    match key {
        KeyCode::Char('s') | KeyCode::Char('q') | KeyCode::Esc => Some(Action::Stop),
        KeyCode::Char('d') => Some(Action::Discard),
        KeyCode::Char('y') => Some(Action::Mark(Outcome::Success)),
        KeyCode::Char('n') => Some(Action::Mark(Outcome::Failure)),
        _ => None,
    }
}

impl ConsoleState {
    pub fn new(pipeline: &Pipeline, settings: &RecordSettings) -> Self {
        Self {
            episode: settings.name.clone(),
            task: pipeline.task.clone(),
            cameras: pipeline.cameras.len(),
            fps: pipeline.fps,
            progress: None,
            started: Instant::now(),
            outcome: settings.outcome,
            stop: None,
            finished: false,
            message: None,
            colour: crate::logging::colour_allowed(),
        }
    }

    pub fn apply(&mut self, action: Action) {
        match action {
            Action::Mark(o) => self.outcome = Some(o),
            a => self.stop = Some(a),
        }
    }
}

/// Draws the console.
pub fn draw(frame: &mut ratatui::Frame, state: &ConsoleState) {
    let areas = Layout::vertical([
        Constraint::Length(4),
        Constraint::Length(6),
        Constraint::Length(3),
        Constraint::Min(3),
    ])
    .split(frame.area());
    let elapsed = state.started.elapsed().as_secs_f64();
    let p = state.progress;
    let rate = p.map(|p| p.sets as f64 / elapsed.max(1e-3)).unwrap_or(0.0);
    let episode = Paragraph::new(vec![
        Line::from(format!("episode {}   task: {}", state.episode, state.task)),
        Line::from(format!(
            "length {:.1} s (simulated {:.1} s)   outcome: {}",
            elapsed,
            p.map(|p| p.t).unwrap_or(0.0),
            match state.outcome {
                Some(Outcome::Success) => "success",
                Some(Outcome::Failure) => "failure",
                None => "not marked",
            }
        )),
    ])
    .block(Block::default().borders(Borders::ALL).title(" rig record "));
    frame.render_widget(episode, areas[0]);
    let devices = Paragraph::new(vec![
        Line::from(format!(
            "cameras  {} at {:.0} Hz: {:.1} frame-sets/s, {} partial, {} frames dropped",
            state.cameras,
            state.fps,
            rate,
            p.map(|p| p.partial).unwrap_or(0),
            p.map(|p| p.dropped).unwrap_or(0)
        )),
        Line::from(format!(
            "glove    {} samples, hand {}",
            p.map(|p| p.glove_samples).unwrap_or(0),
            p.and_then(|p| p.hand_age)
                .map(|a| format!("aligned ({:.1} ms old)", a * 1e3))
                .unwrap_or_else(|| "missing".into())
        )),
        Line::from(vec![
            "object   ".into(),
            match (p.is_some_and(|p| p.task_object_tracked), state.colour) {
                (true, true) => "tracked".fg(Color::Green),
                (false, true) => "lost".fg(Color::Red),
                (true, false) => "tracked".into(),
                (false, false) => "lost".bold(),
            },
        ]),
    ])
    .block(Block::default().borders(Borders::ALL).title(" devices "));
    frame.render_widget(devices, areas[1]);
    let ratio = p
        .map(|p| p.sets as f64 / p.pulses.max(1) as f64)
        .unwrap_or(0.0);
    frame.render_widget(
        Gauge::default()
            .block(Block::default().borders(Borders::ALL).title(" frame-sets "))
            .gauge_style(if state.colour {
                Style::default().fg(Color::Cyan)
            } else {
                Style::default()
            })
            .ratio(ratio.clamp(0.0, 1.0)),
        areas[2],
    );
    let help = Paragraph::new(vec![
        Line::from("s stop and keep · d discard · y success · n failure · q stop"),
        Line::from(state.message.clone().unwrap_or_default()),
    ]);
    frame.render_widget(help, areas[3]);
}

/// Records with the console in the terminal; returns when the episode is finished.
pub fn record(
    pipeline: Pipeline,
    title: &str,
    settings: &RecordSettings,
    out: &mut dyn Write,
) -> anyhow::Result<()> {
    let state = Arc::new(Mutex::new(ConsoleState::new(&pipeline, settings)));
    let signals = crate::signals::SignalStop::watch()?;
    // The terminal first: where it cannot be had, nothing has been recorded yet.
    let mut terminal = match ratatui::try_init() {
        Ok(terminal) => terminal,
        Err(e) => {
            // Undo whatever part of raw mode and the alternate screen it got to.
            ratatui::restore();
            anyhow::bail!("--console: cannot take the terminal ({e})");
        }
    };
    let capture = {
        let (settings, state) = (settings.clone(), state.clone());
        std::thread::spawn(move || {
            let mut watch = |p: &Progress| {
                let mut s = state.lock().unwrap_or_else(|e| e.into_inner());
                s.progress = Some(*p);
                if s.stop.is_none() && signals.signalled() {
                    s.apply(Action::Stop);
                }
                if s.stop.is_some() {
                    Control::Stop
                } else {
                    Control::Continue
                }
            };
            let report = capture::pipeline::run(pipeline, Some(&settings), &mut watch);
            state.lock().unwrap_or_else(|e| e.into_inner()).finished = true;
            report
        })
    };
    let ui = run_ui(&mut terminal, &state);
    ratatui::restore();
    ui?;
    let report = capture
        .join()
        .map_err(|_| anyhow::anyhow!("the capture thread panicked"))??;
    let state = state.lock().unwrap_or_else(|e| e.into_inner()).clone();
    let dir = settings.root.join(&settings.name);
    capture::pipeline::print(title, &report, out)?;
    if state.stop == Some(Action::Discard) {
        std::fs::remove_dir_all(&dir)?;
        writeln!(out, "discarded {}", dir.display())?;
        return Ok(());
    }
    if state.outcome != settings.outcome {
        let mut meta = EpisodeMeta::load(&dir)?;
        meta.outcome = state.outcome;
        meta.store(&dir)?;
    }
    writeln!(out, "kept {} (outcome: {:?})", dir.display(), state.outcome)?;
    Ok(())
}

fn run_ui<B: Backend>(
    terminal: &mut Terminal<B>,
    state: &Arc<Mutex<ConsoleState>>,
) -> anyhow::Result<()> {
    loop {
        {
            let s = state.lock().unwrap_or_else(|e| e.into_inner());
            terminal
                .draw(|f| draw(f, &s))
                .map_err(|e| anyhow::anyhow!("the console: {e}"))?;
            if s.finished {
                return Ok(());
            }
        }
        if event::poll(Duration::from_millis(100))?
            && let Event::Key(key) = event::read()?
            && key.kind == KeyEventKind::Press
            // The terminal is raw: Ctrl-C arrives as a key, not as SIGINT.
            && let Some(action) = if key.modifiers.contains(KeyModifiers::CONTROL)
                && key.code == KeyCode::Char('c')
            {
                Some(Action::Stop)
            } else {
                action_of(key.code)
            }
        {
            let mut s = state.lock().unwrap_or_else(|e| e.into_inner());
            s.apply(action);
            s.message = Some(format!("{action:?}"));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;

    /// The console of a recording called `name` on the default simulated rig.
    fn console_of(name: &str) -> ConsoleState {
        let config = simrig::pipeline::SimCaptureConfig::default();
        let settings = RecordSettings {
            root: "episodes".into(),
            name: name.into(),
            min_free_bytes: 0,
            outcome: None,
            video_codec: Default::default(),
            log_images: None,
        };
        let (pipeline, _) =
            simrig::pipeline::sim_pipeline(&config).unwrap_or_else(|e| panic!("{e:#}"));
        ConsoleState::new(&pipeline, &settings)
    }

    #[test]
    fn the_console_shows_the_episode_the_devices_and_the_keys() {
        let mut state = console_of("mocap-7");
        state.progress = Some(Progress {
            sets: 45,
            pulses: 90,
            t: 1.5,
            dropped: 3,
            partial: 1,
            task_object_tracked: true,
            hand_age: Some(0.004),
            glove_samples: 180,
        });
        state.apply(action_of(KeyCode::Char('y')).unwrap_or_else(|| panic!("y marks")));
        let mut terminal = Terminal::new(TestBackend::new(100, 20))
            .unwrap_or_else(|e| panic!("test terminal: {e}"));
        terminal
            .draw(|f| draw(f, &state))
            .unwrap_or_else(|e| panic!("draw: {e}"));
        let text: String = terminal
            .backend()
            .buffer()
            .content()
            .iter()
            .map(|c| c.symbol())
            .collect();
        for needle in [
            "mocap-7",
            "pick up the bottle",
            "outcome: success",
            "16 at 30 Hz",
            "1 partial, 3 frames dropped",
            "180 samples, hand aligned (4.0 ms old)",
            "tracked",
            "50%",
        ] {
            assert!(text.contains(needle), "{needle:?} missing from the console");
        }
        assert_eq!(state.stop, None);
        state.apply(action_of(KeyCode::Char('d')).unwrap_or_else(|| panic!("d discards")));
        assert_eq!(state.stop, Some(Action::Discard));
        assert_eq!(action_of(KeyCode::Char('x')), None);
    }

    #[test]
    fn without_colour_no_cell_is_coloured() {
        let mut state = console_of("mocap-8");
        state.progress = Some(Progress {
            sets: 10,
            pulses: 20,
            t: 0.5,
            dropped: 0,
            partial: 0,
            task_object_tracked: true,
            hand_age: None,
            glove_samples: 5,
        });
        let coloured = |state: &ConsoleState| {
            let mut terminal = Terminal::new(TestBackend::new(100, 20))
                .unwrap_or_else(|e| panic!("test terminal: {e}"));
            terminal
                .draw(|f| draw(f, state))
                .unwrap_or_else(|e| panic!("draw: {e}"));
            terminal
                .backend()
                .buffer()
                .content()
                .iter()
                .filter(|c| c.fg != Color::Reset || c.bg != Color::Reset)
                .count()
        };
        state.colour = true;
        assert!(coloured(&state) > 0, "the colour console has no colour");
        state.colour = false;
        assert_eq!(coloured(&state), 0, "NO_COLOR: coloured cells");
    }
}
