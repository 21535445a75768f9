//! Frame statistics: redraw and sample rates, GPU pass times, UI cost, ray counts.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use velvet_gpu::GpuRayCounters;

/// Counts events over the last second.
#[derive(Debug, Default)]
pub struct RateMeter {
    events: VecDeque<(Instant, u32)>,
}

impl RateMeter {
    /// Records `n` events at `now`.
    pub fn add(&mut self, now: Instant, n: u32) {
        self.events.push_back((now, n));
        while self.events.front().is_some_and(|(t, _)| now.duration_since(*t) > WINDOW) {
            self.events.pop_front();
        }
    }

    /// Events per second over the last second (0 until two records exist).
    pub fn rate(&self) -> f64 {
        let (Some(first), Some(last)) = (self.events.front(), self.events.back()) else {
            return 0.0;
        };
        let dt = last.0.duration_since(first.0).as_secs_f64();
        if dt <= 0.0 {
            return 0.0;
        }
        // The first record's events happened before the measured span began.
        let n: u32 = self.events.iter().skip(1).map(|(_, n)| n).sum();
        n as f64 / dt
    }
}

const WINDOW: Duration = Duration::from_secs(1);

/// An exponential moving average.
#[derive(Clone, Copy, Debug, Default)]
pub struct Ema {
    value: Option<f64>,
}

impl Ema {
    /// Adds a sample (weight 0.1 once started).
    pub fn add(&mut self, x: f64) {
        self.value = Some(match self.value {
            None => x,
            Some(v) => v + 0.1 * (x - v),
        });
    }

    /// The average, if any sample was added.
    pub fn get(&self) -> Option<f64> {
        self.value
    }
}

/// What the statistics panel shows.
#[derive(Debug, Default)]
pub struct Stats {
    /// Window redraws.
    pub redraws: RateMeter,
    /// Accumulated frames.
    pub samples: RateMeter,
    /// GPU milliseconds of the last timed `trace_frame` pass.
    pub trace_ms: Option<f64>,
    /// GPU milliseconds of the last timed `tonemap` pass.
    pub tonemap_ms: Option<f64>,
    /// Wall-clock milliseconds of the last timed frame (submission to completion).
    pub timed_wall_ms: Option<f64>,
    /// When the last timed frame ran.
    pub last_timed: Option<Instant>,
    /// CPU milliseconds of a redraw's interface when egui's pass runs: the pass (layout,
    /// input), tessellation, the upload of its vertices and the recording of its render pass.
    pub ui_ms: Ema,
    /// CPU milliseconds of a redraw's interface when the pass is skipped: the previous pass's
    /// paint jobs recorded again.
    pub cached_ui_ms: Ema,
    /// egui passes run.
    pub passes: RateMeter,
    /// Wall milliseconds per accumulated frame (for the batch size).
    pub frame_ms: Ema,
    /// Wall milliseconds per accumulated frame of the redraws while nothing moved (frames
    /// batched for [`crate::redraw::TARGET_REDRAW_MS`], so about the GPU time of a frame).
    pub still_frame_ms: Ema,
    /// Rays of one frame, counted once per configuration.
    pub rays: Option<GpuRayCounters>,
    /// The configuration the rays were counted for.
    pub rays_version: Option<u64>,
}

impl Stats {
    /// Milliseconds one frame takes on the GPU: the `trace_frame` timestamps, unless they are
    /// implausibly short against the wall clock of the same frame (some CPU drivers write
    /// timestamps when commands are recorded), then the wall clock.
    pub fn frame_ms(&self) -> Option<f64> {
        match (self.trace_ms, self.timed_wall_ms) {
            (Some(t), Some(w)) if t < 0.25 * w => Some(w),
            (Some(t), _) if t > 0.0 => Some(t),
            (_, w) => w,
        }
    }

    /// Milliseconds of GPU time one frame takes, for the frames-per-redraw policy: the timed
    /// frames' [`Stats::frame_ms`] if any, else the wall time per frame while nothing moved.
    pub fn frame_gpu_ms(&self) -> Option<f64> {
        self.frame_ms().or(self.still_frame_ms.get())
    }

    /// Whether the GPU timestamps disagree with the wall clock (see [`Stats::frame_ms`]).
    pub fn timestamps_implausible(&self) -> bool {
        matches!((self.trace_ms, self.timed_wall_ms), (Some(t), Some(w)) if t < 0.25 * w)
    }

    /// Rays per second: one frame's rays over the time of one frame ([`Stats::frame_ms`]), or
    /// times the measured frame rate.
    pub fn rays_per_second(&self) -> Option<f64> {
        let rays = self.rays?.rays() as f64;
        match self.frame_ms() {
            Some(ms) if ms > 0.0 => Some(rays / (ms * 1e-3)),
            _ => {
                let fps = self.samples.rate();
                (fps > 0.0).then_some(rays * fps)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_counts_events_over_the_span() {
        let t0 = Instant::now();
        let mut m = RateMeter::default();
        assert_eq!(m.rate(), 0.0);
        for i in 0..=10 {
            m.add(t0 + Duration::from_millis(50 * i), 2);
        }
        // 10 records of 2 after the first, over 0.5 s.
        assert!((m.rate() - 40.0).abs() < 1e-9, "{}", m.rate());
        // Old records drop out of the one-second window.
        m.add(t0 + Duration::from_millis(2000), 1);
        assert_eq!(m.rate(), 0.0);
        let mut e = Ema::default();
        assert_eq!(e.get(), None);
        e.add(10.0);
        e.add(20.0);
        assert!((e.get().unwrap() - 11.0).abs() < 1e-12);
    }

    #[test]
    fn rays_per_second_prefers_gpu_time() {
        let mut s = Stats {
            rays: Some(GpuRayCounters { primary: 1000, shadow: 2000, ..Default::default() }),
            trace_ms: Some(10.0),
            ..Default::default()
        };
        assert_eq!(s.rays_per_second(), Some(300_000.0));
        // Timestamps far below the wall clock of the same frame are not trusted.
        s.timed_wall_ms = Some(100.0);
        assert!(s.timestamps_implausible());
        assert_eq!(s.rays_per_second(), Some(30_000.0));
        s.timed_wall_ms = Some(12.0);
        assert!(!s.timestamps_implausible());
        assert_eq!(s.rays_per_second(), Some(300_000.0));
        s.trace_ms = None;
        s.timed_wall_ms = None;
        assert_eq!(s.rays_per_second(), None, "no frame rate yet");
        // The policy's frame time: timed frames first, else the batched frames' wall time.
        assert_eq!(s.frame_gpu_ms(), None);
        s.still_frame_ms.add(2.5);
        assert_eq!(s.frame_gpu_ms(), Some(2.5));
        s.trace_ms = Some(1.5);
        assert_eq!(s.frame_gpu_ms(), Some(1.5));
    }
}
