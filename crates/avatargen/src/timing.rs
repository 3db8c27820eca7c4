//! Where a forward pass spends its time, stage by stage, for `avatargen bench generator`.
//!
//! The hot path only marks its stages ([`stage`]); nothing is threaded through it. A
//! caller that wants the split runs the pass inside [`record`], which collects the
//! marks of the current thread. Outside a recording a mark costs one thread-local read.
//! The stages of one pass run on the thread that called it (rayon's workers run inside
//! a stage, never across one), so one thread's marks are the whole pass.

use std::cell::RefCell;
use std::time::{Duration, Instant};

/// The stages of the generator, in the order a forward pass runs them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// z, c → w.
    Mapping,
    /// w → canonical tri-plane.
    Synthesis,
    /// Body model forward pass and the posed bodies' spatial structures.
    Posing,
    /// Per-ray near/far narrowed to the band around the body.
    RayBounds,
    /// Nearest-vertex look-ups, inverse LBS and the residual deformation: x → x̄.
    CanonicalMapping,
    /// Closest surface point and sign: d_o(x), and the culling it decides.
    BodySdf,
    /// Tri-plane sampling and the SDF and colour MLPs.
    Mlps,
    /// Volume integration into feature image, depth and opacity.
    Integration,
    /// Feature image → final image.
    SuperResolution,
}

impl Stage {
    pub const ALL: [Stage; 9] = [
        Stage::Mapping,
        Stage::Synthesis,
        Stage::Posing,
        Stage::RayBounds,
        Stage::CanonicalMapping,
        Stage::BodySdf,
        Stage::Mlps,
        Stage::Integration,
        Stage::SuperResolution,
    ];

    /// Column heading in benchmark tables.
    pub fn label(self) -> &'static str {
        match self {
            Stage::Mapping => "mapping",
            Stage::Synthesis => "synth",
            Stage::Posing => "posing",
            Stage::RayBounds => "bounds",
            Stage::CanonicalMapping => "canon",
            Stage::BodySdf => "bodySDF",
            Stage::Mlps => "MLPs",
            Stage::Integration => "integr",
            Stage::SuperResolution => "superres",
        }
    }
}

/// Accumulated wall-clock time per stage.
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct StageTimes {
    times: [Duration; Stage::ALL.len()],
}

impl StageTimes {
    pub fn get(&self, stage: Stage) -> Duration {
        self.times[stage as usize]
    }

    pub fn add(&mut self, stage: Stage, elapsed: Duration) {
        self.times[stage as usize] += elapsed;
    }

    /// The sum over all stages.
    pub fn total(&self) -> Duration {
        self.times.iter().sum()
    }
}

thread_local! {
    static RECORDING: RefCell<Option<StageTimes>> = const { RefCell::new(None) };
}

fn recording() -> bool {
    RECORDING.with(|r| r.borrow().is_some())
}

/// Runs `work` as (part of) `stage`: its time is booked to that stage when the thread is
/// inside [`record`].
pub fn stage<T>(stage: Stage, work: impl FnOnce() -> T) -> T {
    if !recording() {
        return work();
    }
    let started = Instant::now();
    let value = work();
    let elapsed = started.elapsed();
    RECORDING.with(|r| {
        if let Some(times) = r.borrow_mut().as_mut() {
            times.add(stage, elapsed);
        }
    });
    value
}

/// Runs `work` and returns what its stages took. Recordings nest: an inner one takes
/// its own stages, and the outer one sees them too.
pub fn record<T>(work: impl FnOnce() -> T) -> (T, StageTimes) {
    let outer = RECORDING.with(|r| r.borrow_mut().replace(StageTimes::default()));
    let value = work();
    let inner = RECORDING
        .with(|r| r.borrow_mut().take())
        .unwrap_or_default();
    if let Some(mut outer) = outer {
        for s in Stage::ALL {
            outer.add(s, inner.get(s));
        }
        RECORDING.with(|r| *r.borrow_mut() = Some(outer));
    }
    (value, inner)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn busy(d: Duration) {
        let started = Instant::now();
        while started.elapsed() < d {
            std::hint::black_box(0u64);
        }
    }

    #[test]
    fn stages_book_to_their_own_rows_only_while_recording() {
        // Outside a recording nothing is kept.
        stage(Stage::Mlps, || busy(Duration::from_millis(2)));
        let ((), times) = record(|| {
            stage(Stage::RayBounds, || busy(Duration::from_millis(3)));
            stage(Stage::BodySdf, || busy(Duration::from_millis(1)));
            stage(Stage::RayBounds, || busy(Duration::from_millis(3)));
        });
        assert!(times.get(Stage::RayBounds) >= Duration::from_millis(6));
        assert!(times.get(Stage::BodySdf) >= Duration::from_millis(1));
        assert!(times.get(Stage::BodySdf) < times.get(Stage::RayBounds));
        assert_eq!(times.get(Stage::Mlps), Duration::ZERO);
        assert_eq!(times.get(Stage::CanonicalMapping), Duration::ZERO);
        assert!(times.total() >= Duration::from_millis(7));
        assert!(!recording());
    }

    #[test]
    fn nested_recordings_are_seen_by_the_outer_one() {
        let ((_, inner), outer) = record(|| {
            stage(Stage::Mapping, || busy(Duration::from_millis(1)));
            record(|| stage(Stage::Synthesis, || busy(Duration::from_millis(2))))
        });
        assert_eq!(inner.get(Stage::Mapping), Duration::ZERO);
        assert!(inner.get(Stage::Synthesis) >= Duration::from_millis(2));
        assert_eq!(outer.get(Stage::Synthesis), inner.get(Stage::Synthesis));
        assert!(outer.get(Stage::Mapping) >= Duration::from_millis(1));
    }
}
