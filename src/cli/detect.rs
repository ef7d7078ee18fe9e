//! `detect`: a sample log through the detector, one JSON line per alarm event. The replay of
//! a log and its summary are shared with `calibrate`.

use super::{CliError, DetectorArgs};
use crate::detector::{AlarmEvent, Detector, Transition};
use crate::samplelog::{LogError, Reader};
use clap::Args;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

#[derive(Args, Debug)]
pub struct DetectArgs {
    /// CSV or NDJSON sample log (`-` reads standard input).
    #[arg(long)]
    pub input: PathBuf,
    #[command(flatten)]
    pub detector: DetectorArgs,
}

fn open(path: &Path) -> Result<Box<dyn BufRead>, CliError> {
    if path.as_os_str() == "-" {
        return Ok(Box::new(BufReader::new(std::io::stdin())));
    }
    let f = std::fs::File::open(path).map_err(|source| CliError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(Box::new(BufReader::new(f)))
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
}

/// Feeds every sample of the log to `det`, calling `on_event` for each alarm event. The first
/// malformed or refused sample stops the replay with an error naming its line.
pub(super) fn replay(
    path: &Path,
    det: &mut Detector,
    mut on_event: impl FnMut(&AlarmEvent) -> Result<(), CliError>,
) -> Result<Replay, CliError> {
    let name = path.display().to_string();
    let mut reader = Reader::new(open(path)?);
    let mut r = Replay::default();
    while let Some(item) = reader.next() {
        let s = item.map_err(|source| CliError::Log {
            path: name.clone(),
            source,
        })?;
        let step = det.push(&s).map_err(|source| CliError::Sample {
            path: name.clone(),
            line: reader.line(),
            source,
        })?;
        r.samples += 1;
        r.first_t.get_or_insert(s.t);
        r.last_t = s.t;
        if step.armed {
            r.armed_at.get_or_insert(s.t);
            r.armed_samples += 1;
            for (m, v) in r.max_armed.iter_mut().zip(step.residuals) {
                *m = m.max(v);
            }
        }
        for e in step.events.iter() {
            on_event(e)?;
            r.events.push(*e);
        }
    }
    if r.samples == 0 {
        return Err(CliError::Log {
            path: name,
            source: LogError::Empty,
        });
    }
    Ok(r)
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
    s += &format!("β̄ = {:.4}", det.friction_nominal());
    if let Some(b) = det.friction_estimate() {
        s += &format!(", β̂ = {b:.4}");
    }
    s += &format!("; thresholds {:.4?}\n", det.thresholds());
    let raised = r
        .events
        .iter()
        .filter(|e| e.transition == Transition::Raised)
        .count();
    s += &format!("{raised} alarm(s) raised\n");
    for e in &r.events {
        s += &format!("  t = {:9.3} s  {:?}  {}\n", e.t, e.transition, e.kind);
    }
    s
}

pub fn detect(a: &DetectArgs) -> Result<(), CliError> {
    let mut det = a.detector.build()?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let r = replay(&a.input, &mut det, |e| {
        serde_json::to_writer(&mut out, e).map_err(std::io::Error::from)?;
        Ok(writeln!(out)?)
    })?;
    eprint!("{}", summary(&r, &det));
    Ok(())
}
