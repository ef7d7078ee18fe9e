//! The per-sample path built a second time with AVX2 and FMA, chosen at run time on x86-64
//! processors that have both. The bank keeps each state row as four lanes, one per observer
//! ([`super::bank`]): one 256-bit register holds a row, where the baseline's SSE2 needs two.
//!
//! Both builds give the same bits: the same IEEE operations in the same order, since Rust
//! never fuses a multiply and an add on its own, and the crate's own sine, cosine and
//! exponentials (`trig`, `exponential`), which are such operations too. The fused ones are
//! written as `mul_add`, one correctly rounded operation wherever it runs: an FMA instruction
//! here and on AArch64, the platform's `fma` in the x86-64 baseline (IEEE 754's
//! fusedMultiplyAdd, which every libm rounds correctly, slower where there is no FMA unit).
//! The test below checks it on a stream with faults and jitter.

use super::{Detector, SampleError, Step};
use crate::dynamics::Sample;

/// Whether this processor has AVX2 and FMA.
pub(super) fn available() -> bool {
    std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
}

/// [`Detector::push`] through the AVX2 and FMA build. Call only where [`available`] is true, which
/// `Detector::wide` records.
#[allow(unsafe_code)]
pub(super) fn push(det: &mut Detector, s: &Sample) -> Result<Step, SampleError> {
    debug_assert!(available());
    // SAFETY: the only requirement of a `target_feature` function is that the processor has
    // the feature, and `Detector::wide` is true only where `available()` found it.
    unsafe { push_avx2(det, s) }
}

#[target_feature(enable = "avx2,fma")]
fn push_avx2(det: &mut Detector, s: &Sample) -> Result<Step, SampleError> {
    det.push_lanes(s)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::detector::DetectorConfig;
    use crate::dynamics::{ActuatorFault, VehicleParams};
    use crate::sim::trajectory::Trajectory;
    use crate::sim::{SimConfig, Simulator};

    #[test]
    fn both_builds_give_the_same_bits() {
        if !available() {
            eprintln!("SKIPPED: this processor has no AVX2");
            return;
        }
        let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
        cfg.duration = 80.0;
        cfg.jitter = 0.2;
        cfg.faults.push(ActuatorFault::bias(2, 50.0, 0.5));
        let samples: Vec<Sample> = Simulator::new(cfg).map(|r| r.sample).collect();
        let build = || Detector::new(VehicleParams::default(), DetectorConfig::default()).unwrap();
        let (mut wide, mut base) = (build(), build());
        base.wide = false;
        assert!(wide.wide);
        let mut events = 0;
        for s in &samples {
            let (a, b) = (wide.push(s).unwrap(), base.push(s).unwrap());
            assert_eq!(
                a.residuals.map(f64::to_bits),
                b.residuals.map(f64::to_bits),
                "t = {}",
                s.t
            );
            assert_eq!(a, b, "t = {}", s.t);
            assert_eq!(
                wide.thresholds().map(f64::to_bits),
                base.thresholds().map(f64::to_bits)
            );
            events += a.events(s.t).iter().count();
        }
        assert!(events > 0, "the fault was raised");
    }
}
