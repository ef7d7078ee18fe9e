//! What the commands that drive a server share: how fast to stream, the operator token, and
//! how alarms and the final verdicts are printed.

use super::CliError;
use crate::alarm::{Entry, EventKind};
use crate::client::drive::{Connection, Pace, Report};
use clap::Args;

#[derive(Args, Debug, Clone)]
pub struct PaceArgs {
    /// Vehicle time runs X times faster than wall time.
    #[arg(long, default_value_t = 1.0, conflicts_with = "as_fast_as_possible")]
    pub speed: f64,
    /// Stream as fast as the server takes the samples.
    #[arg(long)]
    pub as_fast_as_possible: bool,
}

impl PaceArgs {
    pub fn pace(&self) -> Result<Pace, CliError> {
        if self.as_fast_as_possible {
            return Ok(Pace::AsFastAsPossible);
        }
        if !(self.speed.is_finite() && self.speed > 0.0) {
            return Err(CliError::Usage(format!(
                "--speed must be positive, got {}",
                self.speed
            )));
        }
        Ok(Pace::Speed(self.speed))
    }
}

fn print_alarm(m: &Entry) {
    let a = &m.alarm;
    let what = match a.kind.actuator() {
        Some(j) => format!("{} on actuator {j}", a.kind.name()),
        None => a.kind.name().to_string(),
    };
    let t = match m.event {
        EventKind::Cleared => a.cleared_t,
        _ => a.raised_t,
    };
    let t = t
        .map(|t| format!("{t:8.2} s"))
        .unwrap_or_else(|| "       - ".into());
    println!(
        "  t = {t}  {:6} {:8} {what}  (seq {}, {})",
        a.vehicle,
        m.event.as_str().to_uppercase(),
        m.seq,
        a.status
    );
}

/// Prints the verdicts; an error when any vehicle's disagrees with what was injected.
pub fn finish(report: &Report) -> Result<(), CliError> {
    println!("\n{}", report.table());
    println!(
        "{} samples in {:.1} s ({:.0} samples/s)",
        report.samples,
        report.wall.as_secs_f64(),
        report.samples as f64 / report.wall.as_secs_f64().max(1e-9)
    );
    if report.agree() {
        Ok(())
    } else {
        Err(CliError::Disagree)
    }
}

/// How the commands stream: with a progress bar, printing each alarm as it arrives.
pub fn connection(
    servers: Vec<String>,
    admin_token: Option<String>,
    pace: Pace,
    binary: bool,
) -> Connection {
    Connection {
        servers,
        admin_token,
        pace,
        binary,
        progress: true,
        on_alarm: Some(Box::new(print_alarm)),
    }
}

/// `UGV_FDI_ADMIN_TOKEN`, when set.
pub fn admin_token() -> Option<String> {
    std::env::var("UGV_FDI_ADMIN_TOKEN")
        .ok()
        .filter(|t| !t.is_empty())
}
