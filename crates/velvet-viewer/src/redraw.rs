//! The redraw policy shared by the window ([`crate::run`]) and the off-screen measurement
//! ([`crate::headless`]): whether a redraw runs egui's pass or draws the previous pass's paint
//! jobs again ([`pass_needed`]), and how many frames it adds to the accumulation
//! ([`frames_per_redraw`]).

use std::time::{Duration, Instant};

use crate::settings::Panels;

/// How often the figures the panels show (samples, redraws and samples per second, GPU times,
/// rays per second) refresh while nothing else changes: 4 times a second.
pub const STATS_INTERVAL: Duration = Duration::from_millis(250);
/// Passes that always run after the start (egui lays new windows out unseen in their first
/// passes).
pub const WARMUP_PASSES: u64 = 3;
/// Frames per redraw at most while nothing moves.
pub const MAX_FRAMES_PER_REDRAW: u32 = 16;
/// Frames per redraw at most while the user moves something: few, so that a move shows on the
/// next redraw.
pub const MAX_FRAMES_WHILE_MOVING: u32 = 8;
/// GPU time a redraw lasts at least while the user moves something, milliseconds (a thousand
/// redraws a second, far above any display's refresh): short frames are batched so that what
/// each redraw costs besides its frames (the interface's pass and its draw over the image) is
/// spread over several.
pub const MIN_MOVING_REDRAW_MS: f64 = 1.0;
/// Wall time a redraw aims at while the image converges, milliseconds.
pub const TARGET_REDRAW_MS: f64 = 40.0;

/// What the interface shows besides what its own input changes, compared between redraws: a
/// pass whose `Shown` differs from the last pass's runs again.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shown {
    /// The workspace's configuration version (materials, settings, number of lights).
    pub config_version: u64,
    /// Which scene is open (counts the scenes opened).
    pub scene: u64,
    /// The window's size, pixels.
    pub size: (u32, u32),
    /// The open panels (Tab toggles them outside the pass).
    pub panels: Panels,
    /// Whether the compare renderer's image exists.
    pub second_image: bool,
    /// Status messages posted so far.
    pub messages: u64,
    /// Whether a scene is loading.
    pub loading: bool,
    /// Whether files are dragged over the window.
    pub hovering_files: bool,
    /// Whether the accumulation has stopped (the final sample count shows).
    pub converged: bool,
}

/// What the last pass left for the next redraw's decision.
#[derive(Clone, Copy, Debug)]
pub struct LastPass {
    /// When it ran.
    pub at: Instant,
    /// Passes run so far, this one included.
    pub count: u64,
    /// What was shown when it started.
    pub shown: Shown,
    /// When egui asked for the next pass (`None`: not until there is new input).
    pub repaint_at: Option<Instant>,
    /// Whether it changed egui's textures (the font atlas, images).
    pub textures_changed: bool,
}

impl LastPass {
    /// The record of a pass started at `at` showing `shown`, whose output asked for a repaint
    /// after `repaint_delay` (egui's `ViewportOutput::repaint_delay`; `Duration::MAX` when it
    /// asked for none).
    pub fn new(
        at: Instant,
        previous: Option<&LastPass>,
        shown: Shown,
        repaint_delay: Duration,
        textures_changed: bool,
    ) -> LastPass {
        LastPass {
            at,
            count: previous.map_or(1, |p| p.count + 1),
            shown,
            repaint_at: at.checked_add(repaint_delay),
            textures_changed,
        }
    }

    /// The record of the pass started at `at` showing `shown` that produced `output`: its
    /// repaint request (the root viewport's `repaint_delay`) and whether it changed textures.
    pub fn from_output(
        at: Instant,
        previous: Option<&LastPass>,
        shown: Shown,
        output: &egui::FullOutput,
    ) -> LastPass {
        let delay = output
            .viewport_output
            .get(&egui::ViewportId::ROOT)
            .map_or(Duration::MAX, |v| v.repaint_delay);
        LastPass::new(at, previous, shown, delay, !output.textures_delta.is_empty())
    }

    /// How long until the pass egui asked for is due (`Duration::MAX` when it asked for none).
    pub fn repaint_delay(&self, now: Instant) -> Duration {
        self.repaint_at.map_or(Duration::MAX, |t| t.saturating_duration_since(now))
    }
}

