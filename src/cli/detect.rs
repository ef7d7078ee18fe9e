//! `detect` and `calibrate`: a log through the detector.

use super::DetectorArgs;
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

#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// A fault-free CSV or NDJSON sample log (`-` reads standard input).
    #[arg(long)]
    pub input: PathBuf,
    /// Thresholds are this multiple of the largest residual seen while armed.
    #[arg(long, default_value_t = 1.5)]
    pub margin: f64,
    #[command(flatten)]
    pub detector: DetectorArgs,
}

fn open(path: &Path) -> Result<Box<dyn BufRead>, String> {
    if path.as_os_str() == "-" {
        return Ok(Box::new(BufReader::new(std::io::stdin())));
    }
    let f =
        std::fs::File::open(path).map_err(|e| format!("cannot open {}: {e}", path.display()))?;
    Ok(Box::new(BufReader::new(f)))
}

/// Statistics of one replay.
#[derive(Default)]
struct Replay {
    samples: u64,
    first_t: Option<f64>,
    last_t: f64,
    armed_at: Option<f64>,
    armed_samples: u64,
    max_armed: [f64; 4],
    events: Vec<AlarmEvent>,
}

/// Feeds every sample of the log to `det`, calling `on_event` for each alarm event. The first
/// malformed or refused sample stops the replay with an error naming its line.
fn replay(
    path: &Path,
    det: &mut Detector,
    mut on_event: impl FnMut(&AlarmEvent) -> Result<(), String>,
) -> Result<Replay, String> {
    let name = path.display().to_string();
    let mut reader = Reader::new(open(path)?);
    let mut r = Replay::default();
    while let Some(item) = reader.next() {
        let s = item.map_err(|e| format!("{name}: {e}"))?;
        let step = det
            .push(&s)
            .map_err(|e| format!("{name}: line {}: {e}", reader.line()))?;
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
        return Err(format!("{name}: {}", LogError::Empty));
    }
    Ok(r)
}

fn summary(r: &Replay, det: &Detector) -> String {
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
        let what = match e.kind.actuator() {
            Some(j) => format!("{} {j}", e.kind.name()),
            None => e.kind.name().to_string(),
        };
        s += &format!("  t = {:9.3} s  {:?}  {what}\n", e.t, e.transition);
    }
    s
}

pub fn detect(a: &DetectArgs) -> Result<(), String> {
    let mut det = a.detector.build()?;
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    let r = replay(&a.input, &mut det, |e| {
        let line = serde_json::to_string(e).map_err(|e| e.to_string())?;
        writeln!(out, "{line}").map_err(|e| e.to_string())
    })?;
    eprint!("{}", summary(&r, &det));
    Ok(())
}

pub fn calibrate(a: &CalibrateArgs) -> Result<(), String> {
    if !(a.margin.is_finite() && a.margin >= 1.0) {
        return Err(format!("--margin must be at least 1, got {}", a.margin));
    }
    let mut det = a.detector.build()?;
    let r = replay(&a.input, &mut det, |_| Ok(()))?;
    if r.armed_samples == 0 {
        return Err("the detector never armed on this log: nothing to calibrate from".into());
    }
    if !r.events.is_empty() {
        eprintln!(
            "warning: the default thresholds raised {} event(s) on this log; is it fault-free?",
            r.events.len()
        );
    }
    // A floor at a tenth of the model's thresholds keeps a noise-free log from giving zero.
    let model = det.thresholds();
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
        serde_json::to_string_pretty(&out).map_err(|e| e.to_string())?
    );
    eprint!("{}", summary(&r, &det));
    Ok(())
}
