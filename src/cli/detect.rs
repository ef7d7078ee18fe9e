//! `detect`: a sample log through the detector, one JSON line per alarm event. The replay of
//! a log and its summary are shared with `calibrate`.

use super::input::{At, BagArgs, Input, read_ahead};
use super::{CliError, DetectorArgs};
use crate::alarm::{AlarmKind, Magnitude};
use crate::detector::{AlarmEvent, Detector, Excitation, Restart, SampleError, Transition};
use crate::dynamics::Sample;
use crate::samplelog::LogError;
use clap::Args;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct DetectArgs {
    /// CSV or NDJSON sample log, or a ROS 2 bag in MCAP (`-` reads standard input).
    #[arg(long)]
    pub input: PathBuf,
    #[command(flatten)]
    pub detector: DetectorArgs,
    #[command(flatten)]
    pub bag: BagArgs,
}

/// Statistics of one replay.
#[derive(Default)]
pub(super) struct Replay {
    pub samples: u64,
    first_t: Option<f64>,
    last_t: f64,
    armed_at: Option<f64>,
    pub armed_samples: u64,
    pub max_armed: [f64; 4],
    pub events: Vec<AlarmEvent>,
    /// Implausible samples skipped (the server refuses them one by one the same way).
    skipped: u64,
}

/// One line of `detect`'s output for an event of `det`'s last step: the event, and for a raised
/// actuator fault its size so far (`magnitude`, null until the data tell) and the isolation's
/// `confidence`.
fn event_line(e: &AlarmEvent, det: &Detector) -> serde_json::Value {
    let mut v = serde_json::to_value(e).unwrap_or_default();
    if let (Transition::Raised, Some(j)) = (e.transition, e.kind.actuator()) {
        v["magnitude"] = serde_json::to_value(det.alarm_size(j)).unwrap_or_default();
        v["confidence"] = serde_json::to_value(e.confidence()).unwrap_or_default();
    }
    v
}

/// The `updated` line of an active alarm whose fault's size moved at vehicle time `t`.
fn resized_line(kind: AlarmKind, t: f64, magnitude: Magnitude) -> serde_json::Value {
    let mut v = serde_json::to_value(kind).unwrap_or_default();
    v["event"] = "updated".into();
    v["t"] = t.into();
    v["magnitude"] = serde_json::to_value(magnitude).unwrap_or_default();
    v
}

/// Feeds every sample of the log to `det`, calling `on_event` with each output line (an alarm
/// event, or an active alarm's new size, at most once a second while it moves). The first
/// malformed sample, or one that is not finite or goes back in time, stops the replay with an
/// error naming its line; an implausible one (a glitch) is skipped with a warning naming it.
/// The detector is built once the log has said what its torques are.
pub(super) fn replay(
    path: &Path,
    args: &DetectorArgs,
    bag: &BagArgs,
    mut on_event: impl FnMut(&serde_json::Value) -> Result<(), CliError>,
) -> Result<(Replay, Detector), CliError> {
    let name = path.display().to_string();
    let mut reader = Input::open(path, bag)?;
    let mut r = Replay::default();
    let first = reader.next().map(|item| (item, reader.at()));
    let mut det = args.build(reader.torque().unwrap_or_default())?;
    let mut take = |item: Result<Sample, LogError>, at: At| -> Result<(), CliError> {
        let s = item.map_err(|source| CliError::Log {
            path: name.clone(),
            source,
        })?;
        let step = match det.push(&s) {
            Ok(step) => step,
            Err(e @ SampleError::Implausible(_)) => {
                eprintln!("warning: {name}: {at}: skipped: {e}");
                r.skipped += 1;
                return Ok(());
            }
            Err(source) => {
                return Err(CliError::Sample {
                    path: name.clone(),
                    at: at.to_string(),
                    source,
                });
            }
        };
        match step.restart() {
            Some(Restart::Healed) => eprintln!(
                "warning: {name}: {at}: detector_reset: the state was not finite; the bank restarted unarmed"
            ),
            Some(Restart::ClockReset) => eprintln!(
                "note: {name}: {at}: the clock jumped to t = {}; the bank restarted unarmed",
                s.t
            ),
            _ => {}
        }
        r.samples += 1;
        r.first_t.get_or_insert(s.t);
        r.last_t = s.t;
        if step.armed() {
            r.armed_at.get_or_insert(s.t);
            r.armed_samples += 1;
            for (m, v) in r.max_armed.iter_mut().zip(step.residuals) {
                *m = m.max(v);
            }
        }
        for e in step.events(s.t).iter() {
            on_event(&event_line(&e, &det))?;
            r.events.push(e);
        }
        if step.resized() {
            for (kind, m) in det.resized() {
                on_event(&resized_line(kind, s.t, m))?;
            }
        }
        Ok(())
    };
    if let Some((item, at)) = first {
        take(item, at)?;
        read_ahead(reader, &mut take)?;
    }
    if r.samples == 0 {
        return Err(CliError::Log {
            path: name,
            source: LogError::Empty,
        });
    }
    Ok((r, det))
}

/// What a replay did, for stderr.
pub(super) fn summary(r: &Replay, det: &Detector) -> String {
    let mut s = format!(
        "{} samples over {:.2} s; ",
        r.samples,
        r.last_t - r.first_t.unwrap_or(0.0)
    );
    match r.armed_at {
        Some(t) => s += &format!("armed at t = {t:.2} s; "),
        None => s += "never armed (residuals did not settle); ",
    }
    let f = det.friction_status();
    let source = serde_json::to_value(f.source).unwrap_or_default();
    s += &format!(
        "β̄ = {:.4} ({}, ±{:.1} %)",
        f.nominal,
        source.as_str().unwrap_or(""),
        100.0 * f.uncertainty
    );
    match (f.estimate, f.excitation) {
        (Some(b), _) => s += &format!(", β̂ = {b:.4}"),
        (None, Excitation::Insufficient) => s += ", β̂ not supported (too little excitation)",
        (None, _) => {}
    }
    s += &format!("; thresholds {:.4?}\n", det.thresholds());
    let raised = r
        .events
        .iter()
        .filter(|e| e.transition == Transition::Raised)
        .count();
    if r.skipped > 0 {
        s += &format!("{} implausible sample(s) skipped\n", r.skipped);
    }
    s += &format!("{raised} alarm(s) raised\n");
    for e in &r.events {
        s += &format!("  t = {:9.3} s  {:?}  {}\n", e.t, e.transition, e.kind);
    }
    s
}

pub fn detect(a: &DetectArgs) -> Result<(), CliError> {
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let (r, det) = replay(&a.input, &a.detector, &a.bag, |e| {
        serde_json::to_writer(&mut out, e).map_err(std::io::Error::from)?;
        Ok(writeln!(out)?)
    })?;
    eprint!("{}", summary(&r, &det));
    Ok(())
}