/// Whether the redraw at `now` runs egui's pass: when there is new input for egui
/// (`new_input`: pointer, keys, focus, files, resize), egui asked for a pass by now, the last
/// pass changed textures, anything in `shown` differs from the last pass's, the statistics
/// are due (every [`STATS_INTERVAL`] while the interface shows), or fewer than
/// [`WARMUP_PASSES`] passes ran. Otherwise the previous pass's paint jobs are drawn again over
/// the new image: nothing they show can have changed.
pub fn pass_needed(now: Instant, new_input: bool, shown: &Shown, last: Option<&LastPass>) -> bool {
    let Some(last) = last else { return true };
    new_input
        || last.count < WARMUP_PASSES
        || last.repaint_at.is_some_and(|t| t <= now)
        || last.textures_changed
        || *shown != last.shown
        || (shown.panels.ui && now.saturating_duration_since(last.at) >= STATS_INTERVAL)
}

/// Frames to add in one redraw, at most `wanted` (the frames the accumulation still wants).
///
/// While the user moves something (`interacting`), enough frames (`frame_gpu_ms` each) that
/// the redraw's GPU time is at least [`MIN_MOVING_REDRAW_MS`] and at least twice the
/// interface's CPU time per redraw (`ui_ms`, an average of recent passes; the CPU prepares the
/// next redraw while the GPU runs this one, so it then never waits for the interface):
/// `max(ceil(MIN_MOVING_REDRAW_MS / f), ceil(2 ui_ms / f))`, from 1 to
/// [`MAX_FRAMES_WHILE_MOVING`]; 1 while the frame time is unknown. Otherwise as many frames as
/// fit in [`TARGET_REDRAW_MS`] at the measured wall time per frame (`frame_wall_ms`), from 1
/// to [`MAX_FRAMES_PER_REDRAW`].
pub fn frames_per_redraw(
    interacting: bool,
    wanted: u32,
    ui_ms: Option<f64>,
    frame_gpu_ms: Option<f64>,
    frame_wall_ms: Option<f64>,
) -> u32 {
    let batch = if interacting {
        match (ui_ms, frame_gpu_ms) {
            (ui, Some(f)) if f > 0.0 && ui.is_none_or(f64::is_finite) => {
                let n = (MIN_MOVING_REDRAW_MS / f).max(2.0 * ui.unwrap_or(0.0) / f);
                n.ceil().clamp(1.0, MAX_FRAMES_WHILE_MOVING as f64) as u32
            }
            _ => 1,
        }
    } else {
        match frame_wall_ms {
            Some(ms) if ms > 0.0 => {
                (TARGET_REDRAW_MS / ms).clamp(1.0, MAX_FRAMES_PER_REDRAW as f64) as u32
            }
            _ => 1,
        }
    };
    batch.min(wanted)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shown() -> Shown {
        Shown {
            config_version: 3,
            scene: 1,
            size: (640, 480),
            panels: Panels::default(),
            second_image: false,
            messages: 2,
            loading: false,
            hovering_files: false,
            converged: false,
        }
    }

    /// A record of the fourth pass, started at `at`, that asked for no repaint.
    fn quiet(at: Instant) -> LastPass {
        let mut p = LastPass::new(at, None, shown(), Duration::MAX, false);
        p.count = 4;
        p
    }

    #[test]
    fn a_pass_is_skipped_only_when_nothing_can_have_changed() {
        let t0 = Instant::now();
        let soon = t0 + Duration::from_millis(10);
        let last = quiet(t0);
        assert!(pass_needed(t0, false, &shown(), None), "the first redraw");
        // Nothing new: skipped, with the interface shown or hidden.
        assert!(!pass_needed(soon, false, &shown(), Some(&last)));
        let hidden = Shown { panels: Panels { ui: false, ..Panels::default() }, ..shown() };
        let last_hidden = LastPass { shown: hidden, ..last };
        assert!(!pass_needed(t0 + Duration::from_secs(60), false, &hidden, Some(&last_hidden)));
        // New input.
        assert!(pass_needed(soon, true, &shown(), Some(&last)));
        // egui asked for a repaint: due now, or not yet.
        let asked = LastPass { repaint_at: Some(t0 + Duration::from_millis(5)), ..last };
        assert!(pass_needed(soon, false, &shown(), Some(&asked)));
        let later = LastPass { repaint_at: Some(t0 + Duration::from_millis(50)), ..last };
        assert!(!pass_needed(soon, false, &shown(), Some(&later)));
        assert!(pass_needed(t0 + Duration::from_millis(50), false, &shown(), Some(&later)));
        // Textures changed.
        let tex = LastPass { textures_changed: true, ..last };
        assert!(pass_needed(soon, false, &shown(), Some(&tex)));
        // The statistics are due (with the interface shown).
        assert!(!pass_needed(t0 + STATS_INTERVAL / 2, false, &shown(), Some(&last)));
        assert!(pass_needed(t0 + STATS_INTERVAL, false, &shown(), Some(&last)));
        // The first passes always run.
        let young = LastPass { count: WARMUP_PASSES - 1, ..last };
        assert!(pass_needed(soon, false, &shown(), Some(&young)));
        // Anything shown changed.
        let s = shown();
        for changed in [
            Shown { config_version: 4, ..s },
            Shown { scene: 2, ..s },
            Shown { size: (641, 480), ..s },
            Shown { panels: Panels { statistics: !s.panels.statistics, ..s.panels }, ..s },
            Shown { panels: Panels { ui: !s.panels.ui, ..s.panels }, ..s },
            Shown { second_image: true, ..s },
            Shown { messages: 3, ..s },
            Shown { loading: true, ..s },
            Shown { hovering_files: true, ..s },
            Shown { converged: true, ..s },
        ] {
            assert!(pass_needed(soon, false, &changed, Some(&last)), "{changed:?}");
        }
    }

    #[test]
    fn last_pass_counts_and_keeps_the_repaint_time() {
        let t0 = Instant::now();
        let a = LastPass::new(t0, None, shown(), Duration::MAX, true);
        assert_eq!((a.count, a.repaint_at), (1, None));
        assert_eq!(a.repaint_delay(t0), Duration::MAX);
        let b = LastPass::new(t0, Some(&a), shown(), Duration::from_millis(100), false);
        assert_eq!(b.count, 2);
        assert_eq!(b.repaint_delay(t0 + Duration::from_millis(40)), Duration::from_millis(60));
        assert_eq!(b.repaint_delay(t0 + Duration::from_secs(1)), Duration::ZERO);
        let c = LastPass::new(t0, Some(&b), shown(), Duration::ZERO, false);
        assert!(pass_needed(t0, false, &shown(), Some(&LastPass { count: 9, ..c })));
    }

    #[test]
    fn frames_while_moving_cover_the_interface_and_stay_few() {
        let f = |ui, gpu| frames_per_redraw(true, 1000, ui, gpu, Some(100.0));
        // Unknown frame time: one frame.
        assert_eq!(f(Some(0.6), None), 1);
        assert_eq!(f(Some(0.6), Some(0.0)), 1);
        // Short frames: at least MIN_MOVING_REDRAW_MS of them, with or without the interface.
        assert_eq!(f(None, Some(0.5)), 2);
        assert_eq!(f(Some(0.0), Some(0.5)), 2);
        assert_eq!(f(Some(0.5), Some(0.5)), 2);
        assert_eq!(f(None, Some(0.3)), 4);
        // The smallest n with n frames' GPU time at least twice the interface's CPU time.
        assert_eq!(f(Some(0.6), Some(0.54)), 3);
        assert_eq!(f(Some(1.1), Some(0.5)), 5);
        assert_eq!(f(Some(2.0), Some(0.5)), 8);
        // Long frames: one, unless the interface is longer still.
        assert_eq!(f(Some(0.5), Some(5.0)), 1);
        assert_eq!(f(Some(6.0), Some(5.0)), 3);
        // Capped.
        assert_eq!(f(Some(2.1), Some(0.5)), MAX_FRAMES_WHILE_MOVING);
        assert_eq!(f(Some(500.0), Some(0.5)), MAX_FRAMES_WHILE_MOVING);
        assert_eq!(f(Some(f64::INFINITY), Some(0.5)), 1);
        // Never more than the accumulation wants.
        assert_eq!(frames_per_redraw(true, 2, Some(5.0), Some(0.5), None), 2);
        assert_eq!(frames_per_redraw(true, 0, Some(5.0), Some(0.5), None), 0);
    }

    #[test]
    fn frames_while_converging_fill_the_target_redraw_time() {
        let f = |wall| frames_per_redraw(false, 1000, Some(50.0), Some(0.01), wall);
        // The interface's cost does not matter while nothing moves.
        assert_eq!(f(None), 1);
        assert_eq!(f(Some(0.0)), 1);
        assert_eq!(f(Some(TARGET_REDRAW_MS)), 1);
        assert_eq!(f(Some(100.0)), 1);
        assert_eq!(f(Some(TARGET_REDRAW_MS / 5.0)), 5);
        assert_eq!(f(Some(TARGET_REDRAW_MS / 5.5)), 5);
        assert_eq!(f(Some(0.5)), MAX_FRAMES_PER_REDRAW);
        assert_eq!(frames_per_redraw(false, 3, None, None, Some(0.5)), 3);
    }
}
