//! `calibrate`: thresholds measured on a fault-free log.

use super::detect::{replay, summary};
use super::input::BagArgs;
use super::{CliError, DetectorArgs};
use clap::Args;
use std::path::PathBuf;

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// A fault-free CSV or NDJSON sample log, or a ROS 2 bag in MCAP (`-` reads standard input).
    #[arg(long)]
    pub input: PathBuf,
    /// Thresholds are this multiple of the largest residual seen while armed.
    #[arg(long, default_value_t = 1.5)]
    pub margin: f64,
    #[command(flatten)]
    pub detector: DetectorArgs,
    #[command(flatten)]
    pub bag: BagArgs,
}

pub fn calibrate(a: &CalibrateArgs) -> Result<(), CliError> {
    if !(a.margin.is_finite() && a.margin >= 1.0) {
        return Err(CliError::Usage(format!(
            "--margin must be at least 1, got {}",
            a.margin
        )));
    }
    let (r, det) = replay(&a.input, &a.detector, &a.bag, |_| Ok(()))?;
    if r.armed_samples == 0 {
        return Err(CliError::NeverArmed);
    }
    if !r.events.is_empty() {
        eprintln!(
            "warning: the default thresholds raised {} event(s) on this log; is it fault-free?",
            r.events.len()
        );
    }
    // A floor at a tenth of the model's thresholds keeps a noise-free log from giving zero.
    let model = det.static_thresholds();
    let thresholds: Vec<f64> = (0..4)
        .map(|j| (a.margin * r.max_armed[j]).max(0.1 * model[j]))
        .collect();
    let out = serde_json::json!({
        "thresholds": thresholds,
        "max_residuals": r.max_armed,
        "margin": a.margin,
        "samples": r.samples,
        "armed_samples": r.armed_samples,
        "friction": det.friction_nominal(),
    });
    println!(
        "{}",
        serde_json::to_string_pretty(&out).map_err(std::io::Error::from)?
    );
    eprint!("{}", summary(&r, &det));
    Ok(())
}
