//! A detector's whole state as bytes, restored exactly: what moves a vehicle's watch from one
//! process to another without restarting it cold (warm-up, friction estimate, alarm holds).
//!
//! The bytes are postcard: each `f64` is its eight bytes, so that a restored detector gives
//! the same bits as the one that was saved, sample for sample. They begin with
//! [`SNAPSHOT_FORMAT`]; a snapshot of another format is refused rather than misread. Restore
//! only snapshots a detector of this build wrote: the state is trusted as it is.

use super::Detector;
use serde::Serialize;

/// The layout of [`Detector::snapshot`]'s bytes. Bump it whenever a field of the detector or
/// of anything it holds changes (the test `a_fresh_detector_snapshot_has_the_known_size` fails
/// as a reminder).
pub const SNAPSHOT_FORMAT: u32 = 7;

/// Why a snapshot could not be taken or restored.
#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    /// Written by a build of another layout.
    #[error("snapshot format {found}; this build reads format {SNAPSHOT_FORMAT}")]
    Format {
        /// The format the snapshot says it has.
        found: u32,
    },
    /// The bytes are not a snapshot (truncated, or not one at all).
    #[error("the snapshot does not decode: {0}")]
    Decode(#[from] postcard::Error),
}

#[derive(Serialize)]
struct Written<'a> {
    format: u32,
    detector: &'a Detector,
}

impl Detector {
    /// The whole state, as bytes that [`Detector::restore`] turns back into this detector.
    pub fn snapshot(&self) -> Result<Vec<u8>, SnapshotError> {
        Ok(postcard::to_allocvec(&Written {
            format: SNAPSHOT_FORMAT,
            detector: self,
        })?)
    }

    /// The detector a [`Detector::snapshot`] saved, in the state it was in.
    pub fn restore(bytes: &[u8]) -> Result<Self, SnapshotError> {
        let (found, rest) = postcard::take_from_bytes::<u32>(bytes)?;
        if found != SNAPSHOT_FORMAT {
            return Err(SnapshotError::Format { found });
        }
        Ok(postcard::from_bytes(rest)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detector::{DetectorConfig, FrictionMode};
    use crate::dynamics::{ActuatorFault, Sample, VehicleParams};
    use crate::sim::trajectory::Trajectory;
    use crate::sim::{SimConfig, Simulator};

    /// What one sample gives, to the bit.
    fn outcome(d: &mut Detector, s: &Sample) -> String {
        let step = d.push(s).unwrap();
        format!(
            "{:?} {:?} {:?} {} {:?} {:?} {:?}",
            step.residuals.map(f64::to_bits),
            d.thresholds().map(f64::to_bits),
            step.events(s.t),
            step.armed(),
            step.restart(),
            d.friction_estimate().map(f64::to_bits),
            d.friction_nominal().to_bits(),
        )
    }

    /// A jittered run with a gap, a fault raised and cleared, and friction estimated.
    fn run() -> Vec<Sample> {
        let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
        cfg.duration = 70.0;
        cfg.jitter = 0.2;
        cfg.seed = 5;
        cfg.faults.push(ActuatorFault::bias(2, 40.0, 0.5));
        cfg.faults.push(ActuatorFault::bias(2, 55.0, -0.5));
        let mut samples: Vec<Sample> = Simulator::new(cfg).map(|r| r.sample).collect();
        // A gap the bank restarts after.
        samples.retain(|s| !(20.0..23.0).contains(&s.t));
        samples
    }

    fn detector() -> Detector {
        Detector::with_friction(
            VehicleParams::default(),
            DetectorConfig::default(),
            FrictionMode::Auto,
        )
        .unwrap()
    }

    #[test]
    fn a_run_split_anywhere_and_restored_gives_the_same_bits() {
        let samples = run();
        let mut whole = detector();
        let reference: Vec<String> = samples.iter().map(|s| outcome(&mut whole, s)).collect();
        let raised = reference.iter().filter(|o| o.contains("Raised")).count();
        let cleared = reference.iter().filter(|o| o.contains("Cleared")).count();
        assert!(raised > 0 && cleared > 0, "the run raises and clears");
        assert!(
            reference.iter().any(|o| o.contains("Gap")),
            "and restarts after its gap"
        );

        // Saved and restored every 37 samples, each time continuing from the restored copy.
        let mut moved = detector();
        for (i, s) in samples.iter().enumerate() {
            if i % 37 == 0 {
                moved = Detector::restore(&moved.snapshot().unwrap()).unwrap();
            }
            assert_eq!(
                outcome(&mut moved, s),
                reference[i],
                "sample {i}, t = {}",
                s.t
            );
        }
        // And split once at points across the run, from an uninterrupted prefix.
        for split in [0, 1, 2, 150, 1999, 2400, 4010, samples.len() - 1] {
            let mut d = detector();
            for s in &samples[..split] {
                d.push(s).unwrap();
            }
            let mut d = Detector::restore(&d.snapshot().unwrap()).unwrap();
            for (i, s) in samples.iter().enumerate().skip(split) {
                assert_eq!(
                    outcome(&mut d, s),
                    reference[i],
                    "split {split}, sample {i}"
                );
            }
        }
    }

    #[test]
    fn a_restored_detector_snapshots_to_the_same_bytes() {
        let mut d = detector();
        for s in run().iter().take(3000) {
            d.push(s).unwrap();
        }
        let bytes = d.snapshot().unwrap();
        assert_eq!(
            Detector::restore(&bytes).unwrap().snapshot().unwrap(),
            bytes
        );
    }

    #[test]
    fn another_format_or_broken_bytes_are_refused() {
        let mut bytes = detector().snapshot().unwrap();
        assert!(matches!(
            Detector::restore(&bytes[..bytes.len() / 2]),
            Err(SnapshotError::Decode(_))
        ));
        bytes[0] = 99;
        let e = Detector::restore(&bytes).unwrap_err();
        assert!(matches!(e, SnapshotError::Format { found: 99 }), "{e}");
        assert!(matches!(
            Detector::restore(&[]),
            Err(SnapshotError::Decode(_))
        ));
    }

    #[test]
    fn a_fresh_detector_snapshot_has_the_known_size() {
        // Changes when the detector's layout does: bump SNAPSHOT_FORMAT with it.
        let n = detector().snapshot().unwrap().len();
        assert_eq!(n, 2763, "snapshot of a fresh detector: {n} bytes");
    }
}
